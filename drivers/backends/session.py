"""Loop side of the wire protocol, independent of the carrier (used by ``can`` and ``sim``).

:class:`LoopSession` numbers the SAMPLE_REQUESTs (4-bit counter on the wire, unwrapped ``seq``
here), pairs the AD_SAMPLE and SAMPLE_META that echo the pending request's counter into an
:class:`AdSample`, unwraps the rig's 32-bit microsecond clock, and builds DA_COMMANDs. Frames that
do not answer the pending request are dropped and counted:

- ``repeated``: a frame of the sample already delivered (duplicate);
- ``duplicates``: a frame answering, again, a request that was sent once (not RESYNC, not sent
  again: :meth:`LoopSession.resent`) and has been answered. A rig answers each request once; a
  CAN bus may deliver a frame twice now and then (a retransmission after an error in the last
  bit), but duplicates for two requests in a row are a second rig answering on the bus
  (:attr:`LoopSession.two_rigs`, ``drivers.errors.RigConflictError``);
- ``stale``: an answer to an older request (counter 1..8 behind the pending one), e.g. a late reply
  after a timeout;
- ``jumps``: a counter that was never asked for (ahead of the pending one);
- ``unsolicited``: a sample frame while no request is pending;
- ``incomplete``: a request superseded while only one of its two frames had arrived;
- ``e2e_failed``: a pair whose CRC-8 (SAMPLE_META ``e2e_crc``, :func:`drivers.e2e.sample_crc`)
  does not match: a corrupted sample, never delivered (the cycle sees a missed sample).

Authority (``rig.dbc``): the session has a random lease ``session`` id (1..65535) sent in every
command frame, and with a :class:`drivers.secoc.FrameAuthenticator` :meth:`LoopSession.encode` signs
SAMPLE_REQUEST, DA_COMMAND, LOOP_HEARTBEAT and MAINT_REQUEST frames with the freshness value of
each (the request number, the number of the request a command answers, the heartbeat number).
The rig's counts of malformed and of refused frames come modulo 64 in SAMPLE_META; the session
sums their forward differences from its first sample into ``RigStatus.rx_errors`` / ``refused``.

:func:`maintenance_requests` / :func:`maintenance_result` translate ``maintenance(op, **kwargs)``
calls into MAINT_REQUEST frames and their replies back into a dict.
"""

from __future__ import annotations

import math
import secrets
import time
from collections.abc import Sequence
from typing import Any

import can
import numpy as np

from drivers.backends.base import DA_LIMIT_V, AdSample, RigStatus, check_da_volts
from drivers.card import AD_GAINS, CODE_ZERO, volts_to_code
from drivers.e2e import sample_crc
from drivers.errors import LeaseError, MaintenanceError
from drivers.protocol import (
    DA_COMMAND_ID,
    HW_TIME_MODULO,
    LOOP_HEARTBEAT_ID,
    MAINT_REQUEST_ID,
    META_COUNT_MODULO,
    READ_ONLY_OPS,
    SAMPLE_REQUEST_ID,
    STEP_US_MAX,
    AdSampleFrame,
    DaCommand,
    DaFlag,
    FaultKind,
    Frame,
    Heartbeat,
    HeartbeatState,
    MaintenanceReply,
    MaintenanceRequest,
    MaintOp,
    MaintStatus,
    ReadTrueIndex,
    RequestFlag,
    SampleMeta,
    SampleRequest,
    da_command_payload,
    encode_payload,
)
from drivers.secoc import FrameAuthenticator

_ARM = int(DaFlag.ARM)
_F64 = np.dtype(np.float64)
COUNTERS = (
    "samples",
    "timeouts",
    "repeated",
    "duplicates",
    "stale",
    "jumps",
    "unsolicited",
    "incomplete",
    "hw_time_backwards",
    "e2e_failed",
)


def new_session_id() -> int:
    """A random lease session id, 1..65535 (0 means none on the wire)."""
    return 1 + secrets.randbelow(0xFFFF)


class LoopSession:
    """Protocol state of one loop talking to one rig (see the module docstring).

    ``ad_gains`` are the AD programmable gains the rig uses per channel (D.1 reads every channel
    at gain 1), used to turn codes into volts; ``session`` the lease id (default: random);
    ``auth`` signs the command frames (message authentication on).
    """

    def __init__(
        self,
        ad_gains: Sequence[int] = (1, 1, 1, 1, 1),
        session: int | None = None,
        auth: FrameAuthenticator | None = None,
    ) -> None:
        if len(ad_gains) != 5 or any(g not in AD_GAINS for g in ad_gains):
            raise ValueError(f"ad_gains = {tuple(ad_gains)} must be five of {AD_GAINS}")
        self.session = new_session_id() if session is None else int(session)
        if not 1 <= self.session <= 0xFFFF:
            raise ValueError(f"session = {session!r} must be 1..65535")
        self.auth = auth
        # volts = code * 20/4096/g - 10/g
        self._scale_f = tuple(20.0 / 4096.0 / g for g in ad_gains)
        self._offset_f = tuple(10.0 / g for g in ad_gains)
        self.counts: dict[str, int] = dict.fromkeys(COUNTERS, 0)
        self.seq = -1  # unwrapped number of the last request
        self.pending: int | None = None  # counter of the outstanding request
        self.last_done: int | None = None  # counter of the last delivered sample
        self._ad: AdSampleFrame | None = None
        self._meta: SampleMeta | None = None
        self._hw_last: int | None = None
        self._hw_wraps = 0
        self._sent_command = False
        self._ad_data: bytes | None = None
        self._meta_data: bytes | None = None
        self._done_seq = -1  # request number of the last delivered sample
        self.heartbeats = 0  # LOOP_HEARTBEATs made (their freshness value)
        self._counts_raw: tuple[int, int] | None = None  # last (rx_errors, refused) mod 64
        #: SAMPLE_REQUEST frames by (counter, step_us, flags), never changed once made
        self._request_messages: dict[tuple[int, int, int], can.Message] = {}
        #: the last sample's RigStatus and what it was made from (the same, most cycles)
        self._status: RigStatus | None = None
        self._status_of: tuple[int, int, int] | None = None
        self.rig_rx_errors = 0
        self.rig_refused = 0
        self._sent_once = False  # the pending request was sent once (not RESYNC, not again)
        #: per counter: its last request was sent once and answered (a frame more: duplicates)
        self._answered_once = [False] * 16
        self._duplicated: int | None = None  # the request number a duplicate last answered
        self.two_rigs = False  # duplicates answered two requests in a row

    # --- requests -------------------------------------------------------------------------------
    def request(self, step_s: float) -> SampleRequest:
        """The next SAMPLE_REQUEST; ``step_s`` [s] is rounded to whole microseconds."""
        return SampleRequest(*self._next_request(step_s), self.session)

    def request_message(self, step_s: float) -> can.Message:
        """``encode(request(step_s))``, the same frame (the loop's request, every cycle: without
        message authentication one of the 16 counters' frames, made once per step and kept)."""
        fields = self._next_request(step_s)
        kept = self._request_messages if self.auth is None else None
        msg = kept.get(fields) if kept is not None else None
        if msg is None:
            msg = self.encode(SampleRequest(*fields, self.session))
            if kept is not None and len(kept) < 64:
                kept[fields] = msg
        return msg

    def _next_request(self, step_s: float) -> tuple[int, int, int]:
        """(counter, step_us, flags) of the next SAMPLE_REQUEST, counted as sent."""
        if not (math.isfinite(step_s) and step_s >= 0.0):
            raise ValueError(f"step_s = {step_s!r} must be finite and >= 0")
        step_us = round(step_s * 1e6)
        if step_us > STEP_US_MAX:
            raise ValueError(f"step_s = {step_s!r} must be <= {STEP_US_MAX * 1e-6:.3f} s")
        if self.pending is not None and (self._ad is not None or self._meta is not None):
            self.counts["incomplete"] += 1
        if self.last_done is None:
            # until the rig has answered, the RESYNC request again, the same frame (request
            # number 0): a rig that is slow to answer it serves it once (lockstep: the plant
            # advances once) and a lease is claimed however many were lost
            self.seq = 0
            flags = int(RequestFlag.RESYNC)
        else:
            self.seq += 1
            flags = 0
        counter = self.seq & 0xF
        self.pending = counter
        self._ad = self._meta = None
        self._sent_once = not flags
        self._answered_once[counter] = False
        return counter, step_us, flags

    def resent(self) -> None:
        """The pending request was sent again (a lockstep retransmit): a second answer to it is
        the rig's answer to the second, not a duplicate."""
        self._sent_once = False

    def heartbeat(self, state: int = HeartbeatState.RUNNING) -> Heartbeat:
        """The next LOOP_HEARTBEAT of this session."""
        self.heartbeats += 1
        return Heartbeat(self.heartbeats & 0xF, int(state), "loop", self.session)

    def encode(self, frame: Frame) -> can.Message:
        """``frame`` as a python-can Message, signed when message authentication is on."""
        fid, data = encode_payload(frame)
        auth = self.auth
        if auth is not None:
            if fid == SAMPLE_REQUEST_ID:
                data = auth.sign(fid, data, self.seq)
            elif fid == DA_COMMAND_ID:
                data = auth.sign(fid, data, self._da_seq(frame.counter))
            elif fid == LOOP_HEARTBEAT_ID:
                data = auth.sign(fid, data, self.heartbeats)
            elif fid == MAINT_REQUEST_ID and frame.op not in READ_ONLY_OPS:
                data = auth.sign_maintenance(data, self.session, max(self.seq, 0))
        return can.Message(arbitration_id=fid, data=data, is_extended_id=False, dlc=len(data))

    def _da_seq(self, counter: int) -> int:
        """Request number of the sample a command with ``counter`` answers."""
        base = self._done_seq if self._done_seq >= 0 else max(self.seq, 0)
        return base - ((base - counter) & 0xF)

    def timed_out(self) -> None:
        """Count a read that ended without a sample (the request stays pending until the next)."""
        self.counts["timeouts"] += 1

    # --- replies --------------------------------------------------------------------------------
    def feed(
        self,
        frame: AdSampleFrame | SampleMeta,
        rx_ns: int | None = None,
        data: bytes | bytearray | None = None,
    ) -> AdSample | None:
        """Take an AD_SAMPLE or SAMPLE_META (``data``: its payload as received, for the E2E
        check; re-encoded from ``frame`` if not given); returns the sample once both halves are
        in and the pair passed its CRC-8."""
        c = frame.counter
        if self.pending is None or c != self.pending:
            if self._answered_once[c]:
                self.counts["duplicates"] += 1
                answered = self.seq - ((self.seq - c) & 0xF)  # the request it answers, again
                if self._duplicated == answered - 1:
                    self.two_rigs = True
                self._duplicated = answered
            elif c == self.last_done:
                self.counts["repeated"] += 1
            elif self.pending is None:
                self.counts["unsolicited"] += 1
            elif 1 <= ((self.pending - c) & 0xF) <= 8:
                self.counts["stale"] += 1
            else:
                self.counts["jumps"] += 1
            return None
        if type(frame) is AdSampleFrame:
            if self._ad is not None:
                self.counts["repeated"] += 1
                return None
            self._ad = frame
            self._ad_data = data
        else:
            if self._meta is not None:
                self.counts["repeated"] += 1
                return None
            self._meta = frame
            self._meta_data = data
        if self._ad is None or self._meta is None:
            return None
        ad_data = self._ad_data
        if ad_data is None:
            ad_data = encode_payload(self._ad)[1]
        meta_data = self._meta_data
        if meta_data is None:
            meta_data = encode_payload(self._meta)[1]
        if sample_crc(ad_data, meta_data, self.session) != self._meta.crc:
            # a corrupted pair: dropped like a lost one (the request stays pending)
            self.counts["e2e_failed"] += 1
            self._ad = self._meta = None
            return None
        return self._complete(rx_ns)

    def _complete(self, rx_ns: int | None) -> AdSample:
        ad, meta = self._ad, self._meta
        assert ad is not None and meta is not None
        raw = meta.hw_time_us
        if self._hw_last is not None and raw < self._hw_last:
            if self._hw_last - raw > HW_TIME_MODULO // 2:
                self._hw_wraps += 1
            else:
                self.counts["hw_time_backwards"] += 1
        self._hw_last = raw
        raw_counts = (meta.rx_errors, meta.refused)
        last = self._counts_raw
        if last is not None:
            self.rig_rx_errors += (raw_counts[0] - last[0]) % META_COUNT_MODULO
            self.rig_refused += (raw_counts[1] - last[1]) % META_COUNT_MODULO
        self._counts_raw = raw_counts
        status_of = (meta.status, self.rig_rx_errors, self.rig_refused)
        if status_of != self._status_of:
            self._status_of = status_of
            self._status = RigStatus.from_flags(*status_of)
        c = c0, c1, c2, c3, c4 = tuple(ad.codes)
        (s0, s1, s2, s3, s4), (o0, o1, o2, o3, o4) = self._scale_f, self._offset_f
        sample = AdSample(
            seq=self.seq,
            hw_time_s=(self._hw_wraps * HW_TIME_MODULO + raw) * 1e-6,
            codes=c,
            # code * 20/4096/g - 10/g per channel, in plain floats (the same IEEE operations as
            # the array expression), as a tuple: no array made on the loop's path
            volts=(c0 * s0 - o0, c1 * s1 - o1, c2 * s2 - o2, c3 * s3 - o3, c4 * s4 - o4),
            status=self._status,
            rx_time_ns=time.perf_counter_ns() if rx_ns is None else rx_ns,
        )
        self.last_done = ad.counter
        self._answered_once[ad.counter] = self._sent_once
        self._done_seq = self.seq
        self.pending = None
        self._ad = self._meta = None
        self.counts["samples"] += 1
        return sample

    # --- commands -------------------------------------------------------------------------------
    def _da_counter(self) -> int:
        if self.last_done is not None:
            return self.last_done
        return self.seq & 0xF if self.seq >= 0 else 0

    def da_command(self, volts: Any) -> DaCommand:
        """DA_COMMAND for volts (2,) [V]; ``ValueError`` on non-finite or |v| > 10 V. The first
        command of a session carries ARM (a fresh loop arms the rig's watchdog)."""
        v0, v1 = check_da_volts(volts).tolist()
        counter, codes, flags = self._da_fields(v0, v1)
        return DaCommand(counter, codes, flags, self.session)

    def _da_fields(self, v0: float, v1: float) -> tuple[int, tuple[int, int], int]:
        """(counter, codes, flags) of the next DA_COMMAND for checked volts [V], counted as
        sent (ARM on the session's first)."""
        flags = 0 if self._sent_command else _ARM
        self._sent_command = True
        return self._da_counter(), (volts_to_code(v0), volts_to_code(v1)), flags

    def da_message(self, volts: Any) -> can.Message:
        """``encode(da_command(volts))`` in one step, the same frame (the loop's command, every
        cycle: no DaCommand made or checked field by field when the volts are in range)."""
        if type(volts) is np.ndarray and volts.dtype is _F64 and volts.shape == (2,):
            v0, v1 = volts.tolist()
        else:
            v0, v1 = check_da_volts(volts).tolist()
        if self.auth is not None or not (abs(v0) <= DA_LIMIT_V and abs(v1) <= DA_LIMIT_V):
            return self.encode(self.da_command(volts))  # raises on NaN, inf, |v| > 10 V
        counter, (c0, c1), flags = self._da_fields(v0, v1)
        data = da_command_payload(counter, c0, c1, flags, self.session)
        return can.Message(arbitration_id=DA_COMMAND_ID, data=data, is_extended_id=False, dlc=8)

    def zero_command(self) -> DaCommand:
        """DA_COMMAND with the ZERO flag (outputs 0 V now)."""
        return DaCommand(self._da_counter(), (CODE_ZERO, CODE_ZERO), int(DaFlag.ZERO), self.session)


# --- maintenance ----------------------------------------------------------------------------------
_TRUE_NAMES = {
    "F1": ReadTrueIndex.F1,
    "q1": ReadTrueIndex.Q1,
    "q1_dot": ReadTrueIndex.Q1_DOT,
    "q2": ReadTrueIndex.Q2,
    "q2_dot": ReadTrueIndex.Q2_DOT,
    "tau1": ReadTrueIndex.TAU1,
    "tau2": ReadTrueIndex.TAU2,
}
_FAULT_NAMES = {k.name.lower(): k for k in FaultKind}

#: maintenance op names (``maintenance(op, ...)``) and their keyword arguments
MAINTENANCE_OPS: dict[str, str] = {
    "hold_joint": "joint (0|1), angle [rad]",
    "spin_joint": "joint (0|1), rate [rad/s]",
    "press_gauge": "load [N] (F1 sign convention: -3 = a 3 N push)",
    "release": "",
    "rearm_watchdog": "",
    "read_da": "-> da0, da1 [V]",
    "read_true": "quantity (F1 q1 q1_dot q2 q2_dot tau1 tau2; default all) -> value(s)",
    "set_fault": "kind (drop delay corrupt stuck disconnect amplifier noise_burst), value",
    "clear_faults": "",
    "reset_plant": "q1 and/or q2 [rad] (joint put at rest there)",
    "ping": "-> value = rig time [s]",
}


def _joint(kwargs: dict[str, Any]) -> int:
    j = kwargs.pop("joint", kwargs.pop("index", None))
    if j not in (0, 1):
        raise ValueError(f"joint = {j!r} must be 0 or 1")
    return int(j)


def _value(kwargs: dict[str, Any], *names: str, default: float | None = None) -> float:
    for n in names:
        if n in kwargs:
            return float(kwargs.pop(n))
    if default is None:
        raise ValueError(f"missing argument {names[0]!r}")
    return default


def maintenance_requests(op: str, **kwargs: Any) -> list[tuple[str, MaintenanceRequest]]:
    """``(label, request)`` pairs for one ``maintenance(op, **kwargs)`` call (tag 0: the backend
    sets it). ``ValueError`` on an unknown op or bad/missing/unexpected arguments."""
    kw = dict(kwargs)
    if op not in MAINTENANCE_OPS:
        raise ValueError(f"unknown maintenance op {op!r}; known: {', '.join(MAINTENANCE_OPS)}")
    out: list[tuple[str, MaintenanceRequest]]
    if op == "hold_joint":
        j = _joint(kw)
        out = [("value", MaintenanceRequest(MaintOp.HOLD_JOINT, j, _value(kw, "angle", "value")))]
    elif op == "spin_joint":
        j = _joint(kw)
        out = [("value", MaintenanceRequest(MaintOp.SPIN_JOINT, j, _value(kw, "rate", "value")))]
    elif op == "press_gauge":
        out = [("value", MaintenanceRequest(MaintOp.PRESS_GAUGE, 0, _value(kw, "load", "value")))]
    elif op == "read_da":
        out = [(f"da{i}", MaintenanceRequest(MaintOp.READ_DA, i)) for i in (0, 1)]
    elif op == "read_true":
        q = kw.pop("quantity", kw.pop("index", None))
        if q is None:
            out = [
                (n, MaintenanceRequest(MaintOp.READ_TRUE, int(i))) for n, i in _TRUE_NAMES.items()
            ]
        else:
            idx = _TRUE_NAMES.get(q) if isinstance(q, str) else ReadTrueIndex(int(q))
            if idx is None:
                raise ValueError(f"quantity = {q!r} must be one of {', '.join(_TRUE_NAMES)}")
            out = [("value", MaintenanceRequest(MaintOp.READ_TRUE, int(idx)))]
    elif op == "set_fault":
        kind = kw.pop("kind", kw.pop("index", None))
        k = _FAULT_NAMES.get(kind) if isinstance(kind, str) else None
        if k is None and isinstance(kind, int) and kind in FaultKind._value2member_map_:
            k = FaultKind(kind)
        if k is None:
            raise ValueError(f"kind = {kind!r} must be one of {', '.join(_FAULT_NAMES)}")
        val = _value(kw, "value", default=1.0)
        out = [("value", MaintenanceRequest(MaintOp.SET_FAULT, int(k), val))]
    elif op == "reset_plant":
        out = []
        for j, name in enumerate(("q1", "q2")):
            if name in kw:
                out.append((name, MaintenanceRequest(MaintOp.RESET_PLANT, j, float(kw.pop(name)))))
        if not out:
            raise ValueError("reset_plant needs q1 and/or q2 [rad]")
    else:  # release, rearm_watchdog, clear_faults, ping
        out = [("value", MaintenanceRequest(MaintOp[op.upper()], 0, 0.0))]
    if kw:
        raise ValueError(f"maintenance {op!r}: unexpected argument(s) {sorted(kw)}")
    for _, req in out:
        if not math.isfinite(req.value):
            raise ValueError(f"maintenance {op!r}: value = {req.value!r} must be finite")
    return out


def maintenance_result(
    op: str, labels: Sequence[str], replies: Sequence[MaintenanceReply]
) -> dict[str, Any]:
    """Fold the replies into ``{"op", "ok", "status", <label>: value ...}``; raises
    :class:`MaintenanceError` if the rig refused one of the requests."""
    result: dict[str, Any] = {"op": op, "ok": True, "status": "ok"}
    for label, rep in zip(labels, replies, strict=True):
        if rep.status == MaintStatus.NOT_LEASED:
            raise LeaseError(
                f"rig refused maintenance {op!r}: this session does not hold the rig's lease "
                "(another loop or tool commands it, or its lease expired)"
            )
        if rep.status != MaintStatus.OK:
            name = MaintStatus(rep.status).name.lower()
            raise MaintenanceError(
                f"rig refused maintenance {op!r} (op {rep.op}, index {rep.index}): {name}"
            )
        result[label] = rep.value
    if op == "read_da":
        result["volts"] = [result["da0"], result["da1"]]
    return result
