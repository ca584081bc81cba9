"""Loop side of the wire protocol, independent of the carrier (used by ``can`` and ``sim``).

:class:`LoopSession` numbers the SAMPLE_REQUESTs (4-bit counter on the wire, unwrapped ``seq``
here), pairs the AD_SAMPLE and SAMPLE_META that echo the pending request's counter into an
:class:`AdSample`, unwraps the rig's 32-bit microsecond clock, and builds DA_COMMANDs. Frames that
do not answer the pending request are dropped and counted:

- ``repeated``: a frame of the sample already delivered (duplicate);
- ``stale``: an answer to an older request (counter 1..8 behind the pending one), e.g. a late reply
  after a timeout;
- ``jumps``: a counter that was never asked for (ahead of the pending one);
- ``unsolicited``: a sample frame while no request is pending;
- ``incomplete``: a request superseded while only one of its two frames had arrived.

:func:`maintenance_requests` / :func:`maintenance_result` translate ``maintenance(op, **kwargs)``
calls into MAINT_REQUEST frames and their replies back into a dict.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from drivers.backends.base import AdSample, RigStatus, check_da_volts
from drivers.card import AD_GAINS, CODE_ZERO, volts_to_code
from drivers.errors import MaintenanceError
from drivers.protocol import (
    HW_TIME_MODULO,
    STEP_US_MAX,
    AdSampleFrame,
    DaCommand,
    DaFlag,
    FaultKind,
    MaintenanceReply,
    MaintenanceRequest,
    MaintOp,
    MaintStatus,
    ReadTrueIndex,
    RequestFlag,
    SampleMeta,
    SampleRequest,
)

COUNTERS = (
    "samples",
    "timeouts",
    "repeated",
    "stale",
    "jumps",
    "unsolicited",
    "incomplete",
    "hw_time_backwards",
)


class LoopSession:
    """Protocol state of one loop talking to one rig (see the module docstring).

    ``ad_gains`` are the AD programmable gains the rig uses per channel (D.1 reads every channel
    at gain 1), used to turn codes into volts.
    """

    def __init__(self, ad_gains: Sequence[int] = (1, 1, 1, 1, 1)) -> None:
        if len(ad_gains) != 5 or any(g not in AD_GAINS for g in ad_gains):
            raise ValueError(f"ad_gains = {tuple(ad_gains)} must be five of {AD_GAINS}")
        # volts = code * 20/4096/g - 10/g
        self._scale = np.array([20.0 / 4096.0 / g for g in ad_gains])
        self._offset = np.array([10.0 / g for g in ad_gains])
        self.counts: dict[str, int] = dict.fromkeys(COUNTERS, 0)
        self.seq = -1  # unwrapped number of the last request
        self.pending: int | None = None  # counter of the outstanding request
        self.last_done: int | None = None  # counter of the last delivered sample
        self._ad: AdSampleFrame | None = None
        self._meta: SampleMeta | None = None
        self._hw_last: int | None = None
        self._hw_wraps = 0
        self._sent_request = False
        self._sent_command = False

    # --- requests -------------------------------------------------------------------------------
    def request(self, step_s: float) -> SampleRequest:
        """The next SAMPLE_REQUEST; ``step_s`` [s] is rounded to whole microseconds."""
        if not (math.isfinite(step_s) and step_s >= 0.0):
            raise ValueError(f"step_s = {step_s!r} must be finite and >= 0")
        step_us = round(step_s * 1e6)
        if step_us > STEP_US_MAX:
            raise ValueError(f"step_s = {step_s!r} must be <= {STEP_US_MAX * 1e-6:.3f} s")
        if self.pending is not None and (self._ad is not None or self._meta is not None):
            self.counts["incomplete"] += 1
        self.seq += 1
        counter = self.seq & 0xF
        self.pending = counter
        self._ad = self._meta = None
        flags = 0 if self._sent_request else int(RequestFlag.RESYNC)
        self._sent_request = True
        return SampleRequest(counter, step_us, flags)

    def timed_out(self) -> None:
        """Count a read that ended without a sample (the request stays pending until the next)."""
        self.counts["timeouts"] += 1

    # --- replies --------------------------------------------------------------------------------
    def feed(self, frame: AdSampleFrame | SampleMeta, rx_ns: int | None = None) -> AdSample | None:
        """Take an AD_SAMPLE or SAMPLE_META; returns the sample once both halves are in."""
        c = frame.counter
        if self.pending is None or c != self.pending:
            if c == self.last_done:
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
        else:
            if self._meta is not None:
                self.counts["repeated"] += 1
                return None
            self._meta = frame
        if self._ad is None or self._meta is None:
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
        codes = np.array(ad.codes, dtype=np.int64)
        sample = AdSample(
            seq=self.seq,
            hw_time_s=(self._hw_wraps * HW_TIME_MODULO + raw) * 1e-6,
            codes=codes,
            volts=codes * self._scale - self._offset,
            status=RigStatus.from_flags(meta.status, meta.rx_errors),
            rx_time_ns=time.perf_counter_ns() if rx_ns is None else rx_ns,
        )
        self.last_done = ad.counter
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
        v = check_da_volts(volts)
        codes = (volts_to_code(float(v[0])), volts_to_code(float(v[1])))
        flags = 0 if self._sent_command else int(DaFlag.ARM)
        self._sent_command = True
        return DaCommand(self._da_counter(), codes, flags)

    def zero_command(self) -> DaCommand:
        """DA_COMMAND with the ZERO flag (outputs 0 V now)."""
        return DaCommand(self._da_counter(), (CODE_ZERO, CODE_ZERO), int(DaFlag.ZERO))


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
        if rep.status != MaintStatus.OK:
            name = MaintStatus(rep.status).name.lower()
            raise MaintenanceError(
                f"rig refused maintenance {op!r} (op {rep.op}, index {rep.index}): {name}"
            )
        result[label] = rep.value
    if op == "read_da":
        result["volts"] = [result["da0"], result["da1"]]
    return result
