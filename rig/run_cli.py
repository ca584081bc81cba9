"""``rig run``, ``rig report``, ``rig export``, ``rig bench`` (issue 4 items 3, 5, 7).

Process model of ``rig run`` (DESIGN.md §3)::

    rig run (this process)          loop process                   virtual rig process
    ----------------------          ------------                   -------------------
    resolve config, run dir
    start virtual-hw  ------------------------------------------>  python -m virtual_hw ...
    start loop  ---------------->  python -m rig.loop SPEC.json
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
from typing import Annotated, Any

import typer

from rig.experiment import ExperimentConfig

# --------------------------------------------------------------------------------------------
# configuration
# --------------------------------------------------------------------------------------------


def resolve_config(
    config: Path | None = None,
    sets: list[str] | None = None,
    **cli: Any,
) -> ExperimentConfig:
    """Shipped thesis experiment < ``--config`` < command-line options < ``--set``."""
    from rig.config import apply_overrides, read_toml, validate
    from rig.experiment import _merge, default_scenario_path

    data = read_toml(default_scenario_path())
    if config is not None:
        data = _merge(data, read_toml(config))
    opts: dict[str, dict[str, Any]] = {}

    def put(section: str, key: str, value: Any) -> None:
        if value is not None:
            opts.setdefault(section, {})[key] = value

    put("run", "rate_hz", cli.get("rate"))
    put("run", "duration_s", cli.get("duration"))
    put("run", "mode", cli.get("mode"))
    put("run", "seed", cli.get("seed"))
    put("backend", "name", cli.get("backend"))
    if cli.get("connect"):
        put("backend", "connect", True)
    put("backend", "transport", cli.get("transport"))
    put("backend", "can_interface", cli.get("can_interface"))
    put("backend", "can_channel", cli.get("can_channel"))
    put("backend", "can_port", cli.get("can_port"))
    put("backend", "endpoint", cli.get("endpoint"))
    if cli.get("calibration") is not None:
        put("backend", "calibration", str(cli["calibration"]))
    put("telemetry", "telemetry_endpoint", cli.get("telemetry_endpoint"))
    if cli.get("telemetry") is not None:
        put("telemetry", "enabled", bool(cli["telemetry"]))
    if cli.get("virtual_config") is not None:
        put("virtual_rig", "config", str(cli["virtual_config"]))
    data = _merge(data, opts)
    data = apply_overrides(ExperimentConfig, data, list(sets or []))
    return validate(ExperimentConfig, data)


def _free_tcp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    try:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
    finally:
        s.close()


def plan_carrier(config: ExperimentConfig) -> ExperimentConfig:
    """Fill in the carrier addresses ``rig run`` picks itself for the virtual rig it starts.

    udp_multicast: a free port and a group derived from it (isolation from other runs and
    tests on this host); Zenoh: a free loopback TCP port that the rig listens on.
    """
    b = config.backend
    if b.connect or b.name != "can":
        return config
    upd: dict[str, Any] = {}
    if b.transport == "zenoh":
        if not b.endpoint:
            upd["endpoint"] = f"tcp/127.0.0.1:{_free_tcp_port()}"
    elif b.can_interface == "udp_multicast" and (not b.can_channel or not b.can_port):
        from drivers.backends.can_backend import free_udp_multicast_config

        free = free_udp_multicast_config()
        upd["can_channel"] = b.can_channel or free["channel"]
        upd["can_port"] = b.can_port or free["port"]
    if not upd:
        return config
    return config.model_copy(update={"backend": b.model_copy(update=upd)})


def plan_cpus(config: ExperimentConfig) -> ExperimentConfig:
    """CPU affinity of the loop and of the virtual rig ``rig run`` starts (``share_cpu``).

    The plan: the loop (SCHED_FIFO ``timing.priority``) and the emulated rig (SCHED_FIFO
    ``virtual_rig.priority``, below the loop) on one CPU, this process (log writer, telemetry,
    status line) on the others (:func:`keep_off_cpus`).

    - The rig below the loop on the same CPU can never preempt the loop's computation: it runs
      while the loop waits for its sample (it is what the loop waits for) or for its next
      deadline. The hand-offs (request -> sample -> command) stay on one CPU: no wake-up of an
      idle vCPU, which costs hundreds of microseconds on a VM.
    - On a VM a vCPU is sometimes frozen by the hypervisor (measured on a 2-vCPU VM under load:
      3-8 ms in every 100 ms once the VM exceeds its quota, now and then 50-100 ms). With the
      loop and the emulated rig on different CPUs such a stall stops only one of them: the loop
      alone -> the rig's watchdog trips; the rig alone -> the loop misses samples. On one CPU
      the stall pauses both (the rig slips its clock over its own pauses, ``virtual_hw.server``).
    - Not for Zenoh (auto): its delivery threads would stay free while the two main threads
      share a CPU (measured: shared 0/2 runs complete, apart 2/2 with 5 misses).
    """
    b, vr, t = config.backend, config.virtual_rig, config.timing
    if b.connect or b.name != "can" or config.run.mode != "realtime" or vr.share_cpu == "never":
        return config
    if vr.share_cpu == "auto" and (t.cpus or vr.cpus or b.transport == "zenoh"):
        return config
    try:
        available = sorted(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return config
    if len(available) < 2 and vr.share_cpu == "auto":
        return config
    # one of the CPUs, by process id: concurrent runs (test suites) spread over the CPUs
    cpus = list(t.cpus or vr.cpus or [available[os.getpid() % len(available)]])
    return config.model_copy(
        update={
            "timing": t.model_copy(update={"cpus": cpus}),
            "virtual_rig": vr.model_copy(update={"cpus": cpus}),
        }
    )


def keep_off_cpus(rt_cpus: list[int]) -> list[int] | None:
    """Move this process (and the threads it starts later) off the real-time CPUs, when other
    CPUs are left; returns the CPUs it now runs on, or None if it was left alone."""
    try:
        available = set(os.sched_getaffinity(0))
        rest = available - set(rt_cpus)
        if not rest or rest == available:
            return None
        os.sched_setaffinity(0, rest)
    except (AttributeError, OSError):
        return None
    return sorted(rest)


# --------------------------------------------------------------------------------------------
# child processes
# --------------------------------------------------------------------------------------------


def _child_preexec(fifo_priority: int = 0, block_signals: bool = False) -> Callable[[], None]:
    """Runs in the child between fork and exec: die with the parent; optional SCHED_FIFO;
    optionally SIGINT/SIGTERM blocked from exec on (the loop takes them in a sigwait thread,
    :class:`rig.safety.SignalWaiter`; every thread its imports start inherits the mask)."""

    def preexec() -> None:  # pragma: no cover - runs in the child
        with contextlib.suppress(Exception):
            import ctypes

            ctypes.CDLL(None).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
        if block_signals:
            signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
        if fifo_priority > 0:
            with contextlib.suppress(Exception):
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(fifo_priority))

    return preexec


class ManagedProcess:
    """A child process in its own session, dying with us, stopped with a timeout."""

    def __init__(
        self,
        name: str,
        cmd: list[str],
        log_path: Path | None,
        fifo_priority: int = 0,
        block_signals: bool = False,
        **popen: Any,
    ) -> None:
        self.name = name
        self.cmd = cmd
        self.log_path = log_path
        self._log = open(log_path, "ab") if log_path else subprocess.DEVNULL  # noqa: SIM115
        env = dict(os.environ)
        env.setdefault("PYTHONUNBUFFERED", "1")
        # 2x2 linear algebra: no BLAS worker threads (they spin after a call, at the child's
        # real-time priority once it has one)
        env.setdefault("OPENBLAS_NUM_THREADS", "1")
        self.proc = subprocess.Popen(
            cmd,
            stdin=subprocess.DEVNULL,
            stdout=popen.pop("stdout", self._log),
            stderr=popen.pop("stderr", self._log),
            start_new_session=True,
            preexec_fn=_child_preexec(fifo_priority, block_signals)
            if sys.platform.startswith("linux")
            else None,
            env=env,
            **popen,
        )

    @property
    def pid(self) -> int:
        return self.proc.pid

    def poll(self) -> int | None:
        return self.proc.poll()

    def signal(self, sig: int) -> None:
        with contextlib.suppress(ProcessLookupError):
            self.proc.send_signal(sig)

    def stop(self, timeout_s: float = 5.0) -> int | None:
        """SIGTERM, wait, SIGKILL, wait. Returns the exit code."""
        try:
            if self.proc.poll() is None:
                self.signal(signal.SIGTERM)
                try:
                    self.proc.wait(timeout_s)
                except subprocess.TimeoutExpired:
                    self.signal(signal.SIGKILL)
                    self.proc.wait(timeout_s)
        finally:
            if self._log is not subprocess.DEVNULL:
                with contextlib.suppress(Exception):
                    self._log.close()
        return self.proc.returncode


def virtual_hw_command(config: ExperimentConfig) -> list[str]:
    """``python -m virtual_hw ...`` for the rig ``rig run`` starts (carrier planned already)."""
    b = config.backend
    vr = config.virtual_rig
    cmd = [sys.executable, "-m", "virtual_hw", "--mode", config.run.mode]
    cmd += ["--seed", str(config.run.seed), "--watchdog-ms", f"{vr.watchdog_ms:g}"]
    if b.transport == "zenoh":
        cmd += ["--transport", "zenoh", "--endpoint", str(b.endpoint)]
        cmd += ["--rig-id", config.run.rig_id]
    else:
        cmd += ["--transport", "can", "--can-interface", b.can_interface]
        if b.can_channel:
            cmd += ["--can-channel", str(b.can_channel)]
        if b.can_port:
            cmd += ["--can-port", str(b.can_port)]
    if vr.config:
        cmd += ["--config", str(vr.config)]
    if vr.sched_fifo and config.run.mode == "realtime":
        cmd += ["--rt-priority", str(vr.priority)]
    if vr.cpus:
        cmd += ["--cpus", ",".join(str(c) for c in vr.cpus)]
    cmd += list(vr.extra_args)
    return cmd


def start_virtual_rig(config: ExperimentConfig, log_path: Path | None) -> ManagedProcess:
    """The virtual rig stands in for hardware, so it gets SCHED_FIFO when permitted (and when
    the run is real time): an emulated card that answers late is not what a real card does.

    The rig switches itself to SCHED_FIFO once it is on the bus (``virtual-hw --rt-priority``),
    not from exec on: its ~1 s of imports at real-time priority would starve the other
    real-time tasks of its CPU and spend that CPU's real-time budget. Its priority is below the
    loop's (:func:`plan_cpus`: it never preempts the loop's computation)."""
    return ManagedProcess("virtual-hw", virtual_hw_command(config), log_path)


# --------------------------------------------------------------------------------------------
# the run
# --------------------------------------------------------------------------------------------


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
    import hashlib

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
    from rig.loop import load_signal_map, record_layout
    from rig.report import run_metrics, write_metrics
    from rig.runlog import LogPump, RecordRing, RunLogWriter, columns_from_rows
    from rig.telemetry import TelemetryPublisher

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
                [sys.executable, "-m", "rig.loop", spec_path],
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
            from rig.loop import run_loop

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
        from rig.figures import make_figures

        make_figures(cols, out_dir, F_d=config.controller.F_d, title=out_dir.name)
    return metrics


# --------------------------------------------------------------------------------------------
# commands
# --------------------------------------------------------------------------------------------


def run(
    config: Annotated[
        Path | None, typer.Option("--config", "-c", help="Experiment TOML over the defaults.")
    ] = None,
    set_: Annotated[
        list[str] | None,
        typer.Option("--set", help="Override one key: key=value (e.g. lambda=20, rate_hz=1000)."),
    ] = None,
    backend: Annotated[
        str | None, typer.Option("--backend", help="I/O backend: can | sim | an installed NAME.")
    ] = None,
    connect: Annotated[
        bool, typer.Option("--connect", help="Use a rig that is already running (no spawn).")
    ] = False,
    transport: Annotated[
        str | None, typer.Option("--transport", help="Carrier of the can backend: can | zenoh.")
    ] = None,
    can_interface: Annotated[
        str | None, typer.Option("--can-interface", help="python-can interface (udp_multicast).")
    ] = None,
    can_channel: Annotated[
        str | None, typer.Option("--can-channel", help="python-can channel (multicast group).")
    ] = None,
    can_port: Annotated[
        int | None, typer.Option("--can-port", help="udp_multicast port (default: a free one).")
    ] = None,
    endpoint: Annotated[
        str | None, typer.Option("--endpoint", help="Zenoh endpoint of the rig (tcp/HOST:PORT).")
    ] = None,
    rate: Annotated[
        float | None, typer.Option("--rate", help="Loop rate [Hz] (default 250).")
    ] = None,
    mode: Annotated[
        str | None, typer.Option("--mode", help="realtime | lockstep (default realtime).")
    ] = None,
    duration: Annotated[
        float | None, typer.Option("--duration", help="Run length [s] (default 25).")
    ] = None,
    seed: Annotated[int | None, typer.Option("--seed", help="Virtual rig seed.")] = None,
    calibration: Annotated[
        Path | None, typer.Option("--calibration", help="Calibration TOML (hash is logged).")
    ] = None,
    virtual_config: Annotated[
        Path | None, typer.Option("--virtual-config", help="virtual-hw --config TOML.")
    ] = None,
    out: Annotated[
        Path | None, typer.Option("--out", "-o", help="Run directory (default runs/<timestamp>).")
    ] = None,
    telemetry_endpoint: Annotated[
        str | None,
        typer.Option("--telemetry-endpoint", help="Zenoh telemetry endpoint (tcp/127.0.0.1:7447)."),
    ] = None,
    telemetry: Annotated[
        bool | None, typer.Option("--telemetry/--no-telemetry", help="Publish telemetry.")
    ] = None,
    in_process: Annotated[
        bool,
        typer.Option(
            "--in-process",
            help="Run the loop in this process, the log writer in a thread (timing.logger).",
        ),
    ] = False,
    no_figures: Annotated[bool, typer.Option("--no-figures", help="Skip the PNG figures.")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No live status line.")] = False,
) -> None:
    """Run the thesis experiment (Appendix D, circle + wall, F_d = -3 N) and print the metrics.

    By default: 25 s at 250 Hz in real time against a virtual rig that this command starts as
    its own process over CAN (python-can udp_multicast) and stops afterwards.
    """
    from rich.console import Console

    from rig.config import ConfigError
    from rig.metrics import summary_lines

    console = Console(stderr=True)
    try:
        cfg = resolve_config(
            config,
            set_,
            rate=rate,
            duration=duration,
            mode=mode,
            seed=seed,
            backend=backend,
            connect=connect,
            transport=transport,
            can_interface=can_interface,
            can_channel=can_channel,
            can_port=can_port,
            endpoint=endpoint,
            calibration=calibration,
            telemetry_endpoint=telemetry_endpoint,
            telemetry=telemetry,
            virtual_config=virtual_config,
        )
    except ConfigError as err:
        console.print(f"[red]config error:[/] {err}")
        raise typer.Exit(2) from None
    out_dir = out if out is not None else default_out_dir()
    try:
        metrics = execute_run(
            cfg,
            out_dir,
            console=console,
            status=not quiet,
            loop_process=False if in_process else None,
            figures=not no_figures,
        )
    except Exception as exc:  # set-up failures (calibration, ring, ...): say it, non-zero exit
        console.print(f"[red]run failed:[/] {type(exc).__name__}: {exc}")
        raise typer.Exit(1) from None
    lines = summary_lines(metrics)
    verdict = [ln for ln in lines if ln.startswith("real time NOT held")]
    typer.echo("\n".join(ln for ln in lines if ln not in verdict))
    typer.echo(f"run directory: {out_dir}")
    for ln in verdict:  # the last word: what failed was the machine's timing, not the physics
        console.print(f"[red]{ln}[/]", highlight=False, soft_wrap=True)
    raise typer.Exit(0 if metrics.get("stop_reason") == "end" else 1)


def report(
    run_dir: Annotated[Path, typer.Argument(help="Run directory (or its run.mcap).")],
    no_figures: Annotated[bool, typer.Option("--no-figures", help="Metrics only.")] = False,
) -> None:
    """Re-make metrics.json and the figures of a run from its run.mcap (also a killed run)."""
    from rig.metrics import summary_lines
    from rig.report import make_report

    path = run_dir if run_dir.is_dir() else run_dir.parent
    if not (path / "run.mcap").exists():
        typer.echo(f"no run.mcap in {path}", err=True)
        raise typer.Exit(2)
    m = make_report(path, figures=not no_figures)
    typer.echo("\n".join(summary_lines(m)))
    typer.echo(f"wrote {path / 'metrics.json'}" + ("" if no_figures else " and figures"))


def export(
    run_dir: Annotated[Path, typer.Argument(help="Run directory (or its run.mcap).")],
    fmt: Annotated[
        str, typer.Option("--format", "-f", help="csv | parquet | control-dat.")
    ] = "csv",
    out: Annotated[Path | None, typer.Option("--out", "-o", help="Output file.")] = None,
) -> None:
    """Export a run log as CSV, Parquet or the thesis's control.dat column order."""
    from rig.export import FORMATS, SUFFIX
    from rig.export import export as do_export
    from rig.runlog import read_run

    if fmt not in FORMATS:
        typer.echo(f"--format {fmt!r} must be one of {', '.join(FORMATS)}", err=True)
        raise typer.Exit(2)
    path = run_dir if run_dir.is_dir() else run_dir.parent
    if not (path / "run.mcap").exists():
        typer.echo(f"no run.mcap in {path}", err=True)
        raise typer.Exit(2)
    run_data = read_run(path / "run.mcap")
    target = out or (path / ("control.dat" if fmt == "control-dat" else f"run{SUFFIX[fmt]}"))
    meta = {"calibration_hash": run_data.calibration_hash, "log_complete": run_data.complete}
    do_export(run_data.columns, fmt, target, metadata=meta)
    typer.echo(
        f"wrote {target} ({len(run_data)} rows{'' if run_data.complete else ', log truncated'})"
    )


# --------------------------------------------------------------------------------------------
# rig bench
# --------------------------------------------------------------------------------------------

_BARE_LOOP = """
import json, sys, time
import numpy as np
from rig import rt
from rig.loop import DeadlineClock
rate, dur, spin = float(sys.argv[1]), float(sys.argv[2]), float(sys.argv[3])
report = rt.apply()
clock = DeadlineClock(1.0 / rate, spin)
n = int(rate * dur)
lat = np.empty(n)
skipped = 0
clock.start()
for i in range(n):
    d = clock.deadline_ns()
    w = clock.wait()
    lat[i] = (w - d) * 1e-3
    skipped += clock.advance(time.perf_counter_ns())
print(json.dumps({"p50": float(np.percentile(lat, 50)), "p99": float(np.percentile(lat, 99)),
                  "ticks": n + skipped, "skipped": skipped, "rt": report}))
"""

_ECHO_PEER = """
import json, sys
import can
c = json.loads(sys.argv[1])
if c["transport"] == "zenoh":
    bus = can.Bus(interface="zenoh", channel="bench", listen=c["endpoint"], node="echo",
                  close_timeout=1.0)
else:
    bus = can.Bus(interface="udp_multicast", channel=c["channel"], port=c["port"])
print("ready", flush=True)
try:
    while True:
        m = bus.recv(1.0)
        if m is None:
            continue
        if m.arbitration_id == 0x100:
            bus.send(can.Message(arbitration_id=0x110, data=m.data, is_extended_id=False))
        elif m.arbitration_id == 0x7FF:
            break
finally:
    bus.shutdown()
"""


def _bare_sleep_loop(rate: float, duration_s: float, spin_us: float) -> dict[str, Any]:
    """The DeadlineClock alone (same rt settings, own process): the pacing baseline."""
    out = subprocess.run(
        [sys.executable, "-c", _BARE_LOOP, str(rate), str(duration_s), str(spin_us)],
        capture_output=True,
        text=True,
        timeout=duration_s + 60,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def _pingpong(transport: str, n: int = 2000) -> dict[str, Any]:
    """The carrier's bare ping-pong with an echo process (8-byte frame out, one back) [us]."""
    import numpy as np

    if transport == "sim":
        from virtual_hw.rig import VirtualRig

        rig = VirtualRig(seed=1)
        rig.apply_da((0.0, 0.0), arm=True)
        ts = []
        for _ in range(n):
            t0 = time.perf_counter_ns()
            rig.advance(1e-3)
            rig.sample()
            ts.append(time.perf_counter_ns() - t0)
        a = np.array(ts) * 1e-3
        return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)),
                "what": "VirtualRig.advance(1 ms) + sample(), in-process"}  # fmt: skip
    import can

    if transport == "zenoh":
        c = {"transport": "zenoh", "endpoint": f"tcp/127.0.0.1:{_free_tcp_port()}"}
    else:
        from drivers.backends.can_backend import free_udp_multicast_config

        free = free_udp_multicast_config()
        c = {"transport": "udp_multicast", "channel": free["channel"], "port": free["port"]}
    peer = ManagedProcess(
        "echo", [sys.executable, "-c", _ECHO_PEER, json.dumps(c)], None, stdout=subprocess.PIPE
    )
    bus = None
    try:
        assert peer.proc.stdout is not None
        peer.proc.stdout.readline()  # "ready"
        if transport == "zenoh":
            bus = can.Bus(interface="zenoh", channel="bench", connect=c["endpoint"],
                          close_timeout=1.0)  # fmt: skip
            bus.wait_for_peer(10.0)
        else:
            bus = can.Bus(interface="udp_multicast", channel=c["channel"], port=c["port"])
        msg = can.Message(arbitration_id=0x100, data=bytes(5), is_extended_id=False)
        ts = []
        for i in range(n + 100):
            t0 = time.perf_counter_ns()
            bus.send(msg)
            while True:
                r = bus.recv(1.0)
                if r is None or r.arbitration_id == 0x110:
                    break
            if i >= 100 and r is not None:
                ts.append(time.perf_counter_ns() - t0)
        with contextlib.suppress(Exception):
            bus.send(can.Message(arbitration_id=0x7FF, data=b"", is_extended_id=False))
    finally:
        if bus is not None:
            bus.shutdown()
        peer.stop(5.0)
    a = np.array(ts) * 1e-3
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)),
            "what": f"{transport} echo process, 5-byte frame"}  # fmt: skip


def _bench_point(
    transport: str, rate: float, duration_s: float, out_dir: Path, logger: str = "process"
) -> dict[str, Any]:
    """One loop-timing point: the real ``rig run`` path (loop process, logger, virtual rig
    process in real time), holding a point in free space."""
    sets = [
        "telemetry.enabled=false",
        "trajectory.kind=hold",
        "x1=-0.07",
        "x2=-0.21",
        "max_missed=1000000",
        f"timing.logger={logger}",
    ]
    opts: dict[str, Any] = {"rate": rate, "duration": duration_s, "mode": "realtime"}
    if transport == "sim":
        opts["backend"] = "sim"
        sets.append("timing.pacing=realtime")
    elif transport == "zenoh":
        opts["transport"] = "zenoh"
    cfg = resolve_config(None, sets, **opts)
    name = f"{transport}-{rate:g}Hz-{logger}"
    m = execute_run(cfg, out_dir / name, status=False, figures=False)
    from rig.runlog import read_run

    cols = read_run(out_dir / name).columns
    import numpy as np

    valid = cols["valid"] > 0
    rtt = cols["timing.rtt_us"][valid]
    cyc = cols["timing.cycle_us"][valid]
    ticks = m.get("cycles", 0) + (m.get("missed_samples") or 0) + (m.get("deadline_misses") or 0)
    return {
        "transport": transport,
        "logger": logger,
        "rate_hz": rate,
        "achieved_hz": m.get("cycles", 0) / duration_s if duration_s else None,
        "lateness_p50_us": m.get("lateness_p50_us"),
        "lateness_p99_us": m.get("lateness_p99_us"),
        "miss_rate": ((m.get("missed_samples") or 0) + (m.get("deadline_misses") or 0))
        / max(1, ticks),
        "deadline_misses": m.get("deadline_misses"),
        "missed_samples": m.get("missed_samples"),
        "compute_p99_us": m.get("compute_p99_us"),
        "cycle_p99_us": float(np.percentile(cyc, 99)) if cyc.size else None,
        "rtt_p50_us": float(np.percentile(rtt, 50)) if rtt.size else None,
        "rtt_p99_us": float(np.percentile(rtt, 99)) if rtt.size else None,
        "stop_reason": m.get("stop_reason"),
    }


def _failed(p: dict[str, Any]) -> bool:
    return (
        p["stop_reason"] != "end"
        or p["miss_rate"] > 0.05
        or (p["achieved_hz"] or 0) < 0.95 * p["rate_hz"]
    )


def run_bench(
    rates: list[float],
    transports: list[str],
    *,
    duration_s: float = 3.0,
    max_rate: float = 16000.0,
    console: Any = None,
    thread_logger_at: tuple[float, ...] = (1000.0,),
    out_dir: Path | None = None,
) -> dict[str, Any]:
    """Loop timing per transport and rate (doubling past the list until it fails), with the
    bare sleep loop and each transport's bare ping-pong measured in the same run."""
    say = (lambda s: console.print(s, highlight=False)) if console is not None else (lambda s: None)
    work = Path(out_dir) if out_dir else Path(tempfile.mkdtemp(prefix="rig-bench-"))
    spin = ExperimentConfig().timing.spin_us
    points: list[dict[str, Any]] = []
    bare: dict[float, dict[str, Any]] = {}
    ping: dict[str, dict[str, Any]] = {}
    for tr in transports:
        say(f"[bold]{tr}[/]: bare ping-pong ...")
        ping[tr] = _pingpong(tr)
        rate_list = sorted(set(rates))
        r = rate_list[-1]
        while r * 2 <= max_rate:
            r *= 2
            rate_list.append(r)
        for rate in rate_list:
            if rate not in bare:
                say(f"bare sleep loop at {rate:g} Hz ...")
                bare[rate] = _bare_sleep_loop(rate, duration_s, spin)
            say(f"{tr} loop at {rate:g} Hz ...")
            try:
                pt = _bench_point(tr, rate, duration_s, work)
            except Exception as exc:  # a point that cannot run at all is a failed point
                pt = {"transport": tr, "logger": "process", "rate_hz": rate, "achieved_hz": 0.0,
                      "lateness_p50_us": None, "lateness_p99_us": None, "miss_rate": 1.0,
                      "deadline_misses": None, "missed_samples": None, "compute_p99_us": None,
                      "cycle_p99_us": None, "rtt_p50_us": None, "rtt_p99_us": None,
                      "stop_reason": f"error: {type(exc).__name__}: {exc}"}  # fmt: skip
            points.append(pt)
            if tr == "udp_multicast" and rate in thread_logger_at:
                say(f"{tr} loop at {rate:g} Hz, logger thread in the loop process ...")
                points.append(_bench_point(tr, rate, duration_s, work, logger="thread"))
            if rate > max(rates) and _failed(pt):
                break
    for p in points:
        b = bare[p["rate_hz"]]
        pp = ping[p["transport"]]
        p["bare_lateness_p50_us"] = b["p50"]
        p["bare_lateness_p99_us"] = b["p99"]
        p["ratio_lateness_p99"] = (p["lateness_p99_us"] or 0) / b["p99"] if b["p99"] else None
        p["pingpong_p50_us"] = pp["p50"]
        p["ratio_rtt_p50"] = (p["rtt_p50_us"] or 0) / pp["p50"] if pp["p50"] else None
        p["failed"] = _failed(p)
    table = format_bench(points, bare, ping)
    if out_dir is None:
        import shutil

        shutil.rmtree(work, ignore_errors=True)
    return {"points": points, "bare_sleep": bare, "pingpong": ping, "table": table,
            "work_dir": str(out_dir) if out_dir else None}  # fmt: skip


def format_bench(points: list[dict[str, Any]], bare: dict, ping: dict) -> str:
    def f(v: Any, fmt: str = ".0f") -> str:
        return "-" if v is None else format(v, fmt)

    head = (
        f"{'transport':<14}{'logger':<8}{'rate':>7}{'achieved':>10}{'lat p50':>9}{'lat p99':>9}"
        f"{'miss %':>8}{'comp p99':>9}{'rtt p50':>9}{'rtt p99':>9}"
        f"{'lat99/bare':>11}{'rtt50/ping':>11}  result"
    )
    lines = ["loop timing (us; realtime pacing; rig run's process model)", head, "-" * len(head)]
    for p in points:
        lines.append(
            f"{p['transport']:<14}{p['logger']:<8}{p['rate_hz']:>7.0f}"
            f"{f(p['achieved_hz'], '.1f'):>10}"
            f"{f(p['lateness_p50_us'], '.1f'):>9}{f(p['lateness_p99_us']):>9}"
            f"{100 * p['miss_rate']:>8.2f}{f(p['compute_p99_us']):>9}{f(p['rtt_p50_us']):>9}"
            f"{f(p['rtt_p99_us']):>9}{f(p['ratio_lateness_p99'], '.2f'):>11}"
            f"{f(p['ratio_rtt_p50'], '.2f'):>11}  {'FAIL' if p['failed'] else 'ok'}"
            f"{'' if p['stop_reason'] == 'end' else ' (' + str(p['stop_reason']) + ')'}"
        )
    lines.append("")
    lines.append("baselines measured in the same run:")
    for rate, b in sorted(bare.items()):
        lines.append(
            f"  bare sleep loop {rate:>7.0f} Hz: lateness p50 {b['p50']:.1f} us, "
            f"p99 {b['p99']:.0f} us, skipped {b['skipped']}/{b['ticks']}"
        )
    for tr, pp in ping.items():
        lines.append(
            f"  ping-pong {tr:<14}: p50 {pp['p50']:.0f} us, p99 {pp['p99']:.0f} us ({pp['what']})"
        )
    return "\n".join(lines)


def bench(
    rates: Annotated[
        str, typer.Option("--rates", help="Comma-separated rates [Hz]; then x2 until it fails.")
    ] = "250,500,1000",
    transports: Annotated[
        str, typer.Option("--transports", help="Comma-separated: sim,udp_multicast,zenoh.")
    ] = "sim,udp_multicast,zenoh",
    duration: Annotated[float, typer.Option("--duration", help="Seconds per point.")] = 3.0,
    max_rate: Annotated[float, typer.Option("--max-rate", help="Stop doubling here [Hz].")] = 16000,
    out: Annotated[
        Path | None, typer.Option("--out", "-o", help="Write the table as JSON.")
    ] = None,
) -> None:
    """Measure loop timing per rate and transport against same-run baselines (never asserts).

    Each point is a real ``rig run`` (loop process, logger, a virtual rig process in real time;
    ``sim``: the in-process rig, paced on deadlines) holding a point in free space. Baselines:
    the bare deadline/sleep loop with the same real-time settings, and each transport's bare
    ping-pong with an echo process. Rates past the given ones double until a point fails
    (not 'end', > 5 % missed ticks, or < 95 % of the rate).
    """
    from rich.console import Console

    console = Console(stderr=True)
    result = run_bench(
        [float(r) for r in rates.split(",") if r.strip()],
        [t.strip() for t in transports.split(",") if t.strip()],
        duration_s=duration,
        max_rate=max_rate,
        console=console,
    )
    typer.echo(result["table"])
    if out is not None:
        out.write_text(json.dumps(result, indent=2, default=str) + "\n")


def register(app: typer.Typer) -> None:
    """Add ``run``, ``report``, ``export`` and ``bench`` to the ``rig`` application."""
    app.command("run")(run)
    app.command("report")(report)
    app.command("export")(export)
    app.command("bench")(bench)
