"""``rig tui``: the terminal UI (textual) for connecting to a rig, calibrating it and running it.

See :mod:`rig.tui.app` for the screens and the process model.
"""
