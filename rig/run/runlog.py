"""Run log: the per-cycle record ring, the MCAP writer that drains it, and the reader.

Data flow (DESIGN.md §3, §7):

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

import contextlib
import json
import math
import mmap
import os
import tempfile
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec
import numpy as np

#: JSON encoder of the per-cycle messages (NaN and inf are written as null)
_ENCODER = msgspec.json.Encoder()

CYCLE_TOPIC = "/rig/cycle"
EVENT_TOPIC = "/rig/events"
CONFIG_TOPIC = "/rig/config"
PROFILE = "compliant-rig"

_MAGIC = 0x31474E4952474952  # "RIGRING1" little-endian
_HEADER_WORDS = 8  # magic, width, capacity, written, read, overflow, closed, spare
_H_MAGIC, _H_WIDTH, _H_CAP, _H_WRITTEN, _H_READ, _H_OVERFLOW, _H_CLOSED = range(7)
_HEADER_BYTES = _HEADER_WORDS * 8


# --------------------------------------------------------------------------------------------
# record layout
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RecordLayout:
    """Names of the columns of a per-cycle record, ``"group.field"`` or a bare top-level name.

    The order is the order of the ``float64`` record. Non-finite values (a missed tick has no
    measurement) are stored as NaN and written to JSON as ``null``.
    """

    names: tuple[str, ...]
    index: dict[str, int] = field(init=False, repr=False, compare=False)
    _groups: tuple[tuple[str | None, tuple[tuple[str, int], ...]], ...] = field(
        init=False, repr=False, compare=False
    )

    def __post_init__(self) -> None:
        if len(set(self.names)) != len(self.names):
            dupes = sorted({n for n in self.names if self.names.count(n) > 1})
            raise ValueError(f"record layout has duplicate names: {dupes}")
        object.__setattr__(self, "index", {n: i for i, n in enumerate(self.names)})
        groups: dict[str | None, list[tuple[str, int]]] = {}
        for i, name in enumerate(self.names):
            group, _, leaf = name.rpartition(".")
            groups.setdefault(group or None, []).append((leaf, i))
        object.__setattr__(
            self, "_groups", tuple((g, tuple(members)) for g, members in groups.items())
        )

    @property
    def width(self) -> int:
        return len(self.names)

    def to_message(self, row: Sequence[float]) -> dict[str, Any]:
        """Nested JSON-ready dict of one record (NaN -> None)."""
        vals = row.tolist() if isinstance(row, np.ndarray) else list(row)
        out: dict[str, Any] = {}
        for group, members in self._groups:
            target = out if group is None else out.setdefault(group, {})
            for leaf, i in members:
                v = vals[i]
                target[leaf] = None if v != v or v in (math.inf, -math.inf) else v
        return out

    def encode_rows(self, rows: np.ndarray) -> list[bytes]:
        """JSON of :meth:`to_message` for each row of ``rows`` (m, width), NaN/inf -> null.

        The same documents as ``json.dumps(to_message(row))`` (floats in their shortest
        round-trip form), about 6x faster: msgspec's encoder, fed plain dicts built from one
        ``tolist()`` of the batch. The log writer keeps up with a lockstep loop this way.
        """
        enc = _ENCODER.encode
        groups = self._groups
        out = []
        for vals in rows.tolist():
            msg: dict[str, Any] = {}
            for group, members in groups:
                if group is None:
                    for leaf, i in members:
                        msg[leaf] = vals[i]
                else:
                    msg[group] = {leaf: vals[i] for leaf, i in members}
            out.append(enc(msg))
        return out

    def json_schema(self) -> dict[str, Any]:
        """JSON schema of :meth:`to_message` (every leaf a number or null)."""
        number = {"type": ["number", "null"]}
        props: dict[str, Any] = {}
        for group, members in self._groups:
            if group is None:
                for leaf, _ in members:
                    props[leaf] = number
            else:
                props[group] = {
                    "type": "object",
                    "properties": {leaf: number for leaf, _ in members},
                }
        return {"title": "rig.Cycle", "type": "object", "properties": props}


# --------------------------------------------------------------------------------------------
# ring
# --------------------------------------------------------------------------------------------


def _ring_dir() -> str | None:
    return "/dev/shm" if os.path.isdir("/dev/shm") and os.access("/dev/shm", os.W_OK) else None


class RecordRing:
    """Single-producer/single-consumer ring of fixed-width ``float64`` records in an mmap.

    ``RecordRing.create(width, capacity)`` makes a new file-backed ring (in ``/dev/shm`` when
    available); ``RecordRing.attach(path)`` opens it from another process. The producer calls
    :meth:`put`; the consumer :meth:`take`. The record is stored before the write counter is
    advanced, and counters are aligned 8-byte words, which is ordered on x86-64 (TSO).
    """

    def __init__(self, path: str, mm: mmap.mmap, owner: bool) -> None:
        self.path = path
        self._mm = mm
        self._owner = owner
        self._header = np.frombuffer(mm, dtype=np.uint64, count=_HEADER_WORDS, offset=0)
        if int(self._header[_H_MAGIC]) != _MAGIC:
            raise ValueError(f"{path} is not a record ring")
        self.width = int(self._header[_H_WIDTH])
        self.capacity = int(self._header[_H_CAP])
        self._data = np.ndarray(
            (self.capacity, self.width), dtype=np.float64, buffer=mm, offset=_HEADER_BYTES
        )
        self._written = int(self._header[_H_WRITTEN])

    @classmethod
    def create(
        cls, width: int, capacity: int = 1 << 15, directory: str | None = None
    ) -> RecordRing:
        """Create a ring file of ``capacity`` records of ``width`` columns."""
        fd, path = tempfile.mkstemp(prefix="rig-ring-", suffix=".bin", dir=directory or _ring_dir())
        size = _HEADER_BYTES + width * capacity * 8
        try:
            os.ftruncate(fd, size)
            mm = mmap.mmap(fd, size)
        finally:
            os.close(fd)
        header = np.frombuffer(mm, dtype=np.uint64, count=_HEADER_WORDS, offset=0)
        header[:] = 0
        header[_H_WIDTH] = width
        header[_H_CAP] = capacity
        header[_H_MAGIC] = _MAGIC
        del header
        return cls(path, mm, owner=True)

    @classmethod
    def attach(cls, path: str) -> RecordRing:
        """Open an existing ring file (the other side)."""
        fd = os.open(path, os.O_RDWR)
        try:
            size = os.fstat(fd).st_size
            mm = mmap.mmap(fd, size)
        finally:
            os.close(fd)
        return cls(path, mm, owner=False)

    # producer -------------------------------------------------------------------------------
    def free(self) -> int:
        """Records that can be put without overwriting unread ones."""
        return self.capacity - (self._written - int(self._header[_H_READ]))

    def put(self, record: np.ndarray, block: bool = False, timeout_s: float = 5.0) -> bool:
        """Store one record. If the ring is full: wait (``block``) or drop and count it.

        Returns False when the record was dropped.
        """
        if self._written - int(self._header[_H_READ]) >= self.capacity:
            if not block:
                self._header[_H_OVERFLOW] += np.uint64(1)
                return False
            deadline = time.monotonic() + timeout_s
            while self._written - int(self._header[_H_READ]) >= self.capacity:
                if time.monotonic() > deadline:
                    self._header[_H_OVERFLOW] += np.uint64(1)
                    return False
                time.sleep(0.0005)
        self._data[self._written % self.capacity] = record
        self._written += 1
        self._header[_H_WRITTEN] = self._written
        return True

    def mark_closed(self) -> None:
        """Producer is done (consumer drains what is left and stops)."""
        self._header[_H_CLOSED] = 1

    # consumer -------------------------------------------------------------------------------
    @property
    def closed(self) -> bool:
        return bool(self._header[_H_CLOSED])

    @property
    def overflows(self) -> int:
        return int(self._header[_H_OVERFLOW])

    @property
    def written(self) -> int:
        return int(self._header[_H_WRITTEN])

    def take(self, max_records: int | None = None) -> np.ndarray:
        """Copy out the records written since the last call (shape (m, width))."""
        read = int(self._header[_H_READ])
        written = int(self._header[_H_WRITTEN])
        n = written - read
        if max_records is not None:
            n = min(n, max_records)
        if n <= 0:
            return np.empty((0, self.width))
        start = read % self.capacity
        if start + n <= self.capacity:
            out = self._data[start : start + n].copy()
        else:
            first = self.capacity - start
            out = np.concatenate([self._data[start:], self._data[: n - first]])
        self._header[_H_READ] = read + n
        return out

    def close(self) -> None:
        """Unmap; the creating side also removes the file."""
        del self._header, self._data
        # a view may still be alive somewhere; the mapping then goes with the process
        with contextlib.suppress(BufferError):
            self._mm.close()
        if self._owner:
            self.unlink()

    def unlink(self) -> None:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.path)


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


def columns_from_rows(layout: RecordLayout, rows: np.ndarray) -> dict[str, np.ndarray]:
    """Columns of an in-memory record table (same shape as :func:`read_run` returns)."""
    rows = np.asarray(rows, dtype=np.float64).reshape(-1, layout.width)
    return {name: rows[:, i].copy() for i, name in enumerate(layout.names)}
