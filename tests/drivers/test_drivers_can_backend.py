"""drivers.backends.can_backend vs a scripted peer over python-can's in-process `virtual` bus."""

from __future__ import annotations

import itertools
import math
import random
import threading
import time
import uuid

import can
import numpy as np
import pytest
from drivers_peer import ScriptedRig, codes_for

from drivers import protocol as p
from drivers.backends import BackendError, load_backend
from drivers.backends.can_backend import CanBackend
from drivers.backends.carrier import free_udp_multicast_config
from drivers.backends.session import MaintenanceError
from drivers.card import code_to_volts, volts_to_code
from drivers.errors import RigConflictError, TimingMismatchError


@pytest.fixture
def channel():
    return f"drivers-test-{uuid.uuid4().hex[:8]}"


@pytest.fixture
def rig(channel):
    bus = can.Bus(interface="virtual", channel=channel)
    r = ScriptedRig(bus).start()
    try:
        yield r
    finally:
        r.stop()
        bus.shutdown()


@pytest.fixture
def backend(channel, rig):
    b = CanBackend(interface="virtual", channel=channel, timing="realtime", heartbeat_s=0)
    b.open()
    # open() claimed the rig with its probe: a RESYNC request of step 0 with the session id
    probe = rig.requests[0]
    assert probe.flags == p.RequestFlag.RESYNC and probe.step_us == 0
    assert probe.session == b.session != 0
    rig.requests.clear()
    rig.seq, rig.time_us = 0, 0
    try:
        yield b
    finally:
        b.close()


def _cycle(b: CanBackend, step=0.004, timeout=1.0):
    b.request_sample(step)
    return b.read_sample(timeout)


def test_cycle_reads_codes_and_volts(backend, rig):
    s = _cycle(backend)
    assert s is not None and s.seq == 1
    assert list(s.codes) == list(codes_for(1, 0))
    assert s.volts == pytest.approx([code_to_volts(c) for c in s.codes])
    assert s.hw_time_s == pytest.approx(0.004)
    assert not s.status.watchdog_tripped and not s.status.lockstep
    backend.write_da(np.array([1.0, -2.5]))
    s2 = _cycle(backend)
    assert s2.seq == 2 and s2.hw_time_s == pytest.approx(0.008)
    assert rig.da_codes == (volts_to_code(1.0), volts_to_code(-2.5))
    assert rig.da_flags[0] == p.DaFlag.ARM  # first command of a session arms the watchdog
    assert rig.requests[0].flags == 0 and rig.requests[1].flags == 0
    assert rig.requests[0].step_us == 4000
    assert {r.session for r in rig.requests} == {backend.session}


def test_counter_wraps_and_seq_unwraps(backend, rig):
    seqs = []
    for _ in range(40):
        s = _cycle(backend, 0.001)
        seqs.append(s.seq)
        backend.write_da([0.0, 0.0])
    assert seqs == list(range(1, 41))
    assert [r.counter for r in rig.requests[:18]] == [*range(1, 16), 0, 1, 2]
    assert backend.stats()["samples"] == 41  # the probe's and the 40


def test_timeout_then_late_reply_is_stale(backend, rig):
    held = []

    def hold_first(req, frames):
        if not held:
            held.extend(frames)
            return []
        return None

    rig.script = hold_first
    assert _cycle(backend, timeout=0.2) is None
    assert backend.stats()["timeouts"] == 1

    def late_then_normal(req, frames):
        return held + frames

    rig.script = late_then_normal
    s = _cycle(backend)
    assert s is not None and s.seq == 2  # seq jumps: the missed sample shows
    assert backend.stats()["stale"] == 2


def test_repeated_and_reordered_frames(backend, rig):
    """Frames out of order and a pair delivered twice (a CAN bus may deliver a frame twice):
    counted and dropped, the next samples are whole."""
    rig.script = lambda req, frames: [frames[1], frames[0], frames[0], frames[1]]
    s = _cycle(backend)
    assert s is not None and list(s.codes) == list(codes_for(1, 0))
    rig.script = None
    s = _cycle(backend)  # the duplicates of sample 1 arrive before sample 2 is complete
    assert s is not None and s.seq == 2
    assert backend.stats()["repeated"] + backend.stats()["duplicates"] == 2
    assert _cycle(backend) is not None


def test_every_request_answered_twice_is_two_rigs(backend, rig):
    """Two requests in a row answered twice: a second rig answers on the bus (its frames may be
    identical: two lockstep rigs of one seed); the next read is refused, the reason said."""
    rig.script = lambda req, frames: [*frames, *frames]
    _cycle(backend)
    with pytest.raises(RigConflictError, match=r"two rigs answer .* two requests in a row"):
        for _ in range(3):
            _cycle(backend)
    assert backend.stats()["duplicates"] >= 4


def test_lockstep_retransmit_answered_twice_is_not_two_rigs(channel):
    """Lockstep requests sent again (their replies were late), two in a row, are each answered
    twice by one rig: the answers to the second sending, not duplicates."""
    bus = can.Bus(interface="virtual", channel=channel)
    rig = ScriptedRig(bus, lockstep=True).start()
    slow = {2, 3}

    def late(req, frames):
        if req.counter in slow:
            slow.discard(req.counter)
            time.sleep(0.08)  # longer than retransmit_s: the loop asks again
        return None

    b = CanBackend(interface="virtual", channel=channel, timing="lockstep", retransmit_s=0.03)
    try:
        b.open()
        rig.script = late
        for _ in range(6):
            assert _cycle(b) is not None
        assert b.stats()["retransmits"] >= 2
        assert b.stats()["duplicates"] == 0
    finally:
        b.close()
        rig.stop()
        bus.shutdown()


def test_jumping_counter_is_dropped(backend, rig):
    def jump(req, frames):
        c = (req.counter + 5) & 0xF
        return [p.AdSampleFrame(c, frames[0].codes), p.SampleMeta(c, 0, 1)]

    rig.script = jump
    assert _cycle(backend, timeout=0.2) is None
    assert backend.stats()["jumps"] == 2
    rig.script = None
    assert _cycle(backend) is not None


def test_half_sample_is_incomplete(backend, rig):
    rig.script = lambda req, frames: frames[:1]
    assert _cycle(backend, timeout=0.2) is None
    rig.script = None
    assert _cycle(backend) is not None
    assert backend.stats()["incomplete"] == 1


def test_write_da_refuses_bad_values(backend, rig):
    _cycle(backend)
    sent = backend.stats()["tx_frames"]
    for bad in ([math.nan, 0.0], [0.0, math.inf], [10.5, 0.0], [0.0, -11.0], [1.0]):
        with pytest.raises(ValueError):
            backend.write_da(np.array(bad))
    assert backend.stats()["tx_frames"] == sent
    backend.write_da([10.0, -10.0])  # the card's range is accepted (clamped to 4095 / 0)
    assert backend.stats()["tx_frames"] == sent + 1


def test_close_sends_zero_and_is_idempotent(channel, rig):
    b = CanBackend(interface="virtual", channel=channel, timing="realtime", heartbeat_s=0)
    with b:
        _cycle(b)
        b.write_da([3.0, 3.0])
    b.close()
    for _ in range(100):
        if rig.da_flags and rig.da_flags[-1] == p.DaFlag.ZERO:
            break
        rig._stop.wait(0.01)
    assert rig.da_flags[-1] == p.DaFlag.ZERO
    assert rig.da_codes == (2048, 2048)
    with pytest.raises(BackendError):
        b.request_sample(0.001)


def test_maintenance(backend, rig):
    _cycle(backend)
    backend.write_da([2.0, -1.0])
    r = backend.maintenance("read_da")
    assert r["ok"] and r["volts"] == pytest.approx(
        [code_to_volts(volts_to_code(v)) for v in (2, -1)]
    )
    r = backend.maintenance("hold_joint", joint=1, angle=0.5)
    assert r["value"] == pytest.approx(1.5)  # the scripted peer echoes value + index
    assert rig.maint[-1].op == p.MaintOp.HOLD_JOINT and rig.maint[-1].index == 1
    r = backend.maintenance("reset_plant", q1=0.9, q2=1.2)
    assert r["q1"] == pytest.approx(0.9) and r["q2"] == pytest.approx(2.2)
    r = backend.maintenance("read_true")
    assert set(r) >= {"F1", "q1", "q1_dot", "q2", "q2_dot", "tau1", "tau2"}
    r = backend.maintenance("set_fault", kind="drop", value=0.5)
    assert rig.maint[-1].index == p.FaultKind.DROP
    with pytest.raises(ValueError, match="unknown maintenance op"):
        backend.maintenance("explode")
    with pytest.raises(ValueError, match="joint"):
        backend.maintenance("hold_joint", joint=3, angle=0.0)
    with pytest.raises(ValueError, match="unexpected"):
        backend.maintenance("release", force=1)
    # a sample in flight while maintenance runs is kept
    backend.request_sample(0.001)
    backend.maintenance("ping")
    assert backend.read_sample(1.0) is not None


def test_maintenance_refused_and_unanswered(backend, rig):
    with pytest.raises(MaintenanceError, match="bad_value"):
        backend.maintenance("press_gauge", load=5000.0)
    rig.stop()
    backend.maintenance_timeout_s = 0.2
    with pytest.raises(MaintenanceError, match="no reply"):
        backend.maintenance("ping")


def test_timing_auto_probe(channel):
    bus = can.Bus(interface="virtual", channel=channel)
    r = ScriptedRig(bus, lockstep=True).start()
    try:
        with CanBackend(interface="virtual", channel=channel, heartbeat_s=0) as b:
            assert b.timing == "lockstep"
            s = _cycle(b)
            assert s.status.lockstep and s.seq == 1  # seq 0 was the probe
    finally:
        r.stop()
        bus.shutdown()


@pytest.mark.parametrize(("rig_lockstep", "asked"), [(True, "realtime"), (False, "lockstep")])
def test_a_rig_that_runs_another_timing_is_refused(channel, rig_lockstep, asked):
    """Asked for real time, a lockstep rig (or the other way round) is refused at open, naming
    both timings, instead of running what was not asked for."""
    bus = can.Bus(interface="virtual", channel=channel)
    r = ScriptedRig(bus, lockstep=rig_lockstep).start()
    runs = "lockstep" if rig_lockstep else "realtime"
    try:
        b = CanBackend(interface="virtual", channel=channel, timing=asked, heartbeat_s=0)
        with pytest.raises(TimingMismatchError, match=f"runs {runs}, this run asks for {asked}"):
            b.open()
        b.close()
    finally:
        r.stop()
        bus.shutdown()


def test_timing_probe_is_repeated_until_the_rig_answers(channel):
    """Start-up race (udp_multicast: a rig not bound yet never sees the datagram): the first
    probes get no answer; open() re-sends the same probe and the first loop sample is seq 1."""
    bus = can.Bus(interface="virtual", channel=channel)
    r = ScriptedRig(bus, lockstep=True)
    r.script = lambda req, normal: [] if len(r.requests) <= 2 else None  # deaf at first
    r.start()
    try:
        with CanBackend(interface="virtual", channel=channel, heartbeat_s=0) as b:
            assert b.timing == "lockstep"
            assert len(r.requests) >= 3
            assert all(q.counter == 0 and q.flags & p.RequestFlag.RESYNC for q in r.requests)
            s = _cycle(b)
            assert s.seq == 1
    finally:
        r.stop()
        bus.shutdown()


def test_timing_auto_without_rig_fails_cleanly(channel):
    b = CanBackend(interface="virtual", channel=channel, open_timeout_s=0.2)
    with pytest.raises(BackendError, match=r"no rig on .* nothing answered"):
        b.open()
    b.close()


def test_a_rig_whose_heartbeats_stopped_is_said_to_be_gone(channel):
    """A rig that answered heartbeats and then went (killed with the ``rig run`` that started
    it) was reported as refusing this loop's requests, with a question about MAC keys."""
    bus = can.Bus(interface="virtual", channel=channel)
    try:
        beat = p.encode(p.Heartbeat(1, p.HeartbeatState.IDLE, "rig"))
        threading.Timer(0.2, bus.send, (beat,)).start()  # once the backend listens
        b = CanBackend(interface="virtual", channel=channel, open_timeout_s=2.5, heartbeat_s=0)
        with pytest.raises(
            BackendError, match=r"its heartbeats stopped \d+\.\d s ago: the rig has gone"
        ):
            b.open()
        b.close()
    finally:
        bus.shutdown()


def test_a_stop_asked_for_while_open_waits_gives_up_at_once(channel):
    """open() waits up to open_timeout_s for a rig; asked to stop meanwhile (a SIGTERM during
    the loop's start-up) it gives up at its next look instead of waiting the timeout out."""
    asked = threading.Event()
    threading.Timer(0.3, asked.set).start()
    b = CanBackend(interface="virtual", channel=channel, open_timeout_s=30.0, heartbeat_s=0)
    b.open_should_stop = asked.is_set
    t0 = time.monotonic()
    with pytest.raises(BackendError, match=r"start-up stopped before the rig .* answered"):
        b.open()
    assert time.monotonic() - t0 < 10.0  # not the 30 s of the timeout
    b.close()


def test_random_frames_do_not_kill_the_backend(backend, rig, channel):
    """10 000 random frames on the bus: counted and ignored; the loop keeps working."""
    noise = can.Bus(interface="virtual", channel=channel)
    rng = random.Random(7)
    ids = [*p.DLC, 0x000, 0x123, 0x7FF, 0x112, 0x602]
    try:
        before = backend.stats()["rx_frames"]
        for _ in range(10_000):
            n = rng.randint(0, 8)
            data = bytes(rng.getrandbits(8) for _ in range(n))
            noise.send(can.Message(arbitration_id=rng.choice(ids), data=data, is_extended_id=False))
        for _ in range(200):  # a few cycles while the flood drains
            backend.request_sample(0.001)
            backend.read_sample(0.5)
        st = backend.stats()
        assert st["rx_frames"] - before >= 10_000
        assert st["rx_errors"] > 1000
        assert st["stale"] + st["jumps"] + st["repeated"] + st["unsolicited"] > 0
        rig.script = None
        ok = 0
        for _ in range(5):
            backend.write_da([0.0, 0.0])
            ok += _cycle(backend) is not None
        assert ok == 5
        assert rig.rx_errors > 1000  # the peer saw the same flood and survived too
    finally:
        noise.shutdown()


def test_garbage_kinds_are_counted(backend, channel):
    noise = can.Bus(interface="virtual", channel=channel)
    try:
        frames = [
            can.Message(arbitration_id=0x110, data=bytes(8), is_extended_id=True),
            can.Message(arbitration_id=0x110, data=bytes(3), is_extended_id=False),
            can.Message(arbitration_id=0x555, data=bytes(8), is_extended_id=False),
            can.Message(arbitration_id=0x110, is_remote_frame=True, dlc=8, is_extended_id=False),
            can.Message(arbitration_id=0x601, data=b"\x00" * 8, is_extended_id=False),
        ]
        for m in frames:
            noise.send(m)
        backend.request_sample(0.001)
        assert backend.read_sample(1.0) is not None
        backend.read_sample(0.2)
        assert backend.stats()["rx_errors"] == len(frames)
    finally:
        noise.shutdown()


def test_load_backend_and_python_can_config_file(tmp_path, channel, rig):
    ini = tmp_path / "can.ini"
    ini.write_text(
        "[default]\ninterface = virtual\nchannel = nowhere\n\n"
        f"[rig]\ninterface = virtual\nchannel = {channel}\n"
    )
    b = load_backend("can", config_file=str(ini), context="rig", timing="realtime")
    assert isinstance(b, CanBackend)
    with b:
        assert _cycle(b) is not None
    with pytest.raises(BackendError, match=r"no CAN interface|cannot open|refused"):
        CanBackend(interface="no-such-interface", channel="x").open()


def test_free_udp_multicast_config_distinct():
    cfgs = [free_udp_multicast_config() for _ in range(3)]
    assert all(c["interface"] == "udp_multicast" for c in cfgs)
    assert all(c["channel"].startswith("239.74.163.") for c in cfgs)
    assert len({c["port"] for c in cfgs}) == 3
    assert list(itertools.chain(*[c.keys() for c in cfgs[:1]])) == ["interface", "channel", "port"]


def test_rig_loop_option_aliases(channel, rig):
    b = CanBackend(interface="virtual", channel=channel, mode="lockstep", heartbeat_s=0)
    assert b.timing == "lockstep"
    with pytest.raises(ValueError, match="endpoint"):
        CanBackend(interface="virtual", channel=channel, endpoint="tcp/127.0.0.1:1")
    b.close()


def test_udp_multicast_stays_on_the_host_unless_told():
    import socket

    from drivers.backends.can_backend import open_bus
    from drivers.backends.carrier import free_udp_multicast_config, host_only

    assert host_only({"interface": "udp_multicast"})["hop_limit"] == 0
    assert host_only({"interface": "udp_multicast", "hop_limit": 3})["hop_limit"] == 3
    assert "hop_limit" not in host_only({"interface": "virtual"})
    bus = open_bus(**free_udp_multicast_config())
    try:
        sock = bus._multicast._socket
        ttl = sock.getsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL)
        assert ttl == 0
    finally:
        bus.shutdown()


def test_udp_multicast_lan_is_a_named_option():
    from drivers.backends.carrier import host_only

    assert host_only({"interface": "udp_multicast", "lan": True})["hop_limit"] == 1
    assert "lan" not in host_only({"interface": "udp_multicast", "lan": False})
    with pytest.raises(ValueError, match="lan"):
        host_only({"interface": "udp_multicast", "lan": "yes"})


def test_unicast_datagrams_to_the_port_are_not_frames():
    """python-can binds ("", port): a plain datagram to 127.0.0.1:<port> reached every bus of
    the port; the group filter drops it, and multicast from the group still arrives."""
    import socket

    from can.interfaces.udp_multicast.utils import pack_message

    from drivers.backends.can_backend import open_bus
    from drivers.backends.carrier import free_udp_multicast_config, group_only

    frame = can.Message(arbitration_id=p.MAINT_REQUEST_ID, data=bytes(8), is_extended_id=False)
    u = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    # the control: python-can's own bus takes the unicast datagram
    other = free_udp_multicast_config()
    plain = can.Bus(interface="udp_multicast", channel=other["channel"], port=other["port"])
    try:
        u.sendto(pack_message(frame), ("127.0.0.1", other["port"]))
        assert plain.recv(2.0) is not None
    finally:
        plain.shutdown()
    cfg = free_udp_multicast_config()
    rx = open_bus(**cfg)
    try:
        u.sendto(pack_message(frame), ("127.0.0.1", cfg["port"]))
        assert rx.recv(0.5) is None  # ours drops it
        tx = open_bus(**cfg)
        try:
            tx.send(frame)  # and still hears the group
            got = rx.recv(2.0)
            assert got is not None and got.arbitration_id == p.MAINT_REQUEST_ID
        finally:
            tx.shutdown()
        assert group_only(rx)  # idempotent
    finally:
        u.close()
        rx.shutdown()


def test_udp_multicast_sends_are_bounded_by_the_kernel_not_by_a_poll_per_frame():
    """python-can's ``send(timeout=x)`` made the udp_multicast socket a CPython timeout socket:
    a ``poll()`` before every send and receive. ``send_timeout`` sets the bound in the kernel
    (SO_SNDTIMEO, SO_RCVTIMEO) and gives ``None`` to send with: the socket stays blocking
    (no O_NONBLOCK, so no poll) through sends and receives. Other buses keep their timeout."""
    import os
    import socket
    import struct

    from drivers.backends.can_backend import open_bus
    from drivers.backends.carrier import free_udp_multicast_config, send_timeout

    cfg = free_udp_multicast_config()
    tx, rx = open_bus(**cfg), open_bus(**cfg)
    try:
        assert send_timeout(tx, 0.1) is None and send_timeout(rx, 0.25) is None
        dup = socket.socket(fileno=os.dup(tx.fileno()))
        try:
            for opt in (socket.SO_SNDTIMEO, socket.SO_RCVTIMEO):
                assert struct.unpack("ll", dup.getsockopt(socket.SOL_SOCKET, opt, 16)) == (
                    0,
                    100000,
                )
        finally:
            dup.close()
        for i in range(3):
            tx.send(can.Message(arbitration_id=0x123, data=bytes([i]), is_extended_id=False))
        got = [rx.recv(2.0) for _ in range(3)]
        assert [m.data[0] for m in got if m is not None] == [0, 1, 2]
        assert os.get_blocking(tx.fileno()) and os.get_blocking(rx.fileno())
    finally:
        tx.shutdown()
        rx.shutdown()
    bus = can.Bus(interface="virtual", channel="send-timeout", receive_own_messages=False)
    try:
        assert send_timeout(bus, 0.1) == 0.1
    finally:
        bus.shutdown()


def test_acceptance_filter_drops_only_the_ids_a_node_sends():
    """udp_multicast loops every frame back to its sender: a bus opened with ``drop_ids`` (the
    loop's, rig.dbc's loop->rig ids) never receives those standard frames, from itself or
    another bus, and still receives every other frame, an extended frame of the same id, and a
    datagram packed otherwise (an int timestamp): never a frame it reads."""
    import socket

    from can.interfaces.udp_multicast.utils import pack_message

    from drivers.backends.can_backend import open_bus
    from drivers.backends.carrier import free_udp_multicast_config

    cfg = free_udp_multicast_config()
    rx = open_bus(**cfg, drop_ids=p.LOOP_TO_RIG_IDS)
    tx = open_bus(**cfg)
    u = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sent = [
            can.Message(arbitration_id=i, data=bytes(8), is_extended_id=False)
            for i in sorted(p.LOOP_TO_RIG_IDS | p.RIG_TO_LOOP_IDS)
        ]
        sent.append(can.Message(arbitration_id=p.DA_COMMAND_ID, data=bytes(8)))  # extended
        sent.append(
            can.Message(
                arbitration_id=p.DA_COMMAND_ID, data=b"\x05" * 8, is_extended_id=False, timestamp=5
            )
        )
        for m in sent:
            tx.send(m)
            rx.send(m)  # its own, looped back
        kept_frame = can.Message(arbitration_id=p.AD_SAMPLE_ID, data=bytes(8), is_extended_id=False)
        u.sendto(pack_message(kept_frame), ("127.0.0.1", cfg["port"]))  # unicast: dropped
        got = []
        while (m := rx.recv(0.5)) is not None:
            got.append((m.arbitration_id, m.is_extended_id, bytes(m.data) == b"\x05" * 8))
        kept = sorted(p.RIG_TO_LOOP_IDS)
        want = [(i, False, False) for i in kept] + [(p.DA_COMMAND_ID, True, False)]
        want.append((p.DA_COMMAND_ID, False, True))
        assert sorted(got) == sorted(want * 2)
        # the other bus, without drop_ids, hears all of them, twice
        heard = 0
        while tx.recv(0.5) is not None:
            heard += 1
        assert heard == 2 * len(sent)
    finally:
        u.close()
        tx.shutdown()
        rx.shutdown()


def test_poll_reads_the_echo_of_the_command_before_the_next_request(channel, rig):
    """On a bus that echoes a node's own frames (udp_multicast does), poll() after the DA write
    takes the DA_COMMAND's echo, so the next cycle's read waits for its sample only."""
    b = CanBackend(
        interface="virtual",
        channel=channel,
        timing="realtime",
        heartbeat_s=0,
        receive_own_messages=True,
    )
    b.open()
    try:
        assert _cycle(b) is not None
        b.poll()  # the echoes of the request and of anything before it
        echoes = b.stats()["echoes"]
        b.write_da(np.array([0.5, -0.5]))
        b.poll()
        assert b.stats()["echoes"] == echoes + 1  # the DA_COMMAND's echo, read now
        b.poll()  # nothing left: poll never blocks
        assert b.stats()["echoes"] == echoes + 1
        assert _cycle(b) is not None
    finally:
        b.close()


def _rig_beats(bus: can.Bus, instances: list[int]) -> None:
    for k, inst in enumerate(instances):
        bus.send(p.encode(p.Heartbeat(k & 0xF, p.HeartbeatState.RUNNING, "rig", 0, 0, inst)))


def test_two_rigs_heartbeats_interleaving_stop_the_reads(backend, channel):
    """A second rig on the bus (another virtual-hw on the same channel) answers every request
    and obeys every command too: once the heartbeats of two instances interleave, a read is
    refused with both named (the loop's safe stop: ``foreign``)."""
    other = can.Bus(interface="virtual", channel=channel)
    try:
        _cycle(backend)
        _rig_beats(other, [0x1111, 0x2222, 0x1111])
        with pytest.raises(
            RigConflictError, match=r"two rigs answer .* instances 2222 and 1111 interleave"
        ):
            for _ in range(50):  # the heartbeats are read on the way
                _cycle(backend)
        assert backend.rigs.conflict == (0x2222, 0x1111)
    finally:
        other.shutdown()


def test_a_restarted_rig_is_not_two_rigs(backend, channel):
    """One instance's heartbeats, then another's (the rig was restarted), then silence of the
    first: one rig at a time, reads go on; instance 0 (a rig that does not name itself) is
    never counted."""
    other = can.Bus(interface="virtual", channel=channel)
    try:
        _rig_beats(other, [0x1111, 0x1111, 0, 0x2222, 0x2222, 0])
        for _ in range(20):
            _cycle(backend)
        assert backend.rigs.conflict is None and backend.rigs.current == 0x2222
    finally:
        other.shutdown()


def test_two_double_receptions_far_apart_are_not_two_rigs(backend, rig):
    """Two pairs delivered twice, 17 requests apart (their counters consecutive mod 16): two
    double receptions of a bus, not two rigs answering every request."""
    twice = {1, 18}
    n = {"k": 0}

    def sometimes_twice(req, frames):
        n["k"] += 1
        return [*frames, *frames] if n["k"] in twice else None

    rig.script = sometimes_twice
    for _ in range(25):
        assert _cycle(backend) is not None
    assert backend.stats()["duplicates"] == 4
