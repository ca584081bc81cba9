"""The four screens of ``rig tui``: Connect, Calibrate, Run, Runs (keyboard first, 80 x 24).

Every screen reads the rig through the app's :class:`rig.tui.link.RigWorker` snapshot (polled on
a timer) or the run's telemetry (drained on a timer); no handler waits for the rig or a process.
"""

from rig.tui.screens.calibrate import CalibrateScreen
from rig.tui.screens.connect import ConnectScreen
from rig.tui.screens.run import RunScreen
from rig.tui.screens.runs import RunsScreen, default_runs_dir

__all__ = ["CalibrateScreen", "ConnectScreen", "RunScreen", "RunsScreen", "default_runs_dir"]
