"""Calibration procedures: sequences of operator steps and measurements, and their fits.

A *procedure* calibrates one signal of the rig (DESIGN.md §4; thesis Appendix D.1 ``AD_convert``
and ``DA_convert``). It is a list of :class:`Step` s - each an instruction for the operator (the
prompt), the bench actions a scripted operator performs instead of a person's hands, the DA volts
held meanwhile (or a :class:`MotorRamp` drive), and the known physical value at that point -
followed by a least-squares fit of the captured points (:mod:`calibration.fitting`) and an
acceptance check against a :class:`~calibration.fitting.Tolerance`.

The procedures, in the order :func:`default_procedures` runs them (each may use the ones before):

``zero`` - AD channel offsets
    both joints held still, nothing on the wall, outputs at 0 V: every channel is averaged; the
    channels whose physical value is then known to be zero (gauge, tachos) give their zero
    readings and every channel its noise. It is the zero point of the gauge and tacho fits.
``q1``, ``q2`` - potentiometers
    the joint is held at >= 3 known angles (a jig or protractor marks; ``hold_joint`` on the
    virtual rig) -> gain [rad/V] and offset [rad] of ``q = gain V + offset``; refused when the
    residuals show non-linearity beyond tolerance.
``q1_dot``, ``q2_dot`` - tacho generators
    method ``rate``: the joint is spun at known rates (``spin_joint``); method ``pot``: the joint
    moves (by hand, or spun at any rate) and the rate of each window is the least-squares slope of
    the calibrated potentiometer angle against the rig's time ("differentiated pot signal"); with
    the zero-rate reading -> gain [rad/s/V] and offset [rad/s].
``F1`` - strain gauge
    the offset from the no-contact reading, then known loads pressed on the wall and released,
    many times (``press_gauge``): the gain [N/V] is the mean of the per-press ratios
    ``F / (V - V0)`` - the right estimator for an unrepeatable gauge whose error is a factor per
    contact (Chapter 5.3, footnote 2: -3 N applied 20 times read within +-10 %). The thesis's
    test itself (one load, 20 presses) gives the repeatability.
``tau1``, ``tau2`` - motor channels
    the other joint is clamped so that the tip of the arm can reach the wall, and the motor drives
    the free joint onto the wall with a torque ramped up and down (:class:`MotorRamp`). In
    quasi-static contact the motor torque balances the wall: ``tau = -J(q)^T F`` (the static
    form of eq. (2.5), F = (F1, 0) the wall's force on the tip in the compliance frame) plus the
    joint's Coulomb friction, which opposes the motion and so flips sign between the up and the
    down ramp. Per contact ``tau = a V + c dir + b`` is fitted (dir = +1 up, -1 down) with the
    noise-free ramp command as the instrument (instrumental variables: V also carries the damping
    term below, i.e. tacho noise, which would dilute an ordinary least-squares slope), and the
    amplifier ratio of ``DA_convert`` (``V = -ratio tau``) is ``-1/a`` averaged over contacts.
    F1 and q come from the calibrated gauge and potentiometers and J from
    :class:`rig.control.model.NominalArm`; velocity feedback from the calibrated tacho damps the
    lightly-damped contact (a damping torque ``-c q_dot``, zero at rest, so it does not bias the
    static balance). Because every contact draws a new gauge factor, the ratio is only as good
    as ``unrepeatability / sqrt(contacts)``: the result states that uncertainty.

Every measurement averages many samples (noise and the card's 12-bit quantisation) after a
settling time; the DA outputs are written every sample period, so the rig's watchdog stays fed.
Units: rad, rad/s, N, N m, V, s.
"""

from __future__ import annotations

import contextlib
import itertools
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from calibration.fitting import (
    LinearFit,
    Repeatability,
    Tolerance,
    Verdict,
    average,
    check,
    fit_linear,
    repeatability,
)
from drivers.signals import AD_SIGNALS, CHANNELS, DA_SIGNALS, DEFAULT_SCALES, OFFSET_UNITS, UNITS

# Channel map and nominal constants (DESIGN.md §4, Appendix D.1 constants, AD_convert, DA_convert)

#: AD channel of each sensor signal.
AD_CHANNELS: dict[str, int] = {s: CHANNELS[s] for s in AD_SIGNALS}
#: DA channel of each motor signal.
DA_CHANNELS: dict[str, int] = {s: CHANNELS[s] for s in DA_SIGNALS}
#: every signal, in calibration order (each procedure uses only those before it).
SIGNALS: tuple[str, ...] = ("q1", "q2", "q1_dot", "q2_dot", "F1", "tau1", "tau2")
#: Nominal (gain, offset) of every signal (``drivers.signals.DEFAULT_SCALES``): AD
#: ``physical = gain volts + offset``; DA ``volts = -9.99 sat((gain tau + offset) / 9.99)``.
NOMINAL: dict[str, tuple[float, float]] = {k: (v.gain, v.offset) for k, v in DEFAULT_SCALES.items()}
#: Unit of each signal's gain (calibration file ``unit``) and of its offset.
GAIN_UNIT: dict[str, str] = dict(UNITS)
OFFSET_UNIT: dict[str, str] = dict(OFFSET_UNITS)
#: Physical unit of each signal (of its fit residuals).
PHYS_UNIT: dict[str, str] = {
    "F1": "N",
    "q1": "rad",
    "q2": "rad",
    "q1_dot": "rad/s",
    "q2_dot": "rad/s",
    "tau1": "N m",
    "tau2": "N m",
}
#: Angle [rad] at which a joint that is not being calibrated is held: with either joint at
#: 1.0 rad and the other anywhere in 0.2..2.0 rad the tip stays off the wall (it is reached only
#: within 0.57 m of the base, the wall being 0.532 m away).
PARK_ANGLE = 1.0


class CalibrationError(RuntimeError):
    """A procedure could not be carried out (lost samples, a rig fault, the operator aborted)."""


class CalibrationAbortedError(CalibrationError):
    """The operator aborted the calibration."""


#: short alias
CalibrationAborted = CalibrationAbortedError


class WatchdogTrippedError(CalibrationError):
    """The rig's watchdog zeroed the outputs while a step was driving them (commands late)."""


# ---------------------------------------------------------------------------------------------
# Steps, drives, measurements, points, results
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class BenchAction:
    """One bench action (``IoBackend.maintenance(op, **kwargs)``), standing in for the operator's
    hands on the virtual rig: ``hold_joint`` (index 0|1, value angle rad), ``spin_joint`` (index,
    value rate rad/s), ``press_gauge`` (value F1 [N], negative = a push), ``release`` (every joint
    and the gauge)."""

    op: str
    kwargs: tuple[tuple[str, Any], ...] = ()

    @classmethod
    def make(cls, op: str, **kwargs: Any) -> BenchAction:
        return cls(op, tuple(sorted(kwargs.items())))

    def as_kwargs(self) -> dict[str, Any]:
        return dict(self.kwargs)

    def __str__(self) -> str:
        args = ", ".join(
            f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in self.kwargs
        )
        return f"{self.op}({args})"


def hold(index: int, angle: float) -> BenchAction:
    return BenchAction.make("hold_joint", index=index, value=float(angle))


def spin(index: int, rate: float) -> BenchAction:
    return BenchAction.make("spin_joint", index=index, value=float(rate))


def press(force: float) -> BenchAction:
    return BenchAction.make("press_gauge", value=float(force))


RELEASE = BenchAction.make("release")


@dataclass(frozen=True)
class MotorRamp:
    """DA drive of a motor step: approach, then a torque ramp up and down, with damping.

    The commanded torque of the free joint is ``push * tau(t) - damping * q_dot`` (q_dot from the
    tacho through ``tacho`` = (channel, gain, offset)), sent as ``V = -ratio * torque`` on DA
    ``channel`` (``DA_convert`` with the current ratio). tau(t) rises from 0 to ``tau_lo`` over
    ``approach_s`` (the tip creeps onto the wall), ramps linearly to ``tau_hi`` over ``ramp_s``
    and back to ``tau_lo`` over ``ramp_s``. Units: N m, s, V, N m s/rad.
    """

    channel: int
    push: float
    ratio: float
    tau_lo: float
    tau_hi: float
    approach_s: float
    ramp_s: float
    damping: float
    tacho: tuple[int, float, float]

    @property
    def duration_s(self) -> float:
        return self.approach_s + 2 * self.ramp_s

    def torque(self, t: float) -> tuple[float, int, float]:
        """(tau(t) [N m], direction +1 up / -1 down / 0 approach, fraction of the current ramp)."""
        if t < self.approach_s:
            return self.tau_lo * min(1.0, t / (0.5 * self.approach_s)), 0, 0.0
        u = (t - self.approach_s) / self.ramp_s
        if u < 1.0:
            return self.tau_lo + (self.tau_hi - self.tau_lo) * u, 1, u
        u = min(u - 1.0, 1.0)
        return self.tau_hi - (self.tau_hi - self.tau_lo) * u, -1, u

    def __call__(self, t: float, volts: np.ndarray | None) -> tuple[float, float]:
        tau, _, _ = self.torque(t)
        qd = 0.0
        if volts is not None:
            ch, g, o = self.tacho
            qd = g * float(volts[ch]) + o
        v = -self.ratio * (self.push * tau - self.damping * qd)
        v = max(-9.99, min(9.99, v))
        return (v, 0.0) if self.channel == 0 else (0.0, v)


@dataclass(frozen=True)
class Step:
    """One operator step and the measurement that follows it.

    ``reference`` is the known physical value at this point (rad, rad/s, N) - or, for a motor
    step, the peak torque of its ramp; ``da`` the DA volts (channel 0, 1) held while settling and
    measuring, or ``drive`` a time-varying DA drive (then ``settle_s`` and ``samples`` cover the
    drive); ``settle_s`` [s] the time waited before averaging ``samples`` samples; ``actions``
    what a scripted operator does; ``ask_value`` whether a person should type the value actually
    set (e.g. the angle read off the protractor); ``tag`` groups points (``"zero"``, ``"load"``,
    ``"repeat"``, ``"contact"``); ``record`` false for a step that only sets the rig up.
    """

    signal: str
    prompt: str
    reference: float
    actions: tuple[BenchAction, ...] = ()
    da: tuple[float, float] = (0.0, 0.0)
    settle_s: float = 0.05
    samples: int = 200
    ask_value: bool = False
    tag: str = ""
    record: bool = True
    drive: MotorRamp | None = field(default=None, compare=False)


@dataclass(frozen=True)
class Measurement:
    """The samples of one step: per AD channel ``mean`` and ``std`` (5,), the block ``volts``
    (n, 5), the rig's times ``t`` (n,) [s], the DA volts in force while the rig advanced to each
    sample ``da`` (n, 2) and, for a driven step, the drive's time of those volts ``drive_t``."""

    mean: np.ndarray
    std: np.ndarray
    volts: np.ndarray
    t: np.ndarray
    da: np.ndarray
    drive_t: np.ndarray | None = None

    @property
    def n(self) -> int:
        return int(self.volts.shape[0])


@dataclass(frozen=True)
class Point:
    """A captured calibration point: ``x`` the averaged reading [V] (a motor: the DA volts), ``y``
    the known physical value, ``x_std`` the spread of the samples behind ``x``; ``info`` named
    extra numbers; ``series`` (x, y) pairs behind the point (a motor contact's ramp)."""

    step: Step
    x: float
    y: float
    x_std: float = 0.0
    info: tuple[tuple[str, float], ...] = ()
    series: tuple[tuple[float, float], ...] = ()

    def info_dict(self) -> dict[str, float]:
        return dict(self.info)


@dataclass
class SignalResult:
    """The outcome of one procedure: the fit, the verdict and the values for the file.

    ``gain``/``offset`` follow the calibration file's convention (AD ``physical = gain V +
    offset``; DA ``V = -(gain tau + offset)``, offset 0). ``gain_rel_stderr`` is the 1-sigma
    relative uncertainty of ``gain``; ``residual`` the RMS fit residual in the physical unit.
    """

    signal: str
    gain: float
    offset: float
    fit: LinearFit
    verdict: Verdict
    points: list[Point]
    nominal: tuple[float, float]
    gain_rel_stderr: float = 0.0
    offset_stderr: float = 0.0
    repeat: Repeatability | None = None
    method: str = ""
    notes: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return self.verdict.ok

    @property
    def residual(self) -> float:
        return self.fit.rms_residual

    @property
    def max_residual(self) -> float:
        return self.fit.max_residual

    @property
    def unit(self) -> str:
        return GAIN_UNIT[self.signal]

    @property
    def phys_unit(self) -> str:
        return PHYS_UNIT[self.signal]

    def summary(self) -> str:
        ng = self.nominal[0]
        dg = 100 * (self.gain / ng - 1) if ng else float("nan")
        txt = (
            f"{self.signal}: gain {self.gain:.6g} {self.unit} +-{100 * self.gain_rel_stderr:.2f} % "
            f"({dg:+.2f} % vs nominal {ng:.6g}), offset {self.offset:+.5f} "
            f"{OFFSET_UNIT[self.signal]}, rms residual {self.residual:.3g} {self.phys_unit}, "
            f"{len(self.points)} points"
        )
        if self.repeat is not None:
            txt += f", repeatability +-{100 * self.repeat.max_dev_frac:.1f} %"
        return txt + ("" if self.ok else " - REJECTED: " + "; ".join(self.verdict.reasons))


# ---------------------------------------------------------------------------------------------
# Context: the current scaling of every signal (nominal, a base file, or just calibrated)
# ---------------------------------------------------------------------------------------------


@dataclass
class Context:
    """Current scaling of every signal, updated as results are accepted, and the arm model.

    ``gains``/``offsets`` start at :data:`NOMINAL` (or a base calibration) and are replaced by
    each accepted result; ``zero`` is the ``zero`` procedure's measurement once it ran;
    ``calibrated`` the signals calibrated in this session, ``base`` those taken from a file.
    """

    gains: dict[str, float] = field(default_factory=lambda: {k: v[0] for k, v in NOMINAL.items()})
    offsets: dict[str, float] = field(default_factory=lambda: {k: v[1] for k, v in NOMINAL.items()})
    zero: Measurement | None = None
    calibrated: set[str] = field(default_factory=set)
    base: set[str] = field(default_factory=set)
    _arm: Any = None

    @classmethod
    def from_calibration(cls, cal) -> Context:
        """Start from a :class:`drivers.calibration_file.Calibration` (every signal in it)."""
        ctx = cls()
        for name, sig in cal.signal_items():
            ctx.gains[name] = float(sig.gain)
            ctx.offsets[name] = float(sig.offset)
            ctx.base.add(name)
        return ctx

    def physical(self, signal: str, volts: float | np.ndarray) -> float | np.ndarray:
        """AD volts -> physical value with the current scaling (``AD_convert``)."""
        return self.gains[signal] * np.asarray(volts, dtype=float) + self.offsets[signal]

    def accept(self, result: SignalResult) -> None:
        self.gains[result.signal] = result.gain
        self.offsets[result.signal] = result.offset
        self.calibrated.add(result.signal)

    @property
    def arm(self):
        """The nominal arm (Appendix D geometry l1 = 0.30 m, l2 = 0.27 m, compliance frame)."""
        if self._arm is None:
            from rig.control.model import NominalArm

            self._arm = NominalArm()
        return self._arm


# ---------------------------------------------------------------------------------------------
# Procedures
# ---------------------------------------------------------------------------------------------


class Procedure:
    """Base class: a signal, its steps, and how captured points become a fit."""

    signal: str = ""
    title: str = ""
    #: signals whose calibration this procedure uses (else their nominal or base scaling)
    needs: tuple[str, ...] = ()
    tolerance: Tolerance = Tolerance()

    def steps(self, ctx: Context) -> list[Step]:
        raise NotImplementedError

    def point(self, step: Step, m: Measurement, ctx: Context, value: float) -> Point:
        """One measurement -> a point; ``value`` is the known physical value (the step's
        reference, or what the operator typed)."""
        ch = AD_CHANNELS[self.signal]
        return Point(step, float(m.mean[ch]), float(value), float(m.std[ch]))

    def fit(self, points: Sequence[Point], ctx: Context) -> SignalResult:
        """Ordinary least squares ``y = gain x + offset`` checked against the tolerance."""
        pts = [p for p in points if p.step.record]
        fit = fit_linear([p.x for p in pts], [p.y for p in pts])
        verdict = check(
            fit,
            self.tolerance,
            signal=self.signal,
            unit=PHYS_UNIT[self.signal],
            nominal_gain=NOMINAL[self.signal][0],
        )
        return SignalResult(
            self.signal,
            fit.gain,
            fit.offset,
            fit,
            verdict,
            pts,
            NOMINAL[self.signal],
            gain_rel_stderr=fit.gain_rel_stderr,
            offset_stderr=fit.offset_stderr,
            method=self.method_text(),
        )

    def method_text(self) -> str:
        return self.title

    def cost_s(self, ctx: Context | None = None) -> float:
        """Rig time [s] the procedure takes (for progress bars)."""
        c = ctx if ctx is not None else Context()
        total = 0.0
        for s in self.steps(c):
            total += s.settle_s + s.samples * 1e-3
        return total


def _spread(lo: float, hi: float, n: int) -> tuple[float, ...]:
    return tuple(float(v) for v in np.linspace(lo, hi, n))


def _tol(**kw: Any) -> Tolerance:
    return Tolerance(**kw)


@dataclass
class ZeroProcedure(Procedure):
    """AD channel offsets: both joints held still, nothing on the wall, DA at 0 V."""

    samples: int = 1000
    settle_s: float = 0.3
    signal: str = "zero"
    title: str = "AD channel offsets (arm still, no contact)"

    def steps(self, ctx: Context) -> list[Step]:
        return [
            Step(
                "zero",
                "Hold both joints still (joint 1 and joint 2 at about 1 rad), nothing touching the "
                "wall; the outputs are held at 0 V.",
                0.0,
                actions=(RELEASE, hold(0, PARK_ANGLE), hold(1, PARK_ANGLE)),
                settle_s=self.settle_s,
                samples=self.samples,
                tag="zero",
            )
        ]

    def point(self, step: Step, m: Measurement, ctx: Context, value: float) -> Point:
        ctx.zero = m
        info = tuple((f"v{c}", float(m.mean[c])) for c in range(5)) + tuple(
            (f"noise{c}", float(m.std[c])) for c in range(5)
        )
        return Point(step, 0.0, 0.0, 0.0, info)

    def fit(self, points, ctx):  # pragma: no cover - the zero procedure has no fit of its own
        raise NotImplementedError


@dataclass
class PotentiometerProcedure(Procedure):
    """Potentiometer of joint ``joint`` (1|2) held at known ``angles`` [rad]: ``q = gain V +
    offset`` (the other joint parked at :data:`PARK_ANGLE`).

    Default angles: 6 points over 1.6 rad covering the experiment's workspace (Fig. 5.5(e, f): q1
    0.8-1.5 rad, q2 0.7-1.4 rad). Tolerance: residuals within 5 mrad, non-linearity within 0.5 %
    of the span (a worn or non-linear track fails), gain uncertainty 0.2 % (1 sigma).
    """

    joint: int = 1
    angles: tuple[float, ...] = ()
    samples: int = 300
    settle_s: float = 0.02
    tolerance: Tolerance = field(
        default_factory=lambda: _tol(
            max_residual=0.005, max_nonlinearity=0.005, max_gain_rel_stderr=0.002, min_points=3
        )
    )

    def __post_init__(self) -> None:
        if self.joint not in (1, 2):
            raise ValueError(f"joint = {self.joint!r} must be 1 or 2")
        self.signal = f"q{self.joint}"
        self.title = f"Joint {self.joint} potentiometer"
        if not self.angles:
            self.angles = _spread(0.4, 2.0, 6) if self.joint == 1 else _spread(0.2, 1.8, 6)

    def method_text(self) -> str:
        return f"held at {len(self.angles)} known angles, least squares"

    def steps(self, ctx: Context) -> list[Step]:
        i, other = self.joint - 1, 2 - self.joint
        steps = [
            Step(
                self.signal,
                f"Hold joint {self.joint} at {a:.4f} rad ({math.degrees(a):.2f} deg) on the jig, "
                f"joint {other + 1} parked at {PARK_ANGLE:g} rad; keep still.",
                a,
                actions=((hold(other, PARK_ANGLE),) if k == 0 else ()) + (hold(i, a),),
                settle_s=self.settle_s,
                samples=self.samples,
                ask_value=True,
            )
            for k, a in enumerate(self.angles)
        ]
        steps.append(
            Step(
                self.signal,
                "Let go of the arm.",
                0.0,
                actions=(hold(i, PARK_ANGLE), RELEASE),
                settle_s=0.0,
                samples=1,
                record=False,
            )
        )
        return steps


@dataclass
class TachoProcedure(Procedure):
    """Tacho generator of joint ``joint``: ``q_dot = gain V + offset``.

    ``method="rate"``: spun at the known ``rates``; ``method="pot"``: the rate of each window is
    the least-squares slope of the calibrated potentiometer angle over the rig's time. The zero
    point is the ``zero`` procedure's reading (or a held joint). Rates alternate in sign so the
    joint comes back to where it started (1.2 rad; the other joint parked).
    """

    joint: int = 1
    rates: tuple[float, ...] = (1.0, -1.0, 2.0, -2.0, 3.0, -3.0)
    method: str = "rate"
    samples: int = 200
    settle_s: float = 0.01
    start_angle: float = 1.2
    tolerance: Tolerance = field(
        default_factory=lambda: _tol(
            max_residual=0.02, max_nonlinearity=0.01, max_gain_rel_stderr=0.002, min_points=3
        )
    )

    def __post_init__(self) -> None:
        if self.method not in ("rate", "pot"):
            raise ValueError(f"tacho method = {self.method!r} must be 'rate' or 'pot'")
        if self.joint not in (1, 2):
            raise ValueError(f"joint = {self.joint!r} must be 1 or 2")
        self.signal = f"q{self.joint}_dot"
        self.title = f"Joint {self.joint} tacho generator"
        self.needs = (f"q{self.joint}",) if self.method == "pot" else ()

    def method_text(self) -> str:
        if self.method == "rate":
            return f"spun at {len(self.rates)} known rates + zero, least squares"
        return f"{len(self.rates)} windows vs the differentiated potentiometer + zero"

    def steps(self, ctx: Context) -> list[Step]:
        i, other = self.joint - 1, 2 - self.joint
        setup = (hold(other, PARK_ANGLE), hold(i, self.start_angle))
        steps: list[Step] = []
        if ctx.zero is None:
            steps.append(
                Step(
                    self.signal,
                    f"Hold joint {self.joint} still (zero rate).",
                    0.0,
                    actions=setup,
                    settle_s=self.settle_s,
                    samples=max(self.samples, 500),
                    tag="zero",
                )
            )
            setup = ()
        for k, r in enumerate(self.rates):
            if self.method == "rate":
                prompt = f"Spin joint {self.joint} at {r:+.3f} rad/s and keep the rate steady."
            else:
                prompt = (
                    f"Move joint {self.joint} steadily at about {r:+.1f} rad/s through the window "
                    "(the rate is taken from the potentiometer)."
                )
            steps.append(
                Step(
                    self.signal,
                    prompt,
                    r,
                    actions=(setup if k == 0 else ()) + (spin(i, r),),
                    settle_s=self.settle_s,
                    samples=self.samples,
                    ask_value=self.method == "rate",
                )
            )
        steps.append(
            Step(
                self.signal,
                f"Stop joint {self.joint} and let go.",
                0.0,
                actions=(hold(i, self.start_angle), RELEASE),
                settle_s=0.0,
                samples=1,
                record=False,
            )
        )
        return steps

    def point(self, step: Step, m: Measurement, ctx: Context, value: float) -> Point:
        ch = AD_CHANNELS[self.signal]
        if self.method == "pot" and step.tag != "zero" and step.record:
            qch = AD_CHANNELS[f"q{self.joint}"]
            q = np.asarray(ctx.physical(f"q{self.joint}", m.volts[:, qch]))
            t = m.t - m.t[0]
            if np.ptp(t) <= 0:
                raise CalibrationError("the samples carry no time stamps: cannot differentiate q")
            slope = float(np.polyfit(t, q, 1)[0])
            return Point(step, float(m.mean[ch]), slope, float(m.std[ch]), (("commanded", value),))
        return Point(step, float(m.mean[ch]), float(value), float(m.std[ch]))

    def fit(self, points: Sequence[Point], ctx: Context) -> SignalResult:
        pts = [p for p in points if p.step.record]
        if ctx.zero is not None and not any(p.step.tag == "zero" for p in pts):
            ch = AD_CHANNELS[self.signal]
            zstep = Step(self.signal, "zero rate (AD channel offsets)", 0.0, tag="zero")
            pts.insert(0, Point(zstep, float(ctx.zero.mean[ch]), 0.0, float(ctx.zero.std[ch])))
        return super().fit(pts, ctx)


@dataclass
class GaugeProcedure(Procedure):
    """Strain gauge: the no-contact zero, known loads pressed and released, repeatability.

    ``loads`` are push magnitudes [N]; the reaction on the tip is ``F1 = -load`` (negative =
    pushing on the wall, the sign of F_d = -3 N). Each load is pressed ``repeats`` times, then
    ``repeat_load`` ``repeat_count`` times (the thesis's test: -3 N, 20 times). Offset: ``-gain
    V0`` with V0 the zero reading; gain: the mean of the per-press ratios ``F / (V - V0)``, whose
    spread gives the gain's uncertainty; the spread of the repeat-load presses, converted to N,
    is the repeatability, accepted up to 15 % (the thesis measured up to +-10 %).
    Non-linearity is judged on the load-averaged points.
    """

    loads: tuple[float, ...] = (2.0, 4.0, 6.0, 8.0, 10.0)
    repeats: int = 80
    repeat_load: float = 3.0
    repeat_count: int = 20
    samples: int = 30
    settle_s: float = 0.08
    release_s: float = 0.02
    zero_samples: int = 1000
    signal: str = "F1"
    title: str = "Strain gauge (contact force F1)"
    tolerance: Tolerance = field(
        default_factory=lambda: _tol(
            max_nonlinearity=0.03,
            max_gain_rel_stderr=0.0035,
            max_offset_stderr=0.02,
            max_repeatability=0.15,
            min_points=4,
        )
    )

    def method_text(self) -> str:
        n = self.repeats * len(self.loads) + self.repeat_count
        return f"zero + {n} presses of known loads, mean of ratios"

    def _press(self, load: float, tag: str) -> list[Step]:
        return [
            Step(
                "F1",
                f"Press {load:g} N on the wall (hang the {load:g} N weight on the gauge), let go.",
                -load,
                actions=(press(-load),),
                settle_s=self.settle_s,
                samples=self.samples,
                ask_value=True,
                tag=tag,
            ),
            Step(
                "F1",
                "Remove the load.",
                0.0,
                actions=(RELEASE,),
                settle_s=self.release_s,
                samples=1,
                record=False,
            ),
        ]

    def steps(self, ctx: Context) -> list[Step]:
        steps = [
            Step(
                "F1",
                "Nothing touches the wall (no contact): zero load.",
                0.0,
                actions=(RELEASE, hold(0, PARK_ANGLE), hold(1, PARK_ANGLE)),
                settle_s=0.2,
                samples=self.zero_samples,
                tag="zero",
            )
        ]
        for _ in range(self.repeats):
            for load in self.loads:
                steps += self._press(load, "load")
        for _ in range(self.repeat_count):
            steps += self._press(self.repeat_load, "repeat")
        steps.append(
            Step("F1", "Let go of the arm.", 0.0, actions=(RELEASE,), samples=1, record=False)
        )
        return steps

    def fit(self, points: Sequence[Point], ctx: Context) -> SignalResult:
        pts = [p for p in points if p.step.record]
        zeros = [p for p in pts if p.step.tag == "zero"]
        loaded = [p for p in pts if p.step.tag != "zero"]
        if not zeros or len(loaded) < 2:
            raise CalibrationError("F1: the gauge needs its zero and at least two loaded points")
        z = zeros[0]
        v0 = z.x
        v0_sem = z.x_std / math.sqrt(max(1, z.step.samples))
        ratios = np.array([p.y / (p.x - v0) for p in loaded if abs(p.x - v0) > 1e-6])
        g = average(ratios)
        gain = g.mean
        offset = -gain * v0
        # load-averaged points (what a straight line must pass through) for residuals/linearity
        by_load: dict[float, list[Point]] = {}
        for p in loaded:
            by_load.setdefault(round(p.y, 9), []).append(p)
        xs = [v0] + [float(np.mean([p.x for p in ps])) for ps in by_load.values()]
        ys = [0.0, *list(by_load.keys())]
        res = [y - (gain * x + offset) for x, y in zip(xs, ys, strict=True)]
        g_se = g.sem if g.n > 1 else 0.0
        o_se = math.hypot(gain * v0_sem, v0 * g.sem)
        fit = LinearFit(gain, offset, tuple(xs), tuple(ys), tuple(res), g_se, o_se)
        rep_pts = [p for p in loaded if p.step.tag == "repeat"]
        rep = repeatability([gain * (p.x - v0) for p in rep_pts]) if len(rep_pts) >= 2 else None
        verdict = check(
            fit,
            self.tolerance,
            signal="F1",
            unit="N",
            nominal_gain=NOMINAL["F1"][0],
            repeat=rep,
            hint="more presses: the gauge reads each contact within +-10 %",
        )
        res_ = SignalResult(
            "F1",
            gain,
            offset,
            fit,
            verdict,
            pts,
            NOMINAL["F1"],
            gain_rel_stderr=fit.gain_rel_stderr,
            offset_stderr=o_se,
            repeat=rep,
            method=self.method_text(),
        )
        res_.notes.append(
            f"per-press gain spread {100 * g.std / abs(gain):.1f} % (1 sigma) over {g.n} presses"
        )
        return res_


@dataclass
class MotorProcedure(Procedure):
    """Motor channel ``motor`` (1|2): the amplifier ratio [V/Nm] from the static torque balance.

    The other joint is clamped at ``clamp_angle`` [rad]; for each of ``contacts`` contacts the
    free joint is set ``gap`` [rad] short of the angle where the tip touches the wall (from the
    nominal geometry), let go, and driven by a :class:`MotorRamp` between ``tau_lo`` and
    ``tau_hi`` [N m] (nominal torque) with velocity damping ``damping`` [N m s/rad]. The samples
    of each ramp (after ``skip`` of each ramp's start, where the joint turns round) give
    ``tau = a V + c dir + b``; the ratio is ``-1 / mean(a)`` and its uncertainty the spread of
    the contacts' slopes over sqrt(contacts) - the gauge's unrepeatability over the contacts.
    """

    motor: int = 1
    clamp_angle: float | None = None
    tau_lo: float | None = None
    tau_hi: float | None = None
    damping: float | None = None
    contacts: int = 60
    gap: float = 0.01
    quiet_s: float = 0.105
    approach_s: float = 0.2
    ramp_s: float | None = None
    skip: float = 0.1
    bins: int = 6
    tolerance: Tolerance = field(
        default_factory=lambda: _tol(
            max_nonlinearity=0.03,
            max_gain_rel_stderr=0.02,
            max_repeatability=0.25,
            gain_range=(0.5, 2.0),
            min_points=4,
        )
    )

    def __post_init__(self) -> None:
        if self.motor not in (1, 2):
            raise ValueError(f"motor = {self.motor!r} must be 1 or 2")
        self.signal = f"tau{self.motor}"
        self.title = f"Motor {self.motor} amplifier (DA channel {self.motor - 1})"
        self.needs = ("F1", "q1", "q2", f"q{self.motor}_dot")
        # Joint 2 clamped at 0.5 rad: link 1 reaches the wall with a lever of ~0.15 m; joint 1
        # clamped at 1.25 rad: link 2 reaches it with a lever of ~0.11 m. The damping gives the
        # contact about critical damping for the default wall (1e4 N/m).
        # Link 1 drives the whole arm onto the wall (about 14 Hz, lightly damped): its ramps are
        # longer, so that what is left of the contact's oscillation averages out (0.3 s ramps
        # read its ratio ~1 % low, 0.6 s ramps within ~0.5 %).
        d = {1: (0.5, 0.5, 2.0, 6.0, 0.6), 2: (1.25, 0.25, 1.0, 1.0, 0.3)}[self.motor]
        if self.clamp_angle is None:
            self.clamp_angle = d[0]
        if self.tau_lo is None:
            self.tau_lo = d[1]
        if self.tau_hi is None:
            self.tau_hi = d[2]
        if self.damping is None:
            self.damping = d[3]
        if self.ramp_s is None:
            self.ramp_s = d[4]

    def method_text(self) -> str:
        return f"{self.contacts} contacts, torque ramps on the wall, tau = -J^T F"

    def contact_angle(self, ctx: Context) -> tuple[float, float]:
        """(angle [rad] of the free joint at which the tip touches the wall x1 = 0, sign of the
        torque that pushes the tip into the wall), from the nominal geometry (``JointToTask``);
        of the crossings, the one with the largest lever |dx1/dq| away from q2 = 0, pi."""
        arm = ctx.arm
        free = self.motor - 1
        clamp = float(self.clamp_angle)

        def q_of(a: float) -> np.ndarray:
            return np.array([a, clamp]) if free == 0 else np.array([clamp, a])

        def x1(a: float) -> float:
            return float(arm.joint_to_task(q_of(a), np.zeros(2))[0][0])

        grid = np.linspace(-math.pi, math.pi, 721)
        vals = np.array([x1(a) for a in grid])
        best: tuple[float, float] | None = None
        for k in range(len(grid) - 1):
            if (vals[k] < 0) == (vals[k + 1] < 0):
                continue
            lo, hi = float(grid[k]), float(grid[k + 1])
            for _ in range(60):
                mid = 0.5 * (lo + hi)
                if (x1(lo) < 0) == (x1(mid) < 0):
                    lo = mid
                else:
                    hi = mid
            a = 0.5 * (lo + hi)
            q = q_of(a)
            if abs(math.sin(q[1])) < 0.2:
                continue
            lever = float(arm.jacobian(q)[0, free])
            if best is None or abs(lever) > abs(best[1]):
                best = (a, lever)
        if best is None:
            raise CalibrationError(
                f"with joint {2 - free} clamped at {clamp:.3f} rad the tip cannot reach the wall "
                "x1 = 0 (choose another clamp angle)"
            )
        return best[0], 1.0 if best[1] > 0 else -1.0

    def steps(self, ctx: Context) -> list[Step]:
        free = self.motor - 1
        other = 1 - free
        contact, push = self.contact_angle(ctx)
        start = contact - push * self.gap
        tacho = f"q{self.motor}_dot"
        drive = MotorRamp(
            channel=DA_CHANNELS[self.signal],
            push=push,
            ratio=ctx.gains[self.signal],
            tau_lo=float(self.tau_lo),
            tau_hi=float(self.tau_hi),
            approach_s=self.approach_s,
            ramp_s=self.ramp_s,
            damping=float(self.damping),
            tacho=(AD_CHANNELS[tacho], ctx.gains[tacho], ctx.offsets[tacho]),
        )
        n = round(drive.duration_s / 1e-3)
        steps: list[Step] = []
        for k in range(self.contacts):
            steps.append(
                Step(
                    self.signal,
                    f"Clamp joint {other + 1} at {self.clamp_angle:.3f} rad; set joint {free + 1} "
                    f"at {start:.3f} rad, just short of the wall (outputs 0 V).",
                    0.0,
                    actions=(RELEASE, hold(free, start), hold(other, float(self.clamp_angle))),
                    settle_s=self.quiet_s,
                    samples=1,
                    record=False,
                )
            )
            steps.append(
                Step(
                    self.signal,
                    f"Let go of joint {free + 1}: motor {self.motor} pushes the tip onto the wall "
                    f"and ramps {self.tau_lo:g} -> {self.tau_hi:g} -> {self.tau_lo:g} N m "
                    f"(contact {k + 1} of {self.contacts}); keep clear.",
                    float(self.tau_hi),
                    actions=(RELEASE, hold(other, float(self.clamp_angle))),
                    settle_s=0.0,
                    samples=n,
                    tag="contact",
                    drive=drive,
                )
            )
        steps.append(
            Step(
                self.signal,
                "Outputs to 0 V; unclamp the arm.",
                0.0,
                actions=(hold(free, start), RELEASE),
                samples=1,
                record=False,
            )
        )
        return steps

    def cost_s(self, ctx: Context | None = None) -> float:
        return self.contacts * (self.quiet_s + self.approach_s + 2 * self.ramp_s)

    def point(self, step: Step, m: Measurement, ctx: Context, value: float) -> Point:
        if not step.record or step.drive is None:
            return Point(step, 0.0, 0.0)
        drive = step.drive
        i = self.motor - 1
        F1 = np.asarray(ctx.physical("F1", m.volts[:, AD_CHANNELS["F1"]]))
        q1 = np.asarray(ctx.physical("q1", m.volts[:, AD_CHANNELS["q1"]]))
        q2 = np.asarray(ctx.physical("q2", m.volts[:, AD_CHANNELS["q2"]]))
        V = m.da[:, drive.channel]
        tau = np.empty(len(V))
        for k in range(len(V)):
            J = ctx.arm.jacobian(np.array([q1[k], q2[k]]))
            tau[k] = -J[0, i] * F1[k]  # -(J^T F)_i with F = (F1, 0)
        t = m.drive_t if m.drive_t is not None else np.arange(len(V)) * 1e-3
        phases = [drive.torque(float(tt)) for tt in t]
        dirs = np.array([p[1] for p in phases], dtype=float)
        frac = np.array([p[2] for p in phases])
        use = (dirs != 0) & (frac >= self.skip)
        if use.sum() < 10:
            raise CalibrationError(f"{self.signal}: too few samples on the ramps")
        if np.max(np.abs(F1[use])) < 0.5 or np.min(np.abs(F1[use])) < 0.2:
            return Point(step, 0.0, 0.0, 0.0, (("contact_lost", 1.0),))
        # Instrumental variables: V holds the damping term, i.e. the tacho's noise, which the
        # arm's inertia filters out of the contact force; ordinary least squares on V would
        # dilute the slope. The noise-free ramp command is the instrument.
        ramp = np.array([-drive.ratio * drive.push * p[0] for p in phases])
        ones = np.ones(int(use.sum()))
        X = np.column_stack([V[use], dirs[use], ones])
        Z = np.column_stack([ramp[use], dirs[use], ones])
        a, c, b = (float(v) for v in np.linalg.solve(Z.T @ X, Z.T @ tau[use]))
        # binned (by the ramp command, not by the noisy V), direction-corrected (x, y) for plots
        # and residuals
        vu, yu, ru = V[use], tau[use] - c * dirs[use], ramp[use]
        edges = np.linspace(ru.min(), ru.max(), self.bins + 1)
        series = []
        for lo, hi in itertools.pairwise(edges):
            sel = (ru >= lo) & (ru <= hi)
            if sel.any():
                series.append((float(vu[sel].mean()), float(yu[sel].mean())))
        return Point(
            step,
            float(vu.mean()),
            float(yu.mean()),
            0.0,
            (("a", float(a)), ("c", float(c)), ("b", float(b)), ("F1_max", float(F1.min()))),
            tuple(series),
        )

    def fit(self, points: Sequence[Point], ctx: Context) -> SignalResult:
        pts = [p for p in points if p.step.record]
        good = [p for p in pts if "a" in p.info_dict()]
        lost = len(pts) - len(good)
        verdict = Verdict()
        if len(good) < 2:
            raise CalibrationError(
                f"{self.signal}: the tip did not stay on the wall ({lost} of {len(pts)} contacts "
                "lost): check the clamp angle, the gap and the torques"
            )
        slopes = average([p.info_dict()["a"] for p in good])
        a = slopes.mean
        ratio = -1.0 / a
        b = float(np.mean([p.info_dict()["b"] for p in good]))
        # contact-averaged bins
        nb = min(len(p.series) for p in good)
        xs = [float(np.mean([p.series[j][0] for p in good])) for j in range(nb)]
        ys = [float(np.mean([p.series[j][1] for p in good])) for j in range(nb)]
        res = [y - (a * x + b) for x, y in zip(xs, ys, strict=True)]
        g_se = slopes.sem
        fit = LinearFit(a, b, tuple(xs), tuple(ys), tuple(res), g_se, 0.0)
        rep = repeatability([p.info_dict()["a"] for p in good])
        verdict = check(
            fit,
            self.tolerance,
            signal=self.signal,
            unit="N m",
            nominal_gain=-1.0 / NOMINAL[self.signal][0],
            repeat=rep,
            hint="more contacts: each contact reads the gauge within +-10 %",
        )
        if lost > 0.2 * len(pts):
            verdict.fail(
                f"{self.signal}: {lost} of {len(pts)} contacts lost (the tip left the wall, or "
                "the watchdog cut the drive because commands came late)"
            )
        out = SignalResult(
            self.signal,
            ratio,
            0.0,
            fit,
            verdict,
            pts,
            NOMINAL[self.signal],
            gain_rel_stderr=fit.gain_rel_stderr,
            repeat=rep,
            method=self.method_text(),
        )
        c = float(np.mean([p.info_dict()["c"] for p in good]))
        out.notes.append(
            f"joint friction seen on the ramps: +-{abs(c):.3f} N m (direction term), bias "
            f"{b:+.3f} N m; slopes vary by {100 * slopes.std / abs(a):.1f} % between contacts "
            "(gauge unrepeatability)"
        )
        return out


def default_procedures(
    signals: Sequence[str] | None = None,
    *,
    tacho_method: str = "rate",
    overrides: dict[str, dict[str, Any]] | None = None,
) -> list[Procedure]:
    """The procedures for ``signals`` (default: all) in dependency order, ``zero`` first when a
    tacho or the gauge is calibrated. ``overrides`` maps a signal (or ``"zero"``) to constructor
    arguments, e.g. ``{"F1": {"repeats": 10}}``."""
    wanted = list(SIGNALS) if not signals else list(signals)
    unknown = [s for s in wanted if s not in SIGNALS and s != "zero"]
    if unknown:
        raise ValueError(
            f"unknown signal(s) {', '.join(unknown)}: choose from {', '.join(SIGNALS)}"
        )
    ov = {k: dict(v) for k, v in (overrides or {}).items()}
    procs: list[Procedure] = []
    if any(s in wanted for s in ("zero", "q1_dot", "q2_dot", "F1")):
        procs.append(ZeroProcedure(**ov.get("zero", {})))
    for s in SIGNALS:
        if s not in wanted:
            continue
        kw = ov.get(s, {})
        if s in ("q1", "q2"):
            procs.append(PotentiometerProcedure(joint=int(s[1]), **kw))
        elif s in ("q1_dot", "q2_dot"):
            method = kw.pop("method", tacho_method)
            procs.append(TachoProcedure(joint=int(s[1]), method=method, **kw))
        elif s == "F1":
            procs.append(GaugeProcedure(**kw))
        else:
            procs.append(MotorProcedure(motor=int(s[3]), **kw))
    return procs


# ---------------------------------------------------------------------------------------------
# Sampling from a backend
# ---------------------------------------------------------------------------------------------


class Backend(Protocol):
    """The part of :class:`drivers.backends.base.IoBackend` calibration uses."""

    timing: str

    def request_sample(self, step_s: float) -> None: ...
    def read_sample(self, timeout_s: float) -> Any: ...
    def write_da(self, volts: np.ndarray) -> None: ...
    def zero_outputs(self) -> None: ...
    def maintenance(self, op: str, **kwargs: Any) -> dict: ...


class Sampler:
    """Owns the per-sample exchange with a backend while calibrating.

    Each :meth:`cycle` requests a sample (a lockstep rig advances ``period_s``), reads it and
    writes the DA volts, so the watchdog stays fed; in real time it paces itself to
    ``period_s``. ``listener(sample, da)`` sees every sample (live values in a UI). Up to
    ``max_misses`` missed samples in a row are tolerated; a fault flag aborts a measurement.
    """

    def __init__(
        self,
        backend: Backend,
        period_s: float = 1e-3,
        timeout_s: float = 0.5,
        max_misses: int = 20,
        listener: Callable[[Any, np.ndarray], None] | None = None,
    ) -> None:
        self.backend = backend
        self.period_s = float(period_s)
        self.timeout_s = float(timeout_s)
        self.max_misses = int(max_misses)
        self.listener = listener
        #: set (by :class:`calibration.session.StopSignals`, a UI) to stop at the next exchange
        self.stop_event: Any = None
        self.da = np.zeros(2)
        self.written = np.zeros(2)  # the DA volts the rig holds now (last written)
        self.last = None
        self.misses = 0
        self.cycles = 0
        #: longest single lockstep advance while settling [s]
        self.max_chunk_s = 0.02
        #: watchdog trips re-armed while the outputs were at 0 V
        self.watchdog_rearms = 0
        self._next = time.perf_counter()
        self._realtime = getattr(backend, "timing", "lockstep") == "realtime"

    def start(self) -> None:
        """Outputs to 0 V and re-arm the rig's watchdog if it has one (tripped before we came)."""
        self.set_da((0.0, 0.0))
        with contextlib.suppress(NotImplementedError):
            self.backend.maintenance("rearm_watchdog")
        self.cycle()

    def set_da(self, volts: Sequence[float]) -> None:
        v = np.asarray(volts, dtype=float).reshape(2)
        if not np.all(np.isfinite(v)) or np.any(np.abs(v) > 9.99):
            raise CalibrationError(f"DA volts {v} must be finite and within +-9.99 V")
        self.da = v

    def cycle(self, step_s: float | None = None) -> Any:
        """One exchange (the rig advances ``step_s``, default one period, in lockstep); returns
        the sample, or None if it was missed."""
        step = self.period_s if step_s is None else float(step_s)
        if self.stop_event is not None and self.stop_event.is_set():
            self.da = np.zeros(2)
            with contextlib.suppress(Exception):
                self.backend.zero_outputs()
            raise CalibrationAbortedError("stopped by a signal: outputs at 0 V")
        if self._realtime:
            now = time.perf_counter()
            if self._next > now:
                time.sleep(self._next - now)
            self._next = max(self._next + step, time.perf_counter() - step)
        self.backend.request_sample(step)
        s = self.backend.read_sample(self.timeout_s)
        self.backend.write_da(self.da)
        self.written = self.da.copy()
        self.cycles += 1
        if s is None:
            self.misses += 1
            if self.misses >= self.max_misses:
                raise CalibrationError(f"{self.misses} samples missed in a row: is the rig there?")
            return None
        self.misses = 0
        self.last = s
        if self.listener is not None:
            self.listener(s, self.da)
        return s

    def wait(self, seconds: float) -> None:
        """Let ``seconds`` of rig time pass at the held DA volts (settling). In lockstep the rig
        advances in chunks of at most ``max_chunk_s`` (well inside a 50 ms watchdog), so a
        settling wait costs a few exchanges instead of one per period."""
        remaining = float(seconds)
        while remaining > 1e-12:
            step = min(remaining, self.max_chunk_s) if not self._realtime else self.period_s
            step = max(step, self.period_s) if remaining >= self.period_s else remaining
            self.cycle(step)
            remaining -= step

    def check_status(self, s: Any, da_in_force: np.ndarray | None = None) -> None:
        """Abandon the measurement on a sensor or amplifier fault, or on a watchdog trip while
        the outputs were meant to be driven. A trip while they were at 0 V changed nothing
        physically (a late command on a busy host): the watchdog is re-armed and counted."""
        st = s.status
        for flag, what in (
            ("sensor_fault", "a sensor fault"),
            ("amplifier_fault", "an amplifier fault"),
        ):
            if getattr(st, flag, False):
                raise CalibrationError(f"the rig reports {what}: measurement abandoned")
        if getattr(st, "watchdog_tripped", False):
            driven = da_in_force is not None and bool(np.any(np.abs(da_in_force) > 0))
            if driven or np.any(np.abs(self.da) > 0):
                self.set_da((0.0, 0.0))
                self.rearm()
                raise WatchdogTrippedError(
                    "the rig's watchdog tripped while the motors were driven (DA commands came "
                    "too late): measurement abandoned"
                )
            self.rearm()

    def rearm(self) -> None:
        """Re-arm a tripped watchdog (outputs at 0 V); counted in :attr:`watchdog_rearms`."""
        with contextlib.suppress(NotImplementedError):
            self.backend.maintenance("rearm_watchdog")
        self.watchdog_rearms += 1

    def run(self, n: int, drive: MotorRamp | None = None, keep: bool = True) -> Measurement | None:
        """``n`` sample periods (a drive, if given, sets the DA volts before each)."""
        rows: list[np.ndarray] = []
        times: list[float] = []
        das: list[np.ndarray] = []
        dts: list[float] = []
        k = 0
        last_volts = None if self.last is None else np.asarray(self.last.volts, dtype=float)
        held_t = -self.period_s  # drive time of the volts the rig holds now
        while k < n:
            in_force, in_force_t = self.written.copy(), held_t
            if drive is not None:
                self.set_da(drive(k * self.period_s, last_volts))
                held_t = k * self.period_s
            s = self.cycle()
            k += 1
            if s is None:
                continue
            last_volts = np.asarray(s.volts, dtype=float)
            if keep:
                self.check_status(s, in_force)
                rows.append(last_volts)
                times.append(float(s.hw_time_s))
                das.append(in_force)
                dts.append(in_force_t)
        if not keep:
            return None
        if not rows:
            raise CalibrationError("no sample arrived during the measurement")
        v = np.vstack(rows)
        std = v.std(axis=0, ddof=1) if len(rows) > 1 else np.zeros(v.shape[1])
        return Measurement(
            v.mean(axis=0),
            std,
            v,
            np.asarray(times),
            np.vstack(das),
            np.asarray(dts) if drive is not None else None,
        )

    def measure(self, step: Step) -> Measurement:
        """Settle ``step.settle_s`` then collect ``step.samples`` samples (DA per the step)."""
        if step.drive is not None:
            n_settle = round(step.settle_s / self.period_s)
            self.set_da(step.drive(0.0, None))
            m = self.run(n_settle + step.samples, drive=step.drive)
            assert m is not None
            return m
        self.set_da(step.da)
        if step.settle_s > 0:
            self.wait(step.settle_s)
        m = self.run(max(1, step.samples))
        assert m is not None
        return m

    def idle(self) -> None:
        """One exchange at the held DA volts (waiting on a person without starving the rig)."""
        self.cycle()


# ---------------------------------------------------------------------------------------------
# Running procedures with an operator
# ---------------------------------------------------------------------------------------------


def run_procedure(
    proc: Procedure,
    sampler: Sampler,
    operator: Any,
    ctx: Context,
    on_point: Callable[[Point, int, int], None] | None = None,
) -> SignalResult | None:
    """Run ``proc``: for each step the operator makes it true (a person follows the prompt, a
    scripted operator performs the bench actions), the sampler measures, the point is captured
    (``on_point(point, k, n_steps)``). Returns the fit (None for ``zero``). DA at 0 V after."""
    points: list[Point] = []
    steps = proc.steps(ctx)
    try:
        for k, step in enumerate(steps):
            sampler.set_da((0.0, 0.0))
            value = operator.prepare(step, sampler, index=k)
            try:
                m = sampler.measure(step)
            except WatchdogTrippedError as exc:
                if step.drive is None:
                    raise
                # a driven contact cut short by the watchdog is lost, not the whole procedure
                p = Point(step, 0.0, 0.0, 0.0, (("contact_lost", 1.0), ("watchdog", 1.0)))
                points.append(p)
                operator.notify(f"{proc.signal}: contact {k} lost: {exc}")
                continue
            known = step.reference if value is None else float(value)
            p = proc.point(step, m, ctx, known)
            points.append(p)
            if on_point is not None and step.record:
                on_point(p, k, len(steps))
    finally:
        sampler.set_da((0.0, 0.0))
    if isinstance(proc, ZeroProcedure):
        return None
    return proc.fit(points, ctx)


@dataclass
class CalibrationReport:
    """All results of a calibration session in order, and the context they leave behind."""

    results: list[SignalResult]
    ctx: Context
    zero: Measurement | None = None

    @property
    def ok(self) -> bool:
        return bool(self.results) and all(r.ok for r in self.results)

    @property
    def failures(self) -> list[str]:
        return [reason for r in self.results for reason in r.verdict.reasons]

    def result(self, signal: str) -> SignalResult:
        for r in self.results:
            if r.signal == signal:
                return r
        raise KeyError(signal)


def calibrate(
    procedures: Sequence[Procedure],
    sampler: Sampler,
    operator: Any,
    ctx: Context | None = None,
    on_result: Callable[[SignalResult], None] | None = None,
    on_point: Callable[[Point, int, int], None] | None = None,
) -> CalibrationReport:
    """Run every procedure in order; each accepted result updates ``ctx`` for the ones after.

    The operator reviews each result (``review`` returns ``"accept"``, ``"redo"`` or ``"abort"``).
    A result that fails its tolerance is kept in the report (and nothing is written); the
    procedures after it use the previous scaling of that signal.
    """
    ctx = ctx if ctx is not None else Context()
    results: list[SignalResult] = []
    for proc in procedures:
        missing = [s for s in proc.needs if s not in ctx.calibrated and s not in ctx.base]
        if missing:
            operator.notify(
                f"{proc.signal} uses {', '.join(missing)} at the nominal scaling (not calibrated)"
            )
        while True:
            operator.notify(f"--- {proc.title} ---")
            res = run_procedure(proc, sampler, operator, ctx, on_point)
            if res is None:
                break
            decision = operator.review(res)
            if decision == "redo":
                continue
            if decision == "abort":
                raise CalibrationAbortedError(f"operator aborted at {proc.signal}")
            results.append(res)
            if res.ok:
                ctx.accept(res)
            if on_result is not None:
                on_result(res)
            break
    return CalibrationReport(results, ctx, ctx.zero)
