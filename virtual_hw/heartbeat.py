"""The virtual rig's RIG_HEARTBEAT (``drivers/rig.dbc``): the state it reports, its counter, the
instance number this process drew as it started (``drivers.rig_instances``), and the other
rigs' instances heard on the same bus."""

from __future__ import annotations

from drivers import protocol as p
from drivers.rig_instances import draw_instance
from virtual_hw.rig import VirtualRig
from virtual_hw.watchdog import WatchdogState

__all__ = ["RigHeartbeat", "heartbeat_state"]


def heartbeat_state(rig: VirtualRig, requested: bool) -> p.HeartbeatState:
    """FAULT (watchdog tripped or a fault injected), BENCH, INIT (no sample requested yet),
    RUNNING (watchdog armed: commands flowing) or IDLE."""
    if rig.watchdog.tripped or rig.faults.any(rig.step_count):
        return p.HeartbeatState.FAULT
    if rig.bench_mode:
        return p.HeartbeatState.BENCH
    if not requested:
        return p.HeartbeatState.INIT
    if rig.watchdog.state == WatchdogState.ARMED:
        return p.HeartbeatState.RUNNING
    return p.HeartbeatState.IDLE


class RigHeartbeat:
    """One rig process's heartbeats."""

    def __init__(self, instance: int | None = None) -> None:
        self.instance = draw_instance() if instance is None else instance
        self.counter = 0
        self.others: set[int] = set()  # other rigs' instances heard on the bus

    def next(self, state: int, lease_holder: int) -> p.Heartbeat:
        """The next heartbeat (counter + 1)."""
        self.counter = p.next_counter(self.counter)
        return p.Heartbeat(self.counter, int(state), "rig", lease_holder, 0, self.instance)

    def stopping(self) -> p.Heartbeat:
        """The last heartbeat, on exit (no lease: the outputs are at 0 V)."""
        return p.Heartbeat(self.counter, p.HeartbeatState.STOPPING, "rig", 0, 0, self.instance)

    def other_rig(self, instance: int) -> bool:
        """Whether ``instance`` (of a RIG_HEARTBEAT heard) is another rig heard for the first
        time (0, "not said", and this rig's own echo are not)."""
        if instance in (0, self.instance) or instance in self.others:
            return False
        self.others.add(instance)
        return True
