"""What the virtual rig says in its log: the changes of its state, once each (the watchdog's
transitions, the bench: joints held or spun, the gauge load; the injected faults), and counts
that keep growing (bad input, refused frames, its own pauses): the first, then at most one line
a second."""

from __future__ import annotations

import logging
import math
import time

from virtual_hw.rig import VirtualRig
from virtual_hw.watchdog import WatchdogState

__all__ = ["CountLog", "StateLog"]

log = logging.getLogger("virtual_hw")  # the rig process's log, as the server's

_JOINT_MODES = ("free", "held", "spun")


class StateLog:
    """Log the changes of a :class:`VirtualRig`'s watchdog, bench and fault state since the
    last :meth:`update` (nothing when nothing changed; nothing at the first call)."""

    def __init__(self) -> None:
        self._state: tuple | None = None

    def update(self, rig: VirtualRig) -> None:
        f = rig.faults
        state = (
            rig.watchdog.state,
            rig.bench_mode,
            tuple(rig.plant.mode),
            rig.press_load,
            f.drop_share,
            f.delay_ms,
            f.corrupt_share,
            tuple(sorted(f.stuck)),
            tuple(sorted(f.disconnected)),
            f.amplifier,
            f.burst_active(rig.step_count),
        )
        old, self._state = self._state, state
        if old is None or old == state:
            return
        if old[0] != state[0]:
            tripped = state[0] == WatchdogState.TRIPPED
            at = rig.watchdog.tripped_at_step if tripped else rig.step_count
            log.info(
                "watchdog %s -> %s at t = %.4f s%s",
                old[0].name,
                state[0].name,
                (at if at is not None else rig.step_count) * rig.step_s,
                " (outputs 0 V until re-armed)" if tripped else "",
            )
        if old[1:4] != state[1:4]:
            log.info(
                "bench: joints %s, gauge load %.3f N",
                f"{_JOINT_MODES[state[2][0]]}/{_JOINT_MODES[state[2][1]]}",
                state[3],
            )
        if old[4:] != state[4:]:
            log.info(
                "faults: drop %.2f, delay %.1f ms, corrupt %.2f, stuck %s, disconnected %s, "
                "amplifier %s, noise burst %s",
                *state[4:],
            )


class CountLog:
    """When to log a count that keeps growing: its first, then at most once per ``period_s`` [s]
    of wall time while it grew since the last line logged."""

    def __init__(self, period_s: float = 1.0) -> None:
        self.period_s = float(period_s)
        self._logged = 0  # the count at the last line logged
        self._at = -math.inf  # wall time [s] of that line

    def due(self, total: int) -> tuple[int, float] | None:
        """None if no line is due for ``total``; else (the growth since the last line, the wall
        time since it [s]), and that line counts as logged."""
        now = time.monotonic()
        if total == 1 or (now - self._at >= self.period_s and total > self._logged):
            since = (total - self._logged, now - self._at)
            self._logged, self._at = total, now
            return since
        return None
