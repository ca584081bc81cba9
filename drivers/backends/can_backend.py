"""``can`` backend: the rig protocol (drivers/rig.dbc) over any python-can bus, Zenoh included.

The bus is configured with python-can's own names, so an operator on a real bus uses
socketcan/PCAN/Kvaser unchanged::

    load_backend("can", interface="socketcan", channel="can0", bitrate=1_000_000)
    load_backend("can", interface="pcan", channel="PCAN_USBBUS1", bitrate=1_000_000)
    load_backend("can", config_file="~/can.ini", context="rig")      # python-can config section
    load_backend("can", interface="udp_multicast", channel="239.74.163.7", port=43117)
    load_backend("can", interface="zenoh", channel="rig1", connect="tcp/127.0.0.1:7447")

``interface``/``channel``/``bitrate`` and any other keyword go to ``can.Bus`` after
``can.util.load_config(path=config_file, config=..., context=context)`` has merged the config file
and ``CAN_*`` environment variables (explicit keywords win).

udp_multicast on one machine (python-can 4.6): every bus binds ``("", port)`` and joins the group,
so on Linux a bus receives every group's datagrams sent to its *port* (IP_MULTICAST_ALL), and the
kernel loops a bus's own frames back to it (receive_own_messages is "unsupported" but happens
anyway). Isolation therefore needs a distinct **port** (and group) per rig/test:
:func:`free_udp_multicast_config` picks both. Own frames coming back are dropped by the bus's
socket filter (:func:`drivers.backends.carrier.group_only`); where they still arrive (another
carrier that echoes, a python-can packing the filter does not know) they are recognised by
direction (loop->rig ids, not decoded) and counted as ``echoes``, not as errors.

Timing: ``timing="lockstep"`` or ``"realtime"`` is what the loop is told; ``"auto"`` (default) asks
the rig in :meth:`CanBackend.open` (a SAMPLE_REQUEST with step 0) and uses its LOCKSTEP flag. The
probe is repeated (the same frame: counter 0 with RESYNC, which a rig always serves) every 0.1 s,
growing to 0.5 s, until a rig answers or ``open_timeout_s`` ends: over udp_multicast a rig that
has not bound its socket yet never sees a datagram, so a single probe loses the start-up race.

Authority: the backend's :class:`LoopSession` has a random lease session id; the timing probe
(always sent by :meth:`CanBackend.open`) is its RESYNC, which claims the rig, and from then on a
heartbeat thread sends LOOP_HEARTBEAT every ``heartbeat_s`` (0.1 s) so that the rig's lease stays
alive in wall time while the loop lives, however slowly a lockstep loop computes; :meth:`close`
hands the lease back (a STOPPING heartbeat). A rig whose RIG_HEARTBEAT shows another session's
lease is reported as :class:`LeaseError`. ``auth_key_file`` turns on message authentication
(:mod:`drivers.secoc`) with the same key file as the rig's.

Bad input never kills the backend: undecodable or foreign frames, carrier errors, stale, repeated
or jumping counters are counted in :meth:`CanBackend.stats` and ignored.
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
import time
from typing import Any, ClassVar, Literal

import can
import numpy as np

from drivers import protocol as p
from drivers.backends.base import AdSample, BackendError, IoBackend
from drivers.backends.carrier import bus_description, group_only, host_only, send_timeout
from drivers.backends.session import (
    LoopSession,
    MaintenanceError,
    maintenance_requests,
    maintenance_result,
)
from drivers.errors import LeaseError, RigConflictError, TimingMismatchError
from drivers.rig_instances import RigInstances
from drivers.secoc import FrameAuthenticator, load_key

log = logging.getLogger(__name__)

_BUS_KEYS = ("interface", "channel", "bitrate")
#: [s] a rig whose RIG_HEARTBEAT (every 0.1 s) has not come for this long has gone
RIG_GONE_S = 1.0
#: [s] the longest a frame's send may wait for the carrier before it counts as failed
SEND_TIMEOUT_S = 0.1


_SECRET_KEYS = ("password", "auth_dictionary", "tls_key")


def _shown(cfg: dict[str, Any]) -> dict[str, Any]:
    """``cfg`` for an error message: secrets (a Zenoh password, ...) replaced by ``***``."""
    return {k: ("***" if k in _SECRET_KEYS and v else v) for k, v in cfg.items()}


def open_bus(
    interface: str | None = None,
    channel: Any = None,
    bitrate: int | None = None,
    config_file: str | None = None,
    context: str | None = None,
    drop_ids: frozenset[int] = frozenset(),
    **kwargs: Any,
) -> can.BusABC:
    """``can.Bus`` from python-can names, a python-can config file/section and ``CAN_*`` env;
    ``drop_ids``: frame ids this node never reads (udp_multicast: dropped in the kernel,
    :func:`drivers.backends.carrier.group_only`)."""
    given = {k: v for k, v in zip(_BUS_KEYS, (interface, channel, bitrate), strict=True) if v}
    given.update(kwargs)
    try:
        cfg = can.util.load_config(path=config_file, config=given, context=context)
    except (can.CanInterfaceNotImplementedError, ValueError) as exc:
        raise BackendError(f"CAN bus configuration refused: {exc}") from exc
    if not cfg.get("interface"):
        raise BackendError(
            "no CAN interface given (interface=..., a config file, or CAN_INTERFACE)"
        )
    try:
        bus = can.Bus(ignore_config=True, **host_only(cfg))
    except (can.CanError, OSError, ValueError, TypeError, ImportError) as exc:
        raise BackendError(f"cannot open CAN bus {_shown(cfg)}: {exc}") from exc
    if cfg.get("interface") == "udp_multicast":
        group_only(bus, drop_ids)
    if str(getattr(bus, "channel_info", "") or "unknown") == "unknown":
        # python-can leaves it "unknown" for some interfaces (udp_multicast): name the bus in
        # messages ("no sample from the rig on ...") by what was opened, without secrets
        bus.channel_info = bus_description(cfg)
    return bus


class CanBackend(IoBackend):
    """The rig protocol over a python-can bus (see the module docstring).

    :param interface, channel, bitrate: python-can bus names; further keywords go to ``can.Bus``.
    :param config_file, context: python-can config file and section (``can.util.load_config``).
    :param bus: an already open ``can.BusABC`` to use instead (not shut down by :meth:`close`
        unless ``own_bus=True``).
    :param timing: ``"auto"`` (ask the rig), ``"realtime"`` or ``"lockstep"``.
    :param ad_gains: the rig's AD gains per channel (codes -> volts), default all 1 (D.1).
    :param open_timeout_s: how long :meth:`open` waits for the rig (zenoh peer, timing probe).
    :param maintenance_timeout_s: how long a maintenance request waits for its reply.
    :param heartbeat_s: LOOP_HEARTBEAT period [s] of the heartbeat thread (0 = none).
    :param auth_key_file: message authentication key file (hex), shared with the rig.
    :param retransmit_s: lockstep: ask again for a sample not answered within this [s] (the
        rig repeats it without advancing); 0 = never.
    :param claim: take the rig's lease on :meth:`open` (the timing probe). ``False``: a
        monitor that only reads (ping, read_da, read_true) and never commands, so it can watch a
        rig another loop holds; it sends nothing on :meth:`close`.
    :param session: the lease session id (1..65535; default: a new random one). A loop that
        tries :meth:`open` again with a new backend gives it the first one's: a rig that was
        slow to start may still answer the earlier attempts' probes, and those are then this
        backend's own RESYNC (served once), not another session's lease.
    """

    name: ClassVar[str] = "can"

    def __init__(
        self,
        interface: str | None = None,
        channel: Any = None,
        bitrate: int | None = None,
        *,
        config_file: str | None = None,
        context: str | None = None,
        bus: can.BusABC | None = None,
        own_bus: bool = False,
        timing: Literal["auto", "realtime", "lockstep"] = "auto",
        ad_gains: tuple[int, ...] = (1, 1, 1, 1, 1),
        open_timeout_s: float = 5.0,
        maintenance_timeout_s: float = 1.0,
        heartbeat_s: float = 0.1,
        auth_key_file: str | None = None,
        claim: bool = True,
        retransmit_s: float = 0.05,
        session: int | None = None,
        **bus_kwargs: Any,
    ) -> None:
        # aliases the rig loop's config uses: mode=<timing> (zenoh's own mode is peer/router/
        # client, a disjoint set, and is passed through), endpoint=<zenoh connect endpoint>
        if bus_kwargs.get("mode") in ("auto", "realtime", "lockstep"):
            timing = bus_kwargs.pop("mode")
        if "endpoint" in bus_kwargs:
            if interface != "zenoh":
                raise ValueError(f"endpoint= is for interface 'zenoh', not {interface!r}")
            bus_kwargs.setdefault("connect", bus_kwargs.pop("endpoint"))
        if timing not in ("auto", "realtime", "lockstep"):
            raise ValueError(f"timing = {timing!r} must be 'auto', 'realtime' or 'lockstep'")
        self._bus_args = dict(
            interface=interface,
            channel=channel,
            bitrate=bitrate,
            config_file=config_file,
            context=context,
            **bus_kwargs,
        )
        self._bus: can.BusABC | None = bus
        self._own_bus = bus is None or own_bus
        self._send_timeout: float | None = SEND_TIMEOUT_S  # carrier.send_timeout once open
        self._requested_timing = timing
        self.timing = "lockstep" if timing == "lockstep" else "realtime"
        self._ad_gains = tuple(ad_gains)
        auth = FrameAuthenticator(load_key(auth_key_file)) if auth_key_file else None
        self._session = LoopSession(self._ad_gains, session=session, auth=auth)
        self.open_timeout_s = float(open_timeout_s)
        self.maintenance_timeout_s = float(maintenance_timeout_s)
        self.heartbeat_s = float(heartbeat_s)
        self._ready: AdSample | None = None
        self._replies: dict[int, p.MaintenanceReply] = {}
        self._tag = 0
        self.claim = bool(claim)
        self.retransmit_s = float(retransmit_s)
        self._last_request: can.Message | None = None
        self._claimed = False
        self._hb_thread: threading.Thread | None = None
        self._hb_stop = threading.Event()
        self._opened = False
        self._closed = False
        self.last_rig_heartbeat: tuple[float, int] | None = None  # (monotonic s, state)
        self.rig_lease = 0  # session holding the rig's lease, from its last heartbeat
        self.rigs = RigInstances()  # the rigs heard, by their heartbeats' instance
        self.counts: dict[str, int] = {
            "rx_frames": 0,
            "rx_errors": 0,  # undecodable frames (unknown id, DLC, garbage)
            "carrier_errors": 0,  # the bus itself raised on receive
            "echoes": 0,  # loop->rig frames seen (own frames looped back, another loop)
            "rig_heartbeats": 0,
            "maint_replies": 0,
            "tx_frames": 0,
            "tx_errors": 0,
            "retransmits": 0,  # lockstep requests sent again (a reply was lost)
        }

    # --- lifecycle ------------------------------------------------------------------------------
    @property
    def bus(self) -> can.BusABC:
        if self._bus is None:
            raise BackendError("CAN backend is not open")
        return self._bus

    def open(self) -> None:
        if self._opened:
            return
        if self._closed:
            raise BackendError("CAN backend was closed; make a new one")
        if self._bus is None:
            # its own frames, looped back by udp_multicast, never reach it
            self._bus = open_bus(**self._bus_args, drop_ids=p.LOOP_TO_RIG_IDS)
        self._send_timeout = send_timeout(self._bus, SEND_TIMEOUT_S)
        self._opened = True
        try:
            wait = getattr(self._bus, "wait_for_peer", None)
            if callable(wait):
                deadline = time.perf_counter() + self.open_timeout_s
                while not wait(max(0.0, min(0.25, deadline - time.perf_counter()))):
                    self._check_open_stop()
                    if time.perf_counter() >= deadline:
                        raise BackendError(self._no_peer())
            if not self.claim:
                return
            s = self._probe()
            self._claimed = True
            rig_timing = "lockstep" if s.status.lockstep else "realtime"
            if self._requested_timing == "auto":
                self.timing = rig_timing
            elif rig_timing != self.timing:
                raise TimingMismatchError(
                    f"the rig on {self._bus.channel_info} runs {rig_timing}, this run asks for "
                    f"{self.timing}: give --mode {rig_timing} (run.mode), or restart the rig "
                    f"with --mode {self.timing}"
                )
            if self.heartbeat_s > 0:
                self._hb_thread = threading.Thread(
                    target=self._heartbeats, name="loop-heartbeat", daemon=True
                )
                self._hb_thread.start()
        except BaseException:
            self.close()
            raise

    @property
    def session(self) -> int:
        """This loop's lease session id."""
        return self._session.session

    def _foreign_lease(self) -> int:
        """The session of another loop/tool that the rig's last heartbeat says holds it (0 if
        none or this one)."""
        lease = self.rig_lease
        return lease if lease not in (0, self._session.session) else 0

    def _probe(self) -> AdSample:
        """The timing probe and lease claim: one SAMPLE_REQUEST (step 0, RESYNC), re-sent until
        answered; :class:`LeaseError` if the rig stays leased to another session."""
        probe = self._session.encode(self._session.request(0.0))
        self._ready = None
        start = time.perf_counter()
        deadline = start + self.open_timeout_s
        wait = 0.1
        while True:
            self._send_msg(probe)
            remaining = deadline - time.perf_counter()
            s = self.read_sample(max(0.0, min(wait, remaining)))
            if s is not None:
                return s
            other = self._foreign_lease()
            now = time.perf_counter()
            if other and (now - start >= 1.0 or now >= deadline):
                raise LeaseError(
                    f"the rig on {self.bus.channel_info} is leased to session {other:04x}: "
                    "another loop or tool commands it (stop that one first)"
                )
            if now >= deadline:
                raise BackendError(self._silent_rig())
            self._check_open_stop()
            wait = min(2 * wait, 0.5)

    def _check_open_stop(self) -> None:
        """While :meth:`open` waits: give up once :attr:`open_should_stop` says so."""
        if self.open_should_stop is not None and self.open_should_stop():
            raise BackendError(
                f"start-up stopped before the rig on {self.bus.channel_info} answered: a stop "
                "was asked for"
            )

    def _no_peer(self) -> str:
        """Why no rig came alive on a carrier that knows its peers (Zenoh): nothing linked at
        the endpoint, or a session linked that shows no rig of this id."""
        bus = self.bus
        endpoint = self._bus_args.get("connect")
        where = bus.channel_info + (f" at {endpoint}" if endpoint else "")
        head = f"no rig on {where} within {self.open_timeout_s:.3g} s: "
        linked = getattr(bus, "linked_peers", None)
        if linked is None:
            return head + "no peer came alive"
        if not linked:
            return head + (
                "no Zenoh session answers there: the rig is not started or listens at another "
                "endpoint, or it refused this node's session: a TLS certificate, CA or name "
                "that does not match, a login (user, password) it does not accept"
            )
        return head + (
            f"a Zenoh session is linked ({len(linked)}) but shows no rig of this id: another "
            "rig id (run.rig_id; virtual-hw --rig-id), or the rig's access control keeps this "
            "node out (--zenoh-allow-cn / --zenoh-allow-user)"
        )

    def _silent_rig(self) -> str:
        """Why the timing probe went unanswered, as far as the bus tells."""
        waited = f"{self.open_timeout_s:.3g} s"
        where = f"{self.bus.channel_info} (a timing probe unanswered for {waited})"
        if self.counts["rig_heartbeats"] == 0:
            same = "--can-channel/--can-port"
            if self._bus_args.get("interface") == "zenoh":  # the rig id is in the key expression
                same = "--endpoint and rig id (run.rig_id; virtual-hw --rig-id)"
            return (
                f"no rig on {where}: nothing answered and no RIG_HEARTBEAT arrived. Is a rig "
                "running, on this channel/port or endpoint? (a virtual rig: virtual-hw with the "
                f"same --transport and {same})"
            )
        heard = self.last_rig_heartbeat
        quiet_s = time.monotonic() - heard[0] if heard is not None else math.inf
        if quiet_s > RIG_GONE_S:
            return (
                f"no sample from the rig on {where}, and its heartbeats stopped {quiet_s:.1f} s "
                "ago: the rig has gone (stopped, killed or its link lost)"
            )
        acl = ""
        if self._bus_args.get("interface") == "zenoh":
            acl = ", and does the rig's access control let this node's frames in?"
        return (
            f"no sample from the rig on {where}, although its heartbeats arrive: it refuses "
            "this loop's requests. Is message authentication (the MAC key) set up alike on "
            f"both sides{acl or '?'}"
        )

    def _two_rigs(self) -> str:
        """Why two rigs are said to answer on this bus (:class:`RigConflictError`)."""
        pair = self.rigs.conflict
        why = (
            f"the heartbeats of {RigInstances.describe(pair)} interleave"
            if pair is not None
            else "two requests in a row, each sent once, were answered twice"
        )
        return (
            f"two rigs answer on {self.bus.channel_info}: {why} (another virtual-hw or rig "
            "serves the same channel/port or endpoint), so a sample may be either's and every "
            "command drives both; stop one of them"
        )

    def _heartbeats(self) -> None:
        """Heartbeat thread: LOOP_HEARTBEAT every ``heartbeat_s`` until :meth:`close`."""
        session = self._session
        while not self._hb_stop.wait(self.heartbeat_s):
            bus = self._bus
            if bus is None:
                return
            # a failed send is counted in tx_errors; the loop sees a dead link by its samples
            with contextlib.suppress(BackendError):
                self._send_msg(session.encode(session.heartbeat()), bus)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        bus, self._bus = self._bus, None
        if bus is None:
            return
        self._hb_stop.set()
        if self._hb_thread is not None:
            self._hb_thread.join(timeout=1.0)
        session = self._session
        if self._claimed:
            with contextlib.suppress(Exception):
                self._send(session.zero_command(), bus)
                self._send(session.heartbeat(p.HeartbeatState.STOPPING), bus)
        if self._own_bus:
            try:
                bus.shutdown()
            except Exception:
                log.exception("CAN bus shutdown failed")

    # --- sending --------------------------------------------------------------------------------
    def _send(self, frame: p.Frame, bus: can.BusABC | None = None) -> None:
        self._send_msg(self._session.encode(frame), bus)

    def _send_msg(self, msg: can.Message, bus: can.BusABC | None = None) -> None:
        b = bus if bus is not None else self.bus
        try:
            b.send(msg, timeout=self._send_timeout)
        except (can.CanError, OSError) as exc:
            self.counts["tx_errors"] += 1
            raise BackendError(f"CAN send failed on {b.channel_info}: {exc}") from exc
        self.counts["tx_frames"] += 1

    def request_sample(self, step_s: float) -> None:
        if not self.claim:
            raise BackendError("a monitor backend (claim=False) does not command the rig")
        self._ready = None
        msg = self._session.request_message(step_s)
        self._last_request = msg
        self._send_msg(msg)

    def write_da(self, volts: np.ndarray) -> None:
        if not self.claim:
            raise BackendError("a monitor backend (claim=False) does not command the rig")
        self._send_msg(self._session.da_message(volts))

    def zero_outputs(self) -> None:
        if self.claim:  # a monitor holds no lease: the rig would refuse (and count) it
            self._send(self._session.zero_command())

    # --- receiving ------------------------------------------------------------------------------
    def _pump(self, timeout_s: float) -> None:
        """Receive and dispatch one frame (or none within ``timeout_s``)."""
        try:
            msg = self.bus.recv(timeout_s)
        except (can.CanError, OSError, ValueError):
            self.counts["carrier_errors"] += 1
            return
        if msg is None:
            return
        self._dispatch(msg, time.perf_counter_ns())

    def _dispatch(self, msg: can.Message, rx_ns: int) -> None:
        self.counts["rx_frames"] += 1
        if msg.arbitration_id in p.LOOP_TO_RIG_IDS and not msg.is_extended_id:
            # a loop's frame (this loop's own looped back, or another loop's): nothing for this
            # side, not decoded (udp_multicast echoes two a cycle, read on the real-time path)
            self.counts["echoes"] += 1
            return
        try:
            frame = p.decode(msg)
        except p.ProtocolError:
            self.counts["rx_errors"] += 1
            return
        t = type(frame)
        if t is p.AdSampleFrame or t is p.SampleMeta:
            sample = self._session.feed(frame, rx_ns, msg.data)
            if sample is not None:
                self._ready = sample
        elif t is p.MaintenanceReply:
            self.counts["maint_replies"] += 1
            self._replies[frame.tag] = frame
        elif t is p.Heartbeat:  # the rig's (the loop's id is a loop->rig id, above)
            self.counts["rig_heartbeats"] += 1
            self.last_rig_heartbeat = (time.monotonic(), frame.state)
            self.rig_lease = frame.session
            self.rigs.heard(frame.instance)  # two rigs' heartbeats: the next read is refused

    def _drain(self, limit: int = 100_000) -> None:
        """Handle every frame already waiting: a backlog (a tool that did not read while the bus
        was busy) would otherwise fill the socket buffer and drop the reply it waits for."""
        bus = self.bus
        for _ in range(limit):
            try:
                msg = bus.recv(0.0)
            except (can.CanError, OSError, ValueError):
                self.counts["carrier_errors"] += 1
                continue
            if msg is None:
                return
            self._dispatch(msg, time.perf_counter_ns())

    def poll(self) -> None:
        """Handle the frames already waiting (:meth:`IoBackend.poll`): on a bus that echoes
        every frame to every node (udp_multicast), the echo of the DA_COMMAND just sent."""
        self._drain(limit=16)

    def read_sample(self, timeout_s: float) -> AdSample | None:
        """The sample asked for, or None after ``timeout_s``. Lockstep: a reply lost on the way
        (a dropped frame) is asked for again every ``retransmit_s`` with the same request, which
        the rig answers with the same sample without advancing: a lost frame costs
        ``retransmit_s``, not the whole timeout, and the run stays exact."""
        if self.rigs.conflict is not None or self._session.two_rigs:
            raise RigConflictError(self._two_rigs())
        now = time.perf_counter()
        deadline = now + max(0.0, timeout_s)
        retry = self.retransmit_s if self.timing == "lockstep" else 0.0
        resend_at = now + retry if retry > 0 else deadline
        while self._ready is None:
            now = time.perf_counter()
            remaining = deadline - now
            if remaining <= 0:
                self._session.timed_out()
                return None
            if now >= resend_at and self._last_request is not None:
                self._send_msg(self._last_request)
                self._session.resent()
                self.counts["retransmits"] += 1
                resend_at = now + retry
            self._pump(min(remaining, max(0.0, resend_at - now)))
        sample, self._ready = self._ready, None
        return sample

    # --- maintenance ----------------------------------------------------------------------------
    def outputs_at_zero(self, timeout_s: float = 0.2) -> bool | None:
        """:meth:`IoBackend.outputs_at_zero`, waiting ``timeout_s`` for the rig's reply."""
        if self._bus is None or self._closed:
            return False
        return super().outputs_at_zero(timeout_s)

    def _read_da_volts(self, timeout_s: float) -> list[float]:
        return self._maintenance("read_da", timeout_s)["volts"]

    def maintenance(self, op: str, **kwargs: Any) -> dict[str, Any]:
        """Bench actions / fault injection / readback on the (virtual) rig, see
        :data:`drivers.backends.session.MAINTENANCE_OPS`; raises MaintenanceError if refused or
        unanswered within ``maintenance_timeout_s``."""
        return self._maintenance(op, self.maintenance_timeout_s, **kwargs)

    def _maintenance(self, op: str, timeout_s: float, **kwargs: Any) -> dict[str, Any]:
        """:meth:`maintenance`, each request waiting ``timeout_s`` for its reply."""
        labelled = maintenance_requests(op, **kwargs)
        replies = []
        self._drain()
        for _, req in labelled:
            self._tag = self._tag % 15 + 1
            tag = self._tag
            self._replies.pop(tag, None)
            self._send(p.MaintenanceRequest(req.op, req.index, req.value, tag, self.session))
            deadline = time.perf_counter() + timeout_s
            while True:
                rep = self._replies.pop(tag, None)
                if rep is not None and rep.op == req.op and rep.index == req.index:
                    replies.append(rep)
                    break
                remaining = deadline - time.perf_counter()
                if remaining <= 0:
                    raise MaintenanceError(
                        f"no reply to maintenance {op!r} within {timeout_s:.3g} s"
                    )
                self._pump(remaining)
        return maintenance_result(op, [lab for lab, _ in labelled], replies)

    def stats(self) -> dict[str, int]:
        out = {**self._session.counts, **self.counts}
        bus = self._bus
        for attr in ("rx_errors", "peers_lost"):
            v = getattr(bus, attr, None) if bus is not None else None
            if isinstance(v, int):
                out[f"bus_{attr}"] = v
        return out
