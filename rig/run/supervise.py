"""Supervision of a run (``rig run``): the run directory, the virtual rig and loop processes, the
log writer, telemetry and the status line, the stop, metrics and figures.

Process model (DESIGN.md section 3)::

    rig run (this process)          loop process                   virtual rig process
    ----------------------          ------------                   -------------------
    resolve config, run dir
    start virtual-hw  ------------------------------------------>  python -m virtual_hw ...
    start loop  ---------------->  python -m rig.run.loop SPEC.json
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
"""

from __future__ import annotations

import contextlib
import datetime as dt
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
from pathlib import Path
from typing import Any

from rig.connection.processes import ManagedProcess
from rig.connection.virtual_rig import (
    keep_off_cpus,
    plan_carrier,
    plan_cpus,
    start_virtual_rig,
    virtual_hw_command,
)
from rig.run.experiment import ExperimentConfig


class _Status:
    """The live status line (rich, from this process; never from the loop)."""

    def __init__(self, console: Any, duration_s: float, enabled: bool) -> None:
        self.console = console
        self.duration_s = duration_s
        self.enabled = enabled
        self.live = None
        self._last = 0.0
        self._last_print = 0.0
        self._rate: list[tuple[float, float]] = []

    def __enter__(self) -> _Status:
        if self.enabled and self.console is not None and self.console.is_terminal:
            from rich.live import Live

            self.live = Live("", console=self.console, refresh_per_second=4, transient=False)
            self.live.__enter__()
        return self

    def __exit__(self, *exc: Any) -> None:
        if self.live is not None:
            self.live.__exit__(None, None, None)

    def update(self, row: dict[str, float | None]) -> None:
        if not self.enabled or self.console is None:
            return
        now = time.monotonic()
        if now - self._last < 0.25:
            return
        self._last = now
        cyc = row.get("cycle") or 0.0
        self._rate.append((now, cyc))
        while len(self._rate) > 2 and now - self._rate[0][0] > 2.0:
            self._rate.pop(0)
        rate = None
        if len(self._rate) >= 2 and self._rate[-1][0] > self._rate[0][0]:
            (w0, c0), (w1, c1) = self._rate[0], self._rate[-1]
            rate = (c1 - c0) / (w1 - w0)

        def f(v: Any, fmt: str) -> str:
            return "-" if v is None else format(v, fmt)

        text = (
            f"t {f(row.get('t'), '6.2f')}/{self.duration_s:g} s | "
            f"{f(rate, '7.1f')} cycles/s | misses {int(row.get('missed') or 0)} | "
            f"deadline misses {int(row.get('skipped') or 0)} | F1 {f(row.get('F1'), '6.2f')} N | "
            f"k_hat {f(row.get('k_hat'), '.3g')} N/m"
        )
        if self.live is not None:
            self.live.update(text)
        elif now - self._last_print >= 5.0:
            self._last_print = now
            self.console.print(text, highlight=False)


def _row_view(layout: Any, row: Any) -> dict[str, float | None]:
    ix = layout.index

    def g(name: str) -> float | None:
        i = ix.get(name)
        if i is None:
            return None
        v = float(row[i])
        return v if v == v else None

    return {
        "t": g("t"),
        "cycle": g("cycle"),
        "F1": g("measurement.F1"),
        "k_hat": g("controller.k_hat"),
        "missed": g("timing.missed"),
        "skipped": g("timing.skipped"),
    }


def _file_sha256(path: str | None) -> str | None:
    if not path:
        return None

    try:
        return "sha256:" + hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except OSError:
        return None


def default_out_dir() -> Path:
    return Path("runs") / dt.datetime.now().strftime("%Y%m%d-%H%M%S")


def execute_run(
    config: ExperimentConfig,
    out_dir: Path,
    *,
    console: Any = None,
    status: bool = True,
    loop_process: bool | None = None,
    figures: bool = True,
    on_started: Callable[[dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """Run the experiment end to end; returns the metrics (also in ``out_dir/metrics.json``)."""
    import numpy as np

    from rig.config import dump_toml
    from rig.connection.backends import load_signal_map
    from rig.results.report import run_metrics, write_metrics
    from rig.run.loop import record_layout
    from rig.run.runlog import LogPump, RecordRing, RunLogWriter, columns_from_rows
    from rig.run.telemetry import TelemetryPublisher

    say = (lambda s: console.print(s, highlight=False)) if console is not None else (lambda s: None)
    if loop_process is None:
        loop_process = config.timing.logger == "process"
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    config = plan_carrier(config)
    shared = plan_cpus(config)
    if shared is not config:
        say(
            f"[dim]loop and virtual rig share CPU {shared.timing.cpus} "
            f"(virtual_rig.share_cpu = {config.virtual_rig.share_cpu})[/]"
        )
        config = shared
    own_cpus: set[int] | None = None
    if loop_process and config.timing.cpus and config.virtual_rig.cpus == config.timing.cpus:
        with contextlib.suppress(AttributeError, OSError):
            own_cpus = os.sched_getaffinity(0)
        rest = keep_off_cpus(config.timing.cpus)
        if rest is None:
            own_cpus = None
        else:
            say(f"[dim]log writer and telemetry (this process) on CPU {rest}[/]")
    config_toml = dump_toml(config)
    (out_dir / "config.toml").write_text(config_toml)
    _, cal_hash = load_signal_map(config)  # refuses a bad calibration file before anything runs
    if cal_hash is None:
        say("[dim]no calibration file: Appendix D's nominal scaling constants[/]")
    else:
        say(f"[dim]calibration {config.backend.calibration} ({cal_hash[:19]}...)[/]")
    layout = record_layout(config)
    ring = RecordRing.create(layout.width, capacity=config.logging.ring_capacity)
    writer = RunLogWriter(
        out_dir / "run.mcap", layout, flush_interval_s=config.logging.flush_interval_s
    )
    info = {
        "timing": config.run.mode,
        "backend": config.backend.name,
        "transport": config.backend.transport,
        "rate_hz": config.run.rate_hz,
        "loop": "process" if loop_process else "in-process",
        "calibration_file_sha256": _file_sha256(config.backend.calibration),
        "python": sys.version.split()[0],
        "host": socket.gethostname(),
        "started": dt.datetime.now().isoformat(timespec="seconds"),
    }
    writer.write_config(config_toml, cal_hash, config.backend.calibration, info)
    rows: list[Any] = []
    telemetry: TelemetryPublisher | None = None
    if config.telemetry.enabled:
        telemetry = TelemetryPublisher(
            layout,
            rig_id=config.run.rig_id,
            endpoint=config.telemetry.telemetry_endpoint,
            mode=config.telemetry.telemetry_mode,
            publish_hz=config.telemetry.publish_hz,
            F_d=config.controller.F_d,
            warn=lambda s: say(f"[yellow]{s}[/]"),
        )
        if not telemetry.start():
            telemetry = None
    stat = _Status(console, config.run.duration_s, status)
    latest: dict[str, Any] = {}

    def on_rows(batch: Any) -> None:
        rows.append(batch)
        if telemetry is not None:
            telemetry.offer(batch)
        latest["row"] = batch[-1]

    pump = LogPump(ring, writer, on_rows=on_rows)
    events: list[dict[str, Any]] = []
    ev_queue: queue.SimpleQueue[dict[str, Any]] = queue.SimpleQueue()
    shown: dict[str, int] = {}

    def record_event(ev: dict[str, Any]) -> None:
        events.append(ev)
        writer.event(ev.get("kind", "info"), ev.get("message", ""), ev.get("t"), ev.get("cycle"),
                     **(ev.get("data") or {}))  # fmt: skip
        kind = ev.get("kind")
        if kind == "fault" and telemetry is not None:
            telemetry.note_fault()
        if kind in ("fault", "warning"):
            key = f"{kind}:{ev.get('message')}"
            shown[key] = shown.get(key, 0) + 1
            if shown[key] <= 3:
                say(f"[yellow]{kind}:[/] {ev.get('message')} (t = {ev.get('t') or 0:.3f} s)")
            elif shown[key] == 4:
                say(f"[yellow]{kind}:[/] {ev.get('message')}: further ones counted, not printed")
        elif kind == "stop":
            reason = (ev.get("data") or {}).get("reason")
            colour = "green" if reason == "end" else "red"
            zeroed = (ev.get("data") or {}).get("outputs_zeroed")
            say(
                f"[{colour}]stopped ({reason}):[/] {ev.get('message')} "
                f"(DA outputs {'0 V' if zeroed else 'not confirmed; rig watchdog'})"
            )
        elif kind in ("start", "info") and not (ev.get("data") or {}).get("quiet"):
            say(f"[dim]{ev.get('message')}[/]")

    rig_proc: ManagedProcess | None = None
    loop_proc: ManagedProcess | None = None
    spec_path: str | None = None
    old_handlers: dict[int, Any] = {}
    forwarded: dict[str, int] = {"n": 0}

    def forward(signum: int, frame: Any) -> None:
        forwarded["n"] += 1
        if loop_proc is not None and loop_proc.poll() is None:
            loop_proc.signal(signum)

    try:
        if config.backend.name == "can" and not config.backend.connect:
            rig_proc = start_virtual_rig(config, out_dir / "virtual_hw.log")
            say(
                f"[dim]virtual rig started (pid {rig_proc.pid}): "
                f"{' '.join(virtual_hw_command(config)[1:])}[/]"
            )
        pids = {"rig_run": os.getpid(), "virtual_hw": rig_proc.pid if rig_proc else None}
        if loop_process:
            fd, spec_path = tempfile.mkstemp(prefix="rig-loop-", suffix=".json")
            with os.fdopen(fd, "w") as fh:
                json.dump(
                    {
                        "config": config.model_dump(mode="json", by_alias=True),
                        "ring_path": ring.path,
                    },
                    fh,
                )
            loop_proc = ManagedProcess(
                "loop",
                [sys.executable, "-m", "rig.run.loop", spec_path],
                out_dir / "loop.log",
                block_signals=True,
                stdout=subprocess.PIPE,
            )
            pids["loop"] = loop_proc.pid

            def read_events() -> None:
                assert loop_proc is not None and loop_proc.proc.stdout is not None
                for line in loop_proc.proc.stdout:
                    with contextlib.suppress(ValueError):
                        ev_queue.put(json.loads(line))
                ev_queue.put({"kind": "_eof"})

            reader = threading.Thread(target=read_events, name="loop-events", daemon=True)
            reader.start()
        else:
            pids["loop"] = os.getpid()
        (out_dir / "pids.json").write_text(json.dumps(pids) + "\n")
        if on_started is not None:
            on_started(pids)

        if loop_process:
            for sig in (signal.SIGINT, signal.SIGTERM):
                with contextlib.suppress(ValueError):
                    old_handlers[sig] = signal.signal(sig, forward)
            with stat:
                eof = False
                while True:
                    n = pump.pump_once()
                    while True:
                        try:
                            ev = ev_queue.get_nowait()
                        except queue.Empty:
                            break
                        if ev.get("kind") == "_eof":
                            eof = True
                        else:
                            record_event(ev)
                    if "row" in latest:
                        stat.update(_row_view(layout, latest["row"]))
                    if eof and loop_proc.poll() is not None:
                        break
                    if (
                        rig_proc is not None
                        and rig_proc.poll() is not None
                        and not forwarded.get("rig_dead")
                    ):
                        forwarded["rig_dead"] = 1
                        say(f"[red]virtual rig exited (code {rig_proc.poll()})[/]")
                    if n == 0:
                        time.sleep(0.01)
            pump.drain()
            code = loop_proc.proc.wait(10)
            if not any(e.get("kind") == "stop" for e in events):
                how = f"signal {-code}" if code is not None and code < 0 else f"exit code {code}"
                record_event(
                    {
                        "kind": "stop",
                        "message": f"loop process died ({how}) without a safe stop; "
                        "the rig's watchdog zeroes the outputs",
                        "t": float(latest["row"][layout.index["t"]]) if "row" in latest else None,
                        "data": {"reason": "loop_died", "outputs_zeroed": False},
                    }
                )
        else:
            from rig.run.loop import run_loop

            def emit(kind: str, message: str, t: float | None = None, cycle=None, **data: Any):
                ev_queue.put(
                    {"kind": kind, "message": message, "t": t, "cycle": cycle, "data": data}
                )

            pump.start()
            stop_box: dict[str, Any] = {}

            def status_loop() -> None:
                while "stop" not in stop_box:
                    while True:
                        try:
                            record_event(ev_queue.get_nowait())
                        except queue.Empty:
                            break
                    if "row" in latest:
                        stat.update(_row_view(layout, latest["row"]))
                    time.sleep(0.05)

            with stat:
                th = threading.Thread(target=status_loop, name="rig-status", daemon=True)
                th.start()
                try:
                    stop_box["record"] = run_loop(config, ring, emit, layout=layout)
                finally:
                    stop_box["stop"] = True
                    th.join(5)
            pump.stop()
            while True:
                try:
                    record_event(ev_queue.get_nowait())
                except queue.Empty:
                    break
    finally:
        if own_cpus is not None:
            with contextlib.suppress(OSError):
                os.sched_setaffinity(0, own_cpus)
        for sig, old in old_handlers.items():
            with contextlib.suppress(ValueError, TypeError):
                signal.signal(sig, old)
        if loop_proc is not None:
            loop_proc.stop(10.0)
        if rig_proc is not None:
            code = rig_proc.stop(config.virtual_rig.stop_timeout_s)
            say(f"[dim]virtual rig stopped (exit code {code})[/]")
        with contextlib.suppress(Exception):
            pump.drain()
        if telemetry is not None:
            stops = [e for e in events if e.get("kind") == "stop"]
            telemetry.finish((stops[-1].get("data") or {}).get("reason") if stops else None)
            telemetry.close()
        writer.close()
        ring.close()
        if spec_path:
            with contextlib.suppress(OSError):
                os.unlink(spec_path)

    table = np.concatenate(rows) if rows else np.empty((0, layout.width))
    cols = columns_from_rows(layout, table)
    timing = config.run.mode
    for e in events:
        if e.get("kind") == "start" and (e.get("data") or {}).get("timing"):
            timing = e["data"]["timing"]
    metrics = run_metrics(
        cols,
        config,
        events,
        timing=timing,
        extra={"calibration_hash": cal_hash, "log_complete": True, "out_dir": str(out_dir)},
    )
    write_metrics(metrics, out_dir)
    if figures and len(table):
        from rig.results.figures import make_figures

        make_figures(cols, out_dir, F_d=config.controller.F_d, title=out_dir.name)
    return metrics
