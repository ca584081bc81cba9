"""Every exception of the controller side (``rig``) that callers catch, in one place.

- :class:`ConfigError` (ValueError): an experiment, scenario or study value was refused; the
  message names the key, the value and why.
- :class:`RunDirectoryError` (FileExistsError): a run would write into a directory that already
  holds something (nothing recorded is overwritten unless asked).
- :class:`RunLogError` (ValueError): a run log a command was given cannot be read as one (no
  such file, not an MCAP file, unreadable, no rig run in it), or an output it was asked to write
  cannot be written there; the message names the file.
- :class:`SingularConfigurationError` (RuntimeError): the arm is at or near a kinematic
  singularity, where the law (2.5) needs J^-1.

A run's stop (end, a limit, a lost link, a signal) is not an error: it is
:class:`rig.run.safety.SafetyStop`, turned into the safe stop at 0 V.
"""

from __future__ import annotations

__all__ = ["ConfigError", "RunDirectoryError", "RunLogError", "SingularConfigurationError"]


class ConfigError(ValueError):
    """A configuration value was refused; the message names the key, the value and why."""


class SingularConfigurationError(RuntimeError):
    """The arm is at or near a kinematic singularity (q2 near 0 or pi): J cannot be inverted.

    Raised when |det J| = l1 l2 |sin q2| falls below :attr:`NominalArm.singular_det`; the law (2.5)
    needs J^-1 and is never evaluated by dividing by such a determinant.
    """


class RunDirectoryError(FileExistsError):
    """A run was asked to write into a directory that is not empty (no ``--overwrite``)."""


class RunLogError(ValueError):
    """A run log (``run.mcap`` or a named MCAP file) that cannot be read as one, or an output
    path (``rig export -o``, ``rig report --out``) that cannot be written; the message names the
    file and why, and is meant to be shown as it is (no traceback)."""
