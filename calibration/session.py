"""Connecting calibration (and the terminal UI) to a rig, and turning results into the file.

- :class:`RigConnection`: which backend and carrier, the same names as ``rig run`` uses
  (``--backend can|sim|NAME``, ``--transport can|zenoh``, ``--can-interface``, ``--can-channel``,
  ``--can-port``, ``--endpoint``, ``--connect``, ``--mode``, ``--seed``, ``--virtual-config``).
  Without ``connect`` a ``can`` connection starts its own virtual rig as a separate process
  (``python -m virtual_hw``) on a free carrier address, exactly as ``rig run`` does, and stops it
  afterwards (SIGTERM, then SIGKILL after a timeout); ``sim`` runs the virtual rig in-process.
- :func:`build_calibration`: the calibration file of the driver layer
  (:mod:`drivers.calibration_file`, per signal gain, offset, unit, date, residual, method; rig id,
  operator, date; its content hash) from a :class:`~calibration.procedures.CalibrationReport`;
  signals not calibrated in the session come from a base file or the Appendix D.1 defaults.
- :func:`report_dict`: every captured point, fit, residual, verdict and the AD channel offsets as
  JSON-ready data (written next to the calibration file as ``<file>.report.json``).
"""

from __future__ import annotations

import contextlib
import datetime as dt
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from calibration.procedures import (
    AD_CHANNELS,
    GAIN_UNIT,
    NOMINAL,
    CalibrationReport,
    SignalResult,
)
from drivers.calibration_file import Calibration, default_calibration, parse_calibration
from drivers.host.ports import free_tcp_port
from drivers.signals import SIGNALS as FILE_SIGNALS


@dataclass
class RigConnection:
    """How to reach a rig (the options of ``rig run``; see the module docstring)."""

    backend: str = "can"
    connect: bool = False
    transport: str = "can"
    can_interface: str = "udp_multicast"
    can_channel: str | None = None
    can_port: int | None = None
    endpoint: str | None = None
    mode: str = "lockstep"
    seed: int = 1
    virtual_config: str | None = None
    rig_id: str = "virtual"
    watchdog_ms: float = 50.0
    options: dict[str, Any] = field(default_factory=dict)
    startup_timeout_s: float = 20.0
    #: SCHED_FIFO priority of a real-time virtual rig started here (0 = none; when permitted)
    rig_priority: int = 40
    #: the rig is a virtual one (answers the maintenance frames): wait for its ping on opening
    virtual: bool = False

    @property
    def starts_virtual_rig(self) -> bool:
        return self.backend == "can" and not self.connect

    @property
    def fifo_priority(self) -> int:
        """SCHED_FIFO priority for a virtual rig started here (real time only)."""
        return self.rig_priority if self.mode == "realtime" else 0

    def planned(self) -> RigConnection:
        """A copy with the free carrier addresses filled in (for a virtual rig we start)."""
        if not self.starts_virtual_rig:
            return self
        if self.transport == "zenoh":
            if self.endpoint:
                return self
            return replace(self, endpoint=f"tcp/127.0.0.1:{free_tcp_port()}")
        if self.can_interface == "udp_multicast" and (not self.can_channel or not self.can_port):
            from drivers.backends.can_backend import free_udp_multicast_config

            free = free_udp_multicast_config()
            return replace(
                self,
                can_channel=self.can_channel or free["channel"],
                can_port=self.can_port or free["port"],
            )
        return self

    def backend_options(self) -> dict[str, Any]:
        """Keywords for :func:`drivers.backends.load_backend`."""
        opts: dict[str, Any] = {}
        if self.backend == "can":
            if self.transport == "zenoh":
                opts["interface"] = "zenoh"
                opts["channel"] = self.can_channel or self.rig_id
                if self.endpoint:
                    opts["endpoint"] = self.endpoint
            else:
                opts["interface"] = self.can_interface
                if self.can_channel:
                    opts["channel"] = self.can_channel
                if self.can_port:
                    opts["port"] = self.can_port
            opts["mode"] = "auto" if self.connect else self.mode
        elif self.backend == "sim":
            opts["seed"] = self.seed
            if self.virtual_config:
                opts["config"] = self.virtual_config
            opts["watchdog_ms"] = self.watchdog_ms
        opts.update(self.options)
        return opts

    def virtual_hw_command(self) -> list[str]:
        """``python -m virtual_hw ...`` for the rig we start (carrier planned already)."""
        cmd = [sys.executable, "-m", "virtual_hw", "--mode", self.mode, "--seed", str(self.seed)]
        cmd += ["--watchdog-ms", f"{self.watchdog_ms:g}", "--rig-id", self.rig_id]
        if self.transport == "zenoh":
            cmd += ["--transport", "zenoh", "--endpoint", str(self.endpoint)]
        else:
            cmd += ["--transport", "can", "--can-interface", self.can_interface]
            if self.can_channel:
                cmd += ["--can-channel", str(self.can_channel)]
            if self.can_port:
                cmd += ["--can-port", str(self.can_port)]
        if self.virtual_config:
            cmd += ["--config", str(self.virtual_config)]
        return cmd

    def describe(self) -> str:
        if self.backend == "sim":
            return f"sim (in-process virtual rig, seed {self.seed})"
        if self.backend != "can":
            return f"{self.backend} {self.options}"
        where = (
            f"zenoh {self.endpoint or '?'}"
            if self.transport == "zenoh"
            else f"{self.can_interface} {self.can_channel or ''}"
            + (f":{self.can_port}" if self.can_port else "")
        )
        who = "rig already running" if self.connect else f"virtual rig ({self.mode})"
        return f"can over {where}, {who}"


STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


def _child_preexec(priority: int):  # pragma: no cover - runs in the child before exec
    def _pre() -> None:
        # a child must not inherit the blocked stop signals of :class:`StopSignals`
        with contextlib.suppress(Exception):
            signal.pthread_sigmask(signal.SIG_UNBLOCK, STOP_SIGNALS)
        if priority > 0:
            with contextlib.suppress(Exception):
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))

    return _pre


class StopSignals:
    """SIGINT / SIGTERM / SIGHUP taken by a ``sigwait`` thread instead of a Python handler.

    A Python signal handler that runs while the main thread waits in
    ``queue.SimpleQueue.get(timeout)`` (the Zenoh bus's receive) can leave that wait hanging for
    ever on CPython 3.11 (contracts.md, Changes, virtual_hw). So, as ``virtual-hw`` does, the
    signals are blocked and a thread waits for them; it sets :attr:`event`, which the calibration
    sampler checks every exchange: the procedure stops, the outputs go to 0 V, nothing is written.
    Enter it before any other thread starts (threads inherit the signal mask).
    """

    def __init__(self) -> None:
        self.event = threading.Event()
        self.signum: int | None = None
        self._active = False
        self._closing = False
        self._thread: threading.Thread | None = None

    def __enter__(self) -> StopSignals:
        if threading.current_thread() is not threading.main_thread():
            return self
        with contextlib.suppress(Exception):
            signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
            self._active = True
            self._thread = threading.Thread(target=self._wait, name="stop-signals", daemon=True)
            self._thread.start()
        return self

    def _wait(self) -> None:
        with contextlib.suppress(Exception):
            signum = signal.sigwait(set(STOP_SIGNALS))
            if not self._closing:
                self.signum = signum
                self.event.set()

    @property
    def name(self) -> str:
        return signal.Signals(self.signum).name if self.signum else ""

    def __exit__(self, *exc: object) -> None:
        if not self._active:
            return
        th = self._thread
        if th is not None and th.is_alive() and th.ident is not None:
            self._closing = True  # wake the waiter, so it does not swallow later signals
            with contextlib.suppress(Exception):
                signal.pthread_kill(th.ident, signal.SIGHUP)
            th.join(1.0)
        with contextlib.suppress(Exception):
            signal.pthread_sigmask(signal.SIG_UNBLOCK, STOP_SIGNALS)


def realtime_thread(priority: int = 30) -> str:
    """SCHED_FIFO for the calling thread when permitted (the sampler of a real-time
    calibration, so that a busy host does not make its DA commands late); a report string."""
    if priority <= 0 or not hasattr(os, "sched_setscheduler"):
        return "off"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError) as exc:
        return f"not permitted: {exc}"
    return f"ok (SCHED_FIFO priority {priority})"


def normal_thread() -> None:
    """Back to SCHED_OTHER for the calling thread."""
    with contextlib.suppress(Exception):
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


class VirtualRigProcess:
    """A ``virtual-hw`` child process in its own session, stopped with a timeout; with
    ``fifo_priority`` > 0 it runs SCHED_FIFO when permitted (it stands in for hardware)."""

    def __init__(
        self, cmd: list[str], log_path: Path | None = None, fifo_priority: int = 0
    ) -> None:
        self.cmd = cmd
        self.log_path = log_path
        self._log = open(log_path, "ab") if log_path else subprocess.DEVNULL  # noqa: SIM115
        env = dict(os.environ)
        env.setdefault("PYTHONUNBUFFERED", "1")
        self.proc = subprocess.Popen(
            cmd,
            stdin=subprocess.DEVNULL,
            stdout=self._log,
            stderr=self._log,
            start_new_session=True,
            env=env,
            preexec_fn=_child_preexec(fifo_priority),
        )

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self, timeout_s: float = 5.0) -> int | None:
        try:
            if self.proc.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    self.proc.send_signal(signal.SIGTERM)
                try:
                    self.proc.wait(timeout_s)
                except subprocess.TimeoutExpired:
                    with contextlib.suppress(ProcessLookupError):
                        self.proc.kill()
                    self.proc.wait(timeout_s)
        finally:
            if self._log is not subprocess.DEVNULL:
                with contextlib.suppress(Exception):
                    self._log.close()
        return self.proc.returncode


class RigLink:
    """An open backend (and the virtual rig process behind it, if we started one).

    Use as a context manager: on exit the outputs go to 0 V, the backend is closed and the
    virtual rig process, if any, is stopped.
    """

    def __init__(self, conn: RigConnection, log_path: Path | None = None) -> None:
        self.conn = conn.planned()
        self.log_path = log_path
        self.process: VirtualRigProcess | None = None
        self.backend: Any = None
        #: a rig we connected to did not answer a ping (no maintenance frames: a real rig)
        self.ping_failed = False

    def open(self) -> RigLink:
        from drivers.backends import load_backend

        try:
            if self.conn.starts_virtual_rig:
                self.process = VirtualRigProcess(
                    self.conn.virtual_hw_command(), self.log_path, self.conn.fifo_priority
                )
            self.backend = load_backend(self.conn.backend, **self.conn.backend_options())
            self._open_backend()
            self._wait_ready()
        except BaseException:
            self.close()
            raise
        return self

    def _open_backend(self) -> None:
        deadline = time.monotonic() + self.conn.startup_timeout_s
        while True:
            try:
                self.backend.open()
                return
            except Exception:
                if time.monotonic() > deadline or (self.process and not self.process.alive()):
                    raise
                from drivers.backends import load_backend

                time.sleep(0.2)
                self.backend = load_backend(self.conn.backend, **self.conn.backend_options())

    def _wait_ready(self) -> None:
        """Ping the rig until it answers (a virtual rig process takes a moment to start). A rig
        we connect to is pinged once: a real one need not implement the maintenance frames."""
        deadline = time.monotonic() + self.conn.startup_timeout_s
        while True:
            try:
                self.backend.maintenance("ping")
                return
            except NotImplementedError:
                return  # a backend without maintenance (a real DAQ): nothing to ping
            except Exception:
                if self.process is None and not self.conn.virtual:
                    self.ping_failed = True
                    return
                if self.process is not None and not self.process.alive():
                    raise RuntimeError(
                        f"the virtual rig process exited with code {self.process.proc.returncode}"
                        + (f" (log: {self.log_path})" if self.log_path else "")
                    ) from None
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.1)

    def close(self) -> None:
        if self.backend is not None:
            with contextlib.suppress(Exception):
                self.backend.zero_outputs()
            with contextlib.suppress(Exception):
                self.backend.close()
        if self.process is not None:
            self.process.stop()

    def __enter__(self) -> RigLink:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()


# ---------------------------------------------------------------------------------------------
# the calibration file and the report
# ---------------------------------------------------------------------------------------------


def _method(r: SignalResult) -> str:
    txt = f"{r.method}; gain 1-sigma {100 * r.gain_rel_stderr:.2f} %"
    txt += f"; max residual {r.max_residual:.3g} {r.phys_unit}"
    if r.repeat is not None:
        txt += f"; repeatability +-{100 * r.repeat.max_dev_frac:.1f} %"
    return txt


def build_calibration(
    report: CalibrationReport,
    *,
    rig_id: str,
    operator: str,
    base: Calibration | None = None,
    date: dt.datetime | None = None,
) -> Calibration:
    """The driver layer's :class:`~drivers.calibration_file.Calibration` from the accepted results
    of ``report``; other signals are copied from ``base`` (else the Appendix D.1 defaults).

    Raises ``ValueError`` if a result in the report failed its tolerance (never written)."""
    bad = [r for r in report.results if not r.ok]
    if bad:
        raise ValueError("; ".join(reason for r in bad for reason in r.verdict.reasons))
    when = (date or dt.datetime.now().astimezone()).replace(microsecond=0)
    start = base if base is not None else default_calibration(rig_id=rig_id, date=when.date())
    data = start.model_dump(mode="python")
    data["rig_id"] = rig_id
    data["operator"] = operator
    data["date"] = when
    for r in report.results:
        data["signals"][r.signal] = {
            "gain": float(r.gain),
            "offset": float(r.offset),
            "unit": GAIN_UNIT[r.signal],
            "date": when,
            "residual": float(r.residual),
            "method": _method(r),
        }
    return parse_calibration(data, "<calibration session>")


def report_dict(report: CalibrationReport, calibration: Calibration | None = None) -> dict:
    """Points, fits, residuals, verdicts and the AD channel offsets as JSON-ready data."""
    out: dict[str, Any] = {"ok": report.ok, "signals": {}}
    if calibration is not None:
        out["content_hash"] = calibration.content_hash
        out["rig_id"] = calibration.rig_id
        out["operator"] = calibration.operator
    if report.zero is not None:
        z = report.zero
        out["ad_zero"] = {
            name: {"volts": float(z.mean[ch]), "noise_rms_v": float(z.std[ch]), "samples": z.n}
            for name, ch in AD_CHANNELS.items()
        }
    for r in report.results:
        out["signals"][r.signal] = {
            "ok": r.ok,
            "reasons": list(r.verdict.reasons),
            "gain": r.gain,
            "offset": r.offset,
            "unit": r.unit,
            "nominal_gain": NOMINAL[r.signal][0],
            "nominal_offset": NOMINAL[r.signal][1],
            "gain_rel_stderr": r.gain_rel_stderr,
            "offset_stderr": r.offset_stderr,
            "rms_residual": r.residual,
            "max_residual": r.max_residual,
            "residual_unit": r.phys_unit,
            "repeatability": None if r.repeat is None else r.repeat.max_dev_frac,
            "method": r.method,
            "notes": list(r.notes),
            "fit_points": [
                {"x": x, "y": y, "residual": e}
                for x, y, e in zip(r.fit.x, r.fit.y, r.fit.residuals, strict=True)
            ],
            "points": [
                {"x": p.x, "y": p.y, "x_std": p.x_std, "tag": p.step.tag, **p.info_dict()}
                for p in r.points
            ],
        }
    return out


def signals_in_file() -> tuple[str, ...]:
    return tuple(FILE_SIGNALS)
