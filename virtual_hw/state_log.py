"""What changed in the virtual rig's state, said once in its log: the watchdog's transitions, the
bench (joints held or spun, the gauge load) and the injected faults."""

from __future__ import annotations

import logging

from virtual_hw.rig import VirtualRig
from virtual_hw.watchdog import WatchdogState

__all__ = ["StateLog"]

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
