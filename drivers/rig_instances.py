"""Which rigs a node hears on its bus, by the ``instance`` of their RIG_HEARTBEATs.

Every rig process draws an instance number as it starts (:func:`draw_instance`) and sends it in
each RIG_HEARTBEAT (``drivers/rig.dbc``). On a real CAN bus two nodes sending the same ids would
collide in arbitration and show as bus errors; on udp_multicast or Zenoh nothing collides, and a
second rig on the same channel (a second ``virtual-hw`` started by mistake, a rig left running)
answers every request and obeys every command as well. Its samples are taken for the first
one's, and the loop's commands drive both arms.

:class:`RigInstances` tells that from a rig that restarted: one instance's heartbeats followed by
another's is a restart; an instance heard again after another one was heard is two rigs alive.
Instance 0 means "not said" (a rig that does not name itself) and is never counted.
"""

from __future__ import annotations

import secrets

__all__ = ["RigInstances", "draw_instance"]


def draw_instance() -> int:
    """A rig process's instance number, 1..65535, from the OS's random source (not the rig's
    seed: two rigs started with the same seed must still differ)."""
    return secrets.randbelow(0xFFFF) + 1


class RigInstances:
    """The rig instances heard, in the order their heartbeats came."""

    def __init__(self) -> None:
        self.current: int | None = None  # the instance of the last heartbeat
        self._before: set[int] = set()  # instances heard before the current one
        self.conflict: tuple[int, int] | None = None  # two instances both alive

    def heard(self, instance: int) -> tuple[int, int] | None:
        """Take one heartbeat's instance; returns the pair (the other, this one) once two rigs'
        heartbeats have interleaved (and from then on), else None."""
        if instance and instance != self.current:
            if instance in self._before and self.current is not None:
                self.conflict = self.conflict or (self.current, instance)
            if self.current is not None:
                self._before.add(self.current)
            self.current = instance
        return self.conflict

    @staticmethod
    def describe(pair: tuple[int, int]) -> str:
        """``"rig instances 3f2a and 91c0"``."""
        return f"rig instances {pair[0]:04x} and {pair[1]:04x}"
