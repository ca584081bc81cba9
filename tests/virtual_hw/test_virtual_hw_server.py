"""RigServer in-process on python-can's ``virtual`` bus: sequence rules, bad input, frame faults."""

from __future__ import annotations

import dataclasses
import itertools
import math
import threading
import time

import can
import numpy as np
import pytest

from drivers import e2e
from drivers import protocol as p
from drivers.card import CODE_ZERO, volts_to_code
from virtual_hw.rig import VirtualRig
from virtual_hw.server import RigServer

_ids = itertools.count()


@pytest.fixture
def setup():
    channel = f"vhw-test-{next(_ids)}"
    rig_bus = can.Bus(interface="virtual", channel=channel)
    loop_bus = can.Bus(interface="virtual", channel=channel)
    rig = VirtualRig(seed=1)
    server = RigServer(rig, rig_bus, mode="lockstep")
    try:
        yield server, loop_bus
    finally:
        rig_bus.shutdown()
        loop_bus.shutdown()


def frames(bus: can.BusABC, timeout: float = 0.05) -> list:
    out = []
    while (m := bus.recv(timeout)) is not None:
        out.append(p.decode(m))
        timeout = 0.01
    return out


#: the lease session of the loop these tests play (the authority rules: test_virtual_hw_lease.py)
SESSION = 0x1234


def send(server: RigServer, frame) -> None:
    """Hand ``frame`` to the server as if from the loop of :data:`SESSION`."""
    if (
        isinstance(frame, p.SampleRequest | p.DaCommand | p.MaintenanceRequest)
        and not frame.session
    ):
        frame = dataclasses.replace(frame, session=SESSION)
    server.handle(p.encode(frame))


def da(counter: int, volts=(-1.0, 0.5), flags: int = 0) -> p.DaCommand:
    return p.DaCommand(counter, (volts_to_code(volts[0]), volts_to_code(volts[1])), flags)


def test_lockstep_resync_asked_again_is_served_once(setup):
    """A loop that did not get its first sample in time sends the same RESYNC request again
    (drivers.backends.session): the rig answers the same sample and advances the plant once."""
    server, loop = setup
    first = p.SampleRequest(0, 1000, p.RequestFlag.RESYNC)
    send(server, first)
    reply = frames(loop)
    send(server, first)
    assert frames(loop) == reply
    assert server.rig.time_s == pytest.approx(1e-3) and server.counts["retransmitted"] == 1
    send(server, da(0))
    send(server, p.SampleRequest(1, 1000))
    (_, meta) = frames(loop)
    assert meta.hw_time_us == 2000
    # once the loop has run on, its RESYNC again is a replay: refused, no sample, no advance
    send(server, first)
    assert frames(loop) == [] and server.lease.refusals == {"resync_replayed": 1}
    assert server.rig.time_s == pytest.approx(2e-3)


def test_lockstep_probe_asked_again_after_its_lease_lapsed_is_served_once(setup):
    """A loop whose rig started late: the rig answered the timing probe after the loop had
    given up on that attempt, and the lease lapsed while the loop waited to try again
    (rig.connection.backends.open_backend keeps the session). The same probe then gets the same
    sample, the plant advanced once and one noise draw: the lockstep run is the run of a prompt
    rig (a fresh sample here shifted every sample of the run by one)."""
    server, loop = setup
    probe = p.SampleRequest(0, 0, p.RequestFlag.RESYNC)
    send(server, probe)
    reply = frames(loop)
    server._end_lease("lost: no frame from it (test)")
    assert not server.lease.holder
    send(server, probe)
    assert frames(loop) == reply
    assert server.counts["samples"] == 1 and server.counts["retransmitted"] == 1
    assert server.lease.holder == SESSION
    # another session never gets that sample: a lease of its own, a sample of its own
    send(server, dataclasses.replace(probe, session=0x0BAD))
    assert frames(loop) == []  # leased to SESSION: refused
    server._end_lease("handed back (test)")
    send(server, dataclasses.replace(probe, session=0x0BAD))
    assert server.counts["samples"] == 2 and server.counts["retransmitted"] == 1
    send(server, p.SampleRequest(1, 1000, session=0x0BAD))
    (_, meta) = frames(loop)[-2:]
    assert meta.counter == 1 and meta.hw_time_us == 1000


def test_lockstep_request_reply_and_counters(setup):
    server, loop = setup
    send(server, p.SampleRequest(0, 1000, p.RequestFlag.RESYNC))
    ad, meta = frames(loop)
    assert type(ad) is p.AdSampleFrame and type(meta) is p.SampleMeta
    assert ad.counter == meta.counter == 0
    assert meta.lockstep and meta.hw_time_us == 1000 and meta.rx_errors == 0
    # repeated (the loop lost the reply and asks again): the same sample, no advance, no error
    send(server, p.SampleRequest(0, 1000))
    assert frames(loop) == [ad, meta]
    assert server.rig.rx_errors == 0 and server.rig.time_s == pytest.approx(1e-3)
    assert server.counts["retransmitted"] == 1
    send(server, p.SampleRequest(3, 1000))  # jump: counted, but served
    (ad, meta) = frames(loop)
    assert meta.counter == 3 and meta.rx_errors == 1 and meta.hw_time_us == 2000
    server.mode = "realtime"  # in real time a repeat is an error (the sample would be stale)
    send(server, p.SampleRequest(3, 1000))
    assert frames(loop) == [] and server.rig.rx_errors == 2


def test_da_must_answer_the_last_sample_once(setup):
    server, loop = setup
    rig = server.rig
    send(server, p.SampleRequest(5, 1000, p.RequestFlag.RESYNC))
    frames(loop)
    send(server, da(4))  # stale
    send(server, da(7))  # jump
    assert rig.da_out == (0.0, 0.0) and rig.rx_errors == 2
    send(server, da(5, flags=p.DaFlag.ARM))
    assert rig.da_out == pytest.approx((-1.0, 0.5), abs=0.005)
    send(server, da(5, volts=(2.0, 2.0)))  # repeated
    assert rig.da_out == pytest.approx((-1.0, 0.5), abs=0.005) and rig.rx_errors == 3
    send(server, p.DaCommand(2, (CODE_ZERO + 100, CODE_ZERO), p.DaFlag.ZERO))  # ZERO: always
    assert rig.da_out == (0.0, 0.0) and rig.rx_errors == 3


def test_bad_frames_are_counted_and_ignored(setup):
    server, loop = setup
    rig = server.rig
    send(server, p.SampleRequest(0, 1000, p.RequestFlag.RESYNC))  # this loop holds the lease
    assert len(frames(loop)) == 2
    bad = [
        can.Message(arbitration_id=0x123, data=b"\x01", is_extended_id=False),  # unknown id
        can.Message(arbitration_id=p.DA_COMMAND_ID, data=b"\x00" * 3, is_extended_id=False),
        can.Message(arbitration_id=p.SAMPLE_REQUEST_ID, data=b"\xff" * 5, is_extended_id=False),
        can.Message(arbitration_id=p.MAINT_REQUEST_ID, data=b"\xee" * 8, is_extended_id=False),
        can.Message(arbitration_id=0x100, data=b"\x00" * 5, is_extended_id=True),
        can.Message(arbitration_id=0x100, is_remote_frame=True, dlc=5, is_extended_id=False),
    ]
    for m in bad:
        server.handle(m)
    assert rig.rx_errors == len(bad)
    # a decodable maintenance request with a bad index is answered BAD_INDEX and counted
    send(server, p.MaintenanceRequest(p.MaintOp.HOLD_JOINT, 9, 1.0, tag=7))
    (rep,) = frames(loop)
    assert rep.status == p.MaintStatus.BAD_INDEX and rep.tag == 7
    assert rig.rx_errors == len(bad) + 1
    # rig->loop frames on the bus (looped back) are echoes, not errors
    send(server, p.AdSampleFrame(0, (0, 0, 0, 0, 0)))
    send(server, p.Heartbeat(1, p.HeartbeatState.RUNNING, "rig"))
    assert rig.rx_errors == len(bad) + 1 and server.counts["echoes"] == 2


def test_maintenance_round_trip(setup):
    server, loop = setup
    send(server, p.SampleRequest(0, 0, p.RequestFlag.RESYNC))  # claim the lease (step 0)
    assert len(frames(loop)) == 2
    send(server, p.MaintenanceRequest(p.MaintOp.HOLD_JOINT, 1, 0.8, tag=1))
    send(server, p.MaintenanceRequest(p.MaintOp.READ_TRUE, p.ReadTrueIndex.Q2, 0.0, tag=2))
    send(server, p.MaintenanceRequest(p.MaintOp.PING, 0, 0.0, tag=3))
    r1, r2, r3 = frames(loop)
    assert r1.ok and r2.ok and r3.ok
    assert r2.value == pytest.approx(0.8) and (r1.tag, r2.tag, r3.tag) == (1, 2, 3)
    send(server, p.SampleRequest(1, 1000))
    _, meta = frames(loop)
    assert meta.bench_mode


def test_frame_faults_drop_corrupt_delay(setup):
    server, loop = setup
    rig = server.rig
    rig.inject_fault("drop", 1.0)
    send(server, p.SampleRequest(0, 1000, p.RequestFlag.RESYNC))
    assert frames(loop) == []
    assert server.counts["dropped_samples"] == 1
    rig.clear_faults()
    rig.inject_fault("corrupt", 1.0)
    # the same rig without the server: what the reply would have been
    ref = VirtualRig(seed=1)
    ref.lockstep = True
    ref.advance(1e-3)
    ref.sample()
    ref.inject_fault("corrupt", 1.0)
    ref.advance(1e-3)
    codes, t, status = ref.sample()
    clean_ad = p.encode(p.AdSampleFrame(1, tuple(int(c) for c in codes))).data
    clean_meta = p.encode(p.SampleMeta(1, status.flags, round(t * 1e6), 0)).data
    clean = [clean_ad, e2e.seal_sample_meta(clean_ad, clean_meta, SESSION)]
    send(server, p.SampleRequest(1, 1000))
    msgs = []
    while (m := loop.recv(0.05)) is not None:
        msgs.append(m)
    assert len(msgs) == 2 and server.counts["corrupted_samples"] == 1
    flipped = sum(
        bin(a ^ b).count("1")
        for m, c in zip(msgs, clean, strict=True)
        for a, b in zip(m.data, c, strict=True)
    )
    assert flipped == 1
    rig.clear_faults()
    rig.inject_fault("delay", 30.0)
    server._t0 = time.monotonic()
    send(server, p.SampleRequest(2, 1000))
    assert loop.recv(0.005) is None  # held back
    time.sleep(0.04)
    server._flush_delayed(server.now_s())
    assert len(frames(loop)) == 2


@pytest.mark.realtime
def test_serve_forever_heartbeats_and_stops_with_zero_outputs(setup):
    server, loop = setup
    server.rig.apply_da((-2.0, 1.0))
    t = threading.Thread(target=server.serve_forever)
    t.start()
    try:
        time.sleep(0.35)
    finally:
        server.stop()
        t.join(2.0)
    assert not t.is_alive()
    got = frames(loop)
    hbs = [f for f in got if type(f) is p.Heartbeat]
    assert len(hbs) >= 3
    assert hbs[-1].state == p.HeartbeatState.STOPPING
    assert server.rig.da_out == (0.0, 0.0)


@pytest.mark.realtime
def test_realtime_mode_follows_the_wall_clock(setup):
    server, loop = setup
    server.mode = "realtime"
    server.rig.lockstep = False
    t = threading.Thread(target=server.serve_forever)
    t.start()
    try:
        # serving once its first heartbeat is out; then let its clock run 0.3 s (its own clock:
        # however late this thread or the server's got the CPU)
        assert loop.recv(5.0) is not None
        while server.now_s() < 0.3:
            time.sleep(0.01)
        t_sent = server.now_s()
        loop.send(p.encode(p.SampleRequest(0, 0, p.RequestFlag.RESYNC, SESSION)))
        deadline = time.monotonic() + 5.0
        meta = None
        while meta is None and time.monotonic() < deadline:
            m = loop.recv(0.1)
            if m is not None and m.arbitration_id == p.SAMPLE_META_ID:
                meta = p.decode(m)
    finally:
        server.stop()
        t.join(2.0)
    assert meta is not None and not meta.lockstep
    # the plant integrated on its own clock meanwhile (step_us = 0: lockstep would say 0)
    assert meta.hw_time_us * 1e-6 >= t_sent - 2e-3 >= 0.25


def test_garbage_on_the_carrier_never_stalls_the_rig(monkeypatch):
    """Datagrams the carrier cannot decode are counted and the next frame is read at once."""
    import virtual_hw.server as server_mod
    from virtual_hw.rig import VirtualRig
    from virtual_hw.server import RigServer

    sleeps: list[float] = []
    monkeypatch.setattr(server_mod.time, "sleep", lambda s: sleeps.append(s))

    class GarbageBus:
        channel_info = "garbage"

        def __init__(self, n: int) -> None:
            self.n = n

        def recv(self, timeout=None):
            if self.n == 0:
                server.stop()
                return None
            self.n -= 1
            raise ValueError("unpack(b) received extra data")  # what msgpack raises on garbage

        def send(self, msg, timeout=None):
            pass

    server = RigServer(VirtualRig(seed=1), GarbageBus(500), mode="lockstep")
    server.serve_forever()
    assert server.errors["carrier"] == 500
    assert sleeps == []


def _lockstep_run(first_request_delay_s: float) -> list:
    """20 lockstep cycles of CanBackend against a served rig (seed 1); the rig busy for
    ``first_request_delay_s`` when the loop's first request (the timing probe) comes."""
    from drivers.backends.can_backend import CanBackend

    channel = f"vhw-exact-{next(_ids)}"
    rig_bus = can.Bus(interface="virtual", channel=channel)
    server = RigServer(VirtualRig(seed=1), rig_bus, mode="lockstep")
    handle, delayed = server.handle, []

    def busy_at_first(msg: can.Message) -> None:
        if not delayed and msg.arbitration_id == p.SAMPLE_REQUEST_ID:
            delayed.append(msg)
            time.sleep(first_request_delay_s)  # meanwhile the loop asks again
        handle(msg)

    server.handle = busy_at_first
    t = threading.Thread(target=server.serve_forever)
    t.start()
    try:
        backend = CanBackend(interface="virtual", channel=channel, timing="lockstep", heartbeat_s=0)
        with backend:
            out = []
            for k in range(20):
                backend.request_sample(0.001)
                s = backend.read_sample(2.0)
                out.append((s.hw_time_s, list(s.codes)))
                backend.write_da(np.array([0.5 * math.sin(k), -0.2]))
            stats = backend.stats()
    finally:
        server.stop()
        t.join(5.0)
        rig_bus.shutdown()
    return out, stats, dict(server.counts)


@pytest.mark.realtime
def test_lockstep_is_exact_when_the_rig_is_slow_to_answer_the_first_request():
    """A rig that answers the loop's first request late gets it again (the probe is re-sent):
    it serves it once, so the run is the run of a prompt rig, sample for sample."""
    prompt, _, _ = _lockstep_run(0.0)
    slow, _, counts = _lockstep_run(0.4)
    assert counts.get("retransmitted", 0) >= 1  # the probe it was sent again
    assert slow == prompt
