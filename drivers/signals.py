"""Channel map and scaling: card volts <-> physical units (D.1 ``AD_convert``, ``DA_convert``).

D.1 (thesis p. 92, 96)::

    F_v_ratio1 = 9/1 {N/V}; q_v_ratio1 = (pi/2)/7.5 {rad/V}; q_dot_v_ratio1 = 5/3 {rad/sV};
    q_v_ratio2 = (pi/2)/7.5; q_dot_v_ratio2 = 5/3; v_tau_ratio1 = 10/20 {V/Nm}; v_tau_ratio2 = 10/5;
    F1 := In_Voltage(0,1)*F_v_ratio1;            q1 := In_Voltage(1,1)*q_v_ratio1 + pi/2;
    q_dot1 := In_Voltage(2,1)*q_dot_v_ratio1;    q2 := In_Voltage(3,1)*q_v_ratio2;
    q_dot2 := In_Voltage(4,1)*q_dot_v_ratio2;
    Out_Voltage_Both(-9.99*sat(tau1*v_tau_ratio1/9.99), -9.99*sat(tau2*v_tau_ratio2/9.99));

Conventions (the calibration file uses the same, see ``drivers/calibration_file.py``):

- AD signal ``s``: ``physical = gain * volts + offset``; ``unit`` names the gain's unit and the
  offset is in the physical unit: F1 ``"N/V"`` (offset N), q1/q2 ``"rad/V"`` (offset rad),
  q1_dot/q2_dot ``"rad/s/V"`` (offset rad/s).
- DA signal ``tau``: ``volts = -9.99 * sat((gain * tau + offset) / 9.99)``; ``unit`` is ``"V/Nm"``
  (gain), the offset is in volts (amplifier zero offset, default 0). The minus sign is the thesis's
  amplifier inversion; the clamp keeps every command inside +-9.99 V.

``torque_to_da`` runs every cycle: plain float arithmetic, no allocation beyond the result.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from drivers.errors import NonFiniteOutputError

if TYPE_CHECKING:
    from drivers.calibration_file import Calibration

#: AD signal names in card channel order (D.1 AD_convert): F1 ch0, q1 ch1, q1_dot ch2, q2 ch3,
#: q2_dot ch4.
AD_SIGNALS: tuple[str, ...] = ("F1", "q1", "q1_dot", "q2", "q2_dot")
#: DA signal names in card channel order: tau1 DA0, tau2 DA1.
DA_SIGNALS: tuple[str, ...] = ("tau1", "tau2")
SIGNALS: tuple[str, ...] = AD_SIGNALS + DA_SIGNALS
#: card channel of every signal
CHANNELS: dict[str, int] = {
    **{s: i for i, s in enumerate(AD_SIGNALS)},
    **{s: i for i, s in enumerate(DA_SIGNALS)},
}
#: unit of the gain of every signal, as written in a calibration file
UNITS: dict[str, str] = {
    "F1": "N/V",
    "q1": "rad/V",
    "q1_dot": "rad/s/V",
    "q2": "rad/V",
    "q2_dot": "rad/s/V",
    "tau1": "V/Nm",
    "tau2": "V/Nm",
}
#: unit of the offset of every signal
OFFSET_UNITS: dict[str, str] = {
    "F1": "N",
    "q1": "rad",
    "q1_dot": "rad/s",
    "q2": "rad",
    "q2_dot": "rad/s",
    "tau1": "V",
    "tau2": "V",
}
#: DA clamp of DA_convert [V]
DA_CLAMP_V: float = 9.99


@dataclass(frozen=True, slots=True)
class SignalScale:
    """Scaling of one signal (see the module docstring for the AD and DA formulas)."""

    gain: float
    offset: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.gain) and self.gain > 0):
            raise ValueError(f"gain = {self.gain!r} must be finite and > 0")
        if not math.isfinite(self.offset):
            raise ValueError(f"offset = {self.offset!r} must be finite")


#: Appendix D.1 constants
DEFAULT_SCALES: dict[str, SignalScale] = {
    "F1": SignalScale(9.0, 0.0),
    "q1": SignalScale((math.pi / 2) / 7.5, math.pi / 2),
    "q1_dot": SignalScale(5.0 / 3.0, 0.0),
    "q2": SignalScale((math.pi / 2) / 7.5, 0.0),
    "q2_dot": SignalScale(5.0 / 3.0, 0.0),
    "tau1": SignalScale(10.0 / 20.0, 0.0),
    "tau2": SignalScale(10.0 / 5.0, 0.0),
}


@dataclass(slots=True)
class Measurement:
    """AD sample in physical units: F1 [N], q1 [rad], q1_dot [rad/s], q2 [rad], q2_dot [rad/s].

    Made once a control cycle (:meth:`SignalMap.ad_to_physical`), so not frozen: a frozen
    dataclass costs about 4x as much to make."""

    F1: float
    q1: float
    q1_dot: float
    q2: float
    q2_dot: float

    @property
    def q(self) -> np.ndarray:
        """Joint angles (q1, q2) [rad]."""
        return np.array((self.q1, self.q2))

    @property
    def q_dot(self) -> np.ndarray:
        """Joint rates (q1_dot, q2_dot) [rad/s]."""
        return np.array((self.q1_dot, self.q2_dot))

    def as_array(self) -> np.ndarray:
        """(F1, q1, q1_dot, q2, q2_dot), AD channel order."""
        return np.array((self.F1, self.q1, self.q1_dot, self.q2, self.q2_dot))


class SignalMap:
    """Volts <-> physical units for the five AD and two DA signals of the rig.

    ``SignalMap()`` uses the Appendix D.1 constants; ``SignalMap.from_calibration(cal)`` takes gain
    and offset per signal from a calibration file (overriding the defaults) and records its
    ``content_hash`` in :attr:`calibration_hash`.
    """

    __slots__ = ("_ad", "_da", "calibration_hash", "scales")

    def __init__(
        self,
        scales: dict[str, SignalScale] | None = None,
        calibration_hash: str | None = None,
    ) -> None:
        merged = dict(DEFAULT_SCALES)
        if scales:
            unknown = set(scales) - set(SIGNALS)
            if unknown:
                raise ValueError(f"unknown signal(s) {sorted(unknown)}; known: {SIGNALS}")
            merged.update(scales)
        self.scales: dict[str, SignalScale] = merged
        self.calibration_hash = calibration_hash
        self._ad = tuple((merged[s].gain, merged[s].offset) for s in AD_SIGNALS)
        self._da = tuple((merged[s].gain, merged[s].offset) for s in DA_SIGNALS)

    @classmethod
    def from_calibration(cls, cal: Calibration) -> SignalMap:
        """Scaling from a :class:`drivers.calibration_file.Calibration` (every signal in it)."""
        scales = {
            name: SignalScale(float(sig.gain), float(sig.offset))
            for name, sig in cal.signal_items()
        }
        return cls(scales, calibration_hash=cal.content_hash)

    # --- AD ------------------------------------------------------------------------------------
    def ad_to_physical(self, volts: Any) -> Measurement:
        """Card volts (5,) in AD channel order -> :class:`Measurement` (D.1 ``AD_convert``)."""
        (g0, o0), (g1, o1), (g2, o2), (g3, o3), (g4, o4) = self._ad
        # a tuple of floats as it is (the CAN backend's); an array's tolist() gives the five
        # floats in one call (not five numpy scalars)
        if type(volts) is tuple:
            v = volts
        elif type(volts) is np.ndarray:
            v = volts.tolist()
        else:
            v = [float(x) for x in volts]
        v0, v1, v2, v3, v4 = v
        return Measurement(g0 * v0 + o0, g1 * v1 + o1, g2 * v2 + o2, g3 * v3 + o3, g4 * v4 + o4)

    def physical_to_ad(self, m: Measurement | Any) -> np.ndarray:
        """Inverse of :meth:`ad_to_physical`: the volts a sensor reading ``m`` would give (5,)."""
        vals = m.as_array() if isinstance(m, Measurement) else np.asarray(m, dtype=float)
        return np.array([(float(x) - o) / g for x, (g, o) in zip(vals, self._ad, strict=True)])

    # --- DA ------------------------------------------------------------------------------------
    def torque_to_da(self, tau: Any) -> np.ndarray:
        """Motor torques (tau1, tau2) [N m] -> DA volts (2,), ``-9.99*sat((g*tau + o)/9.99)``.

        D.1 ``DA_convert``. Raises :class:`NonFiniteOutputError` if a torque is NaN or infinite;
        the result always lies within +-9.99 V.
        """
        t1, t2 = tau
        t1 = float(t1)
        t2 = float(t2)
        if not (math.isfinite(t1) and math.isfinite(t2)):
            raise NonFiniteOutputError(
                f"torque (tau1, tau2) = ({t1!r}, {t2!r}) N m is not finite; nothing is sent"
            )
        (g1, o1), (g2, o2) = self._da
        a1 = (g1 * t1 + o1) / DA_CLAMP_V
        a2 = (g2 * t2 + o2) / DA_CLAMP_V
        # -9.99 * sat(a), sat inlined (D.1 Function sat); a huge finite tau gives a = +-inf -> +-1
        a1 = 1.0 if a1 > 1.0 else (-1.0 if a1 < -1.0 else a1)
        a2 = 1.0 if a2 > 1.0 else (-1.0 if a2 < -1.0 else a2)
        return np.array((-DA_CLAMP_V * a1, -DA_CLAMP_V * a2))

    def da_to_torque(self, volts: Any) -> np.ndarray:
        """Inverse of :meth:`torque_to_da` inside the clamp: torque [N m] the volts stand for."""
        (g1, o1), (g2, o2) = self._da
        v1, v2 = volts
        return np.array(((-float(v1) - o1) / g1, (-float(v2) - o2) / g2))

    def __repr__(self) -> str:
        body = ", ".join(f"{k}=({v.gain:.6g}, {v.offset:.6g})" for k, v in self.scales.items())
        return f"SignalMap({body}, calibration_hash={self.calibration_hash!r})"


def sat(a: float) -> float:
    """The thesis's saturation function (D.1 ``Function sat``): ``a`` clipped to [-1, 1]."""
    return 1.0 if a > 1.0 else (-1.0 if a < -1.0 else a)
