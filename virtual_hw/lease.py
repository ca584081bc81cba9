"""The rig's command authority: one lease holder commands it (``drivers/rig.dbc``).

A loop (or a maintenance tool) claims the rig with the RESYNC SAMPLE_REQUEST of a random session
id. While that session holds the lease the rig obeys SAMPLE_REQUEST, DA_COMMAND and the
state-changing MAINT ops only from it; ping, read_da and read_true answer anyone. The lease is
held while the holder's frames keep coming (its LOOP_HEARTBEAT, sent from its own thread, keeps it
in wall time) and lost after ``timeout_s`` of silence; whoever drives the rig then puts its
outputs to 0 V. A new session may claim the rig only when no lease is held.

With a :class:`drivers.secoc.FrameAuthenticator` every such frame must also carry the right MAC
for its freshness value, which this class keeps: the holder's request number (the 4-bit counter
is its truncated value), the number of the request a DA_COMMAND answers, the heartbeat number.

Every refusal is counted in :attr:`Lease.refused` (reported, modulo 64, in SAMPLE_META
``refused``) and by kind in :attr:`Lease.refusals`; heartbeats of other sessions (a second loop
that waits) are only counted in ``refusals["foreign_heartbeat"]``.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable

from drivers import protocol as p
from drivers.secoc import FrameAuthenticator

__all__ = ["DEFAULT_LEASE_TIMEOUT_S", "Lease"]

#: wall time [s] without a frame from the holder after which its lease is lost
DEFAULT_LEASE_TIMEOUT_S = 0.5
_RESYNC = int(p.RequestFlag.RESYNC)  # a plain int: an IntFlag operation costs a microsecond


class Lease:
    """Who may command the rig now (see the module docstring).

    :param timeout_s: silence [s, wall time] after which the holder loses the lease.
    :param auth: verify MACs with this (message authentication on), else none.
    :param clock: wall clock [s] (``time.monotonic``).
    """

    def __init__(
        self,
        timeout_s: float = DEFAULT_LEASE_TIMEOUT_S,
        auth: FrameAuthenticator | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not timeout_s > 0:
            raise ValueError(f"lease timeout_s = {timeout_s!r} must be > 0")
        self.timeout_s = float(timeout_s)
        self.auth = auth
        self.clock = clock
        self.holder = 0  # session id holding the lease, 0 = none
        self.cycle = 0  # holder's request number of the last accepted SAMPLE_REQUEST
        self._counter = 0  # its 4-bit counter
        self._served = False  # a request after the RESYNC was accepted
        self._heartbeat = 0  # holder's heartbeat number last accepted
        self._last_maint: tuple[int, int, int] | None = None
        self._seen = 0.0  # wall time of the holder's last accepted frame
        self.refused = 0
        self.refusals: Counter[str] = Counter()
        self.grants = 0

    # -- state ---------------------------------------------------------------------------------
    @property
    def held(self) -> bool:
        return self.holder != 0

    def expired(self, now: float | None = None) -> bool:
        """Whether a held lease has gone silent for longer than ``timeout_s``."""
        t = self.clock() if now is None else now
        return self.holder != 0 and t - self._seen > self.timeout_s

    def silence_s(self, now: float | None = None) -> float:
        """Wall time [s] since the holder's last accepted frame."""
        return (self.clock() if now is None else now) - self._seen

    def release(self) -> int:
        """Drop the lease (expired or handed back); returns the session that held it."""
        old, self.holder = self.holder, 0
        self._last_maint = None
        return old

    def _refuse(self, kind: str) -> bool:
        self.refused += 1
        self.refusals[kind] += 1
        return False

    def _mac_ok(self, fid: int, data: bytes | bytearray, freshness: int) -> bool:
        auth = self.auth
        return auth is None or auth.verify(fid, data, freshness)

    # -- frames --------------------------------------------------------------------------------
    def admit_request(self, req: p.SampleRequest, data: bytes | bytearray) -> bool:
        """Whether to serve this SAMPLE_REQUEST; a RESYNC from a new session claims a free rig
        (a lease that expired is free). Returns False (counted) when refused."""
        now = self.clock()
        if self.holder and now - self._seen > self.timeout_s:
            self.release()
        resync = bool(req.flags & _RESYNC)
        if resync:
            if req.session == 0:
                return self._refuse("no_session")
            if self.holder and req.session != self.holder:
                return self._refuse("leased_to_another")
            if self.holder and self._served:
                # the holder's RESYNC once it has run on: a replayed frame, or a second loop
                # that drew the same session id
                return self._refuse("resync_replayed")
            if not self._mac_ok(p.SAMPLE_REQUEST_ID, data, 0):
                return self._refuse("bad_mac")
            if self.holder != req.session:
                self.grants += 1
            self.holder = req.session
            self.cycle = 0
            self._counter = req.counter
            self._served = False
            self._heartbeat = 0
            self._last_maint = None
            self._seen = now
            return True
        if not self.holder or req.session != self.holder:
            return self._refuse("not_holder")
        d = p.counter_delta(req.counter, self._counter)
        fresh = self.cycle + d  # d = 0: a repeat, refused by the server's sequence rules
        if not self._mac_ok(p.SAMPLE_REQUEST_ID, data, fresh):
            return self._refuse("bad_mac")
        if d == 0:
            return True
        self.cycle = fresh
        self._counter = req.counter
        self._served = True
        self._seen = now
        return True

    def admit_command(self, cmd: p.DaCommand, data: bytes | bytearray) -> bool:
        """Whether this DA_COMMAND comes from the holder (with a good MAC for the request it
        answers). Returns False (counted) when refused."""
        if not self.holder or cmd.session != self.holder:
            return self._refuse("not_holder")
        fresh = self.cycle - ((self._counter - cmd.counter) & 0xF)
        if not self._mac_ok(p.DA_COMMAND_ID, data, fresh):
            return self._refuse("bad_mac")
        self._seen = self.clock()
        return True

    def admit_heartbeat(self, hb: p.Heartbeat, data: bytes | bytearray) -> bool:
        """Whether this LOOP_HEARTBEAT is the holder's (it then keeps the lease alive)."""
        if not self.holder or hb.session != self.holder:
            self.refusals["foreign_heartbeat"] += 1
            return False
        d = p.counter_delta(hb.counter, self._heartbeat)
        fresh = self._heartbeat + (d if d else 16)
        if not self._mac_ok(p.LOOP_HEARTBEAT_ID, data, fresh):
            return self._refuse("bad_mac")
        self._heartbeat = fresh
        self._seen = self.clock()
        return True

    def admit_maintenance(self, req: p.MaintenanceRequest, data: bytes | bytearray) -> bool:
        """Whether to carry out this MAINT_REQUEST: read-only ops always; the others only from
        the holder (with authentication: a good MAC in place of the session, over the holder's
        last request number, and not a repeat of the last one accepted)."""
        if req.op in p.READ_ONLY_OPS:
            return True
        if not self.holder:
            return self._refuse("maintenance_not_leased")
        if self.auth is None:
            if req.session != self.holder:
                return self._refuse("maintenance_not_holder")
        else:
            key = (req.op, req.tag, self.cycle)
            if not self.auth.verify_maintenance(data, self.holder, self.cycle):
                return self._refuse("bad_mac")
            if key == self._last_maint:
                return self._refuse("maintenance_replayed")
            self._last_maint = key
        self._seen = self.clock()
        return True
