"""Real-time settings of the loop process: :mod:`drivers.host.realtime`, which every rig process
uses (the reasons for its order -- SCHED_FIFO last, only once started -- are written there).

The loop calls ``apply(sched_fifo=..., priority=..., cpus=..., mlockall=..., gc_freeze=...)``
after its backend is open and before its first cycle, logs ``summary(report)`` and calls
``restore(report)`` at the end. It raises only its own thread (``all_threads`` off): run in-process
it shares the process with the log writer and the telemetry, which must stay SCHED_OTHER.
"""

from __future__ import annotations

from drivers.host.realtime import apply, restore, summary

__all__ = ["apply", "restore", "summary"]
