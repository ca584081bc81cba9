"""``sim`` backend: the virtual rig in-process, lockstep, through the same frames as on a bus.

Every cycle goes through the wire codec exactly as the ``can`` backend does, only without a
carrier: the SAMPLE_REQUEST is encoded and decoded "on the rig side", the rig advances exactly the
requested step with the held DA outputs (``VirtualRig.advance``), samples (``VirtualRig.sample``),
and its AD_SAMPLE + SAMPLE_META are encoded, decoded and paired by the same
:class:`drivers.backends.session.LoopSession`; a DA command is turned into 12-bit codes, encoded
and decoded, and applied as codes (``VirtualRig.apply_da_codes``). So the sim exercises the
protocol, the counters, the 32-bit clock unwrapping and the DA quantisation, and a lockstep run
over ``sim`` gives the same numbers as one over a bus. The frame faults of the rig (drop, delay,
corrupt; ``virtual_hw.faults``) are honoured with the rig's ``frame_rng``.

``virtual_hw`` is imported lazily (only ``virtual_hw.sim_backend`` may import it).
"""

from __future__ import annotations

import collections
import contextlib
import time
from pathlib import Path
from typing import Any, ClassVar

import can
import numpy as np

from drivers import protocol as p
from drivers.backends.base import AdSample, BackendError, IoBackend
from drivers.backends.session import LoopSession, maintenance_requests, maintenance_result


def _make_rig(config: Any, seed: int, watchdog_ms: float | None = None) -> Any:
    from virtual_hw.config import VirtualRigConfig, load_rig_config, validate_rig_config
    from virtual_hw.rig import VirtualRig

    if config is None:
        cfg = VirtualRigConfig()
    elif isinstance(config, VirtualRigConfig):
        cfg = config
    elif isinstance(config, dict):
        cfg = validate_rig_config(config)
    elif isinstance(config, str | Path):
        cfg = load_rig_config(config)
    else:
        raise TypeError(f"config = {config!r} must be a VirtualRigConfig, a dict or a TOML path")
    if watchdog_ms is not None:
        data = cfg.model_dump()
        data.setdefault("watchdog", {})["timeout_ms"] = float(watchdog_ms)
        cfg = validate_rig_config(data)
    return VirtualRig(cfg, seed=seed)


class SimBackend(IoBackend):
    """The virtual rig in-process (lockstep only).

    :param config: ``VirtualRigConfig``, a dict, a TOML path, or None (defaults).
    :param seed: the rig's seed (a run is deterministic for a seed).
    :param rig: an existing ``virtual_hw.VirtualRig`` to drive instead.
    :param frame_faults: honour the rig's drop/delay/corrupt faults (default True).
    :param mode: must be ``"lockstep"`` if given (the sim has no clock of its own).
    :param watchdog_ms: override the rig config's watchdog timeout [ms].
    """

    name: ClassVar[str] = "sim"
    timing = "lockstep"

    def __init__(
        self,
        config: Any = None,
        seed: int = 0,
        rig: Any = None,
        frame_faults: bool = True,
        mode: str = "lockstep",
        watchdog_ms: float | None = None,
    ) -> None:
        if mode != "lockstep":
            raise ValueError(f"mode = {mode!r}: the sim backend runs in lockstep only")
        self._watchdog_ms = watchdog_ms
        self._config = config
        self._seed = int(seed)
        self._rig = rig
        self.frame_faults = frame_faults
        self._session: LoopSession | None = None
        self._queue: collections.deque[tuple[int, can.Message]] = collections.deque()
        self._closed = False
        self.counts: dict[str, int] = {
            "rx_frames": 0,
            "rx_errors": 0,
            "tx_frames": 0,
            "dropped_replies": 0,
            "dropped_commands": 0,
            "refused_commands": 0,
        }

    @property
    def rig(self) -> Any:
        """The ``virtual_hw.VirtualRig`` (for tests: ``true_state()``)."""
        if self._rig is None:
            self.open()
        return self._rig

    def open(self) -> None:
        if self._closed:
            raise BackendError("sim backend was closed; make a new one")
        if self._session is not None:
            return
        if self._rig is None:
            self._rig = _make_rig(self._config, self._seed, self._watchdog_ms)
        self._rig.lockstep = True
        gains = tuple(getattr(getattr(self._rig, "sensors", None), "ad_gains", (1,) * 5))
        self._session = LoopSession(gains)
        # the can backend's lease claim and timing probe, a step-0 sample: so that a lockstep run
        # over sim and one over a bus draw the same samples
        self.request_sample(0.0)
        self.read_sample(0.0)

    def _require(self) -> LoopSession:
        if self._session is None:
            if self._closed:
                raise BackendError("sim backend is closed")
            self.open()
        assert self._session is not None
        return self._session

    # --- the rig side: decode what the loop sent, act, encode the replies ----------------------
    def _to_rig(self, frame: p.Frame) -> p.Frame:
        self.counts["tx_frames"] += 1
        return p.decode(p.encode(frame))

    def _faulty(self) -> bool:
        return self.frame_faults and self._rig.faults.frame_faults()

    def request_sample(self, step_s: float) -> None:
        session = self._require()
        req = self._to_rig(session.request(step_s))
        rig = self._rig
        rig.advance(req.step_us * 1e-6)
        ad_data, meta_data = rig.sample_reply(req.counter, req.session)
        ad = can.Message(arbitration_id=p.AD_SAMPLE_ID, data=ad_data, is_extended_id=False)
        meta = can.Message(arbitration_id=p.SAMPLE_META_ID, data=meta_data, is_extended_id=False)
        due = 0
        if self._faulty():
            faults = rig.faults
            due = time.perf_counter_ns() + round(faults.delay_ms * 1e6)
        for msg in (ad, meta):
            if self._faulty():
                if rig.faults.drop(rig.frame_rng):
                    self.counts["dropped_replies"] += 1
                    continue
                msg.data = bytearray(rig.faults.corrupt(bytes(msg.data), rig.frame_rng))
            self._queue.append((due, msg))

    def read_sample(self, timeout_s: float) -> AdSample | None:
        session = self._require()
        deadline = time.perf_counter_ns() + round(max(0.0, timeout_s) * 1e9)
        while self._queue:
            due, msg = self._queue[0]
            if due > deadline:
                break  # delayed beyond the timeout: it arrives (stale) next cycle
            self._queue.popleft()
            if due:
                while time.perf_counter_ns() < due:
                    time.sleep(max(0.0, (due - time.perf_counter_ns()) * 1e-9))
            self.counts["rx_frames"] += 1
            try:
                frame = p.decode(msg)
            except p.ProtocolError:
                self.counts["rx_errors"] += 1
                continue
            sample = session.feed(frame, data=msg.data)  # only AD_SAMPLE / SAMPLE_META queued
            if sample is not None:
                return sample
        session.timed_out()
        return None

    def _command(self, cmd: p.DaCommand) -> None:
        cmd = self._to_rig(cmd)
        rig = self._rig
        if self._faulty() and rig.faults.drop(rig.frame_rng):
            self.counts["dropped_commands"] += 1
            return
        ok = rig.apply_da_codes(
            cmd.codes, arm=bool(cmd.flags & p.DaFlag.ARM), zero=bool(cmd.flags & p.DaFlag.ZERO)
        )
        if not ok:
            self.counts["refused_commands"] += 1  # watchdog tripped: outputs stay 0 V

    def write_da(self, volts: np.ndarray) -> None:
        self._command(self._require().da_command(volts))

    def zero_outputs(self) -> None:
        self._command(self._require().zero_command())

    def close(self) -> None:
        if self._closed:
            return
        if self._session is not None:
            with contextlib.suppress(Exception):
                self.zero_outputs()
        self._closed = True
        self._session = None
        self._queue.clear()

    def maintenance(self, op: str, **kwargs: Any) -> dict[str, Any]:
        """As :meth:`drivers.backends.can_backend.CanBackend.maintenance`, in-process."""
        self._require()
        labelled = maintenance_requests(op, **kwargs)
        replies = []
        for tag, (_, req) in enumerate(labelled, start=1):
            r = self._to_rig(p.MaintenanceRequest(req.op, req.index, req.value, tag))
            status, value = self._rig.maintenance(r.op, r.index, r.value)
            rep = p.MaintenanceReply(r.op, r.index, int(status), float(value), r.tag)
            replies.append(p.decode(p.encode(rep)))
        return maintenance_result(op, [lab for lab, _ in labelled], replies)

    def stats(self) -> dict[str, int]:
        base = self._session.counts if self._session is not None else {}
        return {**base, **self.counts}
