"""``ZenohBus``: a python-can bus that carries CAN frames over Zenoh (interface name ``zenoh``).

Registered through the entry point group ``can.interface`` (pyproject.toml), so the same code runs
over a real CAN bus, udp_multicast or Zenoh::

    bus = can.Bus(interface="zenoh", channel="rig1", listen="tcp/127.0.0.1:7447")   # the rig
    bus = can.Bus(interface="zenoh", channel="rig1", connect="tcp/127.0.0.1:7447")  # the loop

Like a CAN bus it is a broadcast medium: every node publishes its frames on
``rig/<channel>/can/<node>`` and subscribes to ``rig/<channel>/can/*`` (remote origin only, so a
node does not hear its own frames unless ``receive_own_messages=True``). A frame is serialised as
``struct "<IBB"`` (SocketCAN-style id word: bit 31 extended, bit 30 remote, bit 29 error frame; the
DLC; bit 0 FD, bit 1 BRS, bit 2 ESI) followed by the data bytes: 6 + n bytes. Received garbage is
counted in :attr:`ZenohBus.rx_errors` and dropped.

Session settings, TLS, logins and access control: :mod:`drivers.zenoh_config` (:func:`make_config`).

Delivery is CAN-like: lossless and in order. The publisher uses ``CongestionControl.BLOCK`` (a
full zenoh tx queue delays ``send`` instead of dropping the frame; zenoh's ``DROP`` lost frames
whenever its tx thread was not scheduled within 1 ms on a loaded machine), ``express=True`` (no
batching delay) and ``Priority.REAL_TIME``. A full queue that does not drain for
``transport/link/tx/queue/congestion_control/block/wait_before_close`` (5 s) closes the link, and
a hung peer is dropped after the lease anyway, so ``send`` never blocks for ever.

Receiving: the subscriber's callback runs directly on zenoh's network thread
(``handlers.Callback(..., indirect=False)``, no hop through a second Python thread) and appends
the frame to a deque; :meth:`ZenohBus.recv` waits on a lock that the callback releases, so a
``recv(timeout)`` returns as soon as a frame arrives and at the latest after ``timeout`` (no
polling). The wait is ``threading.Lock.acquire(timeout=...)``, which recomputes its timeout
correctly after a signal handler ran (CPython 3.11's ``queue.SimpleQueue.get(timeout)`` can wait
for ever in that case).

Scheduling: zenoh delivers frames through its own threads (its runtime's ``rx-N``/``net-N``/...
threads and a Python callback thread per subscriber). A reader that runs at a real-time
priority (the loop's ``SCHED_FIFO``) would otherwise wait for SCHED_OTHER threads that queue
behind every other job on a loaded machine (measured: 20-sample stalls, watchdog trips). So
:meth:`ZenohBus.recv` gives the carrier's threads the scheduling policy and priority of the
thread that calls it, whenever that changes (``follow_reader_priority=True``, Linux; best effort,
a refusal is logged once).

Liveliness: each bus declares the token ``rig/<channel>/alive/<node>`` and watches
``rig/<channel>/alive/*`` (with history), so :attr:`ZenohBus.peers` lists the live peers and
:attr:`ZenohBus.peers_lost` counts peers that went away. Below that, :attr:`ZenohBus.linked_peers`
lists the zenoh ids this session has an open link with (a peer that passed TLS and login checks,
whatever the ACL then lets through), and :attr:`ZenohBus.has_subscribers` says whether zenoh
knows a subscriber on another node for this bus's frames (never, while an ACL keeps it out).

Shutdown never hangs: :meth:`ZenohBus.shutdown` undeclares the subscribers, the token and the
publisher before ``session.close()`` (known zenoh-python hangs when a session is closed with live
callback entities), all in a helper thread joined with a timeout.
"""

from __future__ import annotations

import contextlib
import inspect
import logging
import os
import re
import struct
import threading
import time
from collections import deque
from collections.abc import Mapping, Sequence
from typing import Any

import can

from drivers.zenoh_config import (
    access_control_for,
    as_bool,
    key_chunk,
    make_config,
    parse_endpoints,
)

log = logging.getLogger(__name__)

_HDR = struct.Struct("<IBB")
_EFF = 0x80000000
_RTR = 0x40000000
_ERR = 0x20000000
_ID_MASK = 0x1FFFFFFF
_FD = 0x01
_BRS = 0x02
_ESI = 0x04
_ZENOH_THREAD = re.compile(r"(app|acc|net|rx|tx)-\d+")  # zenoh's runtime threads (tokio)
_SCHED = hasattr(os, "sched_getscheduler") and os.path.isdir("/proc/self/task")
#: [s] how often recv looks whether its caller's scheduling policy changed (follow_reader_priority)
FOLLOW_CHECK_S = 0.1


def _task_ids() -> set[int]:
    """Native ids of this process's threads (Linux ``/proc/self/task``)."""
    try:
        return {int(t) for t in os.listdir("/proc/self/task")}
    except OSError:
        return set()


def _zenoh_runtime_threads() -> set[int]:
    out = set()
    for tid in _task_ids():
        try:
            with open(f"/proc/self/task/{tid}/comm") as f:
                if _ZENOH_THREAD.fullmatch(f.read().strip()):
                    out.add(tid)
        except OSError:
            continue
    return out


def pack_frame(msg: can.Message) -> bytes:
    """Serialise a CAN frame: ``<IBB`` (flagged id, dlc, fd flags) + data."""
    ident = msg.arbitration_id & _ID_MASK
    if msg.is_extended_id:
        ident |= _EFF
    if msg.is_remote_frame:
        ident |= _RTR
    if msg.is_error_frame:
        ident |= _ERR
    fd = (_FD if msg.is_fd else 0) | (_BRS if msg.bitrate_switch else 0)
    fd |= _ESI if msg.error_state_indicator else 0
    data = bytes(msg.data or b"")
    return _HDR.pack(ident, msg.dlc, fd) + data


def unpack_frame(payload: bytes, timestamp: float = 0.0) -> can.Message:
    """Inverse of :func:`pack_frame`; ``ValueError`` on a malformed payload."""
    if len(payload) < _HDR.size:
        raise ValueError(f"zenoh CAN frame too short ({len(payload)} bytes)")
    ident, dlc, fd = _HDR.unpack_from(payload)
    data = payload[_HDR.size :]
    is_fd = bool(fd & _FD)
    if fd & ~(_FD | _BRS | _ESI) or len(data) > (64 if is_fd else 8):
        raise ValueError("zenoh CAN frame: bad flags or data length")
    remote = bool(ident & _RTR)
    if not remote and dlc != len(data):
        raise ValueError("zenoh CAN frame: dlc does not match data length")
    extended = bool(ident & _EFF)
    arb = ident & _ID_MASK
    if not extended and arb > 0x7FF:
        raise ValueError("zenoh CAN frame: 11-bit id out of range")
    return can.Message(
        timestamp=timestamp,
        arbitration_id=arb,
        is_extended_id=extended,
        is_remote_frame=remote,
        is_error_frame=bool(ident & _ERR),
        is_fd=is_fd,
        bitrate_switch=bool(fd & _BRS),
        error_state_indicator=bool(fd & _ESI),
        dlc=dlc,
        data=None if remote else data,
        check=False,
    )


def close_session(
    session: Any, entities: Sequence[Any], timeout_s: float, name: str = "zenoh-close"
) -> bool:
    """Undeclare ``entities`` (last declared first), then close ``session``, in a helper thread
    joined for at most ``timeout_s`` [s] (zenoh-python can hang closing a session that still has
    live callback entities). Returns False if it did not finish in time."""

    def _close() -> None:
        for ent in reversed(list(entities)):
            with contextlib.suppress(Exception):
                ent.undeclare()
        if session is not None:
            with contextlib.suppress(Exception):
                session.close()

    t = threading.Thread(target=_close, name=name, daemon=True)
    t.start()
    t.join(timeout_s)
    return not t.is_alive()


def session_config(
    rig_id: str,
    *,
    connect: str | Sequence[str] | None = None,
    listen: str | Sequence[str] | None = None,
    mode: str = "peer",
    multicast_scouting: bool | str = False,
    lease_ms: int | str = 1000,
    keep_alive: int | str = 4,
    tx_queue: int | str = 16,
    config_file: str | None = None,
    config_json5: str | None = None,
    zenoh_config: str | None = None,
    settings: Mapping[str, Any] | None = None,
    tls_root_ca: str | None = None,
    tls_cert: str | None = None,
    tls_key: str | None = None,
    tls_mtls: bool | str | None = None,
    tls_verify_name: bool | str | None = None,
    user: str | None = None,
    password: str | None = None,
    auth_dictionary: str | None = None,
    access_control: Mapping[str, Any] | str | None = None,
    acl_node: str | None = None,
    acl_cert_common_names: str | Sequence[str] | None = None,
    acl_usernames: str | Sequence[str] | None = None,
) -> Any:
    """The ``zenoh.Config`` of a :class:`ZenohBus` on rig ``rig_id`` from its session keywords
    (see the class): ``ValueError`` when they cannot work (a missing or non-PEM file, TLS
    certificates with a ``tcp/`` endpoint, an ACL without its node, ...), found before any
    session opens, so a loop's configuration is refused at once (``rig run``: a config error,
    not a bus that fails to open until the start-up timeout)."""
    if config_file and zenoh_config:
        raise ValueError("give config_file or zenoh_config (the same thing), not both")
    if acl_node is not None:
        if access_control is not None:
            raise ValueError("give access_control or acl_node (which builds one), not both")
        access_control = access_control_for(
            rig_id,
            str(acl_node),
            cert_common_names=acl_cert_common_names,
            usernames=acl_usernames,
        )
    elif acl_cert_common_names or acl_usernames:
        raise ValueError("acl_cert_common_names/acl_usernames need acl_node (the peer's node)")
    return make_config(
        connect=parse_endpoints(connect),
        listen=parse_endpoints(listen),
        mode=mode,
        multicast_scouting=as_bool(multicast_scouting),
        lease_ms=int(lease_ms),
        keep_alive=int(keep_alive),
        tx_queue=int(tx_queue),
        config_file=config_file or zenoh_config,
        config_json5=config_json5,
        settings=settings,
        tls_root_ca=tls_root_ca,
        tls_cert=tls_cert,
        tls_key=tls_key,
        tls_mtls=None if tls_mtls is None else as_bool(tls_mtls),
        tls_verify_name=None if tls_verify_name is None else as_bool(tls_verify_name),
        user=user,
        password=password,
        auth_dictionary=auth_dictionary,
        access_control=access_control,
    )


#: the keywords of a bus that make its session's zenoh config (:func:`session_config`)
SESSION_KEYWORDS = frozenset(inspect.signature(session_config).parameters) - {"rig_id"}


class ZenohBus(can.BusABC):
    """CAN frames over Zenoh (see the module docstring).

    :param channel: the rig id, one key chunk (key expressions ``rig/<channel>/...``).
    :param connect: endpoint(s) to connect to, e.g. ``"tcp/127.0.0.1:7447"`` (str, "a,b" or list).
    :param listen: endpoint(s) to listen on; default ``tcp/127.0.0.1:0`` (loopback only).
    :param mode: zenoh mode, ``"peer"`` (default), ``"router"`` or ``"client"``.
    :param node: this node's name (key chunk); default the session's zenoh id.
    :param multicast_scouting: enable zenoh multicast scouting (default off).
    :param lease_ms: transport lease [ms]; a silent peer is dropped after it (default 1000).
    :param keep_alive: keep-alive messages per lease (default 4).
    :param tx_queue: zenoh tx queue of the REAL_TIME priority, in batches (1..16, default 16).
    :param config_file: a zenoh JSON5 config file applied before the explicit settings
        (``zenoh_config`` is the same: ``load_backend("can", ...)`` keeps ``config_file`` for the
        python-can config file).
    :param settings: zenoh config key path -> JSON value, applied over the file.
    :param tls_root_ca: PEM file of the CA that signed the peers' certificates (``tls/`` links).
    :param tls_cert: this node's PEM certificate (its common name is its ACL identity).
    :param tls_key: this node's unencrypted PEM private key.
    :param tls_mtls: mutual TLS (default on when ``tls_cert`` is given).
    :param tls_verify_name: check that the server certificate names the endpoint's host (zenoh's
        default: on).
    :param user: this node's user name for zenoh's user/password login.
    :param password: its password.
    :param auth_dictionary: file of ``user:password`` lines this node accepts as logins.
    :param access_control: zenoh's ``access_control`` section (mapping, JSON5 text or file).
    :param acl_node: let only this peer node publish frames here (``rig/<channel>/can/<acl_node>``)
        and talk to this node at all: the peer whose certificate common name is in
        ``acl_cert_common_names`` and/or whose login is in ``acl_usernames``
        (:func:`access_control_for`).
    :param acl_cert_common_names: ``"a,b"`` or a list: the trusted peer's certificate CN(s).
    :param acl_usernames: ``"a,b"`` or a list: the trusted peer's login name(s).
    :param receive_own_messages: also receive the frames this bus sends.
    :param close_timeout: seconds :meth:`shutdown` waits for zenoh to close (default 2).
    :param follow_reader_priority: give zenoh's delivery threads the scheduling policy/priority of
        the thread calling :meth:`recv` (default True; see the module docstring).
    """

    #: its session's keywords, taken besides those of ``__init__`` (:func:`session_config`)
    session_keywords = SESSION_KEYWORDS

    def __init__(
        self,
        channel: str = "default",
        node: str | None = None,
        receive_own_messages: bool | str = False,
        close_timeout: float | str = 2.0,
        follow_reader_priority: bool | str = True,
        can_filters: can.typechecking.CanFilters | None = None,
        **kwargs: Any,
    ) -> None:
        import zenoh

        self.rig_id = key_chunk("channel", "default" if channel is None else str(channel))
        self.channel_info = f"zenoh rig/{self.rig_id}"
        # received frames (callback -> recv); _rx_ready is released whenever _rx may be non-empty
        self._rx: deque[tuple[float, bytes]] = deque()
        self._rx_ready = threading.Lock()
        self._rx_ready.acquire()
        self._closing = False
        self._lock = threading.Lock()
        self._peers: set[str] = set()
        self.peers_lost = 0
        self.rx_errors = 0
        self._close_timeout = float(close_timeout)
        self._entities: list[Any] = []
        self._session = None
        self._follow = _SCHED and as_bool(follow_reader_priority)
        self._sched = (
            (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority) if _SCHED else None
        )
        self._sched_warned = False
        self._sched_checked = -1.0  # monotonic time of the last look at the reader's policy
        threads_before = _task_ids() if self._follow else set()
        # the session keywords (SESSION_KEYWORDS) make its zenoh config; the rest is python-can's
        session = {k: kwargs.pop(k) for k in SESSION_KEYWORDS & kwargs.keys()}
        cfg = session_config(self.rig_id, **session)
        try:
            self._session = zenoh.open(cfg)
        except Exception as exc:  # zenoh.ZError: bad endpoint, port in use, ...
            raise can.CanInitializationError(f"zenoh session failed to open: {exc}") from exc
        try:
            self.zid = str(self._session.info.zid())
            self.node = key_chunk("node", node or self.zid)
            base = f"rig/{self.rig_id}"
            self.frame_key = f"{base}/can/{self.node}"
            self.alive_key = f"{base}/alive/{self.node}"
            origin = zenoh.Locality.ANY if as_bool(receive_own_messages) else zenoh.Locality.REMOTE
            self._sub = self._session.declare_subscriber(
                f"{base}/can/*", self._on_frame, allowed_origin=origin
            )
            self._entities.append(self._sub)
            self._live_sub = self._session.liveliness().declare_subscriber(
                f"{base}/alive/*", self._on_liveliness, history=True
            )
            self._entities.append(self._live_sub)
            self._token = self._session.liveliness().declare_token(self.alive_key)
            self._entities.append(self._token)
            self._pub = self._session.declare_publisher(
                self.frame_key,
                express=True,
                congestion_control=zenoh.CongestionControl.BLOCK,
                priority=zenoh.Priority.REAL_TIME,
                allowed_destination=origin,  # REMOTE: own frames are not routed back to us
            )
            self._entities.append(self._pub)
        except BaseException:
            self._close_zenoh()
            raise
        # the threads zenoh(-python) started for this bus (callback threads, maybe the runtime)
        self._own_threads = (_task_ids() - threads_before) if self._follow else set()
        super().__init__(channel=self.rig_id, can_filters=can_filters, **kwargs)

    # --- zenoh callbacks (zenoh threads) --------------------------------------------------------
    def _on_frame(self, sample: Any) -> None:
        """Zenoh network thread: queue the frame and wake a waiting :meth:`recv`."""
        if self._closing:
            return
        try:
            self._rx.append((time.time(), sample.payload.to_bytes()))
        except Exception:  # never let an exception escape into zenoh
            self.rx_errors += 1
            return
        try:  # last: the woken reader then hardly waits for this thread to drop the GIL
            self._rx_ready.release()
        except RuntimeError:  # already released: the reader will see this frame too
            return

    def _on_liveliness(self, sample: Any) -> None:
        import zenoh

        try:
            peer = str(sample.key_expr).rsplit("/", 1)[-1]
            if peer == getattr(self, "node", None):
                return
            if self._closing:
                return
            with self._lock:
                if sample.kind == zenoh.SampleKind.PUT:
                    self._peers.add(peer)
                elif peer in self._peers:
                    self._peers.discard(peer)
                    self.peers_lost += 1
                    log.warning("zenoh bus rig/%s: peer %s is gone", self.rig_id, peer)
        except Exception:
            log.exception("liveliness callback failed")

    # --- python-can API -------------------------------------------------------------------------
    @property
    def peers(self) -> frozenset[str]:
        """Nodes whose liveliness token is alive on this rig id (not including this node)."""
        with self._lock:
            return frozenset(self._peers)

    @property
    def linked_peers(self) -> frozenset[str]:
        """Zenoh ids of the sessions this one has an open link (transport) with: a peer that
        passed TLS and login checks shows here even if access control lets nothing through."""
        session = self._session
        if session is None:
            return frozenset()
        try:
            return frozenset(
                str(z) for z in (*session.info.peers_zid(), *session.info.routers_zid())
            )
        except Exception:  # closing
            return frozenset()

    @property
    def has_subscribers(self) -> bool:
        """True when zenoh knows a subscriber on another node for this bus's frames, so a
        :meth:`send` now is delivered somewhere; False while no peer listens, or while a peer's
        access control keeps this node out (it declares nothing to us). With
        ``receive_own_messages=True`` this bus's own subscriber counts too."""
        try:
            return bool(self._pub.matching_status.matching)
        except Exception:  # shut down
            return False

    def wait_for_peer(self, timeout: float = 5.0, node: str | None = None) -> bool:
        """Block until a peer (or the named ``node``) is alive; ``False`` after ``timeout`` [s]."""
        deadline = time.monotonic() + timeout
        while True:
            peers = self.peers
            if (node in peers) if node else peers:
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.01)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self._closing:
            raise can.CanOperationError("zenoh bus is shut down")
        try:
            self._pub.put(pack_frame(msg))
        except Exception as exc:
            raise can.CanOperationError(f"zenoh put failed: {exc}") from exc

    def _follow_reader(self) -> None:
        """Give the carrier's threads this thread's scheduling policy/priority if it changed
        (looked at once every ``FOLLOW_CHECK_S``: two system calls per frame otherwise)."""
        now = time.monotonic()
        if now - self._sched_checked < FOLLOW_CHECK_S:
            return
        self._sched_checked = now
        try:
            policy = os.sched_getscheduler(0)
            sched = (policy, os.sched_getparam(0).sched_priority)
        except OSError:
            return
        if sched == self._sched:
            return
        self._sched = sched
        param = os.sched_param(sched[1])
        failed = ""
        for tid in self._own_threads | _zenoh_runtime_threads():
            try:
                os.sched_setscheduler(tid, policy, param)
            except ProcessLookupError:
                continue
            except OSError as exc:
                failed = exc.strerror or str(exc)
        if failed and not self._sched_warned:
            self._sched_warned = True
            log.warning("zenoh bus: cannot give its threads the reader's priority: %s", failed)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        """The oldest received frame; waits up to ``timeout`` [s] (None: for ever) for one."""
        if self._follow:
            self._follow_reader()
        deadline = None if timeout is None else time.monotonic() + timeout
        rx = self._rx
        while True:
            try:
                ts, payload = rx.popleft()
            except IndexError:
                # empty: wait until the callback releases _rx_ready (it may already have, for
                # a frame taken meanwhile: then the deque is checked again, a harmless extra turn)
                if deadline is None:
                    self._rx_ready.acquire()
                    continue
                remaining = deadline - time.monotonic()
                woken = remaining > 0 and self._rx_ready.acquire(timeout=remaining)
                if woken or rx:
                    continue
                return None, False
            try:
                return unpack_frame(payload, ts), False
            except ValueError:
                self.rx_errors += 1  # garbage on the key: counted, dropped, keep waiting

    def shutdown(self) -> None:
        """Undeclare everything, then close the session; never blocks longer than close_timeout."""
        if self._is_shutdown:
            return
        super().shutdown()
        self._close_zenoh()

    def _close_zenoh(self) -> None:
        self._closing = True
        entities, self._entities = self._entities, []
        session, self._session = self._session, None

        if not close_session(session, entities, self._close_timeout, name="zenoh-bus-close"):
            log.warning("zenoh session close did not finish in %.1f s", self._close_timeout)

    @staticmethod
    def _detect_available_configs() -> list[dict[str, Any]]:
        return []
