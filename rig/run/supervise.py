"""Supervision of a run (``rig run``): the run directory, the virtual rig and loop processes, the
log writer, telemetry and the status line, the stop, metrics and figures.

Process model (docs/design.md §3)::

    rig run (this process)          loop process                   virtual rig process
    ----------------------          ------------                   -------------------
    resolve config, run dir
    start virtual-hw  ------------------------------------------>  python -m virtual_hw ...
    start loop  ---------------->  python -m rig.run.loop_process SPEC.json
    drain record ring  <--------   per-cycle record (shared mmap)
    MCAP writer, telemetry,        events (JSON lines, stdout)
    status line                    request/sample/DA  <---- CAN udp_multicast | Zenoh ---->
    on exit: drain, stop event,
    stop virtual-hw (TERM, KILL),
    metrics.json, figures

The loop process does only the loop: its records go into a lock-free ring in shared memory,
so the MCAP encoding, the Zenoh telemetry and the rich status line never take its GIL or its
core (``--in-process`` runs the loop in this process with the writer in a thread instead; rig
bench measures both). Every child is started in its own session (a terminal Ctrl-C reaches
``rig run`` only, which forwards it once), dies with its parent (PR_SET_PDEATHSIG), and is
stopped with a timeout in a ``finally`` (SIGTERM, then SIGKILL).

A log that cannot be written (disk full, an I/O error: :attr:`rig.run.runlog.RunLogWriter.failure`)
stops the run through the loop's own safe stop, as any other safety stop does: SIGTERM to the
loop process (its stop event is then logged with reason ``recording_failed``), or the stop
request of the loop run here; the outcome says what ``run.mcap`` holds.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import errno
import hashlib
import json
import os
import queue
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from rich.markup import escape

from drivers.host.processes import ManagedProcess
from drivers.host.signals import OPERATOR_STOP_SIGNALS
from rig.config import dump_toml
from rig.connection.backends import calibration_edited, load_signal_map, recorded_config
from rig.connection.virtual_rig import (
    keep_off_cpus,
    off_the_loops_cpus,
    plan_carrier,
    plan_cpus,
    start_virtual_rig,
    virtual_hw_command,
)
from rig.run.experiment import ExperimentConfig
from rig.run.foxglove_schemas import StandardTopics
from rig.run.live_view import LiveView
from rig.run.record import RecordLayout, record_layout
from rig.run.ring import RecordRing
from rig.run.row_store import RowStore
from rig.run.runlog import LogPump, RunLogWriter
from rig.run.safety import StopLine
from rig.run.status_line import StatusLine, row_view
from rig.run.telemetry import TelemetryPublisher


def _file_sha256(path: str | None) -> str | None:
    if not path:
        return None

    try:
        return "sha256:" + hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except OSError:
        return None


@dataclass
class RunOutcome:
    """What a finished run hands to its report (:mod:`rig.results.report`): the resolved
    configuration, the run directory, the record layout and every record the loop produced
    (also those the log could not take), the events (start, faults, stop), the calibration hash
    and the timing mode the loop ran in; if the recording failed, why
    (``"recording failed: No space left on device"``), how many rows ``run.mcap`` holds and up
    to which run time [s]."""

    config: ExperimentConfig
    out_dir: Path
    layout: RecordLayout
    table: np.ndarray
    events: list[dict[str, Any]]
    calibration_hash: str | None
    timing: str
    recording_failure: str | None = None
    rows_recorded: int | None = None
    recorded_until_t: float | None = None
    log_complete: bool = False  # run.mcap has its summary and footer


class RunSupervisor:
    """One run of the experiment, in named steps (see the module docstring for the processes).

    :meth:`run` = :meth:`plan` (carrier, CPUs, config.toml, calibration) -> :meth:`open_log`
    (record ring, MCAP writer, telemetry) -> :meth:`start_rig` -> :meth:`run_loop_process` or
    :meth:`run_loop_here` -> :meth:`close` (always: stop the children with a timeout, drain,
    close the log) -> :class:`RunOutcome`.
    """

    def __init__(
        self,
        config: ExperimentConfig,
        out_dir: Path,
        *,
        console: Any = None,
        status: bool = True,
        loop_process: bool | None = None,
        on_started: Callable[[dict[str, Any]], None] | None = None,
    ) -> None:
        self.config = config
        self.out_dir = Path(out_dir)
        self.console = console
        self.status_enabled = status
        if loop_process is None:
            loop_process = config.timing.logger == "process"
        self.loop_process = loop_process
        self.on_started = on_started
        self.events: list[dict[str, Any]] = []
        self.rows: RowStore | None = None  # made with the run directory (plan)
        self.latest: dict[str, Any] = {}
        self.cal_hash: str | None = None
        self.telemetry: TelemetryPublisher | None = None
        self.live_view: LiveView | None = None
        self.ring = self.writer = self.pump = None  # open_log's RecordRing, RunLogWriter, LogPump
        self.rig_proc: ManagedProcess | None = None
        self.loop_proc: ManagedProcess | None = None
        self._own_cpus: set[int] | None = None
        self._spec_path: str | None = None
        self._old_handlers: dict[int, Any] = {}
        self._shown: dict[str, int] = {}
        self._rig_dead_said = False
        self._ev_queue: queue.SimpleQueue[dict[str, Any]] = queue.SimpleQueue()
        self._held_stop: list[dict[str, Any]] = []  # stop events waiting for the ring drain
        self._stop_line = StopLine()
        #: (reason, message) of a SIGTERM this command sent the loop (a failed recording, a
        #: virtual rig that exited before the first sample): the loop's "signal" stop says it
        self._stopped_for: tuple[str, str] | None = None
        self._loop_started = False

    def say(self, text: str) -> None:
        if self.console is not None:
            self.console.print(text, highlight=False)

    # -- steps ---------------------------------------------------------------------------------
    def run(self) -> RunOutcome:
        """Run the experiment end to end (the outputs end at 0 V whatever happens)."""
        try:  # whatever fails, from the plan on, close() undoes what was set up
            self.plan()
            self.open_log()
            if self.writer.failure is not None:  # nothing has moved yet: do not start
                raise OSError(
                    self.writer.failure_errno or errno.EIO,
                    f"{self.writer.failure} before the run started ({self.out_dir / 'run.mcap'})",
                )
            self.start_rig()
            if self.loop_process:
                self.run_loop_process()
            else:
                self.run_loop_here()
        finally:
            self.close()
        table = np.empty((0, self.layout.width))
        if self.rows is not None:  # every record is in (close): mapped, the file can go
            table = self.rows.table()
            self.rows.close()
        timing = self.config.run.mode
        for e in self.events:
            if e.get("kind") == "start" and (e.get("data") or {}).get("timing"):
                timing = e["data"]["timing"]
        config = self.config
        if config.backend.connect and timing != config.run.mode:  # the rig decided (§3)
            config = config.model_copy(
                update={"run": config.run.model_copy(update={"mode": timing})}
            )
            # config.toml says what ran (the log's config metadata: what was asked)
            with contextlib.suppress(OSError):
                recorded = recorded_config(config, self.cal_hash)
                (self.out_dir / "config.toml").write_text(dump_toml(recorded))
        w = self.writer
        return RunOutcome(
            config,
            self.out_dir,
            self.layout,
            table,
            self.events,
            self.cal_hash,
            timing,
            recording_failure=w.failure,
            rows_recorded=w.rows_recorded,
            recorded_until_t=w.recorded_until_t,
            log_complete=w.complete,
        )

    def plan(self) -> None:
        """Carrier addresses, the CPU plan, the run directory's config.toml, the calibration."""
        self.out_dir.mkdir(parents=True, exist_ok=True)
        config = plan_carrier(self.config)
        shared = plan_cpus(config)
        planned = shared is not config
        if planned:
            t, vr = shared.timing, shared.virtual_rig
            where = (
                f"loop and virtual rig share CPU {t.cpus}"
                if vr.cpus == t.cpus
                else f"loop on CPU {t.cpus}, virtual rig on CPU {vr.cpus}"
            )
            self.say(f"[dim]{where} (virtual_rig.share_cpu = {config.virtual_rig.share_cpu})[/]")
            config = shared
        if self.loop_process and off_the_loops_cpus(config, planned):
            with contextlib.suppress(AttributeError, OSError):
                self._own_cpus = os.sched_getaffinity(0)
            rest = keep_off_cpus(config.timing.cpus)
            if rest is None:
                self._own_cpus = None
            else:
                self.say(f"[dim]log writer and telemetry (this process) on CPU {rest}[/]")
        self.config = config
        # a bad calibration file is refused before anything is written into the run directory
        _, self.cal_hash = load_signal_map(config)
        self.config_toml = dump_toml(recorded_config(config, self.cal_hash))  # no secrets
        (self.out_dir / "config.toml").write_text(self.config_toml)
        if self.cal_hash is None:
            self.say("[dim]no calibration file: Appendix D's nominal scaling constants[/]")
        else:
            self.say(
                f"[dim]calibration {escape(str(config.backend.calibration))} "
                f"({self.cal_hash[:19]}...)[/]"
            )
            edited = calibration_edited(str(config.backend.calibration), self.cal_hash)
            if edited is not None:  # a hand edit, used as given: said before the run
                self.say(f"[yellow]{escape(edited)}[/]")

    def open_log(self) -> None:
        """The record ring the loop writes, the MCAP writer that drains it, telemetry."""
        config = self.config
        self.layout = record_layout(config)
        self.rows = RowStore(self.out_dir, self.layout.width)
        self.ring = RecordRing.create(self.layout.width, capacity=config.logging.ring_capacity)
        if not self.loop_process:
            self.ring.unlink()  # mapped here, the loop's too: no file to leave behind
        fox = config.foxglove
        if fox.enabled:  # on the log writer's side: never in the loop's process (live_view)
            self.live_view = LiveView(
                host=fox.host, port=fox.port, warn=lambda s: self.say(f"[yellow]{escape(s)}[/]")
            )
        self.writer = RunLogWriter(
            self.out_dir / "run.mcap",
            self.layout,
            flush_interval_s=config.logging.flush_interval_s,
            on_failure=self._recording_failed,
            standard=StandardTopics(self.layout, F_d=config.controller.F_d),
            tee=self.live_view.tee if self.live_view is not None else None,
        )
        if self.live_view is not None:
            if self.live_view.start(self.writer.channels()):
                self.say(f"live view for Foxglove: {self.live_view.url}")
            else:
                self.live_view = None
        info = {
            "timing": config.run.mode,
            "backend": config.backend.name,
            "transport": config.backend.transport,
            "rate_hz": config.run.rate_hz,
            "loop": "process" if self.loop_process else "in-process",
            "calibration_file_sha256": _file_sha256(config.backend.calibration),
            "python": sys.version.split()[0],
            "host": socket.gethostname(),
            "started": dt.datetime.now().isoformat(timespec="seconds"),
        }
        self.writer.write_config(self.config_toml, self.cal_hash, config.backend.calibration, info)
        if config.telemetry.enabled:
            tel = config.telemetry
            self.telemetry = TelemetryPublisher(
                self.layout,
                rig_id=config.run.rig_id,
                endpoint=tel.telemetry_endpoint,
                mode=tel.telemetry_mode,
                publish_hz=tel.publish_hz,
                F_d=config.controller.F_d,
                warn=lambda s: self.say(f"[yellow]{escape(s)}[/]"),
            )
            if not self.telemetry.start():
                self.telemetry = None
        self.status = StatusLine(self.console, config.run.duration_s, self.status_enabled)
        self.pump = LogPump(self.ring, self.writer, on_rows=self._on_rows)

    def _on_rows(self, batch: np.ndarray) -> None:
        if self.rows is not None:
            self.rows.append(batch)
        if self.telemetry is not None:
            self.telemetry.offer(batch)
        self.latest["row"] = batch[-1]

    def _recording_failed(self, message: str) -> None:
        """The log could not be written (disk full, an I/O error; the writer's thread): the run
        stops through the loop's own safe stop, as for any other safety stop -- SIGTERM to the
        loop process, or the stop request of the loop running here."""
        where = f"[red]{escape(message)}[/] (writing {escape(str(self.out_dir / 'run.mcap'))})"
        if not self._loop_started:  # run() refuses to start
            self.say(where)
            return
        proc = self.loop_proc if self.loop_process else None
        ended = proc is not None and proc.poll() is not None
        if ended or any(e.get("kind") == "stop" for e in [*self.events, *self._held_stop]):
            # the writer lagged: the stop the loop said (an operator's too) stays its own
            self.say(f"{where}: after the loop had stopped (the last lines say what is on disk)")
            return
        # the loop's records reach the writer later: a fast (lockstep) loop may be done already
        self.say(f"{where}: the run is stopped if still going (the loop's safe stop, DA 0 V)")
        if self.loop_process:
            if proc is not None:  # still running (not ``ended``): its "signal" stop is ours
                self._stopped_for = ("recording_failed", message)
                proc.signal(signal.SIGTERM)
        else:
            self._stop_line.request("recording_failed", message)

    def record_event(self, ev: dict[str, Any]) -> None:
        """Log an event of the loop (MCAP, telemetry) and say what matters on the console."""
        kind, msg, data = ev.get("kind"), ev.get("message"), ev.get("data") or {}
        if kind == "stop" and self._stopped_for is not None and data.get("reason") == "signal":
            # the SIGTERM that stopped the loop process was ours: say why it was sent
            reason, msg_for = self._stopped_for
            data = {**data, "reason": reason, "loop_message": msg}
            msg = msg_for
            ev = {**ev, "message": msg, "data": data}
        self.events.append(ev)
        self.writer.event(kind or "info", msg or "", ev.get("t"), ev.get("cycle"), **data)
        if kind == "fault" and self.telemetry is not None:
            self.telemetry.note_fault()
        shown = escape(msg or "")  # a message is text, not console markup ("u = [nan, 1.2]")
        if kind in ("fault", "warning"):
            key = f"{kind}:{msg}"
            self._shown[key] = n = self._shown.get(key, 0) + 1
            if n <= 3:
                self.say(f"[yellow]{kind}:[/] {shown} (t = {ev.get('t') or 0:.3f} s)")
            elif n == 4:
                self.say(f"[yellow]{kind}:[/] {shown}: further ones counted, not printed")
        elif kind == "stop":
            reason = data.get("reason")
            colour = "green" if reason == "end" else "red"
            zeroer = (
                "rig watchdog" if self.config.run.mode == "realtime" else "the rig's lease timeout"
            )
            zeroed = "DA outputs " + (
                "0 V" if data.get("outputs_zeroed") else f"not confirmed; {zeroer}"
            )
            if data.get("backend_open") is False:  # stopped before a backend opened
                zeroed = "no backend open: no DA command was sent"
            self.say(f"[{colour}]stopped ({reason}):[/] {shown} ({zeroed})")
        elif kind in ("start", "info") and not data.get("quiet"):
            self.say(f"[dim]{shown}[/]")

    def start_rig(self) -> None:
        """The virtual rig process (unless the run connects to a rig that is already there)."""
        config = self.config
        if config.backend.name == "can" and not config.backend.connect:
            self.rig_proc = start_virtual_rig(
                config, self.out_dir / "virtual_hw.log", start_cpus=self._own_cpus
            )
            cmd = " ".join(virtual_hw_command(config)[1:])
            self.say(f"[dim]virtual rig started (pid {self.rig_proc.pid}): {escape(cmd)}[/]")

    def _pids(self) -> None:
        pids = {
            "rig_run": os.getpid(),
            "virtual_hw": self.rig_proc.pid if self.rig_proc else None,
            "loop": self.loop_proc.pid if self.loop_proc else os.getpid(),
        }
        (self.out_dir / "pids.json").write_text(json.dumps(pids) + "\n")
        if self.on_started is not None:
            self.on_started(pids)

    def _start_loop_process(self) -> None:
        fd, self._spec_path = tempfile.mkstemp(prefix="rig-loop-", suffix=".json")
        spec = {
            "config": self.config.model_dump(mode="json", by_alias=True),
            "ring_path": self.ring.path,
        }
        with os.fdopen(fd, "w") as fh:
            json.dump(spec, fh)
        self.loop_proc = ManagedProcess(
            "loop",
            [sys.executable, "-m", "rig.run.loop_process", self._spec_path],
            self.out_dir / "loop.log",
            block_signals=True,
            cpus=self._own_cpus,  # this process is off the real-time CPUs: not its children
            stdout=subprocess.PIPE,
        )
        threading.Thread(target=self._read_events, name="loop-events", daemon=True).start()

    def _read_events(self) -> None:
        """The loop process's events: JSON lines on its stdout (a thread of this process)."""
        assert self.loop_proc is not None and self.loop_proc.proc.stdout is not None
        for line in self.loop_proc.proc.stdout:
            with contextlib.suppress(ValueError):
                self._ev_queue.put(json.loads(line))
        self._ev_queue.put({"kind": "_eof"})

    def _forward(self, signum: int, frame: Any) -> None:
        """SIGINT/SIGTERM/SIGHUP to ``rig run`` (SIGHUP: the terminal closed, an ssh session
        lost; the children have sessions of their own and do not get it): passed to the loop
        process, which decides (its safe stop, naming the signal)."""
        if self.loop_proc is not None and self.loop_proc.poll() is None:
            self.loop_proc.signal(signum)

    def _drain_events(self, hold_stop: bool = False) -> bool:
        """Record the queued events; True once the loop process's output has ended. The stop
        event goes into the log after every record the loop put in the ring before it (the ring
        is drained first), so a log cut short never holds a stop whose records it lacks;
        ``hold_stop``: the ring is drained by another thread now, keep the stop for the next
        call without it."""
        eof = False
        while True:
            if self._held_stop and not hold_stop:
                self.pump.drain()
                self.record_event(self._held_stop.pop(0))
                continue
            try:
                ev = self._ev_queue.get_nowait()
            except queue.Empty:
                return eof
            if ev.get("kind") == "_eof":
                eof = True
            elif ev.get("kind") == "stop":
                self._held_stop.append(ev)
            else:
                self.record_event(ev)

    def run_loop_process(self) -> None:
        """The loop in its own process; this one drains the ring and watches the children."""
        self._start_loop_process()
        self._loop_started = True
        self._pids()
        for sig in OPERATOR_STOP_SIGNALS:  # a closed terminal too
            with contextlib.suppress(ValueError):
                self._old_handlers[sig] = signal.signal(sig, self._forward)
        assert self.loop_proc is not None
        eof, self._rows_at = False, time.monotonic()
        with self.status:
            while not (eof and self.loop_proc.poll() is not None):
                n = self.pump.pump_once()
                eof = self._drain_events() or eof
                if "row" in self.latest:
                    self.status.update(row_view(self.layout, self.latest["row"]))
                self._watch_rig()
                self._watch_cycles(n)
                if n == 0:
                    time.sleep(0.01)
        self.pump.drain()
        self._note_silent_death(self.loop_proc.proc.wait(10))

    def _watch_cycles(self, rows: int) -> None:
        """Say once when a running loop has put no record in the ring for 2 s (its process
        stopped, SIGSTOP, or a frozen machine): the status line would only stand still."""
        now = time.monotonic()
        if rows or "row" not in self.latest or self._held_stop:
            self._rows_at = now if rows else self._rows_at
            return
        if now - self._rows_at > 2.0 and not any(e.get("kind") == "stop" for e in self.events):
            self._rows_at = float("inf")  # said once
            self.say("[yellow]no cycle from the loop process for 2 s: is it stopped?[/]")

    def _watch_rig(self) -> None:
        """Say when the virtual rig this command started exits, and stop the loop at once:
        before its first sample its start-up would wait ``backend.startup_timeout_s`` for it,
        during the run its missed-sample limit (read as a lost link, or the machine's rate)."""
        rig, loop = self.rig_proc, self.loop_proc
        if rig is None or rig.poll() is None or self._rig_dead_said:
            return
        self._rig_dead_said = True
        code = rig.poll()
        self.say(f"[red]virtual rig exited (code {code})[/]")
        if loop is None or loop.poll() is not None:
            return
        if "row" not in self.latest:
            self.say("[red]the run cannot start without it: stopping the loop[/]")
            why = ("exception", f"start-up failed: the virtual rig exited (code {code}) before "
                   "the loop's first sample (its log is shown below)")  # fmt: skip
        else:
            self.say("[red]no rig to sample: stopping the loop (outputs 0 V)[/]")
            why = ("missed", f"the virtual rig process exited (code {code}) during the run: no "
                   "rig to sample (virtual_hw.log in the run directory says why)")  # fmt: skip
        self._stopped_for = why
        loop.signal(signal.SIGTERM)

    def _note_silent_death(self, code: int | None) -> None:
        """A loop process that died without its stop event (SIGKILL): say so in the log."""
        if any(e.get("kind") == "stop" for e in self.events):
            return
        how = f"signal {-code}" if code is not None and code < 0 else f"exit code {code}"
        row = self.latest.get("row")
        self.record_event(
            {
                "kind": "stop",
                "message": f"loop process died ({how}) without a safe stop; "
                "the rig zeroes the outputs (its watchdog in real time, the lease timeout in "
                "lockstep)",
                "t": float(row[self.layout.index["t"]]) if row is not None else None,
                "data": {"reason": "loop_died", "outputs_zeroed": False},
            }
        )

    def run_loop_here(self) -> None:
        """The loop in this process (``--in-process``), the log writer in a thread."""

        def emit(kind: str, message: str, t: float | None = None, cycle=None, **data: Any):
            self._ev_queue.put({"kind": kind, "message": message, "t": t, "cycle": cycle,
                                "data": data})  # fmt: skip

        from rig.run.loop_process import run_loop  # the loop's modules: only when it runs here

        self._pids()
        self._loop_started = True  # a stop request now waits for the loop's supervisor
        self.pump.start()
        done = threading.Event()

        def status_loop() -> None:
            while not done.is_set():
                self._drain_events(hold_stop=True)  # the pump thread drains the ring
                if "row" in self.latest:
                    self.status.update(row_view(self.layout, self.latest["row"]))
                time.sleep(0.05)

        with self.status:
            th = threading.Thread(target=status_loop, name="rig-status", daemon=True)
            th.start()
            try:
                run_loop(
                    self.config,
                    self.ring,
                    emit,
                    layout=self.layout,
                    signal_waiter=self._stop_line,  # type: ignore[arg-type]
                    # the stop event is said here ("stopped (...)", _on_event): not twice
                    say=lambda line: None,
                )
            finally:
                done.set()
                th.join(5)
        self.pump.stop()
        self._drain_events()

    def close(self) -> None:
        """Always: CPUs and signal handlers back, children stopped with a timeout, log closed."""
        if self._own_cpus is not None:
            with contextlib.suppress(OSError):
                os.sched_setaffinity(0, self._own_cpus)
        for sig, old in self._old_handlers.items():
            with contextlib.suppress(ValueError, TypeError):
                signal.signal(sig, old)
        if self.loop_proc is not None:
            self.loop_proc.stop(10.0)
        if self.rig_proc is not None:
            code = self.rig_proc.stop(self.config.virtual_rig.stop_timeout_s)
            self.say(f"[dim]virtual rig stopped (exit code {code})[/]")
        if self.pump is not None:
            with contextlib.suppress(Exception):
                self.pump.stop()  # the thread's or this drain: every record, then the stop event
                self._drain_events()
        if self.telemetry is not None:
            stops = [e for e in self.events if e.get("kind") == "stop"]
            self.telemetry.finish((stops[-1].get("data") or {}).get("reason") if stops else None)
            self.telemetry.close()
        if self.writer is not None:
            self.writer.close()
        if self.live_view is not None:
            self.live_view.close()
        if self.ring is not None:
            self.ring.close()
        if self._spec_path:
            with contextlib.suppress(OSError):
                os.unlink(self._spec_path)


def execute_run(config: ExperimentConfig, out_dir: Path, **options: Any) -> RunOutcome:
    """The run end to end (:class:`RunSupervisor`); its report: ``rig.results.report``."""
    return RunSupervisor(config, out_dir, **options).run()
