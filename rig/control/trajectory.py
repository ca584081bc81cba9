"""Reference trajectories x_r(t) with their first and second derivatives (Lanzon 1997).

Every trajectory is a callable ``traj(t)`` returning ``np.array([x_r, x_r_dot, x_r_ddot])`` in
[m], [m/s], [m/s^2] for a scalar time t [s]; given an array of times it returns shape
``(3, *t.shape)``. The controller of Chapter 3/4 needs x_r twice differentiable (Section 3.1.2),
so every trajectory here is at least C^2 where the thesis allows it.

- :func:`circle_axis1`, :func:`circle_axis2`: Appendix D's ``ref_sig1`` / ``ref_sig2`` (a circle
  of radius ``amp`` centred at (0, -3 amp) in the compliance frame; half of it inside the wall).
- :func:`chapter3_test_reference`: the test reference of Section 3.1.2 / Fig. 3.11 (used again in
  Sections 3.2, 3.3 and, for axis 1, in Section 4.3); :func:`chapter4_axis2_reference` is the
  axis-2 reference of Section 4.3 (the same signal a quarter period later).
- :func:`tabulated`: a cubic spline through user samples; :func:`expression`: an expression in t.
"""

from __future__ import annotations

import ast
import math
from collections.abc import Callable
from typing import Protocol, runtime_checkable

import numpy as np

__all__ = [
    "APPENDIX_B_SPLINE",
    "Chapter3Reference",
    "ExpressionTrajectory",
    "TabulatedTrajectory",
    "Trajectory",
    "chapter3_test_reference",
    "chapter4_axis2_reference",
    "circle_axis1",
    "circle_axis2",
    "expression",
    "tabulated",
]


@runtime_checkable
class Trajectory(Protocol):
    """x_r(t): returns (position [m], velocity [m/s], acceleration [m/s^2]), shape (3,)."""

    def __call__(self, t: float) -> np.ndarray: ...


# --------------------------------------------------------------------------------------------
# Appendix D circle
# --------------------------------------------------------------------------------------------
class _Circle:
    """Appendix D ``ref_sig1`` (axis 1) / ``ref_sig2`` (axis 2)."""

    def __init__(self, axis: int, amp: float, period: float) -> None:
        if not (math.isfinite(amp) and amp > 0):
            raise ValueError(f"amp = {amp!r} must be > 0 m (Appendix D ref_sig)")
        if not (math.isfinite(period) and period > 0):
            raise ValueError(f"period = {period!r} must be > 0 s (Appendix D ref_sig)")
        self.axis = axis
        self.amp = float(amp)
        self.period = float(period)
        self._w = 2 * math.pi / self.period

    def __repr__(self) -> str:
        return f"circle_axis{self.axis}(amp={self.amp}, period={self.period})"

    def __call__(self, t):
        w, a = self._w, self.amp
        if type(t) is float or np.ndim(t) == 0:
            c, s = math.cos(w * t), math.sin(w * t)
        else:
            t = np.asarray(t, dtype=float)
            c, s = np.cos(w * t), np.sin(w * t)
        if self.axis == 1:
            # X_r[0] := -amp cos(2 pi t/T); X_r[1] := amp (2 pi/T) sin; X_r[2] := amp (2 pi/T)^2 cos
            return np.array([-a * c, a * w * s, a * w * w * c])
        # X_r[0] := -3 amp + amp sin; X_r[1] := amp (2 pi/T) cos; X_r[2] := -amp (2 pi/T)^2 sin
        return np.array([-3 * a + a * s, a * w * c, -a * w * w * s])


def circle_axis1(amp: float = 0.07, period: float = 4.0) -> Trajectory:
    """Appendix D ``ref_sig1``: x_r1 = -amp cos(2 pi t / period) [m]; amp [m], period [s]."""
    return _Circle(1, amp, period)


def circle_axis2(amp: float = 0.07, period: float = 4.0) -> Trajectory:
    """Appendix D ``ref_sig2``: x_r2 = -3 amp + amp sin(2 pi t / period); amp [m], period [s]."""
    return _Circle(2, amp, period)


# --------------------------------------------------------------------------------------------
# Chapter 3/4 test reference
# --------------------------------------------------------------------------------------------
APPENDIX_B_SPLINE = (1.0, -1.1510, 0.5633)
"""(c1, c3, c5) of Appendix B's quintic x_r = c1 s + c3 s^3 + c5 s^5, s = t - 0.1012."""

APPENDIX_B_SPLINE_OFFSET = 0.1012
"""[s] Appendix B's t = 0 is the spline's s = -0.1012 (x_r = -0.1000 m, x_r_dot = 0.9649 m/s)."""


def _spline_half_width(c1: float, c3: float, c5: float) -> float:
    """Smallest s > 0 where the odd quintic's velocity c1 + 3 c3 s^2 + 5 c5 s^4 vanishes."""
    roots = np.roots([5 * c5, 3 * c3, c1])  # in s^2
    cand = sorted(r.real for r in roots if abs(r.imag) < 1e-12 and r.real > 0)
    if not cand:
        raise ValueError("the quintic spline's velocity never vanishes: no rest point to join")
    return math.sqrt(cand[0])


class Chapter3Reference:
    """The Section 3.1.2 test reference: sine outside the wall, quintic spline, sine inside.

    Section 3.1.2 says what the reference is made of (a sine varying outside the environment, a
    spline crossing x_r = 0 at exactly 1 m/s, a sine varying inside the environment), Appendix B
    gives the spline, and Appendix C (Fig. C.3, "Repeating Sequence" feeding two integrators)
    shows it was a periodic signal. The timing and amplitudes are not printed anywhere; this is
    our reconstruction from the figures:

    - The quintic s(σ) = σ - 1.1510 σ^3 + 0.5633 σ^5 is odd and comes to rest (s' = 0) at
      σ = ±T, T = 0.68489 s, where s = ±0.400002 m and s'' = ∓1.11046 m/s^2. So the spline runs
      from -0.4 m to +0.4 m (the range of Figs. 3.11(a) and 3.12(b), x_d down to -0.4 m), and a
      sine joined at its extremum there is C^2 iff its amplitude A and angular frequency ω satisfy
      A ω^2 = |s''(T)| = 1.11046 m/s^2 (1.11033 = 0.1125 π^2 to the spline's 4 printed digits).
      We use A = |s''(T)| / ω^2 and the spline's own end value s(T) as the sine's extremum, so
      position, velocity and acceleration are exactly continuous; the jerk jumps at the joins
      (the thesis's quintic allows no better).
    - Cycle, starting in the middle of the outer segment: outer sine (duration T_o), spline up
      (2T), inner sine (T_o, the mirror image of the outer one), spline down (2T); period
      P = 2 T_o + 4T. The thesis's windows fix the crossings: impact at ~2.7 s (Figs. 3.11(e),
      4.1(e): 2.6-2.95 s, switch at x_r = -0.1 m ~0.1 s earlier), leaving at ~8.05 s (Fig. 3.11(f):
      7.9-8.25 s), free motion tracked over 9-12.5 s (Fig. 3.11(c)), impacts again at ~34.9 s
      (Fig. 3.21(b), 34.6-35.8 s). With T_o = 4 s: crossing in at T_o/2 + T = 2.685 s, out
      at 3T_o/2 + 3T = 8.055 s, P = 10.74 s, impacts at 2.685 + n P (34.90 s for n = 3).
    - Fig. 4.5(b) puts the initial condition of axis 1 at x_1 ≈ -0.4 m (at rest), so the middle of
      the outer segment is a trough: T_o must be an even number of sine periods. We take 2 periods
      of 2 s (ω = π rad/s, A = 0.1125 m: outer sine between -0.4 and -0.175 m, inner between 0.175
      and 0.4 m, peak speed 0.35 m/s; the gate test x_r_dot + mu x_r stays < 0 outside). The sine
      period is the one free choice the figures leave (1 s, A = 0.028 m, would fit them as well);
      it is a parameter.

    ``delay`` [s] shifts the whole signal: x_r(t) = canonical(t - delay). ``_eval(t)`` is the
    scalar fast path (a float tuple, a few microseconds) that the simulations call directly.
    """

    def __init__(
        self,
        sine_period: float = 2.0,
        sine_cycles: int = 2,
        delay: float = 0.0,
        coefficients: tuple[float, float, float] = APPENDIX_B_SPLINE,
    ) -> None:
        if not (math.isfinite(sine_period) and sine_period > 0):
            raise ValueError(f"sine_period = {sine_period!r} must be > 0 s")
        if int(sine_cycles) != sine_cycles or sine_cycles < 2 or sine_cycles % 2:
            raise ValueError(
                f"sine_cycles = {sine_cycles!r} must be an even integer >= 2 (the segment's "
                "middle and both ends must be extrema for the C^2 joins)"
            )
        if not math.isfinite(delay):
            raise ValueError(f"delay = {delay!r} must be finite")
        self.c1, self.c3, self.c5 = (float(c) for c in coefficients)
        self.T = _spline_half_width(self.c1, self.c3, self.c5)
        T = self.T
        self.peak = self.c1 * T + self.c3 * T**3 + self.c5 * T**5  # s(T) [m]
        peak_acc = 6 * self.c3 * T + 20 * self.c5 * T**3  # s''(T) [m/s^2] (< 0)
        self.sine_period = float(sine_period)
        self.sine_cycles = int(sine_cycles)
        self.omega = 2 * math.pi / self.sine_period
        self.amplitude = abs(peak_acc) / self.omega**2
        self.segment = self.sine_cycles * self.sine_period  # T_o [s]
        self.period = 2 * self.segment + 4 * T  # P [s]
        self.delay = float(delay)
        To = self.segment
        # Segment boundaries in the cycle phase tau in [-To/2, P - To/2).
        self._b1 = To / 2  # outer -> spline up
        self._b2 = To / 2 + 2 * T  # spline up -> inner
        self._b3 = 3 * To / 2 + 2 * T  # inner -> spline down
        self.crossing_in = To / 2 + T + self.delay  # first x_r = 0 upward after delay [s]
        self.crossing_out = 3 * To / 2 + 3 * T + self.delay  # first x_r = 0 downward [s]

    def __repr__(self) -> str:
        return (
            f"chapter3_test_reference(sine_period={self.sine_period}, "
            f"sine_cycles={self.sine_cycles}, delay={self.delay})"
        )

    def spline(self, s):
        """Appendix B quintic and its derivatives at local time s [s] (s = 0 at x_r = 0)."""
        c1, c3, c5 = self.c1, self.c3, self.c5
        s2 = s * s
        return (
            s * (c1 + s2 * (c3 + s2 * c5)),
            c1 + s2 * (3 * c3 + 5 * c5 * s2),
            s * (6 * c3 + 20 * c5 * s2),
        )

    def _eval(self, t: float) -> tuple[float, float, float]:
        To, P, T = self.segment, self.period, self.T
        tau = (t - self.delay + To / 2) % P - To / 2
        A, w, X = self.amplitude, self.omega, self.peak
        if tau < self._b1:  # outer sine, trough -X at tau = 0 and at both ends
            c, s = math.cos(w * tau), math.sin(w * tau)
            return (-X + A * (1 - c), A * w * s, A * w * w * c)
        if tau < self._b2:  # spline up, crossing x_r = 0 at +1 m/s
            return self.spline(tau - self._b1 - T)
        if tau < self._b3:  # inner sine, crest +X at both ends
            u = tau - self._b2
            c, s = math.cos(w * u), math.sin(w * u)
            return (X - A * (1 - c), -A * w * s, -A * w * w * c)
        x, v, a = self.spline(tau - self._b3 - T)  # spline down (mirror image)
        return (-x, -v, -a)

    def __call__(self, t):
        if np.ndim(t) == 0:
            return np.array(self._eval(float(t)))
        t = np.asarray(t, dtype=float)
        out = np.array([self._eval(float(ti)) for ti in t.ravel()]).T
        return out.reshape((3, *t.shape))


def chapter3_test_reference(
    sine_period: float = 2.0, sine_cycles: int = 2, delay: float = 0.0
) -> Trajectory:
    """Section 3.1.2 test reference (Fig. 3.11); :class:`Chapter3Reference` explains the choices.

    sine_period [s] of the outer/inner sines (amplitude follows from C^2 joins), sine_cycles
    (even) per sine segment, delay [s] shift. Defaults: period 10.74 s, x_r(0) = -0.4 m at rest,
    x_r crosses 0 upward at 1 m/s at t = 2.685 s and downward at t = 8.055 s.
    """
    return Chapter3Reference(sine_period=sine_period, sine_cycles=sine_cycles, delay=delay)


def chapter4_axis2_reference(
    sine_period: float = 2.0, sine_cycles: int = 2, delay: float | None = None
) -> Trajectory:
    """Section 4.3 axis-2 reference: the test reference a quarter period (2.685 s) later.

    Fig. 4.1 shows axis 2 doing what axis 1 does about 2.7-3 s later (impact windows 2.6-2.95 s vs
    5.35-5.7 s, leaving 8-8.5 s vs 10.8-11.2 s, tracking 9-12.5 s vs 12-15.5 s, force-control
    magnifications 25.5-30 s vs 28.5-33 s), and Fig. 4.5(b) draws the initial condition where axis
    2 is "just after leaving the environment" (x_2 between 0 and -0.15 m) while axis 1 is at its
    trough (-0.4 m). A quarter-period delay (as ref_sig2 is to ref_sig1 in Appendix D) gives both:
    x_r2(0) = 0 m moving out at -1 m/s, impact at 5.37 s, leaving at 10.74 s. ``delay`` [s]
    defaults to P/4.
    """
    base = Chapter3Reference(sine_period=sine_period, sine_cycles=sine_cycles)
    d = base.period / 4 if delay is None else delay
    return Chapter3Reference(sine_period=sine_period, sine_cycles=sine_cycles, delay=d)


# --------------------------------------------------------------------------------------------
# User trajectories
# --------------------------------------------------------------------------------------------
class TabulatedTrajectory:
    """Cubic spline through samples (t_i, x_i) (scipy ``CubicSpline``), with its derivatives.

    ``bc_type`` is scipy's ("not-a-knot" default, "clamped" for zero end velocities, "natural",
    "periodic"). Outside [t_0, t_N]: ``outside="hold"`` holds the end position with zero velocity
    and acceleration; ``"periodic"`` repeats the table with period t_N - t_0 (then use
    ``bc_type="periodic"`` and x_N = x_0 so the repeat is smooth); ``"extrapolate"`` continues
    the end polynomials.
    """

    def __init__(self, t, x, bc_type="not-a-knot", outside: str = "hold") -> None:
        from scipy.interpolate import CubicSpline

        t = np.asarray(t, dtype=float).ravel()
        x = np.asarray(x, dtype=float).ravel()
        if t.shape != x.shape or t.size < 2:
            raise ValueError(f"t and x must be 1-D of equal length >= 2, got {t.shape}, {x.shape}")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(x))):
            raise ValueError("t and x must be finite")
        if np.any(np.diff(t) <= 0):
            raise ValueError("sample times t must be strictly increasing")
        if outside not in ("hold", "periodic", "extrapolate"):
            raise ValueError(f"outside = {outside!r} must be 'hold', 'periodic' or 'extrapolate'")
        self.t0, self.t1 = float(t[0]), float(t[-1])
        self.outside = outside
        self._spl = CubicSpline(t, x, bc_type=bc_type, extrapolate=True)
        self._d1 = self._spl.derivative(1)
        self._d2 = self._spl.derivative(2)

    def __call__(self, t):
        scalar = np.ndim(t) == 0
        tt = np.atleast_1d(np.asarray(t, dtype=float))
        if self.outside == "periodic":
            tt = self.t0 + np.mod(tt - self.t0, self.t1 - self.t0)
        out = np.array([self._spl(tt), self._d1(tt), self._d2(tt)])
        if self.outside == "hold":
            below, above = tt < self.t0, tt > self.t1
            out[0, below] = self._spl(self.t0)
            out[0, above] = self._spl(self.t1)
            out[1:, below | above] = 0.0
        return out[:, 0] if scalar else out.reshape((3, *np.shape(t)))


def tabulated(t, x, bc_type="not-a-knot", outside: str = "hold") -> Trajectory:
    """A trajectory through samples x [m] at times t [s]; see :class:`TabulatedTrajectory`."""
    return TabulatedTrajectory(t, x, bc_type=bc_type, outside=outside)


_ALLOWED_FUNCTIONS: dict[str, Callable] = {
    name: getattr(np, name)
    for name in [
        "sin",
        "cos",
        "tan",
        "arcsin",
        "arccos",
        "arctan",
        "arctan2",
        "sinh",
        "cosh",
        "tanh",
        "exp",
        "expm1",
        "log",
        "log1p",
        "log10",
        "sqrt",
        "cbrt",
        "abs",
        "sign",
        "minimum",
        "maximum",
        "clip",
        "where",
        "heaviside",
        "floor",
        "ceil",
        "mod",
        "hypot",
    ]
}
_ALLOWED_FUNCTIONS.update({"asin": np.arcsin, "acos": np.arccos, "atan": np.arctan})
_ALLOWED_CONSTANTS = {"pi": math.pi, "e": math.e}
_ALLOWED_NODES = (
    ast.Expression,
    ast.BinOp,
    ast.UnaryOp,
    ast.Call,
    ast.Name,
    ast.Load,
    ast.Constant,
    ast.Compare,
    ast.IfExp,
    ast.Add,
    ast.Sub,
    ast.Mult,
    ast.Div,
    ast.Pow,
    ast.Mod,
    ast.FloorDiv,
    ast.USub,
    ast.UAdd,
    ast.Lt,
    ast.LtE,
    ast.Gt,
    ast.GtE,
)


def _compile_expression(expr: str, what: str = "expression"):
    """Parse ``expr`` (a function of t) and refuse anything but arithmetic on allowed names."""
    if not isinstance(expr, str) or not expr.strip():
        raise ValueError(f"{what} must be a non-empty string in t")
    try:
        tree = ast.parse(expr.strip(), mode="eval")
    except SyntaxError as err:
        raise ValueError(f"{what} {expr!r} is not a valid expression: {err.msg}") from None
    allowed_names = {"t", *_ALLOWED_FUNCTIONS, *_ALLOWED_CONSTANTS}
    for node in ast.walk(tree):
        if not isinstance(node, _ALLOWED_NODES):
            raise ValueError(f"{what} {expr!r}: {type(node).__name__} is not allowed")
        if isinstance(node, ast.Name) and node.id not in allowed_names:
            raise ValueError(
                f"{what} {expr!r}: unknown name '{node.id}' (allowed: t, "
                f"{', '.join(sorted(_ALLOWED_CONSTANTS))}, {', '.join(sorted(_ALLOWED_FUNCTIONS))})"
            )
        if isinstance(node, ast.Call) and not (
            isinstance(node.func, ast.Name) and node.func.id in _ALLOWED_FUNCTIONS
        ):
            raise ValueError(f"{what} {expr!r}: only calls of allowed numpy functions")
        if isinstance(node, ast.Call) and node.keywords:
            raise ValueError(f"{what} {expr!r}: keyword arguments are not allowed")
        if isinstance(node, ast.Constant) and not isinstance(node.value, int | float):
            raise ValueError(f"{what} {expr!r}: only numeric constants are allowed")
    code = compile(tree, f"<{what}>", "eval")
    namespace = {"__builtins__": {}, **_ALLOWED_FUNCTIONS, **_ALLOWED_CONSTANTS}

    def f(t):
        with np.errstate(all="ignore"):
            return eval(code, namespace, {"t": t})  # safe: AST checked above

    return f


class ExpressionTrajectory:
    """x_r(t) from an expression string in t [s] giving metres, e.g. ``"-0.07*cos(2*pi*t/4)"``.

    The expression may use t, pi, e, + - * / ** %, comparisons, ``a if c else b`` and a fixed set
    of numpy functions (sin, cos, exp, sqrt, tanh, where, minimum, ...); nothing else is evaluated
    (checked on the syntax tree, no builtins). Derivatives: give ``velocity`` and
    ``acceleration`` expressions for exact values; otherwise they are computed by fourth-order
    central differences, x' = (-x(t+2h) + 8x(t+h) - 8x(t-h) + x(t-2h)) / (12h) with
    h = 1e-3 ``time_scale`` and x'' = (-x(t+2h) + 16x(t+h) - 30x(t) + 16x(t-h) - x(t-2h)) / (12h^2)
    with h = 5e-3 ``time_scale`` (steps near the optimum for double precision: relative errors
    of order 1e-11 and 1e-9 for a signal whose time scale is ``time_scale`` seconds). Set
    ``time_scale`` to the shortest time scale of a fast signal; a non-smooth expression gives
    the derivative of its smoothed version near a kink.
    """

    def __init__(
        self,
        expr: str,
        velocity: str | None = None,
        acceleration: str | None = None,
        time_scale: float = 1.0,
    ) -> None:
        if not (math.isfinite(time_scale) and time_scale > 0):
            raise ValueError(f"time_scale = {time_scale!r} must be > 0 s")
        self.expr = expr
        self._x = _compile_expression(expr)
        self._v = _compile_expression(velocity, "velocity") if velocity is not None else None
        self._a = (
            _compile_expression(acceleration, "acceleration") if acceleration is not None else None
        )
        self._h1 = 1e-3 * time_scale
        self._h2 = 5e-3 * time_scale
        probe = np.asarray(self._x(np.float64(0.0)), dtype=float)
        if probe.shape != ():
            raise ValueError(f"expression {expr!r} must give a scalar for a scalar t")

    def __repr__(self) -> str:
        return f"expression({self.expr!r})"

    def _f(self, f, t):
        return np.broadcast_to(np.asarray(f(t), dtype=float), np.shape(t)).astype(float)

    def __call__(self, t):
        t = np.asarray(t, dtype=float)
        x = self._f(self._x, t)
        if self._v is not None:
            v = self._f(self._v, t)
        else:
            h = self._h1
            v = (
                -self._f(self._x, t + 2 * h)
                + 8 * self._f(self._x, t + h)
                - 8 * self._f(self._x, t - h)
                + self._f(self._x, t - 2 * h)
            ) / (12 * h)
        if self._a is not None:
            a = self._f(self._a, t)
        else:
            h = self._h2
            a = (
                -self._f(self._x, t + 2 * h)
                + 16 * self._f(self._x, t + h)
                - 30 * x
                + 16 * self._f(self._x, t - h)
                - self._f(self._x, t - 2 * h)
            ) / (12 * h * h)
        return np.array([x, v, a])


def expression(
    expr: str,
    velocity: str | None = None,
    acceleration: str | None = None,
    time_scale: float = 1.0,
) -> Trajectory:
    """A trajectory from an expression in t; see :class:`ExpressionTrajectory`."""
    return ExpressionTrajectory(expr, velocity, acceleration, time_scale)
