"""Every exception the driver layer raises, in one place (python-can's ``can/exceptions.py``).

::

    DriverError
     +-- ProtocolError         a frame not in the protocol, or one that cannot be sent (ValueError)
     +-- CalibrationError      a calibration file refused, naming the file and field (ValueError)
     +-- NonFiniteOutputError  a NaN/inf torque for a DA channel: never sent (ValueError)
     +-- AuthKeyError          a message-authentication key file refused (ValueError)
     +-- BackendError          a backend could not be opened or an operation failed (RuntimeError)
          +-- MaintenanceError the rig refused a maintenance request or did not answer
          +-- OpenRefusedError the rig is there but must not be used: waiting would not help
               +-- LeaseError       another session holds the rig's lease
               +-- TimingMismatchError  the rig runs another timing (lockstep/realtime) than asked
               +-- RigConflictError two rigs answer on the backend's bus

Bad data on the wire is counted, not raised: these are for the caller's mistakes and for links
that cannot be used.
"""

from __future__ import annotations

__all__ = [
    "AuthKeyError",
    "BackendError",
    "CalibrationError",
    "DriverError",
    "LeaseError",
    "MaintenanceError",
    "NonFiniteOutputError",
    "OpenRefusedError",
    "ProtocolError",
    "RigConflictError",
    "TimingMismatchError",
]


class DriverError(Exception):
    """Base of every exception of :mod:`drivers`."""


class ProtocolError(DriverError, ValueError):
    """A frame not in the protocol (unknown id, wrong DLC, garbage), or one that cannot be sent."""


class CalibrationError(DriverError, ValueError):
    """A calibration file was refused; the message names the file and the field."""


class NonFiniteOutputError(DriverError, ValueError):
    """A torque to be sent to a DA channel is NaN or infinite: it is never sent."""


class AuthKeyError(DriverError, ValueError):
    """A message-authentication key file was refused; the message names the file and why."""


class BackendError(DriverError, RuntimeError):
    """A backend could not be opened or an operation failed (bad data is counted, not raised)."""


class MaintenanceError(BackendError):
    """The rig refused a maintenance request (status not OK) or did not answer."""


class OpenRefusedError(BackendError):
    """The rig answers but this backend must not use it, and waiting would not help: a start-up
    that retries a rig not up yet gives up at once on it."""


class LeaseError(OpenRefusedError):
    """The rig is leased to another session (another loop or tool commands it)."""


class TimingMismatchError(OpenRefusedError):
    """The rig runs lockstep and the run asks for real time, or the other way round."""


class RigConflictError(OpenRefusedError):
    """Two rigs answer on the backend's bus (their RIG_HEARTBEAT instances interleave): their
    samples cannot be told apart, and every command drives both."""
