"""The TUI's link to a rig: one thread owns the backend; the UI only reads snapshots.

:class:`RigWorker` runs in a textual thread worker. It opens a
:class:`calibration.session.RigLink`, then loops: run a queued job (a calibration procedure,
given the :class:`calibration.procedures.Sampler`), or else monitor - one sample every 10 ms -
and publish a :class:`LiveSnapshot` (raw volts, physical values through the current
calibration, DA volts, status flags, liveliness, counters) that the UI polls on a timer.
Nothing the UI thread does ever waits for the rig. :meth:`RigWorker.estop` is honoured at the
next exchange: outputs to 0 V and the running job cancelled.

Idle, the link does not command the rig: it requests samples and sends no DA command, so the
rig's watchdog (docs/design.md §5: no DA command for longer than its timeout, 50 ms, trips it)
has nothing to time out and the outputs stay at the 0 V a lease starts from (the link zeroes
them on connecting if it finds them otherwise). Feeding the watchdog with 0 V commands from
this thread, as it once did, tripped it whenever a command came late: the thread shares the
UI process's GIL, and one full garbage collection of that process holds every thread for
~100 ms (measured: a gen-2 collection of 101 ms, a 104 ms gap between commands, one trip). A
job commands the rig for as long as it runs and ends with a ZERO command; the watchdog then
times out on that 0 V command, as intended, and the link re-arms it without counting a fault.
:attr:`LiveSnapshot.watchdog_rearms` counts the trips re-armed *while a job commanded the rig*
(:meth:`calibration.procedures.Sampler.check_status`), the ones worth reporting.

:class:`VirtualRigHandle` keeps a virtual rig process alive independently of the link, so the
link can step aside while ``rig run`` drives the same rig and reconnect afterwards.
"""

from __future__ import annotations

import contextlib
import queue
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from calibration.errors import ProcedureError
from calibration.procedures import AD_CHANNELS, Context, Sampler
from calibration.session import (
    RigConnection,
    RigLink,
    VirtualRigProcess,
    normal_thread,
    realtime_thread,
)

#: the idle monitor's sample period [s] (lockstep: rig time advanced per sample)
MONITOR_STEP_S = 0.01


@dataclass
class LiveSnapshot:
    """What the UI shows of the rig (copied out of the worker thread)."""

    connected: bool = False
    description: str = ""
    volts: np.ndarray | None = None
    physical: dict[str, float] = field(default_factory=dict)
    da: tuple[float, float] = (0.0, 0.0)
    status: Any = None
    seq: int = 0
    hw_time_s: float = 0.0
    age_s: float | None = None
    rate_hz: float = 0.0
    stats: dict[str, int] = field(default_factory=dict)
    peers: list[str] | None = None
    heartbeat_age_s: float | None = None
    rig_da: tuple[float, float] | None = None
    job: str | None = None
    error: str | None = None
    timing: str = ""
    #: watchdog trips re-armed while a job commanded the rig (0 V then; see the module docstring)
    watchdog_rearms: int = 0
    #: the link's own re-arms after its last command (a job's end, an E-STOP): expected
    idle_rearms: int = 0


class VirtualRigHandle:
    """A virtual rig process the TUI started (its addresses planned), shared by link and runs."""

    def __init__(self, conn: RigConnection, log_path: Path | None = None) -> None:
        self.conn = conn.planned()
        self.process = VirtualRigProcess(
            self.conn.virtual_hw_command(), log_path, self.conn.fifo_priority
        )
        self.log_path = log_path

    @property
    def connection(self) -> RigConnection:
        """How a client reaches this rig (``connect = True``; a virtual rig: wait for its ping)."""
        return replace(self.conn, connect=True, virtual=True)

    @property
    def pid(self) -> int:
        return self.process.proc.pid

    def alive(self) -> bool:
        return self.process.alive()

    def stop(self) -> None:
        self.process.stop()


class RigWorker:
    """Owns a backend in its own thread (see the module docstring)."""

    def __init__(
        self,
        conn: RigConnection,
        ctx: Context,
        description: str | None = None,
        serving: Any = None,
    ) -> None:
        self.conn = conn
        #: the virtual rig process behind ``conn`` (the TUI's, :class:`VirtualRigHandle`): if it
        #: exits, connecting stops at once with its last words (:meth:`RigLink.rig_exited`)
        self.serving = serving
        self.ctx = ctx
        self.description = description or conn.describe()
        self._jobs: queue.Queue[tuple[str, Callable[[Sampler], Any]]] = queue.Queue()
        self._stop = threading.Event()
        self._estop = threading.Event()
        self._lock = threading.Lock()
        self._snap = LiveSnapshot(description=self.description)
        self._times: deque[float] = deque(maxlen=200)
        self._last_rx = None
        self.link: RigLink | None = None
        self.sampler: Sampler | None = None
        self.cancel_job: Callable[[], None] | None = None
        self.opened = threading.Event()
        self.finished = threading.Event()
        #: the rig as found on connecting, before anything was written (DA outputs, watchdog)
        self.found = ""
        self.found_da: tuple[float, float] | None = None
        self.found_status: Any = None
        self.rt_report = "off"

    # -- UI side ---------------------------------------------------------------------------
    def snapshot(self) -> LiveSnapshot:
        with self._lock:
            snap = replace(self._snap)
        if self._last_rx is not None:
            snap.age_s = time.monotonic() - self._last_rx
        return snap

    def submit(self, title: str, job: Callable[[Sampler], Any]) -> None:
        """Run ``job(sampler)`` in the worker thread (after the current one)."""
        self._jobs.put((title, job))

    def estop(self) -> None:
        """Outputs to 0 V at the next exchange, cancel the running job."""
        self._estop.set()
        cancel = self.cancel_job
        if cancel is not None:
            cancel()

    def stop(self) -> None:
        self._stop.set()
        self.estop()

    # -- worker side -----------------------------------------------------------------------
    def _on_sample(self, s: Any, da: np.ndarray) -> None:
        now = time.monotonic()
        self._last_rx = now
        self._times.append(now)
        volts = np.asarray(s.volts, dtype=float)
        phys = {name: float(self.ctx.physical(name, volts[ch])) for name, ch in AD_CHANNELS.items()}
        if self._estop.is_set():
            self._do_estop()
        with self._lock:
            self._snap.volts = volts
            self._snap.physical = phys
            self._snap.da = (float(da[0]), float(da[1]))
            self._snap.status = s.status
            self._snap.seq = int(s.seq)
            self._snap.hw_time_s = float(s.hw_time_s)
            if len(self._times) > 1 and self._times[-1] > self._times[0]:
                self._snap.rate_hz = (len(self._times) - 1) / (self._times[-1] - self._times[0])

    def _do_estop(self) -> None:
        self._estop.clear()
        if self.sampler is not None:
            self.sampler.set_da((0.0, 0.0))
        if self.link is not None and self.link.backend is not None:
            with contextlib.suppress(Exception):
                self.link.backend.zero_outputs()
                if self.sampler is not None:
                    self.sampler.written = np.zeros(2)

    def _set(self, **kw: Any) -> None:
        with self._lock:
            for k, v in kw.items():
                setattr(self._snap, k, v)

    def _housekeeping(self, be: Any) -> None:
        peers = None
        bus = getattr(be, "_bus", None)
        if bus is not None and hasattr(bus, "peers"):
            with contextlib.suppress(Exception):
                peers = sorted(bus.peers)
        hb = getattr(be, "last_rig_heartbeat", None)
        hb_age = time.monotonic() - hb[0] if hb else None
        rig_da = None
        with contextlib.suppress(Exception):
            r = be.maintenance("read_da")
            rig_da = (float(r["da0"]), float(r["da1"]))
        stats = {}
        with contextlib.suppress(Exception):
            stats = dict(be.stats())
        self._set(peers=peers, heartbeat_age_s=hb_age, rig_da=rig_da, stats=stats)

    def _inspect(self, be: Any) -> None:
        """Read the rig's DA outputs and status as found, before writing anything."""
        with contextlib.suppress(Exception):
            r = be.maintenance("read_da")
            self.found_da = (float(r["da0"]), float(r["da1"]))
        with contextlib.suppress(Exception):
            be.request_sample(MONITOR_STEP_S if be.timing == "lockstep" else 1e-3)
            s = be.read_sample(0.5)
            if s is not None:
                self.found_status = s.status
        parts = []
        if self.found_da is not None:
            parts.append(f"DA {self.found_da[0]:+.3f} V {self.found_da[1]:+.3f} V")
        if self.found_status is not None:
            wd = (
                "timed out after the last command (0 V, as designed); re-armed"
                if self.found_status.watchdog_tripped
                else "ok"
            )
            parts.append(f"watchdog {wd}")
        if parts:
            when = time.strftime("%H:%M:%S")
            self.found = f"on connecting ({when}): " + ", ".join(parts)

    def _idle_cycle(self, be: Any) -> None:
        """One idle exchange: request a sample and read it; no DA command (the module docstring
        says why). A tripped watchdog is re-armed (it timed out on our last command, 0 V)."""
        sampler = self.sampler
        assert sampler is not None
        be.request_sample(MONITOR_STEP_S)
        s = be.read_sample(sampler.timeout_s)
        if s is None:
            sampler.misses += 1
            if sampler.misses >= sampler.max_misses:
                raise ProcedureError(f"{sampler.misses} samples missed in a row: is the rig there?")
            return
        sampler.misses = 0
        sampler.last = s
        self._on_sample(s, sampler.written)
        if s.status.watchdog_tripped:
            with contextlib.suppress(NotImplementedError):
                be.maintenance("rearm_watchdog")
            with self._lock:
                self._snap.idle_rearms += 1

    def _end_commanding(self, be: Any) -> None:
        """A job ended (or was cancelled): outputs to 0 V with a ZERO command, which the rig
        obeys whatever its watchdog says; from now on the link sends no DA command."""
        sampler = self.sampler
        assert sampler is not None
        sampler.set_da((0.0, 0.0))
        with contextlib.suppress(Exception):
            be.zero_outputs()
            sampler.written = np.zeros(2)

    def run(self) -> None:
        """The worker thread's body."""
        try:
            self.link = RigLink(self.conn, serving=self.serving)
            self.link.open()
            be = self.link.backend
            self._inspect(be)
            if be.timing == "realtime":
                self.rt_report = realtime_thread(30)  # this thread only, never the UI's
            self.sampler = Sampler(be, period_s=1e-3, listener=self._on_sample)
            with contextlib.suppress(NotImplementedError):
                be.maintenance("rearm_watchdog")  # tripped before we came: outputs are 0 V
            if self.found_da != (0.0, 0.0):
                be.zero_outputs()  # outputs found driven (or unknown): 0 V now
            self._idle_cycle(be)
            self._set(connected=True, error=None, timing=be.timing)
            self.opened.set()
            last_house = 0.0
            while not self._stop.is_set():
                if self._estop.is_set():
                    self._do_estop()
                try:
                    title, job = self._jobs.get_nowait()
                except queue.Empty:
                    job = None
                if job is not None:
                    self._set(job=title)
                    try:
                        job(self.sampler)
                    except ProcedureError as exc:
                        self._set(error=f"{title}: {exc}")
                    except Exception as exc:  # a job must never take the link down
                        self._set(error=f"{title}: {type(exc).__name__}: {exc}")
                    finally:
                        self.cancel_job = None
                        self._end_commanding(be)
                        self._set(job=None, watchdog_rearms=self.sampler.watchdog_rearms)
                    continue
                self._idle_cycle(be)
                time.sleep(MONITOR_STEP_S)  # lockstep: rig time at about the wall-clock rate
                now = time.monotonic()
                if now - last_house > 0.5:
                    last_house = now
                    self._housekeeping(be)
        except Exception as exc:
            self._set(error=f"{type(exc).__name__}: {exc}", connected=False)
        finally:
            self._set(connected=False)
            if self.link is not None:
                self.link.close()
            normal_thread()
            self.opened.set()
            self.finished.set()
