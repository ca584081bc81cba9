"""The rig's wire protocol: frame dataclasses and a hand-written codec matching ``drivers/rig.dbc``.

``rig.dbc`` is the single source of truth for the layout (classic CAN, 11-bit ids, <= 8 data bytes,
little-endian/Intel signals, spare bits zero); this module is the fast path used every control cycle
(``int.from_bytes`` and shifts, ``struct`` for the float32), and
``tests/drivers/test_drivers_protocol.py`` checks it against cantools + the DBC for every frame
and its edge values.

Frames (bit positions are LSB-first in the little-endian 64-bit payload)::

    0x100 SAMPLE_REQUEST  DLC 8  loop->rig  counter 0|4, resync 4|1, step_us 8|24 [us],
                                            session 32|16, mac 48|16
    0x110 AD_SAMPLE       DLC 8  rig->loop  counter 0|4, ch0 4|12, ch1 16|12, ch2 28|12, ch3 40|12,
                                            ch4 52|12   (DT2801 codes, D.1 AD_convert channel order)
    0x111 SAMPLE_META     DLC 8  rig->loop  counter 0|4, status 4|8 (StatusFlag), hw_time_us 12|32,
                                            e2e_crc 44|8, rx_errors 52|6, refused 58|6 (mod 64)
    0x120 DA_COMMAND      DLC 8  loop->rig  counter 0|4, da0 4|12, da1 16|12, zero 28|1, arm 29|1,
                                            session 32|16, mac 48|16
    0x700 RIG_HEARTBEAT   DLC 6  rig        counter 0|4, state 8|8 (HeartbeatState), lease 16|16,
                                            instance 32|16
    0x701 LOOP_HEARTBEAT  DLC 6  loop       counter 0|4, state 8|8, session 16|16, mac 32|16
    0x600 MAINT_REQUEST   DLC 8  tool->rig  op 0|8 (MaintOp), index 8|4, tag 12|4, session 16|16,
                                            value 32|32 float32
    0x601 MAINT_REPLY     DLC 8  rig->tool  op 0|8, index 8|8, tag 16|8, status 24|8 (MaintStatus),
                                            value 32|32 float32

Counters are 4 bit (0..15, wrap 15 -> 0). The loop increments the SAMPLE_REQUEST counter once per
cycle; the rig echoes it in AD_SAMPLE and SAMPLE_META; DA_COMMAND carries the counter of the sample
it answers.

Authority (docs/design.md §4): ``session`` is the lease a loop claims at RESYNC; ``mac`` the
optional truncated MAC of :mod:`drivers.secoc` (0 when off); ``e2e_crc`` the CRC-8 of the sample
pair (:mod:`drivers.e2e`). :func:`decode` raises :class:`ProtocolError` on an unknown id, an
extended, remote, error or FD frame, a wrong DLC, a spare bit set, an unknown enum value or a
non-finite float: a receiver counts that and ignores the frame.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from enum import IntEnum, IntFlag
from pathlib import Path

import can

from drivers.errors import ProtocolError

DBC_PATH: Path = Path(__file__).with_name("rig.dbc")

# --- frame ids ---------------------------------------------------------------------------------
SAMPLE_REQUEST_ID = 0x100
AD_SAMPLE_ID = 0x110
SAMPLE_META_ID = 0x111
DA_COMMAND_ID = 0x120
MAINT_REQUEST_ID = 0x600
MAINT_REPLY_ID = 0x601
RIG_HEARTBEAT_ID = 0x700
LOOP_HEARTBEAT_ID = 0x701
#: the ids each side sends (rig.dbc's transmitters): the other side's to read
LOOP_TO_RIG_IDS = frozenset((SAMPLE_REQUEST_ID, DA_COMMAND_ID, MAINT_REQUEST_ID, LOOP_HEARTBEAT_ID))
RIG_TO_LOOP_IDS = frozenset((AD_SAMPLE_ID, SAMPLE_META_ID, MAINT_REPLY_ID, RIG_HEARTBEAT_ID))

#: data length code of every frame id
DLC: dict[int, int] = {
    SAMPLE_REQUEST_ID: 8,
    AD_SAMPLE_ID: 8,
    SAMPLE_META_ID: 8,
    DA_COMMAND_ID: 8,
    MAINT_REQUEST_ID: 8,
    MAINT_REPLY_ID: 8,
    RIG_HEARTBEAT_ID: 6,
    LOOP_HEARTBEAT_ID: 6,
}
#: frame name (as in rig.dbc) of every frame id
FRAME_NAMES: dict[int, str] = {
    SAMPLE_REQUEST_ID: "SAMPLE_REQUEST",
    AD_SAMPLE_ID: "AD_SAMPLE",
    SAMPLE_META_ID: "SAMPLE_META",
    DA_COMMAND_ID: "DA_COMMAND",
    MAINT_REQUEST_ID: "MAINT_REQUEST",
    MAINT_REPLY_ID: "MAINT_REPLY",
    RIG_HEARTBEAT_ID: "RIG_HEARTBEAT",
    LOOP_HEARTBEAT_ID: "LOOP_HEARTBEAT",
}

COUNTER_MODULO = 16
CODE_MAX = 4095
STEP_US_MAX = (1 << 24) - 1
HW_TIME_MODULO = 1 << 32
#: SAMPLE_META's rx_errors and refused are counts modulo this
META_COUNT_MODULO = 64
SESSION_MAX = 0xFFFF
#: byte offset of the 16-bit mac in the frames that carry one (it covers the bytes before it)
MAC_OFFSET: dict[int, int] = {SAMPLE_REQUEST_ID: 6, DA_COMMAND_ID: 6, LOOP_HEARTBEAT_ID: 4}


class StatusFlag(IntFlag):
    """SAMPLE_META status bits (bits 4..11 of the frame)."""

    WATCHDOG_TRIPPED = 0x01  # no DA command within the watchdog timeout: outputs are 0 V
    SENSOR_FAULT = 0x02  # a sensor channel is stuck / disconnected (reads a rail)
    AMPLIFIER_FAULT = 0x04  # a power amplifier is faulted (no torque)
    BENCH_MODE = 0x08  # a bench (maintenance) action holds/spins a joint or presses the gauge
    LOCKSTEP = 0x10  # the rig advances exactly step_us per SAMPLE_REQUEST
    FAULT_INJECTED = 0x20  # a fault is being injected on purpose


class RequestFlag(IntFlag):
    """SAMPLE_REQUEST flag bits (bit 4 onwards)."""

    RESYNC = 0x01  # loop (re)started: the rig forgets its counter history, lease to ``session``


class DaFlag(IntFlag):
    """DA_COMMAND flag bits (bit 28 onwards)."""

    ZERO = 0x01  # outputs to 0 V now, whatever the codes say
    ARM = 0x02  # re-arm the watchdog with this command


class HeartbeatState(IntEnum):
    INIT = 0
    IDLE = 1
    RUNNING = 2
    BENCH = 3
    FAULT = 4
    STOPPING = 5


class MaintOp(IntEnum):
    """MAINT_REQUEST operations; ``index`` and ``value`` meanings in the comments."""

    HOLD_JOINT = 1  # index joint 0|1, value angle [rad]
    SPIN_JOINT = 2  # index joint 0|1, value rate [rad/s]
    PRESS_GAUGE = 3  # value load on the strain gauge [N] (F1 sign convention)
    RELEASE = 4  # end every bench action
    REARM_WATCHDOG = 5
    READ_DA = 6  # index DA channel 0|1 -> reply value: DA volts [V]
    READ_TRUE = 7  # index ReadTrueIndex -> reply value: true quantity (SI)
    SET_FAULT = 8  # index FaultKind, value kind-specific (see FaultKind)
    CLEAR_FAULTS = 9
    RESET_PLANT = 10  # index joint 0|1, value angle [rad]; joint put at rest there
    PING = 11  # reply ok, value = rig time [s]


class ReadTrueIndex(IntEnum):
    """``index`` of MaintOp.READ_TRUE (AD channel order, then the applied torques)."""

    F1 = 0  # [N]
    Q1 = 1  # [rad]
    Q1_DOT = 2  # [rad/s]
    Q2 = 3  # [rad]
    Q2_DOT = 4  # [rad/s]
    TAU1 = 5  # applied motor torque [N m]
    TAU2 = 6  # [N m]


class FaultKind(IntEnum):
    """``index`` of MaintOp.SET_FAULT; ``value`` meaning per kind."""

    DROP = 1  # value: share 0..1 of frames the rig drops
    DELAY = 2  # value: extra delay of every reply [ms]
    CORRUPT = 3  # value: share 0..1 of replies sent corrupted
    STUCK = 4  # value: AD channel 0..4 that freezes at its current code
    DISCONNECT = 5  # value: AD channel 0..4 that reads the rail
    AMPLIFIER = 6  # value: 1 = amplifiers faulted (no torque), 0 = healthy
    NOISE_BURST = 7  # value: extra sensor noise rms [V] on every AD channel


class MaintStatus(IntEnum):
    OK = 0
    UNKNOWN_OP = 1
    BAD_INDEX = 2
    BAD_VALUE = 3
    UNSUPPORTED = 4
    FAILED = 5
    NOT_LEASED = 6  # refused for authority: the sender does not hold the rig's lease


_MAINT_OPS = frozenset(int(o) for o in MaintOp)
#: the MAINT ops anyone may send (they change nothing); every other op needs the lease
READ_ONLY_OPS = frozenset((int(MaintOp.PING), int(MaintOp.READ_DA), int(MaintOp.READ_TRUE)))
_MAINT_STATUSES = frozenset(int(s) for s in MaintStatus)
_HB_STATES = frozenset(int(s) for s in HeartbeatState)
_STATUS_MASK = int(
    StatusFlag.WATCHDOG_TRIPPED
    | StatusFlag.SENSOR_FAULT
    | StatusFlag.AMPLIFIER_FAULT
    | StatusFlag.BENCH_MODE
    | StatusFlag.LOCKSTEP
    | StatusFlag.FAULT_INJECTED
)
_REQ_MASK = int(RequestFlag.RESYNC)
_DA_MASK = int(DaFlag.ZERO | DaFlag.ARM)


# --- frames ------------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class SampleRequest:
    """0x100 loop->rig: sample now (lockstep rig: advance ``step_us`` first)."""

    counter: int
    step_us: int
    flags: int = 0  # RequestFlag
    session: int = 0  # lease session id (1..65535)
    mac: int = 0  # truncated MAC (drivers.secoc), 0 when off


@dataclass(frozen=True, slots=True)
class AdSampleFrame:
    """0x110 rig->loop: five 12-bit AD codes (ch0 F1, ch1 q1, ch2 q1_dot, ch3 q2, ch4 q2_dot)."""

    counter: int
    codes: tuple[int, int, int, int, int]


@dataclass(frozen=True, slots=True)
class SampleMeta:
    """0x111 rig->loop: status flags, hardware time of the sample [us, mod 2^32], counts (mod 64)
    of malformed and of refused frames, and the pair's E2E CRC-8 (:mod:`drivers.e2e`)."""

    counter: int
    status: int  # StatusFlag
    hw_time_us: int
    rx_errors: int = 0  # mod 64
    refused: int = 0  # mod 64
    crc: int = 0

    @property
    def watchdog_tripped(self) -> bool:
        return bool(self.status & StatusFlag.WATCHDOG_TRIPPED)

    @property
    def sensor_fault(self) -> bool:
        return bool(self.status & StatusFlag.SENSOR_FAULT)

    @property
    def amplifier_fault(self) -> bool:
        return bool(self.status & StatusFlag.AMPLIFIER_FAULT)

    @property
    def bench_mode(self) -> bool:
        return bool(self.status & StatusFlag.BENCH_MODE)

    @property
    def lockstep(self) -> bool:
        return bool(self.status & StatusFlag.LOCKSTEP)

    @property
    def fault_injected(self) -> bool:
        return bool(self.status & StatusFlag.FAULT_INJECTED)


@dataclass(frozen=True, slots=True)
class DaCommand:
    """0x120 loop->rig: DA codes (da0 = tau1, da1 = tau2); ``counter`` of the sample answered."""

    counter: int
    codes: tuple[int, int]
    flags: int = 0  # DaFlag
    session: int = 0
    mac: int = 0


@dataclass(frozen=True, slots=True)
class Heartbeat:
    """0x700 (``source="rig"``) / 0x701 (``source="loop"``) periodic heartbeat; ``session`` is the
    rig's lease holder (0 = none) or the loop's own session; ``mac`` (loop only) 0 when off;
    ``instance`` (rig only) a number the rig process drew as it started, 1..65535 (0: not
    said), so that a node tells two rigs answering on one bus from one rig (two instances'
    heartbeats interleave) or a restarted one (one instance follows the other)."""

    counter: int
    state: int  # HeartbeatState
    source: str = "rig"
    session: int = 0
    mac: int = 0
    instance: int = 0


@dataclass(frozen=True, slots=True)
class MaintenanceRequest:
    """0x600 tool->rig: bench action, fault injection, readback (see :class:`MaintOp`)."""

    op: int  # MaintOp
    index: int = 0  # 0..15
    value: float = 0.0
    tag: int = 0  # echoed in the reply (0..15)
    session: int = 0  # lease session, or the truncated MAC with authentication on


@dataclass(frozen=True, slots=True)
class MaintenanceReply:
    """0x601 rig->tool: reply to a MaintenanceRequest with the same op, index and tag."""

    op: int
    index: int
    status: int  # MaintStatus
    value: float = 0.0
    tag: int = 0

    @property
    def ok(self) -> bool:
        return self.status == MaintStatus.OK


Frame = (
    SampleRequest
    | AdSampleFrame
    | SampleMeta
    | DaCommand
    | Heartbeat
    | MaintenanceRequest
    | MaintenanceReply
)

_F32, _AD_CHANNELS = struct.Struct("<f"), ("ch0", "ch1", "ch2", "ch3", "ch4")


# --- encode ------------------------------------------------------------------------------------
def _bad(name: str, value: object, cond: str) -> ProtocolError:
    return ProtocolError(f"{name} = {value!r} must satisfy {cond}")


def _u(name: str, value: int, hi: int) -> int:
    if type(value) is not int:
        if isinstance(value, bool) or not hasattr(value, "__index__"):
            raise _bad(name, value, f"integer 0 <= {name} <= {hi}")
        value = value.__index__()
    if not 0 <= value <= hi:
        raise _bad(name, value, f"0 <= {name} <= {hi}")
    return value


def _f32(name: str, value: float) -> bytes:
    try:
        v = float(value)
        if not math.isfinite(v):
            raise ValueError
        return _F32.pack(v)
    except (ValueError, TypeError, OverflowError, struct.error):
        raise _bad(name, value, "be a finite float32") from None


def encode_payload(msg: Frame) -> tuple[int, bytes]:
    """Encode a frame to ``(arbitration_id, data)``; raises ProtocolError on out-of-range fields."""
    t = type(msg)
    if t is DaCommand:
        c = msg.codes
        if len(c) != 2:
            raise _bad("DaCommand.codes", c, "two codes")
        fields = (
            _u("counter", msg.counter, 15),
            _u("da0", c[0], CODE_MAX),
            _u("da1", c[1], CODE_MAX),
            _u("DaCommand.flags", int(msg.flags), _DA_MASK),
            _u("session", msg.session, SESSION_MAX),
            _u("mac", msg.mac, 0xFFFF),
        )
        if msg.flags & ~_DA_MASK:
            raise _bad("DaCommand.flags", msg.flags, f"only bits {_DA_MASK:#x}")
        return DA_COMMAND_ID, da_command_payload(*fields)
    if t is SampleRequest:
        f = _u("SampleRequest.flags", int(msg.flags), 0xFF)
        if f & ~_REQ_MASK:
            raise _bad("SampleRequest.flags", f, f"only bits {_REQ_MASK:#x}")
        x = (
            _u("counter", msg.counter, 15)
            | f << 4
            | _u("step_us", msg.step_us, STEP_US_MAX) << 8
            | _u("session", msg.session, SESSION_MAX) << 32
            | _u("mac", msg.mac, 0xFFFF) << 48
        )
        return SAMPLE_REQUEST_ID, x.to_bytes(8, "little")
    if t is AdSampleFrame:
        c = msg.codes
        if len(c) != 5:
            raise _bad("AdSampleFrame.codes", c, "five codes")
        codes = [_u(name, c[i], CODE_MAX) for i, name in enumerate(_AD_CHANNELS)]
        return AD_SAMPLE_ID, ad_sample_payload(_u("counter", msg.counter, 15), codes)
    if t is SampleMeta:
        s = _u("SampleMeta.status", int(msg.status), 0xFF)
        if s & ~_STATUS_MASK:
            raise _bad("SampleMeta.status", s, f"only bits {_STATUS_MASK:#x}")
        return SAMPLE_META_ID, sample_meta_payload(
            _u("counter", msg.counter, 15),
            s,
            _u("hw_time_us", msg.hw_time_us, HW_TIME_MODULO - 1),
            _u("rx_errors", msg.rx_errors, META_COUNT_MODULO - 1),
            _u("refused", msg.refused, META_COUNT_MODULO - 1),
            _u("crc", msg.crc, 0xFF),
        )
    if t is Heartbeat:
        if msg.source == "rig":
            fid = RIG_HEARTBEAT_ID
        elif msg.source == "loop":
            fid = LOOP_HEARTBEAT_ID
        else:
            raise _bad("Heartbeat.source", msg.source, "source in ('rig', 'loop')")
        st = _u("Heartbeat.state", int(msg.state), 255)
        if st not in _HB_STATES:
            raise _bad("Heartbeat.state", st, "a HeartbeatState")
        head = bytes((_u("counter", msg.counter, 15), st))
        session = _u("session", msg.session, SESSION_MAX).to_bytes(2, "little")
        if fid == RIG_HEARTBEAT_ID:
            if msg.mac:
                raise _bad("Heartbeat.mac", msg.mac, "0 (a rig heartbeat has no mac)")
            return fid, head + session + _u("instance", msg.instance, 0xFFFF).to_bytes(2, "little")
        if msg.instance:
            raise _bad("Heartbeat.instance", msg.instance, "0 (a loop heartbeat has no instance)")
        return fid, head + session + _u("mac", msg.mac, 0xFFFF).to_bytes(2, "little")
    if t is MaintenanceRequest:
        op = _u("MaintenanceRequest.op", int(msg.op), 255)
        if op not in _MAINT_OPS:
            raise _bad("MaintenanceRequest.op", op, "a MaintOp")
        head = bytes((op, _u("index", int(msg.index), 15) | _u("tag", msg.tag, 15) << 4)) + _u(
            "session", msg.session, SESSION_MAX
        ).to_bytes(2, "little")
        return MAINT_REQUEST_ID, head + _f32("value", msg.value)
    if t is MaintenanceReply:
        op = _u("MaintenanceReply.op", int(msg.op), 255)
        if op not in _MAINT_OPS:
            raise _bad("MaintenanceReply.op", op, "a MaintOp")
        st = _u("MaintenanceReply.status", int(msg.status), 255)
        if st not in _MAINT_STATUSES:
            raise _bad("MaintenanceReply.status", st, "a MaintStatus")
        head = bytes((op, _u("index", int(msg.index), 255), _u("tag", msg.tag, 255), st))
        return MAINT_REPLY_ID, head + _f32("value", msg.value)
    raise ProtocolError(f"cannot encode {msg!r}: not a protocol frame")


def ad_sample_payload(counter: int, codes: list[int] | tuple[int, ...]) -> bytes:
    """The AD_SAMPLE payload of fields already in range (unchecked, as :func:`da_command_payload`;
    the rig's card makes the codes in range, every sample)."""
    c0, c1, c2, c3, c4 = codes
    x = counter | c0 << 4 | c1 << 16 | c2 << 28 | c3 << 40 | c4 << 52
    return x.to_bytes(8, "little")


def sample_meta_payload(
    counter: int, status: int, hw_time_us: int, rx_errors: int, refused: int, crc: int = 0
) -> bytes:
    """The SAMPLE_META payload of fields already in range (unchecked, as above)."""
    x = counter | status << 4 | hw_time_us << 12 | crc << 44 | rx_errors << 52 | refused << 58
    return x.to_bytes(8, "little")


def da_command_payload(
    counter: int, da0: int, da1: int, flags: int, session: int, mac: int = 0
) -> bytes:
    """The DA_COMMAND payload of fields already in range (unchecked: :func:`encode_payload`
    checks them; the loop's session makes them in range, every cycle)."""
    x = counter | da0 << 4 | da1 << 16 | flags << 28 | session << 32 | mac << 48
    return x.to_bytes(8, "little")


def encode(msg: Frame) -> can.Message:
    """Encode a frame as a classic 11-bit python-can Message (raises ProtocolError)."""
    fid, data = encode_payload(msg)
    return can.Message(arbitration_id=fid, data=data, is_extended_id=False, dlc=len(data))


# --- decode ------------------------------------------------------------------------------------
def _d_sample_request(x: int) -> SampleRequest:
    flags = (x >> 4) & 0xF
    if flags & ~_REQ_MASK:
        raise ProtocolError("SAMPLE_REQUEST: spare bits set")
    return SampleRequest(x & 0xF, (x >> 8) & 0xFFFFFF, flags, (x >> 32) & 0xFFFF, x >> 48)


def _d_ad_sample(x: int) -> AdSampleFrame:
    return AdSampleFrame(
        x & 0xF,
        (
            (x >> 4) & 0xFFF,
            (x >> 16) & 0xFFF,
            (x >> 28) & 0xFFF,
            (x >> 40) & 0xFFF,
            (x >> 52) & 0xFFF,
        ),
    )


def _d_sample_meta(x: int) -> SampleMeta:
    status = (x >> 4) & 0xFF
    if status & ~_STATUS_MASK:
        raise ProtocolError("SAMPLE_META: spare bits set")
    return SampleMeta(
        x & 0xF,
        status,
        (x >> 12) & 0xFFFFFFFF,
        (x >> 52) & 0x3F,
        x >> 58,
        (x >> 44) & 0xFF,
    )


def _d_da_command(x: int) -> DaCommand:
    flags = (x >> 28) & 0xF
    if flags & ~_DA_MASK:
        raise ProtocolError("DA_COMMAND: spare bits set")
    return DaCommand(
        x & 0xF, ((x >> 4) & 0xFFF, (x >> 16) & 0xFFF), flags, (x >> 32) & 0xFFFF, x >> 48
    )


def _d_heartbeat(x: int, source: str) -> Heartbeat:
    state = (x >> 8) & 0xFF
    if x & 0xF0 or state not in _HB_STATES:
        raise ProtocolError(f"HEARTBEAT: spare bits set or unknown state {state}")
    if source == "rig":
        return Heartbeat(x & 0xF, state, source, (x >> 16) & 0xFFFF, 0, x >> 32)
    return Heartbeat(x & 0xF, state, source, (x >> 16) & 0xFFFF, x >> 32)


def _value(data: bytes | bytearray, name: str) -> float:
    v = _F32.unpack_from(data, 4)[0]
    if not math.isfinite(v):
        raise ProtocolError(f"{name}: value is not finite")
    return v


def decode_payload(arbitration_id: int, data: bytes | bytearray) -> Frame:
    """Decode ``(arbitration_id, data)``; raises ProtocolError on anything not in the protocol."""
    n = DLC.get(arbitration_id)
    if n is None:
        raise ProtocolError(f"unknown frame id {arbitration_id:#x}")
    if len(data) != n:
        raise ProtocolError(
            f"{FRAME_NAMES[arbitration_id]}: DLC {len(data)} (expected {n}), id {arbitration_id:#x}"
        )
    if arbitration_id == AD_SAMPLE_ID:
        return _d_ad_sample(int.from_bytes(data, "little"))
    if arbitration_id == SAMPLE_META_ID:
        return _d_sample_meta(int.from_bytes(data, "little"))
    if arbitration_id == DA_COMMAND_ID:
        return _d_da_command(int.from_bytes(data, "little"))
    if arbitration_id == SAMPLE_REQUEST_ID:
        return _d_sample_request(int.from_bytes(data, "little"))
    if arbitration_id == RIG_HEARTBEAT_ID:
        return _d_heartbeat(int.from_bytes(data, "little"), "rig")
    if arbitration_id == LOOP_HEARTBEAT_ID:
        return _d_heartbeat(int.from_bytes(data, "little"), "loop")
    op = data[0]
    if op not in _MAINT_OPS:
        raise ProtocolError(f"{FRAME_NAMES[arbitration_id]}: unknown op {op}")
    if arbitration_id == MAINT_REQUEST_ID:
        b1 = data[1]
        session = data[2] | data[3] << 8
        return MaintenanceRequest(op, b1 & 0xF, _value(data, "MAINT_REQUEST"), b1 >> 4, session)
    index, tag, b3 = data[1], data[2], data[3]
    if b3 not in _MAINT_STATUSES:
        raise ProtocolError(f"MAINT_REPLY: unknown status {b3}")
    return MaintenanceReply(op, index, b3, _value(data, "MAINT_REPLY"), tag)


def decode(msg: can.Message) -> Frame:
    """Decode a python-can Message; raises ProtocolError on an unknown id, an extended, remote,
    error or CAN-FD frame, a wrong DLC, a spare bit set, an unknown enum value or a non-finite
    float."""
    if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame or msg.is_fd:
        raise ProtocolError(f"not a classic 11-bit data frame: {msg!r}")
    data = msg.data
    if data is None or msg.dlc != len(data):
        raise ProtocolError(
            f"DLC {msg.dlc} does not match {0 if data is None else len(data)} bytes"
        )
    return decode_payload(msg.arbitration_id, data)


def counter_delta(new: int, old: int) -> int:
    """Forward distance ``(new - old) mod 16`` between two 4-bit counters (0 = repeated)."""
    return (new - old) & 0xF


def next_counter(c: int) -> int:
    """``(c + 1) mod 16``."""
    return (c + 1) & 0xF


def load_dbc():
    """The cantools database of ``rig.dbc`` (cantools imported lazily: not on the hot path)."""
    import cantools

    return cantools.database.load_file(str(DBC_PATH))
