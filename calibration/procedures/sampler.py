"""The averaged measurement sampler: the per-sample exchange with a backend while calibrating.

Every measurement averages many samples (noise and the card's 12-bit quantisation) after a
settling time; the DA outputs are written every sample period, so the rig's watchdog stays fed.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Sequence
from typing import Any, Protocol

import numpy as np

from calibration.errors import CalibrationAbortedError, ProcedureError, WatchdogTrippedError
from calibration.procedures.steps import AveragedReading, Drive, Step


class Backend(Protocol):
    """The part of :class:`drivers.backends.base.IoBackend` calibration uses."""

    timing: str

    def request_sample(self, step_s: float) -> None: ...
    def read_sample(self, timeout_s: float) -> Any: ...
    def write_da(self, volts: np.ndarray) -> None: ...
    def zero_outputs(self) -> None: ...
    def maintenance(self, op: str, **kwargs: Any) -> dict: ...


class Sampler:
    """Owns the per-sample exchange with a backend while calibrating.

    Each :meth:`cycle` requests a sample (a lockstep rig advances ``period_s``), reads it and
    writes the DA volts, so the watchdog stays fed; in real time it paces itself to
    ``period_s``. ``listener(sample, da)`` sees every sample (live values in a UI). Up to
    ``max_misses`` missed samples in a row are tolerated; a fault flag aborts a measurement.
    """

    def __init__(
        self,
        backend: Backend,
        period_s: float = 1e-3,
        timeout_s: float = 0.5,
        max_misses: int = 20,
        listener: Callable[[Any, np.ndarray], None] | None = None,
    ) -> None:
        self.backend = backend
        self.period_s = float(period_s)
        self.timeout_s = float(timeout_s)
        self.max_misses = int(max_misses)
        self.listener = listener
        #: set (by :class:`calibration.session.StopSignals`, a UI) to stop at the next exchange
        self.stop_event: Any = None
        self.da = np.zeros(2)
        self.written = np.zeros(2)  # the DA volts the rig holds now (last written)
        self.last = None
        self.misses = 0
        self.cycles = 0
        #: longest single lockstep advance while settling [s]
        self.max_chunk_s = 0.02
        #: watchdog trips re-armed while the outputs were at 0 V
        self.watchdog_rearms = 0
        self._next = time.perf_counter()
        self._realtime = getattr(backend, "timing", "lockstep") == "realtime"

    def start(self) -> None:
        """Outputs to 0 V and re-arm the rig's watchdog if it has one (tripped before we came)."""
        self.set_da((0.0, 0.0))
        with contextlib.suppress(NotImplementedError):
            self.backend.maintenance("rearm_watchdog")
        self.cycle()

    def set_da(self, volts: Sequence[float]) -> None:
        v = np.asarray(volts, dtype=float).reshape(2)
        if not np.all(np.isfinite(v)) or np.any(np.abs(v) > 9.99):
            raise ProcedureError(f"DA volts {v} must be finite and within +-9.99 V")
        self.da = v

    def cycle(self, step_s: float | None = None) -> Any:
        """One exchange (the rig advances ``step_s``, default one period, in lockstep); returns
        the sample, or None if it was missed."""
        step = self.period_s if step_s is None else float(step_s)
        if self.stop_event is not None and self.stop_event.is_set():
            self.da = np.zeros(2)
            with contextlib.suppress(Exception):
                self.backend.zero_outputs()
            raise CalibrationAbortedError("stopped by a signal: outputs at 0 V")
        if self._realtime:
            self._pace(step)
        self.backend.request_sample(step)
        s = self.backend.read_sample(self.timeout_s)
        self.backend.write_da(self.da)
        self.written = self.da.copy()
        self.cycles += 1
        if s is None:
            self.misses += 1
            if self.misses >= self.max_misses:
                raise ProcedureError(f"{self.misses} samples missed in a row: is the rig there?")
            return None
        self.misses = 0
        self.last = s
        if self.listener is not None:
            self.listener(s, self.da)
        return s

    def wait(self, seconds: float) -> None:
        """Let ``seconds`` of rig time pass at the held DA volts (settling). In lockstep the rig
        advances in chunks of at most ``max_chunk_s`` (well inside a 50 ms watchdog), so a
        settling wait costs a few exchanges instead of one per period."""
        remaining = float(seconds)
        while remaining > 1e-12:
            step = min(remaining, self.max_chunk_s) if not self._realtime else self.period_s
            step = max(step, self.period_s) if remaining >= self.period_s else remaining
            self.cycle(step)
            remaining -= step

    def check_status(self, s: Any, da_in_force: np.ndarray | None = None) -> None:
        """Abandon the measurement on a sensor or amplifier fault, or on a watchdog trip while
        the outputs were meant to be driven. A trip while they were at 0 V changed nothing
        physically (a late command on a busy host): the watchdog is re-armed and counted."""
        st = s.status
        for flag, what in (
            ("sensor_fault", "a sensor fault"),
            ("amplifier_fault", "an amplifier fault"),
        ):
            if getattr(st, flag, False):
                raise ProcedureError(f"the rig reports {what}: measurement abandoned")
        if getattr(st, "watchdog_tripped", False):
            driven = da_in_force is not None and bool(np.any(np.abs(da_in_force) > 0))
            if driven or np.any(np.abs(self.da) > 0):
                self.set_da((0.0, 0.0))
                self.rearm()
                raise WatchdogTrippedError(
                    "the rig's watchdog tripped while the motors were driven (DA commands came "
                    "too late): measurement abandoned"
                )
            self.rearm()

    def rearm(self) -> None:
        """Re-arm a tripped watchdog (outputs at 0 V); counted in :attr:`watchdog_rearms`."""
        with contextlib.suppress(NotImplementedError):
            self.backend.maintenance("rearm_watchdog")
        self.watchdog_rearms += 1

    def run(self, n: int, drive: Drive | None = None, keep: bool = True) -> AveragedReading | None:
        """``n`` sample periods (a drive, if given, sets the DA volts before each); with ``keep``
        their average, else None (the samples only keep the rig fed)."""
        rows: list[np.ndarray] = []
        times: list[float] = []
        das: list[np.ndarray] = []
        dts: list[float] = []
        k = 0
        last_volts = None if self.last is None else np.asarray(self.last.volts, dtype=float)
        held_t = -self.period_s  # drive time of the volts the rig holds now
        while k < n:
            in_force, in_force_t = self.written.copy(), held_t
            if drive is not None:
                self.set_da(drive(k * self.period_s, last_volts))
                held_t = k * self.period_s
            s = self.cycle()
            k += 1
            if s is None:
                continue
            last_volts = np.asarray(s.volts, dtype=float)
            if keep:
                self.check_status(s, in_force)
                rows.append(last_volts)
                times.append(float(s.hw_time_s))
                das.append(in_force)
                dts.append(in_force_t)
        if not keep:
            return None
        if not rows:
            raise ProcedureError("no sample arrived during the measurement")
        v = np.vstack(rows)
        std = v.std(axis=0, ddof=1) if len(rows) > 1 else np.zeros(v.shape[1])
        return AveragedReading(
            v.mean(axis=0),
            std,
            v,
            np.asarray(times),
            np.vstack(das),
            np.asarray(dts) if drive is not None else None,
        )

    def measure(self, step: Step) -> AveragedReading:
        """Settle ``step.settle_s`` then collect ``step.samples`` samples (DA per the step)."""
        if step.drive is not None:
            n_settle = round(step.settle_s / self.period_s)
            self.set_da(step.drive(0.0, None))
            m = self.run(n_settle + step.samples, drive=step.drive)
            assert m is not None
            return m
        self.set_da(step.da)
        if step.settle_s > 0:
            self.wait(step.settle_s)
        m = self.run(max(1, step.samples))
        assert m is not None
        return m

    def idle(self) -> None:
        """One exchange at the held DA volts (waiting on a person without starving the rig).

        A person works in wall time, so a wait is paced to ``period_s`` of wall time in every
        timing: a lockstep rig then advances as a real one would while the arm is held, and the
        wait does not spin the host's CPU (a UI beside it stays responsive)."""
        if not self._realtime:  # (in real time every cycle is paced)
            self._pace(self.period_s)
        self.cycle()

    def _pace(self, step: float) -> None:
        """Sleep until the next exchange is due; the one after is ``step`` [s] later (a late
        exchange is never made up by a burst)."""
        now = time.perf_counter()
        if self._next > now:
            time.sleep(self._next - now)
        self._next = max(self._next + step, time.perf_counter() - step)
