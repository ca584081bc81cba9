"""Least-squares fits, residuals, repeatability and acceptance tolerances for calibration.

Every sensor of the rig is linear in the thesis's model (Appendix D.1 ``AD_convert``:
``physical = ratio * volts + offset``), and so is every motor channel (``DA_convert``:
``volts = -ratio * tau`` inside the +-9.99 V clamp). A calibration point is therefore a pair
(``x``, ``y``) - the averaged reading and the known physical value - and a calibration is a
straight-line fit through the points. This module does the arithmetic only: no backend, no
operator, no file. SI units throughout (the caller says which: rad, rad/s, N, N m, V).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Average:
    """Mean of many samples of one reading (noise averaging), with its spread.

    ``std`` is the sample standard deviation of the individual samples and ``sem`` the
    standard error of the mean (``std / sqrt(n)``), both in the unit of the samples.
    """

    mean: float
    std: float
    n: int

    @property
    def sem(self) -> float:
        return self.std / math.sqrt(self.n) if self.n > 0 else math.inf


def average(samples: Sequence[float] | np.ndarray) -> Average:
    """Average of ``samples`` (at least one, all finite)."""
    a = np.asarray(samples, dtype=float).ravel()
    if a.size == 0:
        raise ValueError("cannot average zero samples")
    if not np.all(np.isfinite(a)):
        raise ValueError("samples contain NaN or inf")
    std = float(a.std(ddof=1)) if a.size > 1 else 0.0
    return Average(mean=float(a.mean()), std=std, n=int(a.size))


@dataclass(frozen=True)
class LinearFit:
    """Least-squares straight line ``y = gain * x + offset`` through calibration points.

    ``residuals`` are ``y - (gain x + offset)`` per point, in the unit of ``y``.
    ``gain_stderr`` and ``offset_stderr`` are 1-sigma standard errors from the scatter of the
    residuals (ordinary least squares; zero when the line passes through every point).
    ``nonlinearity`` is ``max |residual| / span(y)``: the deviation from a straight line as a
    fraction of the calibrated range (the usual full-scale linearity figure of a potentiometer).
    ``through_origin`` says the offset was held at zero (proportional fit).
    """

    gain: float
    offset: float
    x: tuple[float, ...]
    y: tuple[float, ...]
    residuals: tuple[float, ...]
    gain_stderr: float
    offset_stderr: float
    through_origin: bool = False

    @property
    def n(self) -> int:
        return len(self.x)

    @property
    def rms_residual(self) -> float:
        r = np.asarray(self.residuals)
        return float(np.sqrt(np.mean(r**2))) if r.size else 0.0

    @property
    def max_residual(self) -> float:
        return float(np.max(np.abs(self.residuals))) if self.residuals else 0.0

    @property
    def span(self) -> float:
        return float(max(self.y) - min(self.y)) if self.y else 0.0

    @property
    def nonlinearity(self) -> float:
        span = self.span
        return self.max_residual / span if span > 0 else math.inf

    @property
    def gain_rel_stderr(self) -> float:
        return abs(self.gain_stderr / self.gain) if self.gain != 0 else math.inf

    def predict(self, x: float | np.ndarray) -> float | np.ndarray:
        return self.gain * np.asarray(x) + self.offset

    def inverse(self, y: float | np.ndarray) -> float | np.ndarray:
        """``x`` for a given ``y``: ``(y - offset) / gain``."""
        return (np.asarray(y) - self.offset) / self.gain


def _check_points(x: np.ndarray, y: np.ndarray, minimum: int) -> None:
    if x.shape != y.shape or x.ndim != 1:
        raise ValueError(f"x and y must be 1-D of equal length, got {x.shape} and {y.shape}")
    if x.size < minimum:
        raise ValueError(f"a fit needs at least {minimum} points, got {x.size}")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise ValueError("calibration points contain NaN or inf")


def fit_linear(x: Sequence[float] | np.ndarray, y: Sequence[float] | np.ndarray) -> LinearFit:
    """Ordinary least squares ``y = gain * x + offset`` (at least two points, distinct ``x``)."""
    xa = np.asarray(x, dtype=float).ravel()
    ya = np.asarray(y, dtype=float).ravel()
    _check_points(xa, ya, 2)
    if np.ptp(xa) == 0:
        raise ValueError("all calibration points have the same reading: gain is undetermined")
    A = np.column_stack([xa, np.ones_like(xa)])
    (gain, offset), *_ = np.linalg.lstsq(A, ya, rcond=None)
    res = ya - (gain * xa + offset)
    dof = xa.size - 2
    if dof > 0:
        s2 = float(res @ res) / dof
        cov = s2 * np.linalg.inv(A.T @ A)
        g_se, o_se = float(np.sqrt(cov[0, 0])), float(np.sqrt(cov[1, 1]))
    else:
        g_se = o_se = 0.0
    return LinearFit(
        gain=float(gain),
        offset=float(offset),
        x=tuple(map(float, xa)),
        y=tuple(map(float, ya)),
        residuals=tuple(map(float, res)),
        gain_stderr=g_se,
        offset_stderr=o_se,
    )


def fit_proportional(x: Sequence[float] | np.ndarray, y: Sequence[float] | np.ndarray) -> LinearFit:
    """Least squares through the origin, ``y = gain * x`` (at least one non-zero ``x``)."""
    xa = np.asarray(x, dtype=float).ravel()
    ya = np.asarray(y, dtype=float).ravel()
    _check_points(xa, ya, 1)
    sxx = float(xa @ xa)
    if sxx == 0:
        raise ValueError("all calibration readings are zero: gain is undetermined")
    gain = float(xa @ ya) / sxx
    res = ya - gain * xa
    dof = xa.size - 1
    g_se = math.sqrt(float(res @ res) / dof / sxx) if dof > 0 else 0.0
    return LinearFit(
        gain=gain,
        offset=0.0,
        x=tuple(map(float, xa)),
        y=tuple(map(float, ya)),
        residuals=tuple(map(float, res)),
        gain_stderr=g_se,
        offset_stderr=0.0,
        through_origin=True,
    )


@dataclass(frozen=True)
class Repeatability:
    """Spread of repeated measurements of one nominally identical quantity (Chapter 5.3, fn. 2:
    "A constant force of -3N was applied to the environment 20 times and the variation in force
    measurement was up to +-10%").

    ``max_dev_frac`` is ``max |v - mean| / |mean|`` and ``std_frac`` is ``std / |mean|``.
    """

    values: tuple[float, ...]
    mean: float
    std: float

    @property
    def n(self) -> int:
        return len(self.values)

    @property
    def max_dev_frac(self) -> float:
        if self.mean == 0:
            return math.inf
        return float(np.max(np.abs(np.asarray(self.values) - self.mean))) / abs(self.mean)

    @property
    def std_frac(self) -> float:
        return self.std / abs(self.mean) if self.mean != 0 else math.inf


def repeatability(values: Sequence[float] | np.ndarray) -> Repeatability:
    a = average(values)
    return Repeatability(values=tuple(map(float, np.ravel(values))), mean=a.mean, std=a.std)


@dataclass(frozen=True)
class Tolerance:
    """Acceptance limits of one signal's calibration; ``None`` disables a limit.

    - ``max_residual``: largest ``|residual|`` allowed, in the physical unit of the signal;
    - ``max_nonlinearity``: largest ``max|residual| / span`` allowed (fraction of the range);
    - ``max_gain_rel_stderr``: largest 1-sigma relative uncertainty of the fitted gain;
    - ``max_offset_stderr``: largest 1-sigma uncertainty of the fitted offset (physical unit);
    - ``max_repeatability``: largest ``max |v - mean| / |mean|`` of repeated points (fraction);
    - ``gain_range``: (lo, hi) factor band around the nominal gain a plausible sensor lies in
      (a gain outside is a wiring or setup fault, e.g. a reversed or unplugged channel);
    - ``min_points``: fewest calibration points accepted.
    """

    max_residual: float | None = None
    max_nonlinearity: float | None = None
    max_gain_rel_stderr: float | None = None
    max_offset_stderr: float | None = None
    max_repeatability: float | None = None
    gain_range: tuple[float, float] | None = (0.5, 2.0)
    min_points: int = 3


@dataclass
class Verdict:
    """The outcome of checking a fit against a :class:`Tolerance`: ``ok``, and why not."""

    reasons: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.reasons

    def fail(self, reason: str) -> None:
        self.reasons.append(reason)


def check(
    fit: LinearFit,
    tol: Tolerance,
    *,
    signal: str,
    unit: str,
    nominal_gain: float | None = None,
    repeat: Repeatability | None = None,
    hint: str = "more points or more samples per point",
) -> Verdict:
    """Check ``fit`` (and the repeated points ``repeat``) against ``tol``; reasons name the
    signal, the measured figure and the limit it broke."""
    v = Verdict()
    if fit.n < tol.min_points:
        v.fail(f"{signal}: {fit.n} calibration points, at least {tol.min_points} are needed")
    if not (math.isfinite(fit.gain) and math.isfinite(fit.offset)):
        v.fail(f"{signal}: fit is not finite (gain {fit.gain}, offset {fit.offset})")
        return v
    if fit.gain == 0:
        v.fail(f"{signal}: fitted gain is zero (the reading does not change with the input)")
    if nominal_gain is not None and tol.gain_range is not None and nominal_gain != 0:
        ratio = fit.gain / nominal_gain
        lo, hi = tol.gain_range
        if not lo <= ratio <= hi:
            v.fail(
                f"{signal}: gain {fit.gain:.6g} is {ratio:.3g} x nominal {nominal_gain:.6g}, "
                f"outside [{lo:g}, {hi:g}] x nominal (reversed, unplugged or mis-scaled channel?)"
            )
    if tol.max_residual is not None and fit.max_residual > tol.max_residual:
        v.fail(
            f"{signal}: largest residual {fit.max_residual:.4g} {unit} exceeds "
            f"{tol.max_residual:.4g} {unit}"
        )
    if (
        tol.max_nonlinearity is not None
        and fit.n > 2
        and not fit.through_origin
        and fit.nonlinearity > tol.max_nonlinearity
    ):
        v.fail(
            f"{signal}: non-linearity {100 * fit.nonlinearity:.3g} % of span exceeds "
            f"{100 * tol.max_nonlinearity:.3g} % (residuals bow away from a straight line)"
        )
    if tol.max_gain_rel_stderr is not None and fit.gain_rel_stderr > tol.max_gain_rel_stderr:
        v.fail(
            f"{signal}: gain uncertainty {100 * fit.gain_rel_stderr:.3g} % (1 sigma) exceeds "
            f"{100 * tol.max_gain_rel_stderr:.3g} % ({hint})"
        )
    if (
        tol.max_offset_stderr is not None
        and not fit.through_origin
        and fit.offset_stderr > tol.max_offset_stderr
    ):
        v.fail(
            f"{signal}: offset uncertainty {fit.offset_stderr:.3g} {unit} (1 sigma) exceeds "
            f"{tol.max_offset_stderr:.3g} {unit}"
        )
    if (
        repeat is not None
        and tol.max_repeatability is not None
        and repeat.max_dev_frac > tol.max_repeatability
    ):
        v.fail(
            f"{signal}: repeated points vary by up to {100 * repeat.max_dev_frac:.3g} %, "
            f"more than {100 * tol.max_repeatability:.3g} %"
        )
    return v
