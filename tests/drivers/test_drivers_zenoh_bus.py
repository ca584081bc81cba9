"""drivers.zenoh_bus: python-can interface `zenoh` (explicit loopback endpoints, no scouting)."""

from __future__ import annotations

import json
import os
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
import uuid

import can
import pytest
from drivers_peer import ScriptedRig
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.backends.can_backend import CanBackend
from drivers.zenoh_bus import ZenohBus, pack_frame, unpack_frame
from drivers.zenoh_config import make_config


def free_port() -> int:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


@pytest.fixture
def endpoint():
    return f"tcp/127.0.0.1:{free_port()}"


@pytest.fixture
def rig_id():
    return f"t{uuid.uuid4().hex[:8]}"


@pytest.fixture
def pair(endpoint, rig_id):
    a = can.Bus(interface="zenoh", channel=rig_id, listen=endpoint, node="rig")
    b = can.Bus(interface="zenoh", channel=rig_id, connect=endpoint, node="loop")
    try:
        assert a.wait_for_peer(10, "loop") and b.wait_for_peer(10, "rig")
        yield a, b
    finally:
        b.shutdown()
        a.shutdown()


messages = st.builds(
    lambda ext, ident, data, remote: can.Message(
        arbitration_id=ident if ext else ident & 0x7FF,
        is_extended_id=ext,
        is_remote_frame=remote,
        dlc=len(data),
        data=None if remote else data,
    ),
    st.booleans(),
    st.integers(0, 0x1FFFFFFF),
    st.binary(max_size=8),
    st.booleans(),
)


@given(messages)
@settings(max_examples=300)
def test_pack_round_trip(msg):
    back = unpack_frame(pack_frame(msg), 1.5)
    assert back.equals(msg, timestamp_delta=None)
    assert len(pack_frame(msg)) == 6 + (0 if msg.is_remote_frame else len(msg.data))


def test_pack_fd():
    msg = can.Message(arbitration_id=0x123, is_extended_id=False, is_fd=True, data=bytes(range(64)))
    assert unpack_frame(pack_frame(msg)).equals(msg, timestamp_delta=None)


@pytest.mark.parametrize(
    "payload",
    [b"", b"\x00\x01", b"\x00\x01\x00\x00\x08\x00" + bytes(3), b"\x00\x09\x00\x00\x01\x00\x00"],
)
def test_unpack_garbage(payload):
    with pytest.raises(ValueError):
        unpack_frame(payload)


def test_config_keys():
    cfg = make_config(connect=["tcp/127.0.0.1:1"], lease_ms=1000, keep_alive=4)
    assert json.loads(cfg.get_json("scouting/multicast/enabled")) is False
    assert json.loads(cfg.get_json("listen/endpoints")) == ["tcp/127.0.0.1:0"]
    assert json.loads(cfg.get_json("connect/endpoints")) == ["tcp/127.0.0.1:1"]
    assert json.loads(cfg.get_json("transport/link/tx/lease")) == 1000
    assert json.loads(cfg.get_json("transport/link/tx/keep_alive")) == 4
    assert json.loads(cfg.get_json("mode")) == "peer"
    assert json.loads(cfg.get_json("transport/link/tx/queue/size/real_time")) == 16
    with pytest.raises(ValueError, match="tx_queue"):
        make_config(tx_queue=17)
    cfg = make_config(multicast_scouting=True, listen=["tcp/127.0.0.1:7"])
    assert json.loads(cfg.get_json("scouting/multicast/enabled")) is True
    with pytest.raises(ValueError, match="lease_ms"):
        make_config(lease_ms=1)
    with pytest.raises(can.CanInitializationError, match="zenoh"):
        ZenohBus(channel="x", listen="tcp/256.0.0.1:1")
    with pytest.raises(ValueError, match="channel"):
        ZenohBus(channel="a/b")


def test_two_buses_exchange_frames(pair):
    a, b = pair
    assert isinstance(a, ZenohBus)
    sent = [
        can.Message(arbitration_id=0x100 + i, data=bytes([i] * (i % 9)), is_extended_id=False)
        for i in range(20)
    ]
    for m in sent:
        b.send(m)
    got = [a.recv(5) for _ in sent]
    assert all(g is not None for g in got)
    assert [(g.arbitration_id, bytes(g.data)) for g in got] == [
        (m.arbitration_id, bytes(m.data)) for m in sent
    ]
    a.send(can.Message(arbitration_id=0x7FF, data=b"\x01", is_extended_id=False))
    back = b.recv(5)
    assert back is not None and back.arbitration_id == 0x7FF
    assert a.recv(0.2) is None and b.recv(0.2) is None  # no own frames


N_BACK_TO_BACK = 20_000


def test_back_to_back_frames_arrive_complete_and_in_order(pair):
    """Like a CAN bus, the carrier never drops a frame: 20 000 frames sent back-to-back in both
    directions at once (CongestionControl.BLOCK; with DROP 7..35 % were lost here)."""
    a, b = pair

    def read_all(bus, out):
        while len(out) < N_BACK_TO_BACK:
            m = bus.recv(10.0)
            if m is None:
                return
            out.append(struct.unpack_from("<I", m.data)[0])

    def send_all(bus):
        for i in range(N_BACK_TO_BACK):
            data = struct.pack("<II", i, 0xA5A5A5A5)
            bus.send(can.Message(arbitration_id=0x110, data=data, is_extended_id=False))

    at_a: list[int] = []
    at_b: list[int] = []
    threads = [
        threading.Thread(target=read_all, args=(a, at_a)),
        threading.Thread(target=read_all, args=(b, at_b)),
        threading.Thread(target=send_all, args=(a,)),
        threading.Thread(target=send_all, args=(b,)),
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    assert not any(t.is_alive() for t in threads)
    assert at_a == list(range(N_BACK_TO_BACK))
    assert at_b == list(range(N_BACK_TO_BACK))
    assert a.rx_errors == b.rx_errors == 0


def test_recv_returns_the_frame_published_while_it_waits(pair):
    """A recv with a long timeout wakes up for a frame sent from another thread meanwhile."""
    a, b = pair
    got: list = []
    waiting = threading.Event()

    def reader():
        waiting.set()
        got.append(a.recv(60.0))

    t = threading.Thread(target=reader)
    t.start()
    assert waiting.wait(10)
    time.sleep(0.1)  # the reader is inside recv by now
    b.send(can.Message(arbitration_id=0x111, data=b"\x2a" * 8, is_extended_id=False))
    t.join(30)  # well before the reader's 60 s timeout
    assert not t.is_alive()
    assert got[0] is not None and got[0].arbitration_id == 0x111
    assert bytes(got[0].data) == b"\x2a" * 8
    # and the next frames still arrive in order, one recv each
    for i in range(3):
        b.send(can.Message(arbitration_id=0x100 + i, data=b"", is_extended_id=False))
    assert [a.recv(5).arbitration_id for _ in range(3)] == [0x100, 0x101, 0x102]
    assert a.recv(0.05) is None


@pytest.mark.timeout(60)
def test_recv_timeout_survives_signal_handlers(endpoint, rig_id):
    """Python signal handlers running while recv(timeout) waits never make it wait for ever
    (CPython 3.11's SimpleQueue.get(timeout) did, here within a few hundred signals)."""
    bus = can.Bus(interface="zenoh", channel=rig_id, listen=endpoint, node="sig")
    handled: list[int] = []
    old = signal.signal(signal.SIGUSR1, lambda *_: handled.append(1))
    stop = threading.Event()
    main = threading.main_thread().ident
    assert main == threading.get_ident()

    def kicker():
        while not stop.is_set():
            signal.pthread_kill(main, signal.SIGUSR1)
            time.sleep(0.0007)

    k = threading.Thread(target=kicker, daemon=True)
    k.start()
    try:
        results = [bus.recv(0.01) for _ in range(300)]
    finally:
        stop.set()
        k.join(5)
        signal.signal(signal.SIGUSR1, old)
        bus.shutdown()
    assert results == [None] * 300
    assert handled


def _policies(tids):
    out = {}
    for tid in tids:
        try:
            out[tid] = (os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority)
        except OSError:
            continue  # a thread that ended meanwhile
    return out


@pytest.mark.skipif(not hasattr(os, "sched_setscheduler"), reason="Linux scheduling API")
def test_recv_gives_the_zenoh_threads_the_readers_priority(pair):
    """A SCHED_FIFO reader (the loop) does not wait for SCHED_OTHER zenoh threads; back to
    SCHED_OTHER with the reader."""
    from drivers import zenoh_bus

    a, b = pair
    result: dict = {}

    def reader():
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(3))
        except PermissionError:
            result["skip"] = True
            return
        try:
            time.sleep(zenoh_bus.FOLLOW_CHECK_S)  # recv looks at the reader's policy this often
            b.send(can.Message(arbitration_id=0x110, data=b"", is_extended_id=False))
            result["frame"] = a.recv(5.0)
            result["fifo"] = _policies(a._own_threads | zenoh_bus._zenoh_runtime_threads())
        finally:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
            time.sleep(zenoh_bus.FOLLOW_CHECK_S)
            a.recv(0.01)
            result["other"] = _policies(a._own_threads | zenoh_bus._zenoh_runtime_threads())

    t = threading.Thread(target=reader)
    t.start()
    t.join(30)
    assert not t.is_alive()
    if result.get("skip"):
        pytest.skip("SCHED_FIFO not permitted here")
    assert result["frame"] is not None and result["frame"].arbitration_id == 0x110
    assert result["fifo"] and a._own_threads  # the subscriber's callback thread(s), the runtime
    assert set(result["fifo"].values()) == {(os.SCHED_FIFO, 3)}
    assert set(result["other"].values()) == {(os.SCHED_OTHER, 0)}


def test_receive_own_messages(endpoint, rig_id):
    bus = can.Bus(interface="zenoh", channel=rig_id, listen=endpoint, receive_own_messages=True)
    try:
        bus.send(can.Message(arbitration_id=0x12, data=b"x", is_extended_id=False))
        m = bus.recv(5)
        assert m is not None and m.arbitration_id == 0x12
    finally:
        bus.shutdown()


def test_garbage_on_the_key_is_counted(pair):
    a, b = pair
    b._pub.put(b"\x01\x02")  # raw garbage on the loop's key
    b.send(can.Message(arbitration_id=0x110, data=bytes(8), is_extended_id=False))
    m = a.recv(5)
    assert m is not None and m.arbitration_id == 0x110
    assert a.rx_errors == 1


def test_liveliness_notices_a_closed_peer(endpoint, rig_id):
    a = can.Bus(interface="zenoh", channel=rig_id, listen=endpoint, node="rig")
    try:
        b = can.Bus(interface="zenoh", channel=rig_id, connect=endpoint, node="loop")
        assert a.wait_for_peer(10, "loop")
        b.shutdown()
        deadline = time.monotonic() + 5
        while "loop" in a.peers and time.monotonic() < deadline:
            time.sleep(0.01)
        assert "loop" not in a.peers and a.peers_lost == 1
    finally:
        a.shutdown()


PEER = """
import sys, time, can
bus = can.Bus(interface="zenoh", channel=sys.argv[1], connect=sys.argv[2], node="rig")
print("up", flush=True)
time.sleep(120)
"""


def test_hung_peer_is_noticed_by_the_lease(endpoint, rig_id, processes):
    """A peer that stops (SIGSTOP, not closed) disappears after the 1 s lease, not zenoh's 10 s."""
    loop = can.Bus(interface="zenoh", channel=rig_id, listen=endpoint, node="loop")
    proc = processes.start(
        [sys.executable, "-c", PEER, rig_id, endpoint], stdout=subprocess.PIPE, text=True
    )
    try:
        assert proc.stdout.readline().strip() == "up"
        assert loop.wait_for_peer(10, "rig")
        os.kill(proc.pid, signal.SIGSTOP)
        t0 = time.monotonic()
        while "rig" in loop.peers and time.monotonic() - t0 < 8:
            time.sleep(0.01)
        assert "rig" not in loop.peers  # within the 8 s bound, well below the 10 s default lease
        assert loop.peers_lost == 1
        # shutting down while the peer is hung must not hang either
        t1 = time.monotonic()
        loop.shutdown()
        assert time.monotonic() - t1 < 10
    finally:
        os.kill(proc.pid, signal.SIGCONT)
        processes.stop(proc)
        loop.shutdown()


def test_can_backend_over_zenoh(endpoint, rig_id):
    rig_bus = can.Bus(interface="zenoh", channel=rig_id, listen=endpoint, node="rig")
    rig = ScriptedRig(rig_bus, lockstep=True).start()
    try:
        with CanBackend(
            interface="zenoh", channel=rig_id, connect=endpoint, node="loop", heartbeat_s=0.05
        ) as b:
            assert b.timing == "lockstep"
            for k in range(30):
                b.request_sample(0.001)
                s = b.read_sample(2.0)
                assert s is not None and s.seq == k + 1
                b.write_da([0.1 * (k % 5), 0.0])
            assert b.maintenance("ping")["ok"]
            st = b.stats()
            assert st["samples"] == 31 and st["echoes"] == 0 and st["bus_rx_errors"] == 0
    finally:
        rig.stop()
        rig_bus.shutdown()
    assert rig.da_flags[-1] == 1  # close() sent the ZERO command


def test_a_loop_that_finds_no_rig_says_whether_anything_answered(endpoint, rig_id):
    """Nothing listening at the endpoint, and a session that links but is no rig of this id,
    read alike ("no rig on zenoh rig/x within 5 s"); each now says which, with the endpoint."""
    from drivers.backends import BackendError

    b = CanBackend(interface="zenoh", channel=rig_id, connect=endpoint, open_timeout_s=0.5)
    with pytest.raises(BackendError) as err:
        b.open()
    b.close()
    assert f"no rig on zenoh rig/{rig_id} at {endpoint}" in str(err.value)
    assert "no Zenoh session answers there" in str(err.value)
    other = can.Bus(interface="zenoh", channel="another-rig", listen=endpoint, node="rig")
    try:
        b = CanBackend(interface="zenoh", channel=rig_id, connect=endpoint, open_timeout_s=1.0)
        with pytest.raises(BackendError, match=r"a Zenoh session is linked .* another rig id"):
            b.open()
        b.close()
    finally:
        other.shutdown()
