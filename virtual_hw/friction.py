"""Joint friction of the true arm: viscous + Coulomb with stiction, Karnopp stick-slip model.

Thesis Section 5.3 blames the raggedness of Figure 5.6(f) on "stiction and lack of control action
between the sampling instances"; the virtual arm therefore has stiction.

Model, per joint i (torques in N m, velocities in rad/s):

* slipping (|q_dot_i| >= stick_velocity, or breaking away):
  tau_f,i = -c_i q_dot_i - Fc_i sgn(q_dot_i) (viscous c_i [N m s/rad] + Coulomb Fc_i);
* inside the Karnopp band |q_dot_i| < stick_velocity the joint is a *stick candidate*: the plant
  solves for the friction torque r_i that keeps q_ddot_i = 0 given everything else acting on the
  arm (motor torques, Coriolis terms, the wall, the other joint, which may itself be stuck or
  slipping: the joints are coupled through the inertia matrix). If |r_i| <= Fs_i (stiction) the
  joint sticks: q_dot_i is set to exactly 0 and stays there; otherwise it breaks away with
  tau_f,i = Fc_i sgn(r_i) (friction opposes the motion that starts, in the direction -sgn(r_i));
* a slipping joint whose velocity would change sign within one step because of friction is caught
  (zero-crossing detection) and treated as a stick candidate in that step, so the friction never
  overshoots and never chatters around zero, at any step size.

The velocity reset makes the stuck state exact (no creep) and the band only needs to be wider than
the velocity noise of the integrator, not than h * acceleration. The stick/slip solve for the
coupled two joints lives in the plant step (it needs the inertia matrix): the pure-Python
reference :meth:`virtual_hw.plant.ArmPlant._step` and its compiled twin in
:mod:`virtual_hw.kernel`; this module holds the parameters and the single-joint rules.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["KarnoppFriction"]


@dataclass(frozen=True)
class KarnoppFriction:
    """Friction parameters per joint: viscous [N m s/rad], Coulomb [N m], stiction [N m]
    (>= Coulomb); stick_velocity [rad/s] (the Karnopp band)."""

    viscous: tuple[float, float] = (0.010, 0.004)
    coulomb: tuple[float, float] = (0.040, 0.015)
    stiction: tuple[float, float] = (0.060, 0.020)
    stick_velocity: float = 1e-3

    def __post_init__(self) -> None:
        for i in range(2):
            for name in ("viscous", "coulomb", "stiction"):
                x = getattr(self, name)[i]
                if not (math.isfinite(x) and x >= 0):
                    raise ValueError(f"{name}[{i}] = {x} must be finite and >= 0 N m (friction)")
            if self.stiction[i] < self.coulomb[i]:
                raise ValueError(
                    f"stiction[{i}] = {self.stiction[i]} must be >= "
                    f"coulomb[{i}] = {self.coulomb[i]}"
                )
        if not self.stick_velocity > 0:
            raise ValueError(f"stick_velocity = {self.stick_velocity} must be > 0 rad/s")

    @classmethod
    def none(cls) -> KarnoppFriction:
        """A frictionless arm (for tests and comparisons with an ideal model)."""
        return cls((0.0, 0.0), (0.0, 0.0), (0.0, 0.0))

    def can_stick(self, i: int) -> bool:
        """A joint without any dry friction never sticks (its velocity is never reset)."""
        return self.stiction[i] > 0.0 or self.coulomb[i] > 0.0

    def slip_torque(self, i: int, v: float) -> float:
        """Coulomb part of the sliding friction on joint ``i`` at velocity ``v`` [N m]."""
        if v > 0.0:
            return -self.coulomb[i]
        if v < 0.0:
            return self.coulomb[i]
        return 0.0
