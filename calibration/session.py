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
import tempfile
import threading
import time
from dataclasses import dataclass, field, fields, replace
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
from drivers.host import realtime
from drivers.host.cli import DEFAULT_SEED
from drivers.host.processes import ManagedProcess, log_tail
from drivers.host.signals import OPERATOR_STOP_SIGNALS, SignalThread
from drivers.signals import SIGNALS as FILE_SIGNALS
from rig.connection.virtual_rig import free_carrier, started_rig_id, virtual_hw_args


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
    #: message authentication key file shared with the rig (``drivers.secoc``; None = off)
    auth_key_file: str | None = None
    mode: str = "lockstep"
    seed: int = DEFAULT_SEED
    virtual_config: str | None = None
    rig_id: str = "virtual"
    watchdog_ms: float = 50.0
    options: dict[str, Any] = field(default_factory=dict)
    startup_timeout_s: float = 20.0
    #: SCHED_FIFO priority of a real-time virtual rig started here, which it applies itself once
    #: on the bus (``virtual-hw --rt-priority``; 0 = none; when permitted)
    rig_priority: int = 40
    #: the rig is a virtual one (answers the maintenance frames): wait for its ping on opening
    virtual: bool = False

    @classmethod
    def from_options(cls, options: dict[str, Any], **overrides: Any) -> RigConnection:
        """From a command's rig-reaching options (``rig.connection.options``: the command's
        locals) plus ``overrides``; other keys are ignored, a virtual config path becomes str.
        Unless named, the rig id of a virtual rig started here is the one its TOML names."""
        names = {f.name for f in fields(cls)}
        kw = {k: v for k, v in options.items() if k in names}
        for key in ("virtual_config", "auth_key_file"):
            if kw.get(key) is not None:
                kw[key] = str(kw[key])
        if kw.get("rig_id") is None and "rig_id" not in overrides and not kw.get("connect"):
            # a virtual rig started here is the rig its TOML names, as in rig run
            kw["rig_id"] = started_rig_id(kw.get("virtual_config"))
        return cls(**{**kw, **overrides})

    @property
    def starts_virtual_rig(self) -> bool:
        return self.backend == "can" and not self.connect

    @property
    def fifo_priority(self) -> int:
        """SCHED_FIFO priority for a virtual rig started here (real time only)."""
        return self.rig_priority if self.mode == "realtime" else 0

    def planned(self) -> RigConnection:
        """A copy with the free carrier addresses filled in (for a virtual rig we start), picked
        as ``rig run`` picks them."""
        if not self.starts_virtual_rig:
            return self
        upd = free_carrier(self)
        return replace(self, **upd) if upd else self

    def backend_options(self) -> dict[str, Any]:
        """Keywords for :func:`drivers.backends.load_backend`."""
        opts: dict[str, Any] = {}
        if self.backend == "can":
            from rig.connection.backends import can_options  # imports python-can: when used

            opts = can_options(self, rig_id=self.rig_id, mode=self.mode)
        elif self.backend == "sim":
            opts["seed"] = self.seed
            if self.virtual_config:
                opts["config"] = self.virtual_config
            opts["watchdog_ms"] = self.watchdog_ms
        opts.update(self.options)
        return opts

    def virtual_hw_command(self) -> list[str]:
        """``python -m virtual_hw ...`` for the rig we start (carrier planned already), built as
        ``rig run`` builds it: a real-time rig switches itself to SCHED_FIFO (``--rt-priority``)
        once it is on the bus, not from exec on."""
        return virtual_hw_args(
            mode=self.mode,
            seed=self.seed,
            watchdog_ms=self.watchdog_ms,
            transport=self.transport,
            can_interface=self.can_interface,
            can_channel=self.can_channel,
            can_port=self.can_port,
            endpoint=self.endpoint,
            rig_id=self.rig_id,
            config=self.virtual_config,
            rt_priority=self.fifo_priority,
            auth_key=self.auth_key_file,
        )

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


class StopSignals(SignalThread):
    """Calibration's stop signals (Ctrl-C, a kill, the operator's terminal going away:
    :data:`drivers.host.signals.OPERATOR_STOP_SIGNALS`), taken by a sigwait thread
    (:class:`drivers.host.signals.SignalThread`, which says why not a Python handler).

    Enter it in the main thread before any other starts. The first signal sets :attr:`event`,
    which the calibration sampler checks every exchange: the procedure stops, the outputs go to
    0 V, nothing is written. No escalation: a second signal stays pending until the end of the
    ``with`` (after the rig link has closed and zeroed the outputs), then takes its usual effect.
    The same holds for a signal the kernel hands to a thread started before the mask was set (a
    BLAS worker): a handler installed while active takes it (see :meth:`start`).
    """

    def __init__(self) -> None:
        super().__init__(signals=OPERATOR_STOP_SIGNALS, name="calibration-signals")
        self._old_handlers: dict[int, Any] = {}
        self._repeated: signal.Signals | None = None

    def start(self) -> StopSignals:
        """Block the signals and start the sigwait thread (main thread only, else nothing).

        Threads that existed before (a BLAS library's workers start when numpy or scipy is
        imported) do not block the signals, and the kernel may hand one to them. While active, a
        Python-level handler takes such a signal to the same orderly stop (:meth:`note`) instead
        of ``KeyboardInterrupt``. It runs in the main thread after its current blocking call
        returns: the main thread blocks the signals, so no wait of its own is interrupted."""
        if self._active or threading.current_thread() is not threading.main_thread():
            return self
        self._repeated = None
        for sig in self.signals:
            with contextlib.suppress(ValueError, OSError):
                self._old_handlers[sig] = signal.signal(sig, self._handler)
        super().start()
        return self

    def close(self) -> None:
        """Stop waiting, restore the previous handlers and unblock the signals: a repeated
        signal (pending, or one the handler took) takes its usual effect now."""
        if not self._active:
            return
        for sig, old in self._old_handlers.items():
            with contextlib.suppress(ValueError, OSError, TypeError):
                signal.signal(sig, old)
        self._old_handlers.clear()
        super().close()
        repeated, self._repeated = self._repeated, None
        if repeated is not None:
            signal.raise_signal(repeated)

    def _handler(self, signum: int, frame: Any) -> None:
        """Main thread: a stop signal that a thread not blocking it took."""
        if self.note(signum) and self._repeated is None:
            self._repeated = signal.Signals(signum)


def realtime_thread(priority: int = 30) -> str:
    """SCHED_FIFO for the calling thread when permitted (the sampler of a real-time calibration,
    so that a busy host does not make its DA commands late); a report string, ``"off"`` for 0."""
    return realtime.set_fifo(priority) if priority > 0 else "off"


def normal_thread() -> None:
    """Back to SCHED_OTHER for the calling thread."""
    realtime.set_other()


class VirtualRigProcess(ManagedProcess):
    """A ``virtual-hw`` child that lives until :meth:`stop`, whichever thread started it: the
    TUI starts it from a worker thread that ends at once, and ``PR_SET_PDEATHSIG`` fires when
    the starting *thread* ends (:func:`drivers.host.processes.child_preexec`).

    ``fifo_priority`` > 0: the rig applies that SCHED_FIFO priority itself once it is on the bus
    (``--rt-priority``, added unless ``cmd`` has it already, as
    :meth:`RigConnection.virtual_hw_command` gives it), never from exec on.
    """

    def __init__(
        self, cmd: list[str], log_path: Path | None = None, fifo_priority: int = 0
    ) -> None:
        if fifo_priority > 0 and "--rt-priority" not in cmd:
            cmd = [*cmd, "--rt-priority", str(fifo_priority)]
        super().__init__("virtual-hw", cmd, log_path, die_with_parent=False)


class RigLink:
    """An open backend (and the virtual rig process behind it, if we started one).

    Use as a context manager: on exit the outputs go to 0 V, the backend is closed and the
    virtual rig process, if any, is stopped.
    """

    def __init__(
        self,
        conn: RigConnection,
        log_path: Path | None = None,
        serving: ManagedProcess | None = None,
    ) -> None:
        self.conn = conn.planned()
        self.log_path = log_path
        self.process: ManagedProcess | None = None
        #: the virtual rig process behind a rig we connect to, started by someone else (the
        #: TUI's): its exit ends the wait for the rig, with its last words
        self.serving = serving
        self._own_log: Path | None = None
        self.backend: Any = None
        #: a rig we connected to did not answer a ping (no maintenance frames: a real rig)
        self.ping_failed = False

    def open(self) -> RigLink:
        try:
            if self.conn.starts_virtual_rig:
                log = self.log_path
                if log is None:  # kept until close: why the rig exited, if it does
                    fd, name = tempfile.mkstemp(prefix="virtual-hw-", suffix=".log")
                    os.close(fd)
                    log = self._own_log = Path(name)
                self.process = ManagedProcess("virtual-hw", self.conn.virtual_hw_command(), log)
            self._open_backend()
            self._wait_ready()
        except BaseException as exc:
            exited = self.rig_exited() if isinstance(exc, Exception) else None
            self.close()
            if exited is not None:
                raise exited from exc
            raise
        return self

    def rig_exited(self) -> RuntimeError | None:
        """The virtual rig process behind this link has exited: the error that says so, with
        its exit code and the error lines of its log (an endpoint in use, a bad TOML); None
        while it runs, or when no process of ours is behind the link."""
        p = self.process or self.serving
        if p is None or p.alive():
            return None
        words = [ln.split(" virtual-hw ", 1)[-1] for ln in log_tail(p.log_path, 5)]
        errors = [w.split(" ", 1)[-1] for w in words if w.startswith(("ERROR", "CRITICAL"))]
        said = "; ".join(errors or words[-1:])
        where = f" (log: {p.log_path})" if p.log_path and p.log_path != self._own_log else ""
        return RuntimeError(
            f"the virtual rig process exited with code {p.proc.returncode}"
            + (f": {said}" if said else "")
            + where
        )

    def _open_backend(self) -> None:
        """Open the backend as ``rig run`` opens it (:func:`rig.connection.backends.open_retrying`):
        a rig not up yet is retried until ``startup_timeout_s`` or until the virtual rig we
        started exits; a rig leased to another loop, running another timing or one of two on
        the bus is refused at once (a calibration must not touch a rig an experiment is running
        on), and every failed attempt's backend is closed (its heartbeats stopped)."""
        from rig.connection.backends import open_retrying

        self.backend = open_retrying(
            self.conn.backend,
            self.conn.backend_options,
            self.conn.startup_timeout_s,
            gone=lambda: self.rig_exited() is not None,
        )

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
                exited = self.rig_exited()
                if exited is not None:
                    raise exited from None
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
        if self._own_log is not None:
            with contextlib.suppress(OSError):
                self._own_log.unlink()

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
