"""The controller side of the compliant-motion rig (Lanzon 1997).

Controller, nominal model, trajectories, the timed loop, runs, logs, reports, CLI and TUI.
"""
