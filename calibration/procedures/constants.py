"""Channel map, nominal scaling and units of the calibrated signals (thesis Appendix D.1).

The nominal constants are those of Appendix D.1's ``AD_convert`` and ``DA_convert``
(``drivers.signals.DEFAULT_SCALES``); a procedure starts from them, or from a base calibration
file, and replaces them with what it measured.
"""

from __future__ import annotations

from drivers.signals import AD_SIGNALS, CHANNELS, DA_SIGNALS, DEFAULT_SCALES, OFFSET_UNITS, UNITS

#: AD channel of each sensor signal.
AD_CHANNELS: dict[str, int] = {s: CHANNELS[s] for s in AD_SIGNALS}
#: DA channel of each motor signal.
DA_CHANNELS: dict[str, int] = {s: CHANNELS[s] for s in DA_SIGNALS}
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
