"""The exceptions raised while calibrating the rig.

All derive from :class:`ProcedureError`: a calibration procedure could not be carried out (a
sample lost, a rig fault, a setup that cannot work, the operator aborted). A fit that misses its
tolerance is not an exception: it is a :class:`calibration.fitting.Verdict` with reasons, and the
calibration file is then not written.

These are distinct from :class:`drivers.calibration_file.CalibrationError`, the ``ValueError`` of
a calibration *file* that cannot be read or does not validate.

::

    ProcedureError (RuntimeError)
     +-- CalibrationAbortedError    the operator (or a stop signal) aborted the calibration
     +-- WatchdogTrippedError       the rig's watchdog zeroed the outputs while a step drove them
"""

from __future__ import annotations

__all__ = ["CalibrationAbortedError", "ProcedureError", "WatchdogTrippedError"]


class ProcedureError(RuntimeError):
    """A calibration procedure could not be carried out (lost samples, a rig fault, a setup that
    cannot work); the base of every calibration exception."""


class CalibrationAbortedError(ProcedureError):
    """The operator aborted the calibration (or a stop signal did; the outputs are at 0 V)."""


class WatchdogTrippedError(ProcedureError):
    """The rig's watchdog zeroed the outputs while a step was driving them (commands came late)."""
