"""``python -m rig.cli ...`` is the ``rig`` command."""

from rig.cli import main

main()
