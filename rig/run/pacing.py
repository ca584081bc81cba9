"""Pacing of the real-time loop on absolute deadlines (DESIGN section 3): sleep, spin the last
``spin_us``, and skip the ticks whose deadlines have passed instead of bursting to catch up."""

from __future__ import annotations

import time


class DeadlineClock:
    """Absolute deadlines ``t0 + k * period`` on ``time.perf_counter_ns``; sleep, then spin."""

    def __init__(self, period_s: float, spin_us: float = 200.0) -> None:
        self.period_ns = round(period_s * 1e9)
        self.spin_ns = round(max(0.0, spin_us) * 1e3)
        self.t0_ns = 0
        self.tick = 0

    def start(self, t0_ns: int | None = None) -> None:
        self.t0_ns = time.perf_counter_ns() if t0_ns is None else t0_ns
        self.tick = 0

    def deadline_ns(self, tick: int | None = None) -> int:
        return self.t0_ns + (self.tick if tick is None else tick) * self.period_ns

    def wait(self) -> int:
        """Wait for the current tick's deadline; returns the wake-up time [ns]."""
        target = self.deadline_ns()
        now = time.perf_counter_ns()
        remaining = target - now - self.spin_ns
        if remaining > 0:
            time.sleep(remaining * 1e-9)
        now = time.perf_counter_ns()
        while now < target:
            now = time.perf_counter_ns()
        return now

    def advance(self, now_ns: int) -> int:
        """Move to the next tick whose deadline is still ahead; returns the ticks skipped."""
        nxt = self.tick + 1
        if now_ns >= self.deadline_ns(nxt):
            first_future = (now_ns - self.t0_ns) // self.period_ns + 1
            skipped = int(first_future - nxt)
            self.tick = int(first_future)
            return skipped
        self.tick = nxt
        return 0
