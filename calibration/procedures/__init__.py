"""Calibration procedures: sequences of operator steps and averaged readings, and their fits.

A *procedure* calibrates one signal of the rig (the thesis's Appendix D.1 ``AD_convert`` and
``DA_convert``). It is a list of :class:`Step` s - each an instruction for the operator (the
prompt), the bench actions a scripted operator performs instead of a person's hands, the DA volts
held meanwhile (or a :class:`MotorRamp` drive), and the known physical value at that point -
followed by a least-squares fit of the captured points (:mod:`calibration.fitting`) and an
acceptance check against a :class:`~calibration.fitting.Tolerance`.

The procedures, in the order :func:`default_procedures` runs them (each may use the ones before;
the registry is :data:`PROCEDURES`), one module each:

- :mod:`.zero` - AD channel offsets: the arm still, no contact, 0 V out;
- :mod:`.potentiometer` - q1, q2: the joint held at known angles;
- :mod:`.tacho` - q1_dot, q2_dot: spun at known rates, or against the differentiated pot;
- :mod:`.gauge` - F1: known loads pressed and released many times (Chapter 5.3's
  unrepeatability: the gain is the mean of per-press ratios);
- :mod:`.motor` - tau1, tau2: torque ramps onto the wall, ``tau = -J(q)^T F`` at rest.

The shared parts: :mod:`.steps` (steps, bench actions, averaged readings, points),
:mod:`.base` (the procedure base class, the scaling :class:`Context`, :class:`SignalResult`),
:mod:`.constants` (channels, nominal scaling, units), :mod:`.sampler` (the averaged measurement
sampler), :mod:`.registry` and :mod:`.runner` (running procedures with an operator). Errors are
in :mod:`calibration.errors`. Units: rad, rad/s, N, N m, V, s.
"""

from calibration.errors import CalibrationAbortedError, ProcedureError, WatchdogTrippedError
from calibration.procedures.base import Context, Procedure, SignalResult
from calibration.procedures.constants import (
    AD_CHANNELS,
    DA_CHANNELS,
    GAIN_UNIT,
    NOMINAL,
    OFFSET_UNIT,
    PARK_ANGLE,
    PHYS_UNIT,
)
from calibration.procedures.gauge import GaugeProcedure
from calibration.procedures.motor import MotorProcedure, MotorRamp
from calibration.procedures.potentiometer import PotentiometerProcedure
from calibration.procedures.registry import CALIBRATED_SIGNALS, PROCEDURES, default_procedures
from calibration.procedures.runner import CalibrationReport, calibrate, run_procedure
from calibration.procedures.sampler import Backend, Sampler
from calibration.procedures.steps import (
    RELEASE,
    AveragedReading,
    BenchAction,
    Drive,
    Point,
    Step,
    hold,
    press,
    spin,
)
from calibration.procedures.tacho import TachoProcedure
from calibration.procedures.zero import ZeroProcedure

__all__ = [
    "AD_CHANNELS",
    "CALIBRATED_SIGNALS",
    "DA_CHANNELS",
    "GAIN_UNIT",
    "NOMINAL",
    "OFFSET_UNIT",
    "PARK_ANGLE",
    "PHYS_UNIT",
    "PROCEDURES",
    "RELEASE",
    "AveragedReading",
    "Backend",
    "BenchAction",
    "CalibrationAbortedError",
    "CalibrationReport",
    "Context",
    "Drive",
    "GaugeProcedure",
    "MotorProcedure",
    "MotorRamp",
    "Point",
    "PotentiometerProcedure",
    "Procedure",
    "ProcedureError",
    "Sampler",
    "SignalResult",
    "Step",
    "TachoProcedure",
    "WatchdogTrippedError",
    "ZeroProcedure",
    "calibrate",
    "default_procedures",
    "hold",
    "press",
    "run_procedure",
    "spin",
]
