"""Command authority on the rig: the lease (virtual_hw.lease) in the server, with and without
message authentication (drivers.secoc)."""

from __future__ import annotations

import itertools
import threading
import time

import can
import pytest

from drivers import protocol as p
from drivers.backends.session import LoopSession
from drivers.card import volts_to_code
from drivers.secoc import FrameAuthenticator
from virtual_hw.lease import Lease
from virtual_hw.rig import VirtualRig
from virtual_hw.server import RigServer

_ids = itertools.count()
KEY = bytes(range(16))


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


@pytest.fixture(params=["plain", "secoc"])
def rig(request):
    channel = f"lease-test-{next(_ids)}"
    rig_bus = can.Bus(interface="virtual", channel=channel)
    loop_bus = can.Bus(interface="virtual", channel=channel)
    clock = Clock()
    auth = FrameAuthenticator(KEY) if request.param == "secoc" else None
    server = RigServer(VirtualRig(seed=1), rig_bus, mode="lockstep", lease=Lease(0.5, auth, clock))
    try:
        yield server, loop_bus, clock, auth
    finally:
        rig_bus.shutdown()
        loop_bus.shutdown()


def drain(bus: can.BusABC) -> list[p.Frame]:
    out, timeout = [], 0.05
    while (m := bus.recv(timeout)) is not None:
        out.append(p.decode(m))
        timeout = 0.01
    return out


def cycle(server: RigServer, loop: LoopSession, bus: can.BusABC, volts=(1.0, -0.5)) -> None:
    """One loop cycle of ``loop``: request, the two replies fed back, the DA command."""
    server.handle(loop.encode(loop.request(0.001)))
    msgs = []
    while (m := bus.recv(0.05)) is not None:
        msgs.append(m)
    for m in msgs:
        f = p.decode(m)
        if type(f) in (p.AdSampleFrame, p.SampleMeta):
            loop.feed(f, data=m.data)
    server.handle(loop.encode(loop.da_command(volts)))


def test_the_holder_commands_a_foreign_session_is_refused(rig):
    server, bus, _clock, auth = rig
    me = LoopSession(session=0x1111, auth=auth)
    cycle(server, me, bus)
    assert server.lease.holder == 0x1111
    assert server.rig.da_out == pytest.approx((1.0, -0.5), abs=5e-3)
    # another sender copies the counter of the last sample and commands 5 V
    for session in (0x2222, 0):
        foreign = p.DaCommand(me.last_done, (volts_to_code(5.0), volts_to_code(5.0)), 0, session)
        server.handle(p.encode(foreign))
    assert server.rig.da_out == pytest.approx((1.0, -0.5), abs=5e-3)
    assert server.lease.refused == 2 and server.rig.refused == 2
    # its RESYNC does not take the rig, its requests are not served (lockstep: no advance)
    t = server.rig.time_s
    server.handle(p.encode(p.SampleRequest(0, 1000, p.RequestFlag.RESYNC, 0x2222)))
    server.handle(p.encode(p.SampleRequest(5, 1000, 0, 0x2222)))
    assert drain(bus) == [] and server.rig.time_s == t
    # the next sample tells the loop how many frames the rig refused
    cycle(server, me, bus)
    assert me.rig_refused == 4 - 0  # counted from the loop's first sample on
    assert server.lease.refusals["leased_to_another"] == 1


def test_state_changing_maintenance_needs_the_lease(rig):
    server, bus, _clock, auth = rig
    q2 = server.rig.plant.q[1]
    # no lease: refused with not_leased, read-only ops answer anyone
    server.handle(p.encode(p.MaintenanceRequest(p.MaintOp.RESET_PLANT, 1, 1.0, 1, 0x3333)))
    server.handle(p.encode(p.MaintenanceRequest(p.MaintOp.PING, 0, 0.0, 2)))
    r1, r2 = drain(bus)
    assert r1.status == p.MaintStatus.NOT_LEASED and r2.ok
    assert server.rig.plant.q[1] == q2
    me = LoopSession(session=0x1111, auth=auth)
    cycle(server, me, bus)
    for op in (p.MaintOp.HOLD_JOINT, p.MaintOp.PRESS_GAUGE, p.MaintOp.SET_FAULT):
        server.handle(p.encode(p.MaintenanceRequest(op, 1, 1.0, 3, 0x3333)))
    replies = drain(bus)
    assert [r.status for r in replies] == [p.MaintStatus.NOT_LEASED] * 3
    assert not server.rig.bench_mode and not server.rig.faults.any(server.rig.step_count)
    # the holder's own request (signed when authentication is on) is carried out
    server.handle(me.encode(p.MaintenanceRequest(p.MaintOp.HOLD_JOINT, 1, 0.9, 4, me.session)))
    (rep,) = drain(bus)
    assert rep.ok and server.rig.bench_mode


def test_a_silent_holder_loses_the_lease_and_the_outputs_go_to_zero(rig):
    server, bus, clock, auth = rig
    me = LoopSession(session=0x1111, auth=auth)
    cycle(server, me, bus, volts=(3.0, 1.0))
    assert server.rig.da_out != (0.0, 0.0)
    # heartbeats keep it (wall time), however long between cycles
    for _ in range(5):
        clock.t += 0.4
        server.handle(me.encode(me.heartbeat()))
        assert not server.lease.expired()
    clock.t += 0.51
    assert server.lease.expired()
    server._end_lease("lost")  # what serve_forever does when it sees the expiry
    assert server.rig.da_out == (0.0, 0.0) and server.lease.holder == 0
    # and then its commands are refused until it claims the rig again
    server.handle(me.encode(me.da_command((2.0, 2.0))))
    assert server.rig.da_out == (0.0, 0.0)
    other = LoopSession(session=0x4444, auth=auth)
    cycle(server, other, bus, volts=(0.5, 0.5))
    assert server.lease.holder == 0x4444


def _serve_until(server: RigServer, done) -> None:
    """serve_forever in a thread until ``done()`` holds (10 s at most; the fake clock stands
    still meanwhile), then a few more passes of its loop, then stop."""
    t = threading.Thread(target=server.serve_forever)
    t.start()
    try:
        deadline = time.monotonic() + 10.0
        while not done() and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.05)
    finally:
        server.stop()
        t.join(5.0)
    assert not t.is_alive()


def test_the_rig_own_stall_does_not_end_the_lease_of_a_holder_whose_frames_wait(rig):
    """The rig process did not run for longer than the lease timeout while the holder went on
    sending: its frames wait in the socket and are read before the silence is judged."""
    server, bus, clock, auth = rig
    me = LoopSession(session=0x1111, auth=auth)
    cycle(server, me, bus, volts=(3.0, 1.0))
    clock.t += 0.4
    bus.send(me.encode(me.heartbeat()))  # sent while the rig was stalled ...
    clock.t += 0.4  # ... which it sees only now, 0.8 s after the holder's last frame it handled
    heartbeats = server.counts["loop_heartbeats"]
    _serve_until(server, lambda: server.counts["loop_heartbeats"] > heartbeats)
    assert server.counts["loop_heartbeats"] == heartbeats + 1  # it was read and handled ...
    assert server.lease.holder == 0x1111 and server.counts["leases_ended"] == 0  # ... in time
    # nothing waiting: the same silence ends the lease (outputs 0 V, test above)
    server._stop = False
    clock.t += 0.8
    _serve_until(server, lambda: server.counts["leases_ended"] > 0)
    assert server.lease.holder == 0 and server.counts["leases_ended"] == 1


def test_stopping_heartbeat_hands_the_lease_back(rig):
    server, bus, _clock, auth = rig
    me = LoopSession(session=0x1111, auth=auth)
    cycle(server, me, bus)
    server.handle(me.encode(me.heartbeat(p.HeartbeatState.STOPPING)))
    assert server.lease.holder == 0 and server.rig.da_out == (0.0, 0.0)
    cycle(server, LoopSession(session=0x5555, auth=auth), bus)
    assert server.lease.holder == 0x5555


def test_a_replayed_resync_is_refused(rig):
    server, bus, _clock, auth = rig
    me = LoopSession(session=0x1111, auth=auth)
    resync = me.encode(me.request(0.0))
    server.handle(resync)
    server.handle(resync)  # the probe again (its reply was lost): the same sample again
    replies = drain(bus)
    assert len(replies) == 4 and replies[:2] == replies[2:]
    assert me.feed(replies[0]) is None and me.feed(replies[1]) is not None
    cycle(server, me, bus)
    refused = server.lease.refused
    server.handle(resync)  # a replay once the loop ran on
    assert drain(bus) == [] and server.lease.refused == refused + 1


def test_with_authentication_a_copied_session_is_not_enough():
    channel = f"lease-test-{next(_ids)}"
    rig_bus = can.Bus(interface="virtual", channel=channel)
    loop_bus = can.Bus(interface="virtual", channel=channel)
    try:
        auth = FrameAuthenticator(KEY)
        server = RigServer(VirtualRig(seed=1), rig_bus, mode="lockstep", lease=Lease(0.5, auth))
        me = LoopSession(session=0x1111, auth=auth)
        cycle(server, me, loop_bus)
        applied = server.rig.da_out
        wrong_key = LoopSession(session=0x1111, auth=FrameAuthenticator(bytes(16)))
        wrong_key.seq, wrong_key.last_done = me.seq, me.last_done
        wrong_key._done_seq = me._done_seq
        wrong_key._sent_command = True
        copied = wrong_key.encode(wrong_key.da_command((5.0, 5.0)))
        server.handle(copied)
        unsigned = p.encode(p.DaCommand(me.last_done, (4000, 4000), 0, 0x1111))
        server.handle(unsigned)
        assert server.rig.da_out == applied
        assert server.lease.refusals["bad_mac"] == 2
        # a recorded command of the loop replayed 16 cycles later (the same 4-bit counter)
        # fails its freshness: the rig knows the full request number
        old = me.encode(me.da_command((2.0, 2.0)))
        for _ in range(16):
            cycle(server, me, loop_bus, volts=(1.5, 1.5))
        assert p.decode(old).counter == me.last_done
        server.rig.apply_da((0.0, 0.0))  # so that a replay that got through would show
        server._da_done = False
        server.handle(old)
        assert server.rig.da_out == (0.0, 0.0)
        assert server.lease.refusals["bad_mac"] == 3
        # the MAINT ops: the session field is the MAC, so a copied session is refused too
        server.handle(p.encode(p.MaintenanceRequest(p.MaintOp.SET_FAULT, 1, 1.0, 5, 0x1111)))
        (rep,) = [f for f in drain(loop_bus) if type(f) is p.MaintenanceReply]
        assert rep.status == p.MaintStatus.NOT_LEASED
    finally:
        rig_bus.shutdown()
        loop_bus.shutdown()
