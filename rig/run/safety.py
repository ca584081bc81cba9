"""Safety supervisor of the control loop (docs/design.md §8).

Every way out of a run ends in :meth:`SafetySupervisor.safe_stop`: the DA outputs are set to
0 V (``IoBackend.zero_outputs``, repeated so that one lost frame does not matter), the reason
is logged as a ``stop`` event and printed. The loop raises :class:`SafetyStop` for:

* ``end``          the run reached its duration;
* ``signal``       SIGINT or SIGTERM (handlers installed by :meth:`install_signal_handlers`, or
                   taken by a :class:`SignalWaiter` thread in the loop process);
* ``missed``       ``max_missed`` samples in a row did not arrive (default 20, as libfranka),
                   or none for ``dead_rig_s`` of wall time (default 1.5 s; a dead lockstep rig);
* ``hw_fault``     the rig reports a fault flag (watchdog tripped, sensor or amplifier fault);
* ``limit``        a joint angle, joint rate or force beyond its limit (:class:`SafetySection`);
* ``singular``     the nominal model met a singular configuration (q2 near 0 or pi);
* ``non_finite``   a NaN or inf anywhere between the sample and the DA command;
* ``foreign``      command frames from another sender refused by the rig (``foreign_frames_max``),
                   or a second rig answering on the bus (:class:`drivers.errors.RigConflictError`);
* ``exception``    any other exception (its type, message and traceback are logged).

:meth:`checked_da` is the last gate before the wire: a DA command must be finite and within
the card's +-9.99 V clamp (``drivers.signals.torque_to_da`` saturates; this re-checks it), or
the run stops and nothing is sent.
"""

from __future__ import annotations

import _thread
import contextlib
import math
import signal
import sys
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from drivers.backends.base import RigStatus
from drivers.card import CODE_MAX, code_to_volts
from drivers.errors import OpenRefusedError, RigConflictError
from drivers.host.signals import OPERATOR_STOP_SIGNALS, SignalThread
from drivers.signals import AD_SIGNALS, DA_CLAMP_V, NonFiniteOutputError
from rig.run.experiment import SafetySection

STOP_KINDS = (
    "end",
    "signal",
    "missed",
    "hw_fault",
    "limit",
    "singular",
    "non_finite",
    "exception",
    "parent_lost",
    "foreign",
)


#: position steps within this [rad] of what q_dot_max allows are plausible: 5 AD codes of a
#: potentiometer (20 V / 4096 x (pi/2)/7.5 rad/V = 1.0 mrad per code) for quantisation and noise
PLAUSIBLE_MARGIN_RAD = 5e-3


def limits_out_of_reach(limits: SafetySection, signals: Any) -> list[str]:
    """The limits of ``limits`` that no reading can cross, each with why (empty if none).

    A sensor's reading ends at the AD card's rails (codes 0 and 4095, -10 V and +9.995 V at
    gain 1, D.2 ``In_Voltage``) scaled by ``signals`` (D.1 ``AD_convert``: gain and offset of
    the nominal constants or of the calibration file). A disconnected or saturated sensor reads
    its rail, so a limit at or beyond the rail could never trip: the run would drive on with that
    check gone. Each limit must lie strictly inside its sensor's range, on both sides for the
    ``|F1|`` and ``|q_dot|`` limits."""
    low = signals.ad_to_physical([code_to_volts(0)] * 5)
    high = signals.ad_to_physical([code_to_volts(CODE_MAX)] * 5)
    span = {
        name: tuple(sorted((getattr(low, name), getattr(high, name))))
        for name in ("F1", "q1", "q1_dot", "q2", "q2_dot")
    }
    sensor = {
        "F1": "the strain gauge (F1)",
        "q1": "the joint 1 potentiometer (q1)",
        "q2": "the joint 2 potentiometer (q2)",
        "q1_dot": "the joint 1 tacho (q1_dot)",
        "q2_dot": "the joint 2 tacho (q2_dot)",
    }
    out = []

    def reads(name: str, unit: str) -> str:
        lo, hi = span[name]
        return f"{sensor[name]} reads {lo:.4g} .. {hi:.4g} {unit} between the AD rails"

    for name in ("q1", "q2"):
        lo, hi = span[name]
        q_min, q_max = getattr(limits, f"{name}_min"), getattr(limits, f"{name}_max")
        if not q_min > lo:
            out.append(
                f"safety.{name}_min = {q_min:g} rad: {reads(name, 'rad')}, so a reading at "
                "the rail would not trip it"
            )
        if not q_max < hi:
            out.append(
                f"safety.{name}_max = {q_max:g} rad: {reads(name, 'rad')}, so a reading at "
                "the rail would not trip it"
            )
    for key, names, unit in (
        ("q_dot_max", ("q1_dot", "q2_dot"), "rad/s"),
        ("force_max_N", ("F1",), "N"),
    ):
        v = getattr(limits, key)
        for name in names:
            lo, hi = span[name]
            if not (v < hi and -v > lo):
                out.append(
                    f"safety.{key} = {v:g} {unit}: {reads(name, unit)}, so a reading at a "
                    "rail would not trip it"
                )
    return out


def _missing_cause(why: Callable[[], str | None] | None) -> str:
    """Why samples are missing, for the stop: what ``why()`` knows, else a lost link or rig."""
    return (why() if why is not None else None) or "link or rig lost"


class SafetyStop(Exception):  # noqa: N818 - a stop, not an error
    """Raised inside the loop to end the run; ``kind`` is one of :data:`STOP_KINDS`."""

    def __init__(self, kind: str, message: str, **data: Any) -> None:
        super().__init__(message)
        self.kind = kind
        self.message = message
        self.data = data


@dataclass
class StopRecord:
    """How a run ended: kind, message, extra data, and whether 0 V was confirmed sent."""

    kind: str
    message: str
    data: dict[str, Any] = field(default_factory=dict)
    outputs_zeroed: bool = False

    @property
    def is_fault(self) -> bool:
        return self.kind not in ("end",)


def _finite(name: str, values: Any) -> None:
    """Raise ``SafetyStop('non_finite')`` unless every value is finite (scalar fast path)."""
    vals = values.tolist() if isinstance(values, np.ndarray) else values
    for x in vals:
        if not math.isfinite(x):
            arr = np.asarray(values, dtype=float).ravel().tolist()
            raise SafetyStop(
                "non_finite",
                f"non-finite {name} = {arr!r}; nothing is sent",
                where=name,
                value=[v if math.isfinite(v) else None for v in arr],
            )


class StopLine:
    """How ``rig run`` asks the loop it runs in its own process (``--in-process``) to stop:
    given to :func:`rig.run.loop_process.run_loop` as its ``signal_waiter``, whose ``attach``
    hands over the loop's :class:`rig.run.safety.SafetySupervisor`; a :meth:`request` then
    becomes that supervisor's stop request (the loop's safe stop at its next cycle, DA 0 V,
    reason logged).
    ``attach`` installs the in-process SIGINT/SIGTERM handlers, as ``run_loop`` does without a
    ``signal_waiter``."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._supervisor: Any = None
        self._pending: tuple[str, str] | None = None

    def attach(self, supervisor: Any) -> None:
        supervisor.install_signal_handlers()
        with self._lock:
            self._supervisor = supervisor
            pending, self._pending = self._pending, None
        if pending is not None:
            supervisor.request_stop(*pending)

    def request(self, kind: str, message: str) -> None:
        """Stop the loop with reason ``kind`` and ``message`` (from any thread)."""
        with self._lock:
            supervisor = self._supervisor
            if supervisor is None:
                self._pending = (kind, message)
                return
        supervisor.request_stop(kind, message)


class SignalWaiter:
    """SIGINT / SIGTERM / SIGHUP of the loop process (``python -m rig.run.loop_process``), taken
    by a sigwait thread (:class:`drivers.host.signals.SignalThread`, which says why not a Python
    handler).

    Construct it first, before any other thread exists (threads inherit the blocked mask; a
    carrier's threads start when the bus opens). The first signal calls
    :meth:`SafetySupervisor.request_stop` (``("signal", "SIGTERM")``; :meth:`attach` passes on
    one that came before): the loop stops at its next cycle check, DA 0 V, reason logged. A second
    one stops at once: ``_thread.interrupt_main`` runs this class's handler in the main thread at
    its next bytecode (after the current blocking call returns; no real signal interrupts it),
    which raises :class:`SafetyStop` -- as the in-process handlers of
    :meth:`SafetySupervisor.install_signal_handlers` do.
    """

    def __init__(self) -> None:
        self._raise_pending = False
        for sig in OPERATOR_STOP_SIGNALS:  # SIGHUP: passed on by rig run (its terminal closed)
            with contextlib.suppress(ValueError):
                signal.signal(sig, self._handler)
        self.thread = SignalThread(
            on_repeat=self._stop_now, signals=OPERATOR_STOP_SIGNALS, name="rig-loop-signals"
        ).start()

    @property
    def received(self) -> list[str]:
        """The names of the signals received so far."""
        return [s.name for s in self.thread.received]

    def attach(self, supervisor: SafetySupervisor) -> None:
        """Send stop requests to ``supervisor`` (also one for a signal received before)."""
        self.thread.set_target(lambda sig: supervisor.request_stop("signal", sig.name))

    def _stop_now(self, sig: signal.Signals) -> None:
        """The sigwait thread, on a repeated signal: have the main thread raise."""
        self._raise_pending = True
        _thread.interrupt_main(int(sig))

    def _handler(self, signum: int, frame: Any) -> None:
        """Main thread: after :meth:`_stop_now` asked for it (``interrupt_main``) -- or for a real
        signal that a thread started before this object (not blocking it) took."""
        name = signal.Signals(signum).name
        if self._raise_pending or (self.thread.note(signum) and self.thread.repeat_escalates()):
            self._raise_pending = False
            raise SafetyStop("signal", f"{name} received again: stopping now", signal=name)


#: the rig's fault flags and what each asks the operator to check
_FAULT_CHECKS = {
    "watchdog_tripped": "no DA command reached the rig within its watchdog time: commands "
    "lost on the link, or the loop stalled",
    "sensor_fault": "a sensor or its cable",
    "amplifier_fault": "the amplifiers: their supply, fault indicators and the motor cables",
}


def _at_rails(codes: Any) -> str:
    """The AD channels of a sample that read a rail (code 0 or 4095: a disconnected or saturated
    sensor), named as D.1 ``AD_convert`` orders them."""
    rails = [
        f"ch{ch} {name} code {c}"
        for ch, (name, c) in enumerate(zip(AD_SIGNALS, codes, strict=False))
        if c in (0, CODE_MAX)  # (whatever a backend's codes are: never raises)
    ]
    if rails:
        return "at a rail: " + ", ".join(rails) + " (a cut cable reads its rail: check its cable "
        "and connector)"
    return "no channel at a rail: a stuck or noisy one, ad_volts in the log show which"


class SafetySupervisor:
    """Checks every cycle and performs the safe stop. See the module docstring."""

    def __init__(
        self,
        limits: SafetySection,
        emit: Callable[..., None] | None = None,
        out: Callable[[str], None] | None = None,
    ) -> None:
        self.limits = limits
        self._emit = emit
        self._out = out or (lambda s: print(s, file=sys.stderr, flush=True))
        self.consecutive_missed = 0
        self._last_sample_ns: int | None = None  # perf_counter_ns of the last sample
        self._last_q: tuple[float, float, float] | None = None  # (t, q1, q2) last accepted
        self.stop_request: tuple[str, str] | None = None
        self._old_handlers: dict[int, Any] = {}
        self.stopped: StopRecord | None = None
        #: ``note(kind, message, **data)``: an event of the run (the loop's, set by it)
        self.note: Callable[..., None] | None = None
        self._flags_noted: set[str] = set()

    # ---- signals -----------------------------------------------------------------------------
    def install_signal_handlers(self) -> None:
        """SIGINT/SIGTERM/SIGHUP request a stop at the next cycle (a second one stops at once):
        the loop in an operator's own process (``rig run --in-process``), where a closed
        terminal is a stop like Ctrl-C."""

        def handler(signum: int, frame: Any) -> None:
            name = signal.Signals(signum).name
            if self.stop_request is not None:
                raise SafetyStop("signal", f"{name} received again: stopping now", signal=name)
            self.stop_request = ("signal", name)

        for sig in OPERATOR_STOP_SIGNALS:
            # not the main thread -> ValueError: the caller handles signals then
            with contextlib.suppress(ValueError):
                self._old_handlers[sig] = signal.signal(sig, handler)

    def restore_signal_handlers(self) -> None:
        for sig, old in self._old_handlers.items():
            with contextlib.suppress(ValueError, TypeError):
                signal.signal(sig, old)
        self._old_handlers.clear()

    def request_stop(self, kind: str, message: str) -> None:
        """Ask the loop to stop at the next cycle (thread-safe enough: one assignment)."""
        self.stop_request = (kind, message)

    def check_requests(self) -> None:
        if self.stop_request is not None:
            kind, what = self.stop_request
            if kind == "signal":
                raise SafetyStop("signal", f"{what} received", signal=what)
            raise SafetyStop(kind, what)

    # ---- per-cycle checks --------------------------------------------------------------------
    def on_missed(self, cycle: int, why: Callable[[], str | None] | None = None) -> None:
        """A sample did not arrive in time: stop after ``max_missed`` in a row, or when none has
        arrived for ``dead_rig_s`` of wall time (whichever comes first). ``why()``, asked only
        then, says what the loop knows of the cause (the rig answering too late); without it
        the stop says the link or the rig is lost."""
        self.consecutive_missed += 1
        n = self.limits.max_missed
        if self.consecutive_missed >= n:
            raise SafetyStop(
                "missed",
                f"{self.consecutive_missed} samples in a row missed (limit {n}): "
                f"{_missing_cause(why)}",
                consecutive=self.consecutive_missed,
                cycle=cycle,
            )
        last = self._last_sample_ns
        if last is not None:
            silent_s = (time.perf_counter_ns() - last) * 1e-9
            if silent_s >= self.limits.dead_rig_s:
                raise SafetyStop(
                    "missed",
                    f"no sample from the rig for {silent_s:.1f} s (limit "
                    f"{self.limits.dead_rig_s:g} s): {_missing_cause(why)}",
                    consecutive=self.consecutive_missed,
                    cycle=cycle,
                )

    def plausible_step(self, q1: float, q2: float, t: float) -> str | None:
        """None if the joint angles q [rad] at hardware time t [s] are reachable from the last
        accepted ones at ``q_dot_max`` (plus a few AD codes of quantisation and noise,
        ``PLAUSIBLE_MARGIN_RAD``), else why not. A corrupt or garbled sample is rejected this
        way instead of driving the arm (a 1 rad step in 4 ms is 30x the rate limit)."""
        last = self._last_q
        if last is not None:
            tq, p1, p2 = last
            reach = self.limits.q_dot_max * max(0.0, t - tq) + PLAUSIBLE_MARGIN_RAD
            for name, q, p in (("q1", q1, p1), ("q2", q2, p2)):
                if abs(q - p) > reach:
                    return (
                        f"{name} jumped {q - p:+.4f} rad in {t - tq:.4f} s (more than "
                        f"q_dot_max = {self.limits.q_dot_max:g} rad/s allows): sample rejected"
                    )
        self._last_q = (t, q1, q2)
        return None

    def silence_left_s(self) -> float:
        """Wall time [s] left before ``dead_rig_s`` of silence from the rig stops the run."""
        last = self._last_sample_ns
        if last is None:
            return self.limits.dead_rig_s
        return self.limits.dead_rig_s - (time.perf_counter_ns() - last) * 1e-9

    def heard_from_rig(self) -> None:
        """The rig answered now (a sample, or the start-up exchange): restarts ``dead_rig_s``."""
        self._last_sample_ns = time.perf_counter_ns()

    def sample_accepted(self) -> int:
        """A sample passed every check: the missed-in-a-row count and ``dead_rig_s`` restart.
        Returns how many were missed in a row before it."""
        missed, self.consecutive_missed = self.consecutive_missed, 0
        self.heard_from_rig()
        return missed

    def check_status(self, status: Any, codes: Any = None) -> None:
        """Stop (``hw_fault``) on the rig's fault flags (watchdog, sensor, amplifier), each said
        with what to check; a sensor fault names the AD channels of ``codes`` (the sample's)
        that read a rail. With ``safety.stop_on_hw_fault = false`` (a bench test) each flag is
        a fault event the first time it is seen (:attr:`note`), never silent."""
        if status is None or (type(status) is RigStatus and not status.any_fault):
            return  # the common case, without the general lookup below
        faults = [name for name in _FAULT_CHECKS if getattr(status, name, False)]
        if not faults:
            return
        said = "rig reports " + "; ".join(f"{f} ({_FAULT_CHECKS[f]})" for f in faults)
        if "sensor_fault" in faults and codes is not None:
            said += f" [{_at_rails(codes)}]"
        if self.limits.stop_on_hw_fault:
            raise SafetyStop("hw_fault", said, flags=faults)
        new = [f for f in faults if f not in self._flags_noted]
        if new and self.note is not None:
            self._flags_noted.update(new)
            self.note("fault", f"{said}: not stopping (safety.stop_on_hw_fault = false)",
                      flags=new)  # fmt: skip

    def check_foreign(self, refused: int) -> None:
        """Stop (``foreign``) once the rig has refused ``foreign_frames_max`` command frames that
        were not this loop's (not its lease session, or a bad MAC) since the run began: another
        sender keeps commanding this rig."""
        n = self.limits.foreign_frames_max
        if refused >= n:
            raise SafetyStop(
                "foreign",
                f"the rig refused {refused} command frames from another sender (limit {n}): "
                "something else on the bus is commanding this rig",
                refused=refused,
            )

    def check_measurement(self, F1: float, q1: float, q1_dot: float, q2: float, q2_dot: float):
        """Finite values within the joint-angle, joint-rate and force limits."""
        isfinite = math.isfinite
        if not (
            isfinite(F1) and isfinite(q1) and isfinite(q1_dot) and isfinite(q2) and isfinite(q2_dot)
        ):
            _finite("measurement (F1, q1, q1_dot, q2, q2_dot)", [F1, q1, q1_dot, q2, q2_dot])
        lim = self.limits
        if not lim.q1_min <= q1 <= lim.q1_max:
            raise SafetyStop(
                "limit", f"q1 = {q1:.4f} rad outside [{lim.q1_min}, {lim.q1_max}] rad", q1=q1
            )
        if not lim.q2_min <= q2 <= lim.q2_max:
            raise SafetyStop(
                "limit", f"q2 = {q2:.4f} rad outside [{lim.q2_min}, {lim.q2_max}] rad", q2=q2
            )
        for name, v in (("q1_dot", q1_dot), ("q2_dot", q2_dot)):
            if abs(v) > lim.q_dot_max:
                raise SafetyStop(
                    "limit", f"|{name}| = {abs(v):.3f} rad/s > {lim.q_dot_max} rad/s", **{name: v}
                )
        if abs(F1) > lim.force_max_N:
            raise SafetyStop("limit", f"|F1| = {abs(F1):.2f} N > {lim.force_max_N} N", F1=F1)

    @staticmethod
    def check_finite(name: str, values: Any) -> None:
        """Stop (``non_finite``) unless every value is finite."""
        _finite(name, values)

    @staticmethod
    def checked_da(volts: Any) -> np.ndarray:
        """The last gate before the wire: finite and within +-9.99 V, else stop; shape (2,)."""
        v = volts if isinstance(volts, np.ndarray) else np.asarray(volts, dtype=float)
        if v.shape != (2,):
            raise SafetyStop("exception", f"DA command of shape {v.shape}, expected (2,)")
        a, b = v.tolist()
        if not (math.isfinite(a) and math.isfinite(b)):
            _finite("DA volts", v)
        if abs(a) > DA_CLAMP_V + 1e-12 or abs(b) > DA_CLAMP_V + 1e-12:
            raise SafetyStop(  # finite, beyond Appendix D's DA_convert clamp: a limit, not NaN
                "limit",
                f"DA command {[a, b]!r} V beyond the +-{DA_CLAMP_V} V output limit (the "
                "signal map's saturation did not hold it); nothing is sent",
                where="DA volts",
            )
        return v

    # ---- stop --------------------------------------------------------------------------------
    @staticmethod
    def classify(exc: BaseException) -> tuple[str, str, dict[str, Any]]:
        """Map an exception to (kind, message, data)."""
        if isinstance(exc, SafetyStop):
            return exc.kind, exc.message, dict(exc.data)
        if isinstance(exc, KeyboardInterrupt):
            return "signal", "SIGINT received (KeyboardInterrupt)", {"signal": "SIGINT"}
        if isinstance(exc, RigConflictError):  # another rig on the bus: foreign frames
            return "foreign", str(exc), {}
        if isinstance(exc, OpenRefusedError):  # said for the operator: no class name to read
            return "exception", str(exc), {}
        name = type(exc).__name__
        tb = "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))
        # imported here: rig.control.model imports Pinocchio (~0.2 s), which rig run's own
        # process, a user of this module, never needs
        from rig.control.model import SingularConfigurationError

        if isinstance(exc, SingularConfigurationError):
            return "singular", f"singular configuration: {exc}", {"traceback": tb}
        if isinstance(exc, NonFiniteOutputError):
            return "non_finite", str(exc), {"traceback": tb}
        if isinstance(exc, FloatingPointError):
            return "non_finite", f"{name}: {exc}", {"traceback": tb}
        return "exception", f"{name}: {exc}", {"traceback": tb}

    def safe_stop(
        self,
        backend: Any,
        kind: str,
        message: str,
        repeats: int = 3,
        *,
        stop_t: float | None = None,
        stop_cycle: int | None = None,
        **data: Any,
    ) -> StopRecord:
        """DA to 0 V (``repeats`` times), log and print the reason. Never raises. ``stop_t`` [s]
        and ``stop_cycle``: when the run stopped (the stop event's t and cycle)."""
        zeroed = False
        errors: list[str] = []
        if backend is not None:
            for _ in range(max(1, repeats)):
                try:
                    backend.zero_outputs()
                    zeroed = True
                except Exception as exc:  # a dead link: the rig's watchdog is the last line
                    errors.append(f"{type(exc).__name__}: {exc}")
            if zeroed:  # sent; confirmed if the rig reads its outputs back at 0 V
                confirm = getattr(backend, "outputs_at_zero", None)
                with contextlib.suppress(Exception):
                    if confirm is not None and confirm() is False:
                        zeroed = False
                        errors.append("the rig did not confirm its DA outputs at 0 V")
        rec = StopRecord(kind, message, dict(data), outputs_zeroed=zeroed)
        if errors:
            rec.data["zero_errors"] = errors[:3]
        self.stopped = rec
        line = f"safe stop [{kind}]: {message} -> DA outputs {'0 V' if zeroed else 'NOT confirmed'}"
        if backend is None:  # stopped before a backend opened: this loop commanded nothing
            line = f"safe stop [{kind}]: {message} -> no backend open: no DA command was sent"
        elif errors:
            line += f" ({errors[0]}; the rig's watchdog zeroes them)"
        with contextlib.suppress(Exception):
            self._out(line)
        if self._emit is not None:
            data = rec.data
            t = data.get("t") if stop_t is None else stop_t
            cycle = data.get("cycle") if stop_cycle is None else stop_cycle
            extra = {k: v for k, v in data.items() if k not in ("reason", "t", "cycle")}
            with contextlib.suppress(Exception):
                self._emit("stop", message, t=t, cycle=cycle, reason=kind, outputs_zeroed=zeroed,
                           backend_open=backend is not None, **extra)  # fmt: skip
        return rec
