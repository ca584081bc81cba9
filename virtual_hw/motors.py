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

import numpy as np

from virtual_hw import kernel as _k
from virtual_hw.config import MotorsConfig

__all__ = ["Amplifiers"]


class Amplifiers:
    """Both power amplifiers + motors, stepped at the plant step ``step_s`` [s].

    Saturation and the fault act on the target torque when the volts or the fault change
    (:meth:`set_volts`, :meth:`set_fault`); :meth:`step` (and the compiled rig kernel,
    ``virtual_hw.kernel.rig_steps``, with the same arithmetic) moves the torque to the target,
    at once or through the lag. Torque, target and lag factor live in one float64 array
    (layout ``virtual_hw.kernel.A_*``); :attr:`torque` is a view of it.
    """

    def __init__(self, config: MotorsConfig, step_s: float) -> None:
        self.config = config
        self._k = tuple(
            -(1.0 + config.gain_error[i]) / config.v_tau_ratio[i] for i in range(2)
        )  # N m per V
        self._lim = tuple(float(x) for x in config.torque_limit)
        #: torque, target [N m] and lag factor, shared with the kernel (``virtual_hw.kernel.A_*``)
        self._a = np.zeros(_k.N_A)
        self._a[_k.A_ALPHA] = 1.0 - math.exp(-step_s / config.lag_s) if config.lag_s > 0 else 1.0
        self._alpha = float(self._a[_k.A_ALPHA])
        self._torque = self._a[_k.A_TAU0 : _k.A_TAU1 + 1]
        self.volts = (0.0, 0.0)
        self.fault = False

    @property
    def torque(self) -> np.ndarray:
        """Motor torques (2,) [N m] of the last step (a view of the state)."""
        return self._torque

    @torque.setter
    def torque(self, value) -> None:
        self._torque[:] = value

    @property
    def target(self) -> tuple[float, float]:
        """Torques (2,) [N m] the amplifiers move to: saturated command, 0 on a fault."""
        a = self._a
        return float(a[_k.A_TGT0]), float(a[_k.A_TGT1])

    @target.setter
    def target(self, value: tuple[float, float]) -> None:
        self._a[_k.A_TGT0], self._a[_k.A_TGT1] = value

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
        s = self._a
        tau0, tau1, tgt0, tgt1, a = s.tolist()
        if a >= 1.0:
            tau0, tau1 = tgt0, tgt1
        else:
            tau0 += a * (tgt0 - tau0)
            tau1 += a * (tgt1 - tau1)
        s[_k.A_TAU0] = tau0
        s[_k.A_TAU1] = tau1
        return tau0, tau1
