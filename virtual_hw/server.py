"""The ``virtual-hw`` process: a :class:`~virtual_hw.rig.VirtualRig` behind the rig's wire protocol.

One thread, one python-can bus (``udp_multicast``, ``zenoh`` via ``drivers.zenoh_bus``, or any
real interface); frames are encoded and decoded only with ``drivers.protocol`` (``drivers/rig.dbc``
is the layout's source of truth).

Modes (docs/design.md §3):

* ``realtime``: the plant integrates on this process's own monotonic clock: between frames the
  loop advances the rig to "now" (bus reads time out every ``idle_s``, 2 ms), and a SAMPLE_REQUEST
  first catches the plant up to the instant it arrived, then is answered at once with AD_SAMPLE
  + SAMPLE_META (hw_time_us = the rig's clock). ``step_us`` is ignored. If the process was stalled
  for more than ``max_catch_up_s`` (1 s), the clock is slipped and that is logged.

  Event time = arrival time, as on a card: a frame takes effect at the instant the carrier
  received it (the bus timestamp, e.g. the kernel's SO_TIMESTAMPNS on udp_multicast, when it is
  plausible: within ``max_catch_up_s`` before now), not when this Python process got around to
  reading it. So when the process itself is stalled (preempted, its vCPU throttled by the host,
  RT throttling), the frames that arrived meanwhile are applied at their own times: the plant
  is never advanced past an input that is waiting in the socket (idle catch-up to "now" happens
  only after a read found the socket empty), a DA_COMMAND counts for the watchdog when it
  arrived, and a sample is taken at the instant it was requested. After such a stall the
  backlog is read at once; a SAMPLE_REQUEST that a newer one in the backlog supersedes is not
  answered (the loop gave up on it; answering the whole backlog would only delay the answer it
  waits for), counted in ``counts["superseded"]`` (not an rx error).

  Pauses: hardware never stalls, but this emulator can (a vCPU frozen by the hypervisor for
  10-100 ms, real-time throttling). When the serving loop finds it did not run for more than
  ``pause_s`` (20 ms; its reads wait at most ``idle_s``), the emulated world pauses with it: the
  rig's clock is slipped by the time it was not running (the plant does not move, the watchdog
  does not count it), logged and counted in ``counts["pauses"]`` / ``counts["paused_ms"]``; never
  behind the plant (a frame that arrived inside the stall, handled at its arrival time before
  the stall was seen, has already advanced the plant that far). A
  stall of the loop alone still trips the watchdog, and a stall of the rig alone still shows as
  missing samples at the loop: only the emulator's own absence is not charged to the emulated
  hardware.
* ``lockstep``: each SAMPLE_REQUEST advances the plant by exactly ``step_us`` with the held DA,
  then samples: for a seed, the samples are bit-identical from run to run. The watchdog runs on
  that simulated clock (a loop that stops asking also stops the arm). A request asked again (the
  same session and counter: a lost or late reply) gets the same sample, without advancing, also
  after that session's lease lapsed and is claimed again (a loop whose first attempt gave up on a
  late rig); another session never gets it.

Authority (``virtual_hw.lease``, ``drivers/rig.dbc``): only the lease holder, the session that
claimed the free rig with its RESYNC SAMPLE_REQUEST, is obeyed: its SAMPLE_REQUESTs are served,
its DA_COMMANDs applied, its state-changing MAINT ops carried out (the read-only ones answer
anyone; a refused one is answered ``not_leased``). Every other command frame, or one whose MAC
fails when message authentication is on, is refused, counted in ``refused`` (SAMPLE_META, apart
from ``rx_errors``) and logged (the first, then summaries). When the holder goes silent for the
lease timeout (wall time, its LOOP_HEARTBEAT included), or says STOPPING, the lease ends and the
outputs go to 0 V at once, in lockstep as in real time: outside a lease the rig never drives the
motors, and a new lease starts from 0 V. RIG_HEARTBEAT carries the holder's session (0 = none).

Sequence rules (counted in ``rx_errors``, reported in every SAMPLE_META, never fatal): a
SAMPLE_REQUEST's counter must be the previous one + 1 (mod 16): a repeated one is refused (no
advance, no reply), any other jump counted and served (lost requests must not stall the loop);
RESYNC starts a new history. A DA_COMMAND must answer the last sample sent (its counter), once: a
stale, jumping or repeated one is counted and ignored (the held DA stays), except that ZERO is
always obeyed (0 V); ARM re-arms a tripped watchdog (``virtual_hw.watchdog``), and a command a
tripped watchdog refuses is counted in ``refused``. Unknown ids, wrong DLCs, spare bits, unknown
ops, non-finite floats (``ProtocolError``) and refused maintenance requests are rx errors;
rig->loop frames are ``echoes`` (udp_multicast loops a sender's datagrams back; the socket
filter drops this rig's own ids, its RIG_HEARTBEAT apart).

Heartbeat: RIG_HEARTBEAT every ``heartbeat_s`` (0.1 s): state INIT (no request yet), IDLE,
RUNNING, BENCH, FAULT (watchdog tripped or a fault injected), STOPPING (the last, on exit); the
lease holder; the instance this process drew (``drivers.rig_instances``). Another instance's
heartbeat is another rig answering on the same bus: logged as an error, once per instance.
Logging: one line per state change, rx-error summaries at most once per second. On SIGTERM/SIGINT
the outputs go to 0 V, a STOPPING heartbeat is sent, the bus is shut down, exit status 0.
"""

from __future__ import annotations

import contextlib
import heapq
import json
import logging
import math
import os
import time
from collections import Counter, deque
from typing import Literal

import can

from drivers import protocol as p
from drivers.backends.carrier import send_timeout
from virtual_hw.heartbeat import RigHeartbeat, heartbeat_state
from virtual_hw.lease import Lease
from virtual_hw.rig import VirtualRig
from virtual_hw.state_log import CountLog, StateLog

__all__ = ["CARRIER_BACKOFF_AFTER", "RigServer"]

#: receive failures in a row after which the carrier is read with a 1 ms pause (a dead socket)
CARRIER_BACKOFF_AFTER = 1000

log = logging.getLogger("virtual_hw")

_LOOP_TO_RIG = (p.SampleRequest, p.DaCommand, p.MaintenanceRequest)
# flag bits as plain ints for the per-frame path (an IntFlag operation costs a microsecond)
_RESYNC = int(p.RequestFlag.RESYNC)
_ZERO = int(p.DaFlag.ZERO)
_ARM = int(p.DaFlag.ARM)
_HB_NAMES = {int(s): s.name for s in p.HeartbeatState}


class RigServer:
    """Serve ``rig`` on ``bus`` until :meth:`stop` is called (see the module docstring).

    ``yield_after_reply``: give the CPU up once a sample pair is out (a SCHED_FIFO rig at the
    loop's priority on the loop's CPU: the loop, woken by the pair, runs now with both frames
    waiting, instead of being woken by each)."""

    def __init__(
        self,
        rig: VirtualRig,
        bus: can.BusABC,
        mode: Literal["realtime", "lockstep"] = "realtime",
        heartbeat_s: float = 0.1,
        idle_s: float = 0.002,
        max_catch_up_s: float = 1.0,
        where: str | None = None,
        pause_s: float = 0.02,
        lease: Lease | None = None,
        yield_after_reply: bool = False,
    ) -> None:
        if mode not in ("realtime", "lockstep"):
            raise ValueError(f"mode = {mode!r} must be 'realtime' or 'lockstep'")
        self.rig = rig
        self.bus, self._send_timeout = bus, send_timeout(bus, 0.05)  # a send waits <= 50 ms
        self.where = where or str(getattr(bus, "channel_info", "bus"))
        self.mode = mode
        self.rig.lockstep = mode == "lockstep"
        self.heartbeat_s = heartbeat_s
        self.idle_s = idle_s
        self.max_catch_up_s = max_catch_up_s
        self.pause_s = pause_s
        self._pause_log = CountLog()
        self._stop = False
        self._t0 = 0.0
        self._last_request: int | None = None
        self._answered: int | None = None  # counter of the last sample sent
        self._da_done = False
        self._delayed: list[tuple[float, int, can.Message]] = []
        self._seq = 0
        self.errors: Counter[str] = Counter()
        self.counts: Counter[str] = Counter()
        self._error_log = CountLog()
        self._state_log = StateLog()
        self._loop_seen = False
        self._backlog: deque[can.Message] = deque()
        self._event_s: float | None = None  # arrival time [rig s] of the frame being handled
        #: a frame this late [s] means this process was stalled: read the backlog at once
        self.stall_s = 2.0 * idle_s
        self._carrier_errors_in_row = 0
        #: the last sample pair sent (session, counter, AD_SAMPLE data, SAMPLE_META data), for a
        #: repeated request
        self._last_reply: tuple[int, int, bytes, bytes] | None = None
        self.lease = lease if lease is not None else Lease(rig.config.lease.timeout_s)
        self._refused_log = CountLog()
        self.yield_after_reply = yield_after_reply  # sched_yield once a pair is out (docstring)
        self.heartbeat = RigHeartbeat()

    # -- control -------------------------------------------------------------------------------
    def stop(self) -> None:
        """Ask :meth:`serve_forever` to return (safe from a signal handler)."""
        self._stop = True

    def now_s(self) -> float:
        """Seconds since the server started (realtime plant clock)."""
        return time.monotonic() - self._t0

    def serve_forever(self) -> None:
        """Run until :meth:`stop`; then outputs 0 V, STOPPING heartbeat (the bus stays open)."""
        self._t0 = time.monotonic()
        log.info(
            "virtual rig %s (instance %04x) serving on %s, mode %s, step %.0f us, watchdog %s ms, "
            "seed %d",
            self.rig.config.rig_id,
            self.heartbeat.instance,
            self.where,
            self.mode,
            self.rig.step_s * 1e6,
            self.rig.config.watchdog.timeout_ms if self.rig.watchdog.enabled else "off",
            self.rig.seed,
        )
        next_hb = 0.0
        realtime = self.mode == "realtime"
        idle = True  # the last read found no frame waiting: the plant may advance to "now"
        last = self.now_s()
        try:
            while not self._stop:
                now = self.now_s()
                if realtime:
                    if now - last > self.pause_s:
                        now = self._pause(now - last - self.idle_s)
                    last = now
                    if idle:
                        self._catch_up(now)
                if self._delayed:
                    self._flush_delayed(now)
                if self.lease.holder and self.lease.expired() and self._still_silent():
                    self._end_lease(
                        f"lost: no frame from it for {self.lease.silence_s():.3f} s (timeout "
                        f"{self.lease.timeout_s:g} s)"
                    )
                if now >= next_hb:
                    self._heartbeat()
                    next_hb = now + self.heartbeat_s
                    self._state_log.update(self.rig)
                if self._backlog:
                    self.handle(self._backlog.popleft())
                    continue
                timeout = min(self.idle_s, max(0.0, next_hb - now))
                if self._delayed:
                    timeout = min(timeout, max(0.0, self._delayed[0][0] - now))
                try:
                    msg = self.bus.recv(timeout)
                except (can.CanError, OSError, ValueError) as exc:
                    self._carrier_error(exc)
                    continue
                self._carrier_errors_in_row = 0
                idle = msg is None
                if msg is None:
                    continue
                if realtime and self.now_s() - self._arrival_s(msg) > self.stall_s:
                    self._read_backlog()
                self.handle(msg)
        finally:
            self.shutdown_outputs()

    def _carrier_error(self, exc: Exception) -> None:
        """A datagram the carrier could not decode (garbage on the port) is counted and the next
        frame is read at once: bad input never stalls the rig. Only a carrier that fails
        ``CARRIER_BACKOFF_AFTER`` times in a row (a dead socket) is read with a 1 ms pause, so it
        does not spin."""
        self._error("carrier", f"bus receive failed: {exc}")
        self._carrier_errors_in_row += 1
        if self._carrier_errors_in_row >= CARRIER_BACKOFF_AFTER:
            time.sleep(0.001)

    def _still_silent(self) -> bool:
        """Whether the lease holder is still silent once every frame waiting has been handled:
        after a stall of this process the loop's frames sent meanwhile are still in the socket,
        and the lease must not lapse for a silence that was this process's own."""
        self._read_backlog()
        while self._backlog:
            self.handle(self._backlog.popleft())
        return bool(self.lease.holder) and self.lease.expired()

    def _read_backlog(self, limit: int = 256) -> None:
        """After a stall: take every frame already waiting (they are handled in order)."""
        while len(self._backlog) < limit:
            try:
                m = self.bus.recv(0.0)
            except (can.CanError, OSError, ValueError):
                return
            if m is None:
                return
            self._backlog.append(m)

    def shutdown_outputs(self) -> None:
        """Outputs to 0 V now and say STOPPING (idempotent)."""
        self.rig.zero_outputs()
        with contextlib.suppress(Exception):
            self._send(self.heartbeat.stopping())
        refusals = ", ".join(f"{k} {v}" for k, v in sorted(self.lease.refusals.items()))
        log.info(
            "virtual rig %s stopping: outputs 0 V (t = %.3f s, %d samples, %d DA and %d zero "
            "commands applied, rx_errors %d, refused %d%s)",
            self.rig.config.rig_id,
            self.rig.time_s,
            self.counts["samples"],
            self.counts["da_commands"],
            self.counts["zero_commands"],
            self.rig.rx_errors,
            self.lease.refused,
            f": {refusals}" if refusals else "",
        )
        summary = {
            **{k: int(v) for k, v in self.counts.items()},
            "rx_errors": self.rig.rx_errors,
            "refused": self.lease.refused,
            "refusals": {k: int(v) for k, v in self.lease.refusals.items()},
            "errors": {k: int(v) for k, v in self.errors.items()},
            "lease_grants": self.lease.grants,
        }
        log.info("final counts %s", json.dumps(summary, sort_keys=True))

    # -- clock ---------------------------------------------------------------------------------
    def _catch_up(self, t: float) -> None:
        """Realtime: integrate the plant up to rig time ``t`` [s] (slip the clock if the process
        was stalled for more than ``max_catch_up_s``)."""
        behind = t - self.rig.time_s
        if behind > self.max_catch_up_s:
            log.warning("rig clock %.3f s behind wall time: slipping the clock", behind)
            shift = behind - self.rig.step_s
            self._t0 += shift
            t -= shift
            if self._event_s is not None:
                self._event_s -= shift
        self.rig.advance_to(t)

    def _pause(self, gap_s: float) -> float:
        """This process did not run for ``gap_s`` [s]: slip the clock, never behind the plant
        (see the module docstring); returns the new now."""
        gap_s = min(gap_s, self.now_s() - self.rig.time_s)
        self._t0 += gap_s
        if gap_s <= 0.0:
            return self.now_s()
        self.counts["pauses"] += 1
        self.counts["paused_ms"] += round(gap_s * 1e3)
        if self._pause_log.due(self.counts["pauses"]) is not None:
            log.warning(
                "rig process was not running for %.1f ms (host/vCPU stall or RT throttling): "
                "emulated time paused (%d pauses, %d ms so far)",
                gap_s * 1e3,
                self.counts["pauses"],
                self.counts["paused_ms"],
            )
        return self.now_s()

    def _arrival_s(self, msg: can.Message) -> float:
        """Rig time [s] at which ``msg`` arrived: its bus timestamp (wall clock, as python-can
        interfaces stamp received frames) when plausible, else now."""
        now = self.now_s()
        ts = msg.timestamp
        if ts:
            t = ts - (time.time() - time.monotonic()) - self._t0
            if now - self.max_catch_up_s <= t <= now + 1e-3:
                return min(t, now)
        return now

    def _event_time(self) -> float:
        """Rig time of the input being handled (realtime; now outside :meth:`handle`)."""
        return self.now_s() if self._event_s is None else self._event_s

    # -- frames --------------------------------------------------------------------------------
    def handle(self, msg: can.Message) -> None:
        """Dispatch one received frame; bad frames are counted, never raised."""
        self.counts["rx_frames"] += 1
        try:
            frame = p.decode(msg)
        except p.ProtocolError as exc:
            self._error("decode", str(exc))
            return
        if self.mode == "realtime":
            self._event_s = self._arrival_s(msg)
            try:
                self._dispatch(frame, msg.data)
            finally:
                self._event_s = None
        else:
            self._dispatch(frame, msg.data)

    def _dispatch(self, frame: p.Frame, data: bytes | bytearray) -> None:
        t = type(frame)
        if t is p.SampleRequest:
            self._on_request(frame, data)
        elif t is p.DaCommand:
            if self.lease.admit_command(frame, data):
                self._on_da(frame)
            else:
                self._refused("DA_COMMAND", frame.session)
        elif t is p.MaintenanceRequest:
            self._on_maintenance(frame, data)
        elif t is p.Heartbeat and frame.source == "loop":
            self._on_loop_heartbeat(frame, data)
        elif t is p.Heartbeat and self.heartbeat.other_rig(frame.instance):
            self.counts["other_rigs"] += 1
            log.error(
                "another rig (instance %04x) sends heartbeats on %s: two rigs answer the same "
                "requests and obey the same commands (a loop stops on it); stop one of them",
                frame.instance,
                self.where,
            )
        else:
            self.counts["echoes"] += 1  # rig->loop frames (own frames looped back, other rigs)

    def _on_loop_heartbeat(self, hb: p.Heartbeat, data: bytes | bytearray) -> None:
        self.counts["loop_heartbeats"] += 1
        refused = self.lease.refused
        if not self.lease.admit_heartbeat(hb, data):
            if self.lease.refused != refused:
                self._refused("LOOP_HEARTBEAT", hb.session)
            return
        if not self._loop_seen:
            self._loop_seen = True
            log.info("loop heartbeat seen (state %s)", _HB_NAMES.get(hb.state, hb.state))
        if hb.state == p.HeartbeatState.STOPPING:
            log.info("loop says STOPPING")
            self._loop_seen = False
            self._end_lease("handed back (the loop says STOPPING)", logging.INFO)

    def _end_lease(self, why: str, level: int = logging.WARNING) -> None:
        """The lease ends: outputs 0 V now (outside a lease the rig never drives the motors)."""
        old = self.lease.release()
        self.rig.zero_outputs()
        self._last_request = None
        self._answered = None
        # the cached reply stays: only its own session may have it again (``_on_request``)
        self.counts["leases_ended"] += 1
        log.log(level, "lease of session %04x %s: outputs 0 V", old, why)

    def _refused(self, what: str, session: int) -> None:
        """Count a frame refused for authority (in SAMPLE_META ``refused``), log the first and
        then a summary at most once a second."""
        self.rig.refused = self.lease.refused
        total = self.lease.refused
        if self._refused_log.due(total) is not None:
            holder = f"{self.lease.holder:04x}" if self.lease.holder else "none"
            kinds = ", ".join(f"{k} {v}" for k, v in sorted(self.lease.refusals.items()))
            log.warning(
                "refused %s from session %04x (lease holder: %s): %d refused so far (%s)",
                what,
                session,
                holder,
                total,
                kinds,
            )

    def _on_request(self, req: p.SampleRequest, data: bytes | bytearray) -> None:
        lease = self.lease
        holder = lease.holder
        if not lease.admit_request(req, data):
            self._refused("SAMPLE_REQUEST", req.session)
            return
        if lease.holder != holder:
            self.rig.zero_outputs()  # a new lease starts from 0 V
            log.info("lease granted to session %04x", lease.holder)
        cached = self._last_reply
        if (
            self.mode == "lockstep"
            and cached is not None
            and cached[:2] == (req.session, req.counter)
        ):
            # the loop asks again for the sample it did not get (lost, or late: its first, RESYNC
            # request included): the same sample again, without advancing (lockstep stays exact
            # however many frames are lost or late)
            self.counts["retransmitted"] += 1
            self._reply(bytearray(cached[2]), bytearray(cached[3]))
            return
        if req.flags & _RESYNC:
            if self._last_request is not None:
                log.info("loop resynchronised (counter %d)", req.counter)
            else:
                log.info("first sample request from a loop")
            self._answered = None
            self._da_done = False
        elif self._last_request is not None:
            d = p.counter_delta(req.counter, self._last_request)
            if d == 0:  # in real time (a lockstep repeat is answered above): the sample is stale
                self._error("request_repeated", f"repeated SAMPLE_REQUEST counter {req.counter}")
                return
            if d != 1:
                self._error("request_jump", f"SAMPLE_REQUEST counter jumped by {d}")
        else:
            log.info("first sample request from a loop (no resync flag)")
        self._last_request = req.counter
        rig = self.rig
        if self.mode == "lockstep":
            rig.advance(req.step_us * 1e-6)
        else:
            if self._backlog and any(
                m.arbitration_id == p.SAMPLE_REQUEST_ID for m in self._backlog
            ):
                self.counts["superseded"] += 1  # a newer request waits: answer that one
                return
            self._catch_up(self._event_time())
        ad, meta = rig.sample_reply(req.counter, req.session)
        self.counts["samples"] += 1
        self._answered = req.counter
        self._da_done = False
        self._last_reply = (req.session, req.counter, ad, meta)
        self._reply(bytearray(ad), bytearray(meta))

    def _reply(self, ad_data: bytearray, meta_data: bytearray) -> None:
        """Send a sample pair (AD_SAMPLE, SAMPLE_META), through the frame faults."""
        rig = self.rig
        faults = rig.faults
        if faults.drop(rig.frame_rng):
            self.counts["dropped_samples"] += 1
            return
        ad = can.Message(arbitration_id=p.AD_SAMPLE_ID, data=ad_data, is_extended_id=False, dlc=8)
        meta = can.Message(
            arbitration_id=p.SAMPLE_META_ID, data=meta_data, is_extended_id=False, dlc=8
        )
        if faults.corrupt_share:
            pick = int(rig.frame_rng.integers(0, 2))
            target = ad if pick == 0 else meta
            data = faults.corrupt(bytes(target.data), rig.frame_rng)
            if data != bytes(target.data):
                self.counts["corrupted_samples"] += 1
                target.data = bytearray(data)
        if faults.delay_ms > 0:
            due = self.now_s() + faults.delay_ms * 1e-3
            for m in (ad, meta):
                self._seq += 1
                heapq.heappush(self._delayed, (due, self._seq, m))
            return
        self._send_msg(ad)
        self._send_msg(meta)
        if self.yield_after_reply:
            os.sched_yield()

    def _on_da(self, cmd: p.DaCommand) -> None:
        rig = self.rig
        if cmd.flags & _ZERO:
            if self.mode == "realtime":
                self._catch_up(self._event_time())
            rig.apply_da_codes(cmd.codes, zero=True, arm=(cmd.flags & _ARM) != 0)
            self.counts["zero_commands"] += 1
            return
        if rig.faults.drop(rig.frame_rng):
            self.counts["dropped_commands"] += 1
            return
        if self._answered is not None:
            if cmd.counter != self._answered:
                d = p.counter_delta(cmd.counter, self._answered)
                kind = "da_stale" if d >= 8 else "da_jump"
                self._error(kind, f"DA_COMMAND counter {cmd.counter}, last sample {self._answered}")
                return
            if self._da_done:
                self._error("da_repeated", f"second DA_COMMAND for sample {cmd.counter}")
                return
        self._da_done = True
        if self.mode == "realtime":
            self._catch_up(self._event_time())
        if rig.apply_da_codes(cmd.codes, arm=(cmd.flags & _ARM) != 0):
            self.counts["da_commands"] += 1
        else:
            self.counts["refused"] += 1

    def _on_maintenance(self, req: p.MaintenanceRequest, data: bytes | bytearray) -> None:
        if not self.lease.admit_maintenance(req, data):
            self._refused(f"MAINT_REQUEST op {req.op}", req.session)
            status = int(p.MaintStatus.NOT_LEASED)
            self._send(p.MaintenanceReply(req.op, req.index, status, 0.0, req.tag))
            return
        if self.mode == "realtime":
            self._catch_up(self._event_time())
        status, value = self.rig.maintenance(req.op, req.index, req.value)
        if status != p.MaintStatus.OK:
            self._error(
                "maintenance",
                f"maintenance op {req.op} index {req.index} value {req.value!r} refused: "
                f"{p.MaintStatus(status).name}",
            )
        else:
            self.counts["maintenance"] += 1
            self.counts[f"maint_op_{req.op}"] += 1
        if not math.isfinite(value) or abs(value) > 3.4e38:
            status, value = int(p.MaintStatus.FAILED), 0.0
        self._send(p.MaintenanceReply(req.op, req.index, status, value, req.tag))
        self._state_log.update(self.rig)

    # -- sending -------------------------------------------------------------------------------
    def _send(self, frame: p.Frame) -> None:
        self._send_msg(p.encode(frame))

    def _send_msg(self, msg: can.Message) -> None:
        try:
            self.bus.send(msg, timeout=self._send_timeout)
            self.counts["tx_frames"] += 1
        except (can.CanError, OSError) as exc:
            self.counts["tx_errors"] += 1
            if self.counts["tx_errors"] == 1:
                log.warning("bus send failed: %s (further send errors only counted)", exc)

    def _flush_delayed(self, now: float) -> None:
        while self._delayed and self._delayed[0][0] <= now:
            _, _, msg = heapq.heappop(self._delayed)
            self._send_msg(msg)

    def _heartbeat(self) -> None:
        state = heartbeat_state(self.rig, self._last_request is not None)
        self._send(self.heartbeat.next(state, self.lease.holder))

    # -- accounting ----------------------------------------------------------------------------
    def _error(self, kind: str, detail: str) -> None:
        self.errors[kind] += 1
        self.rig.rx_errors += 1
        total = self.rig.rx_errors
        since = self._error_log.due(total)
        if since is None:
            return
        if total == 1:
            log.warning("bad input (%s): %s; counted in rx_errors, ignored", kind, detail)
        else:
            summary = ", ".join(f"{k} {v}" for k, v in sorted(self.errors.items()))
            log.warning("rx_errors %d (+%d in %.1f s): %s", total, *since, summary)
