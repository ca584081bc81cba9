"""Power amplifiers and d.c. motors: DA volts -> joint torque (Appendix D.1 ``DA_convert``).

The loop sends ``V_i = -9.99 sat(tau_i v_tau_ratio_i / 9.99)`` (v_tau_ratio = 10/20 V/Nm for joint 1
and 10/5 V/Nm for joint 2): the power amplifiers invert the sign. So the rig produces

    tau_i = -(1 + gain_error_i) V_i / v_tau_ratio_i,      |tau_i| <= torque_limit_i   [N m],

i.e. tau1 = -V1 / (10/20) = -2 V1 and tau2 = -V2 / (10/5) = -V2 / 2 at the nominal gains, through
an optional first-order lag (time constant ``lag_s``, the current loop / motor electrical time
constant; 0 = none), discretised exactly: tau += (1 - exp(-h/T)) (tau_target - tau). An amplifier
fault (:attr:`Amplifiers.fault`) makes both amplifiers output 0 N m (the lag state decays).
"""

from __future__ import annotations

import math

from virtual_hw.config import MotorsConfig

__all__ = ["Amplifiers"]


class Amplifiers:
    """Both power amplifiers + motors, stepped at the plant step ``step_s`` [s]."""

    def __init__(self, config: MotorsConfig, step_s: float) -> None:
        self.config = config
        self._k = tuple(
            -(1.0 + config.gain_error[i]) / config.v_tau_ratio[i] for i in range(2)
        )  # N m per V
        self._lim = tuple(float(x) for x in config.torque_limit)
        self._alpha = 1.0 - math.exp(-step_s / config.lag_s) if config.lag_s > 0 else 1.0
        self.volts = (0.0, 0.0)
        self.fault = False
        self.target = (0.0, 0.0)
        self.torque = [0.0, 0.0]

    def set_volts(self, v0: float, v1: float) -> None:
        """Hold DA volts (v0, v1) [V] at the amplifier inputs (zero-order hold)."""
        self.volts = (float(v0), float(v1))
        self._update_target()

    def set_fault(self, fault: bool) -> None:
        self.fault = bool(fault)
        self._update_target()

    def _update_target(self) -> None:
        if self.fault:
            self.target = (0.0, 0.0)
            return
        t = []
        for i in range(2):
            x = self._k[i] * self.volts[i]
            lim = self._lim[i]
            t.append(lim if x > lim else (-lim if x < -lim else x))
        self.target = (t[0], t[1])

    @property
    def lagged(self) -> bool:
        return self._alpha < 1.0

    def step(self) -> tuple[float, float]:
        """Advance the lag one step; returns the torques (tau1, tau2) [N m] for that step."""
        if self._alpha >= 1.0:
            self.torque[0], self.torque[1] = self.target
        else:
            a = self._alpha
            self.torque[0] += a * (self.target[0] - self.torque[0])
            self.torque[1] += a * (self.target[1] - self.torque[1])
        return self.torque[0], self.torque[1]
