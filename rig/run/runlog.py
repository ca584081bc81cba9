"""Run log: the per-cycle record ring, the MCAP writer that drains it, and the reader.

Data flow (docs/design.md §3, §7):

* The control loop packs one fixed-layout ``float64`` record per tick (reference, AD volts,
  physical measurements, task-space state, controller internals, tau, DA volts, timing) and
  stores it in a :class:`RecordRing` -- a single-producer/single-consumer ring in a shared,
  file-backed ``mmap``. Storing a record is a numpy slice assignment: no lock, no system call,
  no allocation, nothing that waits for another thread's GIL slice.
* A consumer -- a thread of the loop process, or (the default for ``rig run``) the parent
  process, which is how the logger stays off the loop's core and GIL -- drains the ring and
  writes :class:`RunLogWriter`: an MCAP file with JSON-schema channels so Foxglove can plot it:

  ``/rig/cycle``   one message per tick, nested groups (``reference``, ``ad_volts``,
                   ``measurement``, ``state``, ``controller``, ``command``, ``timing``);
  ``/rig/events``  start, faults, warnings, the stop reason;
  ``/rig/config``  the resolved configuration (TOML text) and the calibration hash (also
                   stored as an MCAP metadata record ``run``).

  The writer closes the current chunk and flushes the file at least every
  ``flush_interval_s`` (default 0.5 s), so a SIGKILL of the writing process loses at most
  that much. :func:`read_run` reads a finished file and also a truncated one (no summary, no
  footer, a torn last chunk): it returns every record up to the last complete chunk.

Units are SI throughout (s, m, rad, N, N m, V); timing fields are in microseconds (``_us``).
"""

from __future__ import annotations

import json
import math
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rig.run.record import RecordLayout
from rig.run.ring import RecordRing

CYCLE_TOPIC = "/rig/cycle"
EVENT_TOPIC = "/rig/events"
CONFIG_TOPIC = "/rig/config"
PROFILE = "compliant-rig"


# --------------------------------------------------------------------------------------------
# record layout
# --------------------------------------------------------------------------------------------


# --------------------------------------------------------------------------------------------
# ring
# --------------------------------------------------------------------------------------------


# --------------------------------------------------------------------------------------------
# writer
# --------------------------------------------------------------------------------------------

EVENT_SCHEMA = {
    "title": "rig.Event",
    "type": "object",
    "properties": {
        "t": {"type": ["number", "null"], "description": "run time [s]"},
        "cycle": {"type": ["integer", "null"]},
        "kind": {"type": "string", "description": "start | fault | warning | info | stop"},
        "message": {"type": "string"},
        "data": {"type": "object"},
    },
}

CONFIG_SCHEMA = {
    "title": "rig.Config",
    "type": "object",
    "properties": {
        "config_toml": {"type": "string"},
        "calibration_hash": {"type": ["string", "null"]},
        "calibration_path": {"type": ["string", "null"]},
        "layout": {"type": "array", "items": {"type": "string"}},
        "info": {"type": "object"},
    },
}


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    return str(obj)


def _clean(obj: Any) -> Any:
    """Replace non-finite floats by None so the JSON is standard."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.generic):
        return _clean(obj.item())
    if isinstance(obj, np.ndarray):
        return _clean(obj.tolist())
    return obj


class RunLogWriter:
    """Incremental MCAP writer of a run (JSON-schema channels, flushed at least every second).

    Time base: ``log_time`` of a cycle is ``t0_ns + t * 1e9`` where ``t`` is the run time of
    the hardware clock (identical in lockstep and real time) and ``t0_ns`` the wall-clock start.
    Thread-safe: one lock around the MCAP writer.
    """

    def __init__(
        self,
        path: Path | str,
        layout: RecordLayout,
        *,
        flush_interval_s: float = 0.5,
        chunk_size: int = 256 * 1024,
    ) -> None:
        from mcap.writer import CompressionType, Writer

        self.path = Path(path)
        self.layout = layout
        self.flush_interval_s = flush_interval_s
        self._fh = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        self._writer = Writer(self._fh, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._writer.start(profile=PROFILE, library="rig.run.runlog")
        self._lock = threading.Lock()
        self.t0_ns = time.time_ns()
        self._last_t = 0.0
        self._last_flush = time.monotonic()
        self._closed = False
        self.cycles_written = 0
        self._t_index = layout.index.get("t")
        self._cycle_index = layout.index.get("cycle")
        ids = {}
        for topic, title, schema in (
            (CYCLE_TOPIC, "rig.Cycle", layout.json_schema()),
            (EVENT_TOPIC, "rig.Event", EVENT_SCHEMA),
            (CONFIG_TOPIC, "rig.Config", CONFIG_SCHEMA),
        ):
            sid = self._writer.register_schema(
                name=title, encoding="jsonschema", data=json.dumps(schema).encode()
            )
            ids[topic] = self._writer.register_channel(
                topic=topic, message_encoding="json", schema_id=sid
            )
        self._cycle_ch = ids[CYCLE_TOPIC]
        self._event_ch = ids[EVENT_TOPIC]
        self._config_ch = ids[CONFIG_TOPIC]
        self._seq = 0
        self.flush()

    def _log_time(self, t: float | None) -> int:
        if t is None or not math.isfinite(t):
            t = self._last_t
        return self.t0_ns + max(0, round(t * 1e9))

    def write_config(
        self,
        config_toml: str,
        calibration_hash: str | None,
        calibration_path: str | None = None,
        info: dict[str, Any] | None = None,
    ) -> None:
        """The resolved configuration, the calibration hash and run info (message + metadata)."""
        msg = {
            "config_toml": config_toml,
            "calibration_hash": calibration_hash,
            "calibration_path": calibration_path,
            "layout": list(self.layout.names),
            "info": _clean(info or {}),
        }
        with self._lock:
            now = time.time_ns()
            self._writer.add_message(
                self._config_ch,
                log_time=self._log_time(0.0),
                data=json.dumps(msg, default=_json_default).encode(),
                publish_time=now,
            )
            meta = {
                "config_toml": config_toml,
                "calibration_hash": calibration_hash or "",
                "calibration_path": calibration_path or "",
                "layout": json.dumps(list(self.layout.names)),
                "info": json.dumps(_clean(info or {}), default=_json_default),
            }
            self._writer.add_metadata("run", meta)
        self.flush()

    def write_rows(self, rows: np.ndarray) -> None:
        """Append per-cycle records (shape (m, width)); flushes when the interval has passed."""
        if rows.size == 0:
            self.maybe_flush()
            return
        with self._lock:
            now = time.time_ns()
            ti = self._t_index
            times = rows[:, ti].tolist() if ti is not None else [None] * len(rows)
            for t, data in zip(times, self.layout.encode_rows(rows), strict=True):
                if t is not None and math.isfinite(t):
                    self._last_t = t
                self._seq += 1
                self._writer.add_message(
                    self._cycle_ch,
                    log_time=self._log_time(t),
                    data=data,
                    publish_time=now,
                    sequence=self._seq,
                )
            self.cycles_written += len(rows)
        self.maybe_flush()

    def event(
        self,
        kind: str,
        message: str,
        t: float | None = None,
        cycle: int | None = None,
        **data: Any,
    ) -> None:
        """Log an event (``start``, ``fault``, ``warning``, ``info``, ``stop``)."""
        msg = {"t": t, "cycle": cycle, "kind": kind, "message": message, "data": _clean(data)}
        with self._lock:
            self._writer.add_message(
                self._event_ch,
                log_time=self._log_time(t),
                data=json.dumps(_clean(msg), default=_json_default).encode(),
                publish_time=time.time_ns(),
            )
        self.flush()

    def maybe_flush(self) -> None:
        if time.monotonic() - self._last_flush >= self.flush_interval_s:
            self.flush()

    def flush(self) -> None:
        """Close the chunk in progress and push everything to the OS (survives a SIGKILL)."""
        with self._lock:
            if self._closed:
                return
            self._writer.flush()
            self._last_flush = time.monotonic()

    def close(self) -> None:
        """Write the summary and footer and close the file (idempotent)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._writer.finish()
            self._fh.close()


class LogPump:
    """Drain a :class:`RecordRing` into a :class:`RunLogWriter`, in a thread or inline.

    ``on_rows`` (optional) sees every batch too (status line, telemetry, in-memory table).
    """

    def __init__(
        self,
        ring: RecordRing,
        writer: RunLogWriter | None,
        on_rows: Callable[[np.ndarray], None] | None = None,
        poll_s: float = 0.01,
    ) -> None:
        self.ring = ring
        self.writer = writer
        self.on_rows = on_rows
        self.poll_s = poll_s
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.rows_seen = 0

    def pump_once(self) -> int:
        rows = self.ring.take(4096)
        if self.writer is not None:
            self.writer.write_rows(rows)
        if len(rows):
            self.rows_seen += len(rows)
            if self.on_rows is not None:
                self.on_rows(rows)
        return len(rows)

    def drain(self) -> None:
        while self.pump_once():
            pass

    def run(self) -> None:
        while not self._stop.is_set():
            if self.pump_once() == 0:
                self._stop.wait(self.poll_s)
        self.drain()

    def start(self) -> None:
        self._thread = threading.Thread(target=self.run, name="rig-log-pump", daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 10.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
        else:
            self.drain()


# --------------------------------------------------------------------------------------------
# reader
# --------------------------------------------------------------------------------------------


@dataclass
class RunData:
    """What a run log holds: flat columns (``"group.field"``), events, config and flags."""

    columns: dict[str, np.ndarray]
    events: list[dict[str, Any]]
    config_toml: str | None
    calibration_hash: str | None
    info: dict[str, Any]
    layout: list[str]
    complete: bool  # footer present (the writer closed the file)
    path: Path | None = None
    last_cycle_logged_ns: int | None = None  # wall clock (time.time_ns) the last cycle was taken

    def __len__(self) -> int:
        return len(next(iter(self.columns.values()))) if self.columns else 0

    def col(self, name: str) -> np.ndarray:
        """Column by full name or unique leaf name (``"F1"`` for ``"measurement.F1"``)."""
        if name in self.columns:
            return self.columns[name]
        matches = [k for k in self.columns if k.rpartition(".")[2] == name]
        if len(matches) == 1:
            return self.columns[matches[0]]
        raise KeyError(name if not matches else f"{name} is ambiguous: {matches}")

    def has(self, name: str) -> bool:
        try:
            self.col(name)
        except KeyError:
            return False
        return True

    @property
    def stop_event(self) -> dict[str, Any] | None:
        stops = [e for e in self.events if e.get("kind") == "stop"]
        return stops[-1] if stops else None


def _flatten(msg: dict[str, Any], prefix: str = "") -> Iterable[tuple[str, Any]]:
    for k, v in msg.items():
        if isinstance(v, dict):
            yield from _flatten(v, f"{prefix}{k}.")
        else:
            yield f"{prefix}{k}", v


def iter_records(path: Path | str) -> tuple[list[Any], bool]:
    """All readable MCAP records of a possibly truncated file, and whether the footer was seen."""
    from mcap.records import Footer
    from mcap.stream_reader import StreamReader

    records: list[Any] = []
    complete = False
    with open(path, "rb") as fh:
        reader = StreamReader(fh, record_size_limit=1 << 30)
        try:
            for rec in reader.records:
                records.append(rec)
                if isinstance(rec, Footer):
                    complete = True
        except Exception:  # truncated: a torn record at the end (EndOfFile, zstd, struct ...)
            pass
    return records, complete


def read_run(path: Path | str) -> RunData:
    """Read ``run.mcap`` (or a run directory) into columns; works on a SIGKILLed run too."""
    from mcap.records import Channel, Message, Metadata

    path = Path(path)
    if path.is_dir():
        path = path / "run.mcap"
    records, complete = iter_records(path)
    channels: dict[int, str] = {}
    cycles: list[dict[str, Any]] = []
    events: list[dict[str, Any]] = []
    config_toml = None
    cal_hash = None
    info: dict[str, Any] = {}
    layout: list[str] = []
    last_pub: int | None = None
    for rec in records:
        if isinstance(rec, Channel):
            channels[rec.id] = rec.topic
        elif isinstance(rec, Message):
            topic = channels.get(rec.channel_id)
            if topic == CYCLE_TOPIC:
                cycles.append(json.loads(rec.data))
                last_pub = rec.publish_time
            elif topic == EVENT_TOPIC:
                events.append(json.loads(rec.data))
            elif topic == CONFIG_TOPIC and config_toml is None:
                msg = json.loads(rec.data)
                config_toml = msg.get("config_toml")
                cal_hash = msg.get("calibration_hash")
                info = msg.get("info") or {}
                layout = msg.get("layout") or []
        elif isinstance(rec, Metadata) and rec.name == "run" and config_toml is None:
            config_toml = rec.metadata.get("config_toml")
            cal_hash = rec.metadata.get("calibration_hash") or None
            layout = json.loads(rec.metadata.get("layout", "[]"))
            info = json.loads(rec.metadata.get("info", "{}"))
    names: list[str] = list(layout)
    seen = set(names)
    flat_rows = []
    for msg in cycles:
        flat = dict(_flatten(msg))
        for k in flat:
            if k not in seen:
                seen.add(k)
                names.append(k)
        flat_rows.append(flat)
    columns = {
        name: np.array(
            [np.nan if (v := r.get(name)) is None else v for r in flat_rows], dtype=np.float64
        )
        for name in names
    }
    return RunData(
        columns=columns,
        events=events,
        config_toml=config_toml,
        calibration_hash=cal_hash,
        info=info,
        layout=layout,
        complete=complete,
        path=path,
        last_cycle_logged_ns=last_pub,
    )
