"""Live view: the run's channels served to Foxglove while it runs (``rig run --foxglove``).

The Foxglove SDK's WebSocket server (``foxglove-sdk``, module ``foxglove``; the Foxglove
WebSocket protocol of github.com/foxglove/ws-protocol, spec v1, which current SDKs negotiate as
subprotocol ``foxglove.sdk.v1`` -- formerly ``foxglove.websocket.v1``) advertises every
channel of the run log -- ``/rig/cycle``, ``/rig/events``, ``/rig/config`` and the standard
topics of :mod:`rig.run.foxglove_schemas`, with the same JSON schemas -- and forwards each
message the log writer writes (:class:`rig.run.runlog.RunLogWriter`'s ``tee``), byte for byte,
to the clients that subscribed to its channel. Open Foxglove, "Open connection", ``ws://127.0.0.1:8765``.

Where it runs: in the process that writes the log, never in the loop's. For ``rig run`` (the
loop in its own process, the default) that is the ``rig run`` process, on the CPUs the loop
does not use; the loop hands its records to it through the shared-memory ring as it does to the
log writer, so a client, or a slow one, cannot delay a cycle. Encoding is not repeated: the live
view forwards the writer's bytes (a call into the SDK of about 1 us per message; the sending is
done by the SDK's own threads, outside the GIL). ``--in-process`` runs the log writer, and so
the live view, in a thread of the loop's process (as it does for the log itself). ``rig bench``
measures what it costs the loop (``rig.results.bench``).

Bound to loopback (127.0.0.1) unless told otherwise (``foxglove.host``); port
``foxglove.port`` (default 8765, 0: any free port). A server that cannot be started (the port is
taken) is said and the run goes on without it, as telemetry does. The SDK keeps at most
``backlog`` messages per client; a client that cannot keep up loses the oldest (the recording
never does).
"""

from __future__ import annotations

import contextlib
import json
from collections.abc import Callable
from typing import Any


class LiveView:
    """The Foxglove WebSocket server of a run (see the module docstring).

    :meth:`start` with the writer's channels (``RunLogWriter.channels()``), then :meth:`tee`
    as the writer's ``tee``; :meth:`close` at the end. Its own SDK context: nothing else the
    process logs through the SDK reaches it, and it reaches no other sink.
    """

    def __init__(
        self,
        *,
        host: str = "127.0.0.1",
        port: int = 8765,
        name: str = "rig",
        backlog: int = 4096,
        warn: Callable[[str], None] | None = None,
    ) -> None:
        self.host = host
        self.requested_port = port
        self.name = name
        self.backlog = backlog
        self._warn = warn or (lambda s: None)
        self._server: Any = None
        self._context: Any = None
        self._channels: dict[str, Any] = {}
        self._last_config: tuple[int, bytes] | None = None
        self.forwarded = 0

    @property
    def running(self) -> bool:
        return self._server is not None

    @property
    def port(self) -> int | None:
        """The port it listens on (the one the OS gave for port 0), None if not running."""
        return None if self._server is None else int(self._server.port)

    @property
    def url(self) -> str | None:
        """``ws://host:port`` to open in Foxglove, None if not running."""
        return None if self._server is None else f"ws://{self.host}:{self.port}"

    def start(self, channels: list[tuple[str, dict[str, Any]]]) -> bool:
        """Start the server and advertise ``channels`` ((topic, JSON schema) pairs, the schema's
        ``title`` its name); False (and a warning) if it cannot be started."""
        try:
            import foxglove

            self._context = foxglove.Context()
            self._server = foxglove.start_server(
                name=self.name,
                host=self.host,
                port=self.requested_port,
                context=self._context,
                message_backlog_size=self.backlog,
                server_listener=_Listener(self),
            )
            for topic, schema in channels:
                self._channels[topic] = foxglove.Channel(
                    topic,
                    schema=foxglove.Schema(
                        name=schema["title"],
                        encoding="jsonschema",
                        data=json.dumps(schema).encode(),
                    ),
                    message_encoding="json",
                    context=self._context,
                )
        except Exception as exc:
            self._warn(
                f"live view off: {type(exc).__name__}: {exc}; the run goes on without it "
                "(--foxglove-port to choose another port)"
            )
            self.close()
            return False
        return True

    def tee(self, topic: str, log_time_ns: int, data: bytes) -> None:
        """Forward one message of the log (the writer's ``tee``): to the subscribed clients."""
        ch = self._channels.get(topic)
        if ch is None:
            return
        if topic == "/rig/config":
            self._last_config = (log_time_ns, data)
        ch.log(data, log_time=log_time_ns)
        self.forwarded += 1

    def _resend_config(self) -> None:
        """A client that subscribes to ``/rig/config`` after it was sent gets it again."""
        last, ch = self._last_config, self._channels.get("/rig/config")
        if last is not None and ch is not None:
            ch.log(last[1], log_time=last[0])

    def close(self) -> None:
        """Stop the server (idempotent)."""
        for ch in self._channels.values():
            with contextlib.suppress(Exception):
                ch.close()
        self._channels.clear()
        server, self._server = self._server, None
        if server is not None:
            with contextlib.suppress(Exception):
                server.stop()
        self._context = None


class _Listener:
    """The SDK's server listener: re-sends the configuration to a late subscriber."""

    def __init__(self, view: LiveView) -> None:
        self._view = view

    def on_subscribe(self, client: Any, channel: Any) -> None:
        if getattr(channel, "topic", None) == "/rig/config":
            with contextlib.suppress(Exception):
                self._view._resend_config()

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        return None


#: binary opcode of a server's message data (ws-protocol v1)
MESSAGE_DATA = 0x01
#: subprotocol names of ws-protocol v1: the SDK's (0.30 accepts only this) and the former one
SUBPROTOCOLS = ("foxglove.sdk.v1", "foxglove.websocket.v1")


class LiveViewClient:
    """A small Foxglove WebSocket client (ws-protocol v1, offered as subprotocols
    :data:`SUBPROTOCOLS`, over the ``websockets`` package's sync client): connect, read the
    server's ``advertise``, subscribe, receive ``messageData`` (opcode 1: uint32 subscription
    id, uint64 log time [ns], payload; little-endian). What ``rig bench`` uses to load the
    live view while it measures.

    ``connect`` retries until ``timeout_s`` (the server may not be up yet).
    """

    def __init__(self, url: str, timeout_s: float = 10.0) -> None:
        import time

        from websockets.sync.client import connect

        deadline = time.monotonic() + timeout_s
        self._stack = contextlib.ExitStack()
        while True:
            try:
                conn = connect(
                    url,
                    subprotocols=list(SUBPROTOCOLS),  # type: ignore[arg-type]
                    open_timeout=max(0.5, deadline - time.monotonic()),
                    compression=None,
                    proxy=None,
                    max_size=None,
                )
                self.ws = self._stack.enter_context(conn)  # type: ignore[arg-type]
                break
            except OSError:
                if time.monotonic() >= deadline:
                    raise
                time.sleep(0.05)
        self.channels: dict[int, dict[str, Any]] = {}
        self.subscriptions: dict[int, str] = {}
        self.counts: dict[str, int] = {}

    def wait_for_channels(self, topics: set[str], timeout_s: float = 10.0) -> None:
        """Read the server's messages until every topic of ``topics`` is advertised."""
        import time

        deadline = time.monotonic() + timeout_s
        while not topics <= {c["topic"] for c in self.channels.values()}:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"not advertised within {timeout_s} s: {sorted(topics)}")
            self._handle(self.ws.recv(left))

    def _handle(self, frame: str | bytes) -> tuple[str, int, bytes] | None:
        if isinstance(frame, str):
            msg = json.loads(frame)
            if msg.get("op") == "advertise":
                for ch in msg.get("channels", []):
                    self.channels[int(ch["id"])] = ch
            elif msg.get("op") == "unadvertise":
                for cid in msg.get("channelIds", []):
                    self.channels.pop(int(cid), None)
            return None
        if frame and frame[0] == MESSAGE_DATA and len(frame) >= 13:
            sub = int.from_bytes(frame[1:5], "little")
            topic = self.subscriptions.get(sub, "?")
            self.counts[topic] = self.counts.get(topic, 0) + 1
            return topic, int.from_bytes(frame[5:13], "little"), bytes(frame[13:])
        return None

    def subscribe(self, topics: set[str] | None = None) -> None:
        """Subscribe to ``topics`` (default: every advertised channel)."""
        subs = []
        for cid, ch in self.channels.items():
            if topics is None or ch["topic"] in topics:
                sid = len(self.subscriptions) + 1
                self.subscriptions[sid] = ch["topic"]
                subs.append({"id": sid, "channelId": cid})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def receive(self, timeout_s: float) -> tuple[str, int, bytes] | None:
        """The next message (topic, log time [ns], payload), None on a control message;
        raises :class:`TimeoutError` after ``timeout_s`` without any frame."""
        return self._handle(self.ws.recv(timeout_s))

    def close(self) -> None:
        """Close the connection (idempotent)."""
        with contextlib.suppress(Exception):
            self._stack.close()
