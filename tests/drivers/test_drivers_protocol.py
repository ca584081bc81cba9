"""drivers.protocol: the hand codec against cantools + drivers/rig.dbc, round trips, garbage."""

from __future__ import annotations

import itertools
import math
import random
import struct

import can
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers import e2e
from drivers import protocol as p
from drivers.backends.session import LoopSession
from drivers.secoc import FrameAuthenticator

DB = p.load_dbc()

counters = st.integers(0, 15)
codes12 = st.integers(0, 4095)
f32 = st.floats(allow_nan=False, allow_infinity=False, width=32)


def _status_bits(status: int) -> dict[str, int]:
    names = ["watchdog_tripped", "sensor_fault", "amplifier_fault", "bench_mode", "lockstep"]
    names.append("fault_injected")
    return {n: (status >> i) & 1 for i, n in enumerate(names)}


def _expected_signals(frame: p.Frame) -> dict[str, float | int]:
    """The raw (unscaled) signal values the DBC must give for a frame."""
    if isinstance(frame, p.SampleRequest):
        return {
            "counter": frame.counter,
            "step_us": frame.step_us,
            "resync": frame.flags & 1,
            "session": frame.session,
            "mac": frame.mac,
        }
    if isinstance(frame, p.AdSampleFrame):
        return {"counter": frame.counter, **{f"ch{i}": c for i, c in enumerate(frame.codes)}}
    if isinstance(frame, p.SampleMeta):
        return {
            "counter": frame.counter,
            **_status_bits(frame.status),
            "hw_time_us": frame.hw_time_us,
            "e2e_crc": frame.crc,
            "rx_errors": frame.rx_errors,
            "refused": frame.refused,
        }
    if isinstance(frame, p.DaCommand):
        return {
            "counter": frame.counter,
            "da0": frame.codes[0],
            "da1": frame.codes[1],
            "zero": frame.flags & 1,
            "arm": (frame.flags >> 1) & 1,
            "session": frame.session,
            "mac": frame.mac,
        }
    if isinstance(frame, p.Heartbeat):
        if frame.source == "rig":
            return {
                "counter": frame.counter,
                "state": frame.state,
                "lease": frame.session,
                "instance": frame.instance,
            }
        return {
            "counter": frame.counter,
            "state": frame.state,
            "session": frame.session,
            "mac": frame.mac,
        }
    if isinstance(frame, p.MaintenanceRequest):
        return {
            "op": frame.op,
            "index": frame.index,
            "tag": frame.tag,
            "session": frame.session,
            "value": frame.value,
        }
    assert isinstance(frame, p.MaintenanceReply)
    return {
        "op": frame.op,
        "index": frame.index,
        "tag": frame.tag,
        "status": frame.status,
        "value": frame.value,
    }


def _f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


u16 = st.integers(0, 0xFFFF)


def _heartbeat(counter: int, state: int, source: str, session: int, mac: int) -> p.Heartbeat:
    if source == "loop":
        return p.Heartbeat(counter, state, source, session, mac)
    return p.Heartbeat(counter, state, source, session, instance=mac)


frames = st.one_of(
    st.builds(
        p.SampleRequest, counters, st.integers(0, 2**24 - 1), st.sampled_from([0, 1]), u16, u16
    ),
    st.builds(p.AdSampleFrame, counters, st.tuples(codes12, codes12, codes12, codes12, codes12)),
    st.builds(
        p.SampleMeta,
        counters,
        st.integers(0, 0x3F),
        st.integers(0, 2**32 - 1),
        st.integers(0, 63),
        st.integers(0, 63),
        st.integers(0, 255),
    ),
    st.builds(p.DaCommand, counters, st.tuples(codes12, codes12), st.integers(0, 3), u16, u16),
    st.builds(
        _heartbeat,
        counters,
        st.sampled_from(list(p.HeartbeatState)),
        st.sampled_from(["rig", "loop"]),
        u16,
        u16,
    ),
    st.builds(
        p.MaintenanceRequest,
        st.sampled_from(list(p.MaintOp)),
        st.integers(0, 15),
        f32.map(_f32),
        st.integers(0, 15),
        u16,
    ),
    st.builds(
        p.MaintenanceReply,
        st.sampled_from(list(p.MaintOp)),
        st.integers(0, 255),
        st.sampled_from(list(p.MaintStatus)),
        f32.map(_f32),
        st.integers(0, 255),
    ),
)


def test_dbc_lists_exactly_the_protocol_frames():
    assert {m.frame_id: m.name for m in DB.messages} == p.FRAME_NAMES
    for m in DB.messages:
        assert m.length == p.DLC[m.frame_id] <= 8
        assert not m.is_extended_frame
        assert m.frame_id < 0x800


@given(frames)
def test_round_trip_and_dbc_agree(frame):
    msg = p.encode(frame)
    assert msg.dlc == len(msg.data) == p.DLC[msg.arbitration_id]
    assert not msg.is_extended_id
    back = p.decode(msg)
    assert back == frame
    # cantools decodes our bytes to the same raw values ...
    dbc = DB.get_message_by_frame_id(msg.arbitration_id)
    got = dbc.decode(bytes(msg.data), decode_choices=False, scaling=False)
    want = _expected_signals(frame)
    assert got.keys() == want.keys()
    for k, v in want.items():
        assert got[k] == v or (isinstance(v, float) and math.isclose(got[k], v)), k
    # ... and cantools' own encoding of those values is our bytes
    assert dbc.encode(want, scaling=False) == bytes(msg.data)


@given(st.integers(0, 4095), counters)
def test_every_code_on_every_channel(code, counter):
    for ch in range(5):
        codes = [2048] * 5
        codes[ch] = code
        f = p.AdSampleFrame(counter, tuple(codes))
        msg = p.encode(f)
        assert p.decode(msg) == f
        phys = DB.decode_message(p.AD_SAMPLE_ID, bytes(msg.data))
        assert phys[f"ch{ch}"] == pytest.approx(code * 20 / 4096 - 10)


def test_edge_values():
    for c in (0, 1, 2047, 2048, 4094, 4095):
        f = p.AdSampleFrame(15, (c, 4095 - c, c, 4095 - c, c))
        assert p.decode(p.encode(f)) == f
        d = p.DaCommand(0, (c, 4095 - c), p.DaFlag.ZERO | p.DaFlag.ARM)
        assert p.decode(p.encode(d)) == d
    m = p.SampleMeta(15, 0x3F, 2**32 - 1, 63, 63, 255)
    assert p.decode(p.encode(m)) == m
    assert p.decode(p.encode(m)).watchdog_tripped and p.decode(p.encode(m)).lockstep
    r = p.SampleRequest(15, 2**24 - 1, 1, 0xFFFF, 0xFFFF)
    assert p.decode(p.encode(r)) == r
    q = p.MaintenanceRequest(p.MaintOp.PING, 15, 1.0, 15, 0xFFFF)
    assert p.decode(p.encode(q)) == q


def test_counter_wraparound():
    c = 14
    seen = []
    for _ in range(40):
        c = p.next_counter(c)
        seen.append(p.decode(p.encode(p.SampleRequest(c, 1000))).counter)
    assert seen[:3] == [15, 0, 1]
    assert all(p.counter_delta(b, a) == 1 for a, b in itertools.pairwise(seen))
    assert p.counter_delta(3, 3) == 0
    assert p.counter_delta(0, 15) == 1


@pytest.mark.parametrize(
    "frame",
    [
        p.AdSampleFrame(16, (0, 0, 0, 0, 0)),
        p.AdSampleFrame(0, (0, 0, 0, 0, 4096)),
        p.AdSampleFrame(0, (0, 0, 0, 0)),
        p.DaCommand(0, (-1, 0)),
        p.DaCommand(0, (0, 0), 4),
        p.SampleRequest(0, 2**24),
        p.SampleMeta(0, 0x40, 0),
        p.SampleMeta(0, 0, 2**32),
        p.SampleMeta(0, 0, 0, 64),
        p.SampleMeta(0, 0, 0, 0, 64),
        p.SampleMeta(0, 0, 0, 0, 0, 256),
        p.SampleRequest(0, 0, 0, 0x10000),
        p.DaCommand(0, (0, 0), 0, 0, 0x10000),
        p.Heartbeat(0, 1, "rig", 1, 5),  # a rig heartbeat has no mac
        p.Heartbeat(0, 1, "loop", 1, 0, 7),  # a loop heartbeat has no instance
        p.Heartbeat(0, 1, "rig", 1, 0, 0x10000),
        p.MaintenanceRequest(1, 16),
        p.MaintenanceRequest(1, 0, 0.0, 16),
        p.Heartbeat(0, 99),
        p.Heartbeat(0, 1, "tool"),
        p.MaintenanceRequest(99),
        p.MaintenanceRequest(1, value=math.nan),
        p.MaintenanceRequest(1, value=1e40),
        p.MaintenanceReply(1, 0, 42),
    ],
)
def test_encode_refuses_out_of_range(frame):
    with pytest.raises(p.ProtocolError):
        p.encode(frame)


def test_encode_refuses_non_frames():
    with pytest.raises(p.ProtocolError):
        p.encode("hello")  # type: ignore[arg-type]


def _msg(fid, data, **kw):
    return can.Message(arbitration_id=fid, data=data, is_extended_id=False, **kw)


@pytest.mark.parametrize(
    "msg",
    [
        _msg(0x123, bytes(8)),  # unknown id
        _msg(p.AD_SAMPLE_ID, bytes(7)),  # short
        _msg(p.DA_COMMAND_ID, bytes(4)),  # the short frame of protocol 1
        can.Message(arbitration_id=p.AD_SAMPLE_ID, data=bytes(8), is_extended_id=True),
        _msg(p.AD_SAMPLE_ID, None, is_remote_frame=True, dlc=8),
        _msg(p.SAMPLE_META_ID, bytes([0, 0x04, 0, 0, 0, 0, 0, 0])),  # spare status bit 10
        _msg(p.SAMPLE_META_ID, bytes([0, 0x08, 0, 0, 0, 0, 0, 0])),  # spare status bit 11
        _msg(p.DA_COMMAND_ID, bytes([0, 0, 0, 0x40, 0, 0, 0, 0])),  # spare flag bit
        _msg(p.SAMPLE_REQUEST_ID, bytes([0x20, 0, 0, 0, 0, 0, 0, 0])),  # spare flag bit
        _msg(p.SAMPLE_REQUEST_ID, bytes(5)),  # the short frame of protocol 1
        _msg(p.RIG_HEARTBEAT_ID, bytes([0, 99, 0, 0, 0, 0])),  # unknown state
        _msg(p.RIG_HEARTBEAT_ID, bytes([0, 1, 0, 0])),  # the short frame without an instance
        _msg(p.LOOP_HEARTBEAT_ID, bytes([0x10, 1, 0, 0, 0, 0])),  # spare nibble
        _msg(p.MAINT_REQUEST_ID, bytes([0, 0, 0, 0]) + struct.pack("<f", 1.0)),  # op 0
        _msg(p.MAINT_REQUEST_ID, bytes([1, 0, 0, 0]) + struct.pack("<f", math.inf)),
        _msg(p.MAINT_REPLY_ID, bytes([1, 0, 0, 0]) + struct.pack("<f", math.nan)),
        _msg(p.MAINT_REPLY_ID, bytes([1, 0, 0, 77]) + struct.pack("<f", 0.0)),  # bad status
    ],
)
def test_decode_refuses_garbage(msg):
    with pytest.raises(p.ProtocolError):
        p.decode(msg)


def test_random_frames_only_raise_protocol_error():
    rng = random.Random(1234)
    ids = [*p.DLC, 0x0, 0x7FF, 0x101, 0x602]
    accepted = 0
    for _ in range(10_000):
        fid = rng.choice(ids)
        n = rng.randint(0, 8)
        msg = _msg(fid, bytes(rng.getrandbits(8) for _ in range(n)))
        try:
            f = p.decode(msg)
        except p.ProtocolError:
            continue
        accepted += 1
        assert p.decode(p.encode(f)) == f
    assert accepted > 0


def test_crc8_is_sae_j1850():
    assert e2e.crc8_sae_j1850(b"123456789") == 0x4B  # the AUTOSAR check value
    assert e2e.crc8_sae_j1850(b"") == 0x00


def test_sample_crc_covers_both_frames_of_the_pair_and_the_session():
    ad = p.encode_payload(p.AdSampleFrame(3, (1, 2, 3, 4, 5)))[1]
    meta = p.encode_payload(p.SampleMeta(3, 0x10, 123456, 2, 1))[1]
    session = 0x5A3C
    sealed = e2e.seal_sample_meta(ad, meta, session)
    m = p.decode_payload(p.SAMPLE_META_ID, sealed)
    assert m.crc == e2e.sample_crc(ad, sealed, session) == e2e.sample_crc(ad, meta, session)
    # the AUTOSAR check over the documented bytes: AD id, session (LE), AD, META with crc 0
    data = p.AD_SAMPLE_ID.to_bytes(2, "little") + session.to_bytes(2, "little") + ad + meta
    assert m.crc == e2e.crc8_sae_j1850(data)
    got = DB.decode_message(p.SAMPLE_META_ID, sealed, decode_choices=False, scaling=False)
    assert got["e2e_crc"] == m.crc
    for i in range(64):  # any single bit flip in either payload is caught
        bad_ad = (int.from_bytes(ad, "little") ^ (1 << i)).to_bytes(8, "little")
        assert e2e.sample_crc(bad_ad, sealed, session) != m.crc
        if 44 <= i < 52:
            continue  # the crc field itself
        bad_meta = (int.from_bytes(sealed, "little") ^ (1 << i)).to_bytes(8, "little")
        assert e2e.sample_crc(ad, bad_meta, session) != m.crc
    for i in range(16):  # a pair sealed for another session fails this one's check
        assert e2e.sample_crc(ad, sealed, session ^ (1 << i)) != m.crc


def test_sample_crc_is_the_crc_of_the_documented_bytes_for_random_pairs():
    """The per-session start state and the masked e2e_crc nibbles give the CRC-8 of the whole
    byte string (AD id, session, AD payload, META payload with e2e_crc zeroed)."""
    rng = random.Random(7)
    for _ in range(500):
        ad, meta = rng.randbytes(8), rng.randbytes(8)
        session = rng.randrange(1, 0x10000)
        zeroed = (int.from_bytes(meta, "little") & ~(0xFF << 44)).to_bytes(8, "little")
        data = p.AD_SAMPLE_ID.to_bytes(2, "little") + session.to_bytes(2, "little") + ad + zeroed
        assert e2e.sample_crc(ad, meta, session) == e2e.crc8_sae_j1850(data)


def test_all_4096_codes_exhaustively_against_the_dbc():
    ad = DB.get_message_by_frame_id(p.AD_SAMPLE_ID)
    da = DB.get_message_by_frame_id(p.DA_COMMAND_ID)
    for code in range(4096):
        f = p.AdSampleFrame(code & 0xF, (code, 4095 - code, code, 4095 - code, code))
        data = p.encode_payload(f)[1]
        assert ad.decode(data, scaling=False) == {
            "counter": code & 0xF,
            "ch0": code,
            "ch1": 4095 - code,
            "ch2": code,
            "ch3": 4095 - code,
            "ch4": code,
        }
        assert p.decode_payload(p.AD_SAMPLE_ID, data) == f
        d = p.DaCommand(code & 0xF, (code, 4095 - code))
        data = p.encode_payload(d)[1]
        assert da.decode(data, scaling=False) == {
            "counter": code & 0xF,
            "da0": code,
            "da1": 4095 - code,
            "zero": 0,
            "arm": 0,
            "session": 0,
            "mac": 0,
        }
        assert p.decode_payload(p.DA_COMMAND_ID, data) == d


def _wire(m: can.Message) -> tuple:
    """What goes on the wire of a classic frame."""
    return m.arbitration_id, bytes(m.data), m.dlc, m.is_extended_id


def test_the_loops_da_message_is_the_checked_encoding_of_its_da_command():
    """LoopSession.da_message (the loop's every-cycle path) makes the frame encode(da_command())
    makes, ARM on the first command only, with and without authentication, and refuses what
    da_command refuses."""
    rng = random.Random(3)
    for auth in (None, FrameAuthenticator(bytes(range(16)))):
        fast = LoopSession(session=0x1234, auth=auth)
        slow = LoopSession(session=0x1234, auth=auth)
        for i in range(300):
            for s in (fast, slow):
                s.request(0.001)
            v = np.array([rng.uniform(-10.0, 10.0), rng.choice((0.0, 10.0, -10.0, 9.99))])
            m = fast.da_message(v)
            assert _wire(m) == _wire(slow.encode(slow.da_command(v)))
            assert bool(p.decode(m).flags & p.DaFlag.ARM) == (i == 0)
    for bad in ([math.nan, 0.0], [0.0, math.inf], [10.5, 0.0], [0.0, -11.0], [1.0]):
        with pytest.raises(ValueError):
            fast.da_message(np.array(bad))


def test_the_loops_request_message_is_the_encoding_of_its_request():
    """LoopSession.request_message (kept frames, one per counter and step) makes the frame
    encode(request()) makes, through RESYNC, counter wrap and a change of step, with and without
    authentication (signed afresh every time: the freshness value differs)."""
    for auth in (None, FrameAuthenticator(bytes(range(16)))):
        fast = LoopSession(session=0x2345, auth=auth)
        slow = LoopSession(session=0x2345, auth=auth)
        for i in range(60):
            step = 0.001 if i < 40 else 0.004
            assert _wire(fast.request_message(step)) == _wire(slow.encode(slow.request(step)))
            if i == 2:  # the rig answers: RESYNC ends, the counter starts to move
                for s in (fast, slow):
                    s.last_done = s.pending
        assert fast.seq == slow.seq and fast.counts == slow.counts
    with pytest.raises(ValueError):
        fast.request_message(math.nan)
