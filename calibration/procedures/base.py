"""The procedure base class, the scaling context procedures share, and their result.

A procedure calibrates one signal: :meth:`Procedure.steps` lists its operator steps,
:meth:`Procedure.point` turns each step's averaged reading into a calibration point, and
:meth:`Procedure.fit` fits the points by least squares (:mod:`calibration.fitting`) and checks
the fit against the procedure's :class:`~calibration.fitting.Tolerance`. A :class:`Context`
carries the current scaling of every signal from one procedure to the next (each may use the
ones calibrated before it).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from calibration.fitting import LinearFit, Repeatability, Tolerance, Verdict, check, fit_linear
from calibration.procedures.constants import AD_CHANNELS, GAIN_UNIT, NOMINAL, OFFSET_UNIT, PHYS_UNIT
from calibration.procedures.steps import AveragedReading, Point, Step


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


@dataclass
class Context:
    """Current scaling of every signal, updated as results are accepted, and the arm model.

    ``gains``/``offsets`` start at :data:`NOMINAL` (or a base calibration) and are replaced by
    each accepted result; ``zero`` is the ``zero`` procedure's reading once it ran;
    ``calibrated`` the signals calibrated in this session, ``base`` those taken from a file.
    """

    gains: dict[str, float] = field(default_factory=lambda: {k: v[0] for k, v in NOMINAL.items()})
    offsets: dict[str, float] = field(default_factory=lambda: {k: v[1] for k, v in NOMINAL.items()})
    zero: AveragedReading | None = None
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


class Procedure:
    """Base class: a signal, its steps, and how captured points become a fit."""

    signal: str = ""
    title: str = ""
    #: signals whose calibration this procedure uses (else their nominal or base scaling)
    needs: tuple[str, ...] = ()
    tolerance: Tolerance = Tolerance()

    def steps(self, ctx: Context) -> list[Step]:
        raise NotImplementedError

    def point(self, step: Step, m: AveragedReading, ctx: Context, value: float) -> Point:
        """One averaged reading -> a point; ``value`` is the known physical value (the step's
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


def spread(lo: float, hi: float, n: int) -> tuple[float, ...]:
    """``n`` evenly spaced values from ``lo`` to ``hi`` (inclusive)."""
    return tuple(float(v) for v in np.linspace(lo, hi, n))
