"""The I/O backend interface: what the control loop sees of a rig, whatever carries it.

Per cycle the loop does ``request_sample(period)``, ``s = read_sample(timeout)``, computes, then
``write_da(volts)`` (D.1 main loop: ``AD_convert`` ... ``DA_convert``). A backend turns that into
frames on a bus (``can``), calls into an in-process virtual rig (``sim``), or drives a real DAQ
(third-party packages, entry point group ``rig.io_backends``).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar, Literal

import numpy as np

from drivers.errors import BackendError as BackendError  # the backend API's error
from drivers.protocol import StatusFlag

#: largest |DA volts| a backend accepts (the card's range; signals.py clamps at 9.99 V before this).
DA_LIMIT_V = 10.0


# the StatusFlag bits as plain ints (an IntFlag operation costs a microsecond or more)
_WATCHDOG_TRIPPED = int(StatusFlag.WATCHDOG_TRIPPED)
_SENSOR_FAULT = int(StatusFlag.SENSOR_FAULT)
_AMPLIFIER_FAULT = int(StatusFlag.AMPLIFIER_FAULT)
_BENCH_MODE = int(StatusFlag.BENCH_MODE)
_LOCKSTEP = int(StatusFlag.LOCKSTEP)
_FAULT_INJECTED = int(StatusFlag.FAULT_INJECTED)


@dataclass(frozen=True, slots=True)
class RigStatus:
    """Status and fault flags of the rig at a sample (SAMPLE_META); ``rx_errors`` is the number of
    malformed frames the rig has received, ``refused`` the number it refused for authority (not
    from this loop's lease session, or a bad MAC), both counted since the loop's first sample."""

    watchdog_tripped: bool = False
    sensor_fault: bool = False
    amplifier_fault: bool = False
    bench_mode: bool = False
    lockstep: bool = False
    rx_errors: int = 0
    fault_injected: bool = False
    refused: int = 0

    @property
    def flags(self) -> int:
        """The SAMPLE_META status byte (:class:`drivers.protocol.StatusFlag`)."""
        return self.flags_of(
            self.watchdog_tripped,
            self.sensor_fault,
            self.amplifier_fault,
            self.bench_mode,
            self.lockstep,
            self.fault_injected,
        )

    @staticmethod
    def flags_of(
        watchdog_tripped: bool,
        sensor_fault: bool,
        amplifier_fault: bool,
        bench_mode: bool,
        lockstep: bool,
        fault_injected: bool,
    ) -> int:
        """The SAMPLE_META status byte of these conditions (a rig makes it without a
        RigStatus, every sample)."""
        return (
            (_WATCHDOG_TRIPPED if watchdog_tripped else 0)
            | (_SENSOR_FAULT if sensor_fault else 0)
            | (_AMPLIFIER_FAULT if amplifier_fault else 0)
            | (_BENCH_MODE if bench_mode else 0)
            | (_LOCKSTEP if lockstep else 0)
            | (_FAULT_INJECTED if fault_injected else 0)
        )

    @classmethod
    def from_flags(cls, status: int, rx_errors: int = 0, refused: int = 0) -> RigStatus:
        """Build from the SAMPLE_META status byte (plain int masks: this runs every cycle)."""
        return cls(
            (status & _WATCHDOG_TRIPPED) != 0,
            (status & _SENSOR_FAULT) != 0,
            (status & _AMPLIFIER_FAULT) != 0,
            (status & _BENCH_MODE) != 0,
            (status & _LOCKSTEP) != 0,
            rx_errors,
            (status & _FAULT_INJECTED) != 0,
            refused,
        )

    @property
    def any_fault(self) -> bool:
        return self.watchdog_tripped or self.sensor_fault or self.amplifier_fault


@dataclass(slots=True)
class AdSample:
    """One AD sample of the five channels (D.1 ``AD_convert`` order: F1, q1, q1_dot, q2, q2_dot).

    ``seq`` is the unwrapped sample number (+1 per sample the rig produced; a jump means samples
    were lost), ``hw_time_s`` the rig's clock at the sample [s] (unwrapped), ``codes`` the five
    12-bit card codes, ``volts`` the five card volts at gain 1 [V] (tuples from the CAN backend:
    no array made on the loop's path; a backend may give arrays, the loop takes either),
    ``rx_time_ns`` the host's
    ``time.perf_counter_ns()`` when the sample was complete. A value handed to the loop, which
    does not change it (not frozen: a frozen dataclass costs 4x as much to make, once a cycle).
    """

    seq: int
    hw_time_s: float
    codes: tuple[int, ...] | np.ndarray
    volts: tuple[float, ...] | np.ndarray
    status: RigStatus
    rx_time_ns: int


def sample_contract_error(s: Any) -> str | None:
    """What a value a backend's ``read_sample`` returned gets wrong about :class:`AdSample`
    (None if nothing): the loop reads its fields every cycle, so a backend that breaks the
    contract is named at its first sample, not by an ``AttributeError`` or a failed unpack."""
    if not isinstance(s, AdSample):
        return f"a {type(s).__name__}, not an AdSample (drivers.backends.base)"
    for name in ("codes", "volts"):
        try:
            n = len(getattr(s, name))
        except TypeError:
            return f"AdSample.{name} = {getattr(s, name)!r}: not five values"
        if n != 5:
            return f"AdSample.{name} has {n} values, not five (F1, q1, q1_dot, q2, q2_dot)"
    if not isinstance(s.status, RigStatus):
        return f"AdSample.status = {s.status!r}: not a RigStatus"
    try:
        float(s.hw_time_s)
    except (TypeError, ValueError):
        return f"AdSample.hw_time_s = {s.hw_time_s!r}: not a time [s]"
    return None


def check_da_volts(volts: Any, n: int = 2) -> np.ndarray:
    """Validate a DA command: shape (n,), every value finite, ``|v| <= 10 V`` (docs/design.md §8).

    Raises ``ValueError`` naming the channel and the value; a backend never sends such a value.
    """
    v = np.asarray(volts, dtype=float)
    if v.shape != (n,):
        raise ValueError(f"DA volts shape {v.shape} must be ({n},)")
    for ch, x in enumerate(v.tolist()):
        if not math.isfinite(x):
            raise ValueError(f"DA{ch} = {x!r} V is not finite; refusing to send it")
        if abs(x) > DA_LIMIT_V:
            raise ValueError(f"DA{ch} = {x!r} V must satisfy |v| <= {DA_LIMIT_V} V")
    return v


class IoBackend(ABC):
    """One rig's AD/DA, as the control loop uses it. SI units; volts at the card.

    ``timing`` is ``"realtime"`` (the rig has its own clock; the loop paces itself) or
    ``"lockstep"`` (the rig advances exactly ``step_s`` per :meth:`request_sample`).
    """

    name: ClassVar[str] = "abstract"
    timing: Literal["realtime", "lockstep"] = "realtime"
    #: set by whoever opens the backend (``rig.connection.backends.open_retrying``): True once the
    #: run is to stop (a stop signal during start-up), so that an :meth:`open` that waits for
    #: the rig gives up at once instead of waiting out its timeout
    open_should_stop: Callable[[], bool] | None = None

    @abstractmethod
    def open(self) -> None:
        """Connect to the rig (idempotent); raises ``BackendError`` soon after
        :attr:`open_should_stop` turns true while it waits."""

    @abstractmethod
    def request_sample(self, step_s: float) -> None:
        """Ask for the next sample; a lockstep rig first advances exactly ``step_s`` [s]."""

    @abstractmethod
    def read_sample(self, timeout_s: float) -> AdSample | None:
        """The sample asked for, or ``None`` after ``timeout_s`` [s] (a miss). Stale, repeated or
        garbled frames are dropped and counted in :meth:`stats`."""

    @abstractmethod
    def write_da(self, volts: np.ndarray) -> None:
        """Command both DA channels [V], shape (2,); raises ``ValueError`` on non-finite or
        ``|v| > 10 V`` values (nothing is sent then)."""

    @abstractmethod
    def zero_outputs(self) -> None:
        """DA outputs to 0 V now."""

    def outputs_at_zero(self, timeout_s: float = 0.2) -> bool | None:
        """After :meth:`zero_outputs`: whether the rig says its DA outputs are at 0 V (its
        ``read_da`` readback within about ``timeout_s`` [s]); False when it does not answer or
        reads otherwise; None when this backend has no readback (a card written directly,
        where :meth:`zero_outputs` returning is the confirmation). Never raises."""
        try:
            volts = self._read_da_volts(timeout_s)
        except NotImplementedError:
            return None
        except Exception:
            return False
        return all(v == 0.0 for v in volts)

    def _read_da_volts(self, timeout_s: float) -> list[float]:
        """The rig's DA readback [V] for :meth:`outputs_at_zero` (``read_da``; a backend whose
        replies can be waited for less long than its other maintenance overrides this)."""
        return self.maintenance("read_da")["volts"]

    @abstractmethod
    def close(self) -> None:
        """``zero_outputs()``, then release the carrier. Idempotent; never raises on a dead link."""

    def maintenance(self, op: str, **kwargs: Any) -> dict[str, Any]:
        """Bench actions, fault injection and readback (virtual rig); see each backend."""
        raise NotImplementedError(f"backend {self.name!r} has no maintenance operations")

    def stats(self) -> dict[str, int]:
        """Counters (rx_errors, stale, timeouts, ...)."""
        return {}

    def poll(self) -> None:
        """Handle what the carrier already holds, without waiting (never blocks, never raises).

        The loop calls it once a cycle after its command is out and its record handed off, so
        that frames of no use to the next sample (a bus's echo of this loop's own command, a
        heartbeat) are read then, not in the next cycle's wait for its sample. Default: nothing.
        """
        return None

    def __enter__(self) -> IoBackend:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
