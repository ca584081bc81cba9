"""The control loop's process: its real-time settings, its backend, its safe stop at the end,
and the child-process entry of ``rig run`` (docs/design.md §3).

:func:`run_loop` applies the real-time settings (:mod:`drivers.host.realtime`), opens the backend,
runs a :class:`rig.run.loop.ControlLoop` and always stops safely (DA 0 V), in this process or in
the child ``python -m rig.run.loop_process SPEC.json`` (events as JSON lines on stdout).
"""

from __future__ import annotations

import contextlib
import json
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from drivers.host import realtime as rt
from drivers.host.processes import exit_with_parent, skip_exit_collection
from rig.config import validate
from rig.connection.backends import load_signal_map, open_backend
from rig.control.kernel import ensure_compiled
from rig.run.experiment import ExperimentConfig
from rig.run.jsonable import finite_json, json_default
from rig.run.loop import ControlLoop, Emit
from rig.run.record import RecordLayout, record_layout
from rig.run.ring import RecordRing
from rig.run.safety import SafetyStop, SafetySupervisor, SignalWaiter, StopRecord


def run_loop(
    config: ExperimentConfig,
    ring: RecordRing | None,
    emit: Emit,
    *,
    backend: Any = None,
    apply_rt: bool = True,
    install_signals: bool = True,
    layout: RecordLayout | None = None,
    signal_waiter: SignalWaiter | None = None,
    say: Callable[[str], None] | None = None,
) -> StopRecord:
    """Apply the real-time settings, open the backend, run the loop, always stop safely.

    Signals: ``signal_waiter`` (the loop process: a sigwait thread, see
    :class:`rig.run.safety.SignalWaiter`), else with ``install_signals`` Python handlers (in-process
    use; restored at the end). Real time (:mod:`drivers.host.realtime`) raises only the loop's
    own thread: run in-process it shares the process with the log writer and the telemetry,
    which must stay SCHED_OTHER. ``say``: where the safe stop's line goes (default stderr:
    the loop process's log)."""
    supervisor = SafetySupervisor(config.safety, emit=emit, out=say)
    if signal_waiter is not None:
        signal_waiter.attach(supervisor)
    elif install_signals:
        supervisor.install_signal_handlers()
    be = backend
    report: dict[str, str] = {}
    try:
        # the compiled controller loaded (or compiled) first: ~0.4 s of numba cache loading at
        # SCHED_FIFO would starve the rig on the CPU this loop shares with it, and spend that
        # CPU's real-time budget (RT throttling: both stall at the start of the run)
        ensure_compiled(config.controller.n_axes)
        if apply_rt:
            # before the backend opens: its timing probe claims the rig's lease, which then
            # lives on the heartbeat thread's frames, and mlockall of a large process stalls
            # every thread of it for as long as it takes (measured under load: past the rig's
            # 0.5 s lease timeout, and a loop whose lease lapsed at start-up is refused)
            t = config.timing
            report = rt.apply(
                sched_fifo=t.sched_fifo,
                priority=t.priority,
                cpus=t.cpus,
                mlockall=t.mlockall,
                gc_freeze=t.gc_freeze,
                cpu_latency_us=None if t.cpu_latency_us < 0 else t.cpu_latency_us,
            )
            emit("info", "real-time settings: " + rt.summary(report), t=0.0, cycle=0, rt=report)
        try:
            signal_map, _cal_hash = load_signal_map(config)
            if be is None:
                be = open_backend(config, lambda: supervisor.stop_request is not None)
            loop = ControlLoop(
                config, be, ring, emit, layout=layout, signal_map=signal_map, supervisor=supervisor
            )
        except BaseException as exc:
            if supervisor.stop_request is None:
                kind, message, data = SafetySupervisor.classify(exc)
                return supervisor.safe_stop(be, kind, f"start-up failed: {message}", **data)
            try:  # asked to stop while starting (the backend gave up for it): say that
                supervisor.check_requests()
            except SafetyStop as stop:
                return supervisor.safe_stop(
                    be, stop.kind, f"stopped during start-up: {stop.message}", **stop.data
                )
            raise  # pragma: no cover - check_requests raises whenever a stop was asked for
        return loop.run()
    finally:
        if report:
            rt.restore(report)
        if be is not None:
            with contextlib.suppress(Exception):
                be.close()
        if ring is not None:
            ring.mark_closed()
        supervisor.restore_signal_handlers()


class _StdoutEmit:
    """Events as JSON lines on a file descriptor (the child's stdout, read by ``rig run``)."""

    def __init__(self, fd: int) -> None:
        self.fd = fd

    def __call__(self, kind: str, message: str, t: float | None = None, cycle=None, **data):
        line = json.dumps(
            finite_json({"kind": kind, "message": message, "t": t, "cycle": cycle, "data": data}),
            default=json_default,
        )
        with contextlib.suppress(OSError):
            os.write(self.fd, (line + "\n").encode())


def main(argv: list[str] | None = None) -> int:
    """Child entry: ``python -m rig.run.loop_process SPEC.json``; spec = {config, ring_path}.

    SIGINT/SIGTERM (and the parent's death, PR_SET_PDEATHSIG) are taken by a sigwait thread
    set up before anything else (:class:`rig.run.safety.SignalWaiter`)."""
    signals = SignalWaiter()
    argv = sys.argv[1:] if argv is None else argv
    spec = json.loads(Path(argv[0]).read_text())
    with contextlib.suppress(OSError):
        os.unlink(argv[0])  # read: nothing of this run is left in /tmp however it ends
    exit_with_parent()
    config = validate(ExperimentConfig, spec["config"])
    out_fd = os.dup(1)
    os.dup2(2, 1)  # stray prints go to stderr; events own the original stdout
    emit = _StdoutEmit(out_fd)
    ring = RecordRing.attach(spec["ring_path"])
    ring.unlink()  # both sides have it mapped: no file is left behind however they end
    layout = record_layout(config)
    if layout.width != ring.width:
        emit("stop", "record layout differs from the logger's", reason="exception")
        return 2
    emit("info", f"loop process {os.getpid()} ready", t=0.0, cycle=0, pid=os.getpid())
    stop = run_loop(config, ring, emit, layout=layout, signal_waiter=signals)
    skip_exit_collection()  # the outputs are at 0 V and the stop is out: `rig run` waits for us
    return 0 if stop.kind == "end" else 1


if __name__ == "__main__":
    sys.exit(main())
