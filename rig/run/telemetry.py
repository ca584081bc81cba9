"""Telemetry: decimated run state over Zenoh for UIs here or on another machine.

The publisher runs where the log is written (the ``rig run`` parent process, or the logger
thread of an in-process run) -- never on the loop thread -- and sees every record batch the
logger sees; it publishes the newest state at ``publish_hz`` (default 50 Hz, >= 30 Hz).

Key: ``rig/telemetry/<rig_id>`` (subscribe to ``rig/telemetry/**``). Payload: UTF-8 JSON::

    {"t": s, "x_r": [m, m], "x": [m, m], "F1": N, "F_d": N, "tau": [N m, N m],
     "u": [m/s^2, m/s^2], "k_hat": N/m, "rate_hz": cycles per wall-clock second,
     "misses": int, "deadline_misses": int,
     "faults": int, "state": "starting" | "running" | "stopped", "reason": str | null,
     "cycle": int, "rig_id": str}

The session uses an explicit endpoint (default: listen on ``tcp/127.0.0.1:7447``, loopback),
multicast scouting off (``drivers.zenoh_config.make_config``). If the endpoint cannot be opened
(port in use, ...) telemetry is switched off with a warning; the run goes on.
"""

from __future__ import annotations

import contextlib
import json
import re
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np

from rig.run.record import RecordLayout

KEY_PREFIX = "rig/telemetry"


def telemetry_key(rig_id: str) -> str:
    return f"{KEY_PREFIX}/{rig_id}"


def _open_session(endpoint: str, mode: str, timeout_s: float = 5.0) -> Any:
    """Open a zenoh session in a helper thread (a bad endpoint must not hang the caller)."""
    import zenoh

    from drivers.zenoh_config import make_config

    if mode == "listen":
        cfg = make_config(listen=[endpoint])
    else:
        cfg = make_config(connect=[endpoint], listen=["tcp/127.0.0.1:0"])
    box: dict[str, Any] = {}

    def _open() -> None:
        try:
            box["session"] = zenoh.open(cfg)
        except Exception as exc:
            box["error"] = exc

    th = threading.Thread(target=_open, name="telemetry-open", daemon=True)
    th.start()
    th.join(timeout_s)
    if "session" in box:
        return box["session"]
    error = box.get("error")
    if error is None:
        raise RuntimeError(f"cannot open a zenoh session on {endpoint} within {timeout_s:g} s")
    text = zenoh_error_text(error)
    raise RuntimeError(text if endpoint in text else f"cannot open {endpoint}: {text}")


#: " at /root/.cargo/.../tcp.rs:61." -- where in zenoh's Rust source an error was made
_RUST_SOURCE = re.compile(r"\s+at\s+\S+\.rs:\d+\.?")


def zenoh_error_text(error: BaseException | str) -> str:
    """A zenoh error for one console line: the Rust source locations zenoh appends (`` at
    /root/.cargo/.../unicast.rs:338.``) and its nesting brackets removed, whitespace folded;
    a taken port is said as such. E.g. ``Can not create a new TCP
    listener bound to tcp/127.0.0.1:7447: [127.0.0.1:7447: Address already in use (os error
    98) at /root/.cargo/...tcp.rs:61.] at .../unicast.rs:338.`` becomes ``tcp/127.0.0.1:7447 is
    in use by another program (Address already in use, os error 98)``."""
    text = _RUST_SOURCE.sub("", str(error))
    text = " ".join(text.replace("[", " ").replace("]", " ").split()).rstrip(". ")
    m = re.search(r"bound to (\S+?):? .*Address already in use(?: \((os error \d+)\))?", text)
    if m:
        code = f", {m.group(2)}" if m.group(2) else ""
        return f"{m.group(1)} is in use by another program (Address already in use{code})"
    return text


def _close(entities: list[Any], session: Any, timeout_s: float = 3.0) -> None:
    """Close the publisher's session without hanging (declaration order: last first)."""
    from drivers.zenoh_bus import close_session  # zenoh: imported only when telemetry is on

    close_session(session, list(reversed(entities)), timeout_s, name="telemetry-close")


class TelemetryPublisher:
    """Publish the newest record at ``publish_hz`` (see the module docstring)."""

    def __init__(
        self,
        layout: RecordLayout,
        *,
        rig_id: str = "virtual",
        endpoint: str = "tcp/127.0.0.1:7447",
        mode: str = "listen",
        publish_hz: float = 50.0,
        F_d: float = -3.0,
        warn: Callable[[str], None] | None = None,
    ) -> None:
        self.layout = layout
        self.rig_id = rig_id
        self.key = telemetry_key(rig_id)
        self.endpoint = endpoint
        self.mode = mode
        self.period_s = 1.0 / max(1.0, publish_hz)
        self.F_d = F_d
        self._warn = warn or (lambda s: None)
        self._session = None
        self._pub = None
        self._last_pub = 0.0
        self._times: deque[tuple[float, float]] = deque(maxlen=4096)
        self._faults = 0
        self._latest: np.ndarray | None = None
        self.published = 0
        ix = layout.index
        self._ix = {
            k: ix.get(v)
            for k, v in {
                "t": "t",
                "cycle": "cycle",
                "valid": "valid",
                "x_r1": "reference.x_r1",
                "x_r2": "reference.x_r2",
                "x1": "state.x1",
                "x2": "state.x2",
                "F1": "measurement.F1",
                "tau1": "command.tau1",
                "tau2": "command.tau2",
                "u1": "command.u1",
                "u2": "command.u2",
                "k_hat": "controller.k_hat",
                "missed": "timing.missed",
                "skipped": "timing.skipped",
            }.items()
        }

    @property
    def enabled(self) -> bool:
        return self._pub is not None

    def start(self) -> bool:
        """Open the session and declare the publisher; False (and a warning) if it cannot."""
        try:
            self._session = _open_session(self.endpoint, self.mode)
            self._pub = self._session.declare_publisher(self.key)
        except Exception as exc:
            self._warn(
                f"telemetry off: {zenoh_error_text(exc)}; the run goes on without it "
                "(--telemetry-endpoint to choose another, --no-telemetry)"
            )
            self.close()
            return False
        self._send(self._message(None, "starting", None))
        return True

    def note_fault(self) -> None:
        self._faults += 1

    def _val(self, row: np.ndarray | None, name: str) -> float | None:
        i = self._ix.get(name)
        if row is None or i is None:
            return None
        v = float(row[i])
        return v if np.isfinite(v) else None

    def _message(self, row: np.ndarray | None, state: str, reason: str | None) -> dict[str, Any]:
        v = self._val
        rate = None
        if len(self._times) >= 2:
            (w0, c0), (w1, c1) = self._times[0], self._times[-1]
            if w1 > w0:
                rate = (c1 - c0) / (w1 - w0)
        cyc = v(row, "cycle")
        return {
            "t": v(row, "t"),
            "cycle": int(cyc) if cyc is not None else None,
            "x_r": [v(row, "x_r1"), v(row, "x_r2")],
            "x": [v(row, "x1"), v(row, "x2")],
            "F1": v(row, "F1"),
            "F_d": self.F_d,
            "tau": [v(row, "tau1"), v(row, "tau2")],
            "u": [v(row, "u1"), v(row, "u2")],
            "k_hat": v(row, "k_hat"),
            "rate_hz": rate,
            "misses": int(v(row, "missed") or 0),
            "deadline_misses": int(v(row, "skipped") or 0),
            "faults": self._faults,
            "state": state,
            "reason": reason,
            "rig_id": self.rig_id,
        }

    def _send(self, msg: dict[str, Any]) -> None:
        if self._pub is None:
            return
        try:
            self._pub.put(json.dumps(msg).encode())
            self.published += 1
        except Exception as exc:  # never let telemetry disturb the run
            self._warn(f"telemetry put failed: {exc}")

    def offer(self, rows: np.ndarray) -> None:
        """See a batch of records; publish the newest valid one if the period has passed."""
        if rows.size == 0:
            return
        iv = self._ix["valid"]
        now = time.monotonic()
        valid = rows[rows[:, iv] > 0.5] if iv is not None else rows
        if len(valid) == 0:
            if self._latest is None:
                return
            row = self._latest
        else:
            row = valid[-1]
            self._latest = row
            # (wall clock, cycle) over the last ~2 s for the achieved rate [cycles per second]
            self._times.append((now, float(row[self._ix["cycle"]])))
            while len(self._times) > 2 and now - self._times[0][0] > 2.0:
                self._times.popleft()
        if now - self._last_pub >= self.period_s:
            self._last_pub = now
            self._send(self._message(row, "running", None))

    def rate_hz(self) -> float | None:
        return self._message(self._latest, "running", None)["rate_hz"]

    def finish(self, reason: str | None) -> None:
        """Publish the final state (``stopped`` with the stop reason)."""
        self._send(self._message(self._latest, "stopped", reason))

    def close(self) -> None:
        pub, sess = self._pub, self._session
        self._pub = None
        self._session = None
        _close([pub] if pub is not None else [], sess)


def subscribe(
    endpoint: str,
    callback: Callable[[dict[str, Any]], None],
    key: str = f"{KEY_PREFIX}/**",
    mode: str = "connect",
) -> Callable[[], None]:
    """Subscribe to telemetry (UIs, tests): ``callback(msg)`` per message; returns ``close()``."""
    session = _open_session(endpoint, mode)

    def _on(sample: Any) -> None:
        with contextlib.suppress(Exception):
            callback(json.loads(bytes(sample.payload.to_bytes()).decode()))

    sub = session.declare_subscriber(key, _on)

    def close() -> None:
        _close([sub], session)

    return close
