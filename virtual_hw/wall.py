"""The environment: the perspex wall on x1 = 0 of the compliance frame, and the gauges behind it.

Compliance frame (Appendix D ``JointToTask``): with ``xo`` the tool point in the base frame O,

    x = CO + R(beta) xo,     R(beta) = [[cos beta, -sin beta], [sin beta, cos beta]],

beta = -pi/2 ("from C to O anticlockwise"), CO = (-0.532, -0.210) m ("from C to O wrt C"). So
x1 = -0.532 + xo2 and x2 = -0.210 - xo1: the wall is the line xo2 = 0.532 m of the base frame, and
the reference circle of Figure 5.7 (centre x = (0, -0.21) m, radius 0.07 m) has the wall on its
diameter. x1 > 0 is inside the wall.

Contact (unilateral, Kelvin-Voigt): while x1 > 0 the wall pushes the tool back with

    F1 = min(0, -k x1 - d x1_dot),   F2 = 0   (no wall friction: Appendix D "F2 := 0"),

in the compliance frame, so F1 is negative when the arm pushes on the wall: F_d = -3 N in
Appendix D is a push of 3 N, and at the default k = 1e3 N/m that is 3 mm of penetration (0.3 mm
at the 1e4 N/m of ``rig_stiff_wall.toml``). The
wall never pulls (F1 <= 0 always, also while the tool leaves at speed). The plant integrates the
contact semi-implicitly (:meth:`virtual_hw.plant.ArmPlant.step`), so stiff walls (1e8 N/m) stay
stable at the 10 kHz step.

Strain gauges (Section 5.3): the gauges are mounted *behind* the perspex, so they "only detect a
force change after the environment has moved", and the wall "swings slightly after the manipulator
loses contact". Model: the plate is a mass-spring-damper driven by the contact force, and the gauge
reads the force in its mount, i.e. F1 through a second-order low-pass of unit DC gain,

    y'' + 2 zeta_p w_p y' + w_p^2 y = w_p^2 F1,    w_p = 2 pi f_p,

default f_p = 20 Hz, zeta_p = 0.38 (it swings past zero for ~0.1 s after release), discretised
exactly (zero-order hold, the matrix exponential in closed form: :func:`plate_zoh`) at the
plant step. The default k, d, f_p and zeta_p are identified from the thesis's Figs. 5.5/5.6
(``rig.studies.identify`` against ``rig/thesis/features.toml``); ``rig_stiff_wall.toml`` keeps
the former 1e4 N/m,
10 N s/m, 100 Hz, 0.1. The plate's
motion is not fed back to the arm: the compound contact stiffness k already contains the mount.
Unrepeatability (footnote 2, p. 69: a constant -3 N applied 20 times read within +-10 %): the gauge
output is ``factor * y`` with a factor drawn uniformly in ``1 +- unrepeatability`` (seeded) at the
start of every new contact, a contact being new once the force has been zero for ``recontact_s``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from virtual_hw import kernel as _k

__all__ = ["ComplianceFrame", "GaugePlate", "WallContact", "plate_zoh"]


@dataclass(frozen=True)
class ComplianceFrame:
    """x = CO + R(beta) xo (Appendix D ``JointToTask``); beta [rad], co [m]."""

    beta: float = -math.pi / 2
    co: tuple[float, float] = (-0.532, -0.210)

    @property
    def rotation(self) -> np.ndarray:
        """R(beta) = cRo, (2, 2)."""
        c, s = math.cos(self.beta), math.sin(self.beta)
        return np.array([[c, -s], [s, c]])

    def to_task(self, xo: np.ndarray) -> np.ndarray:
        """Base-frame point xo (2,) [m] -> compliance-frame x (2,) [m]."""
        return np.asarray(self.co) + self.rotation @ np.asarray(xo)[:2]

    def to_base(self, x: np.ndarray) -> np.ndarray:
        """Compliance-frame point x (2,) [m] -> base-frame point xo (2,) [m]."""
        return self.rotation.T @ (np.asarray(x) - np.asarray(self.co))


@dataclass(frozen=True)
class WallContact:
    """Unilateral Kelvin-Voigt wall on x1 = 0: stiffness k [N/m], damping d [N s/m]."""

    stiffness: float = 1e4
    damping: float = 10.0
    enabled: bool = True

    def force(self, x1: float, x1_dot: float) -> float:
        """Explicit contact law F1(x1, x1_dot) [N] (<= 0; 0 out of contact). The plant uses the
        semi-implicit form of the same law."""
        if not self.enabled or x1 <= 0.0:
            return 0.0
        return min(0.0, -self.stiffness * x1 - self.damping * x1_dot)


def plate_zoh(
    frequency_hz: float, damping_ratio: float, step_s: float
) -> tuple[float, float, float, float, float, float]:
    """Exact zero-order-hold discretisation of the plate, y'' + 2 zeta w y' + w^2 y = w^2 F1
    (w = 2 pi f [rad/s], state (y, y_dot), step h [s]): (Phi00, Phi01, Phi10, Phi11, Gamma0,
    Gamma1) with x[k+1] = Phi x[k] + Gamma F1[k].

    Phi = exp(A h) in closed form (Cayley-Hamilton for a 2x2 matrix M = A h of trace 2a and
    determinant (w h)^2: exp(M) = e^a [c I + (sinh r / r)(M - a I)], r^2 = a^2 - (w h)^2, c =
    cosh r; cos and sin for r^2 < 0, the limits at r = 0), and Gamma = A^-1 (Phi - I) B with
    Phi11 - 1 formed from expm1 and half-angle terms, so that a small w h loses no digits to
    cancellation. Equal to scipy.linalg.expm of the augmented [[A h, B h], [0, 0]] to ~1e-11
    relative over 1-1e4 Hz, zeta in (0, 2] and 1e-5-2e-4 s steps (tests/virtual_hw)."""
    w = 2.0 * math.pi * frequency_hz
    z = damping_ratio
    wh = w * step_s
    a = -z * wh  # half the trace of A h
    r2 = (z * z - 1.0) * wh * wh  # a^2 - det(A h)
    if r2 > 0.0:  # overdamped
        r = math.sqrt(r2)
        sinc = math.sinh(r) / r
        c_minus_1 = 2.0 * math.sinh(0.5 * r) ** 2
    elif r2 < 0.0:  # underdamped
        r = math.sqrt(-r2)
        sinc = math.sin(r) / r
        c_minus_1 = -2.0 * math.sin(0.5 * r) ** 2
    else:  # critically damped
        sinc, c_minus_1 = 1.0, 0.0
    e = math.exp(a)
    phi00 = e * (1.0 + c_minus_1 - a * sinc)
    phi01 = e * sinc * step_s
    phi10 = -e * sinc * w * wh
    phi11_minus_1 = math.expm1(a) + e * (c_minus_1 + a * sinc)
    gamma0 = -2.0 * z * w * phi01 - phi11_minus_1
    gamma1 = w * w * phi01
    return phi00, phi01, phi10, 1.0 + phi11_minus_1, gamma0, gamma1


class GaugePlate:
    """Second-order wall-plate dynamics between the contact force and the gauge (unit DC gain).

    State (y [N], y_dot [N/s]); :meth:`step` advances one plant step with the input held (ZOH).
    Each new contact draws a gain factor in 1 +- ``unrepeatability`` from ``rng``;
    :meth:`new_contact` forces a fresh draw (a bench press is a new contact).

    The state and the discretised matrices live in one float64 array (layout
    ``virtual_hw.kernel.G_*``) that :meth:`step` and the compiled rig kernel both advance; the
    kernel stops after a step that starts a new contact so that :meth:`new_contact` draws the
    factor here, from ``rng``, in the same order as :meth:`step` would.
    """

    def __init__(
        self,
        frequency_hz: float,
        damping_ratio: float,
        step_s: float,
        unrepeatability: float,
        recontact_s: float,
        rng: np.random.Generator,
    ) -> None:
        g = np.zeros(_k.N_G)
        (
            g[_k.G_P00],
            g[_k.G_P01],
            g[_k.G_P10],
            g[_k.G_P11],
            g[_k.G_G0],
            g[_k.G_G1],
        ) = plate_zoh(frequency_hz, damping_ratio, step_s)
        self._quiet_steps_needed = max(1, round(recontact_s / step_s))
        g[_k.G_NEED] = self._quiet_steps_needed
        g[_k.G_QUIET] = self._quiet_steps_needed  # start "long out of contact"
        #: state + matrices, shared with the kernel (``virtual_hw.kernel.G_*``)
        self._g = g
        self.unrepeatability = unrepeatability
        self._rng = rng
        self.factor = 1.0
        self.contacts = 0

    @property
    def y(self) -> float:
        """Force in the plate's mount [N] (before the unrepeatability factor)."""
        return float(self._g[_k.G_Y])

    @y.setter
    def y(self, value: float) -> None:
        self._g[_k.G_Y] = value

    @property
    def y_dot(self) -> float:
        """Its rate [N/s]."""
        return float(self._g[_k.G_YD])

    @y_dot.setter
    def y_dot(self, value: float) -> None:
        self._g[_k.G_YD] = value

    @property
    def _quiet_steps(self) -> int:
        """Steps since the input force was last non-zero."""
        return int(self._g[_k.G_QUIET])

    @_quiet_steps.setter
    def _quiet_steps(self, value: int) -> None:
        self._g[_k.G_QUIET] = value

    def new_contact(self) -> None:
        """Draw a new unrepeatability factor (start of a contact)."""
        u = self.unrepeatability
        self.factor = 1.0 + (float(self._rng.uniform(-u, u)) if u > 0 else 0.0)
        self.contacts += 1

    def step(self, force: float) -> None:
        """Advance one step with input force [N] held (the reference of the kernel's step)."""
        g = self._g
        if force != 0.0:
            if g[_k.G_QUIET] >= self._quiet_steps_needed:
                self.new_contact()
            g[_k.G_QUIET] = 0.0
        else:
            g[_k.G_QUIET] += 1.0
        y, yd, _, _, p00, p01, p10, p11, g0, g1 = g[: _k.G_G1 + 1].tolist()
        g[_k.G_Y] = p00 * y + p01 * yd + g0 * force
        g[_k.G_YD] = p10 * y + p11 * yd + g1 * force

    @property
    def reading(self) -> float:
        """The force the gauges report [N] (before the amplifier's gain/offset): factor * y."""
        return self.factor * float(self._g[_k.G_Y])

    def reset(self) -> None:
        self._g[_k.G_Y] = 0.0
        self._g[_k.G_YD] = 0.0
