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

  ``/rig/cycle``   ``rig.Cycle``, one message per tick, nested groups (``reference``,
                   ``ad_volts``, ``measurement``, ``state``, ``controller``, ``command``,
                   ``hw``, ``timing``), every field a number or integer with its unit
                   (:meth:`rig.run.record.RecordLayout.json_schema`);
  ``/rig/events``  ``foxglove.Log``: start, faults, warnings, the stop reason, with the rig's
                   fields (``kind``, ``t``, ``cycle``, ``data``);
  ``/rig/config``  ``rig.Config``: the resolved configuration (TOML text), the calibration
                   hash and the run info (also stored as an MCAP metadata record ``run``);
  and, given a :class:`rig.run.foxglove_schemas.StandardTopics`, the standard topics
  ``/rig/joint_states``, ``/rig/contact_force``, ``/rig/tf`` and ``/rig/scene`` (Foxglove's
  well-known schemas), so Foxglove's default panels show a run without set-up.

  The writer closes the current chunk and flushes the file at least every
  ``flush_interval_s`` (default 0.5 s), so a SIGKILL of the writing process loses at most
  that much. Every flush leaves a valid MCAP on disk: what was written so far, ended by a
  provisional end (a DataEnd and a Footer without summary, then the magic) that the next flush
  writes over (:class:`LogFile`). So the stock reader (``mcap.reader.make_reader``) reads a
  killed run's file up to its last flush; only :meth:`RunLogWriter.close` writes the summary.
  :func:`read_run` reads a finished file and also a truncated one (no summary, no footer, a
  torn last chunk): it returns every record up to the last complete chunk.

* A write that fails (disk full, an I/O error) never raises out of the writer: the file is put
  back to its last flush, the space held by a :class:`DiskReserve` beside it
  (``run.mcap.reserve``) is given back and the write retried, and from then on
  :attr:`RunLogWriter.failure` says why (``"recording failed: No space left on device"``);
  rows are no longer recorded, events (the stop) and the summary still are, if they fit.

Units are SI throughout (s, m, rad, N, N m, V); timing fields are in microseconds (``_us``).
"""

from __future__ import annotations

import contextlib
import errno
import json
import math
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from rig.run.foxglove_schemas import (
    CONFIG_SCHEMA,
    EVENT_SCHEMA,
    LOG_ONLY_KEYS,
    StandardTopics,
    event_message,
)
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
# the file under the writer: a valid MCAP after every flush, and space held for the end
# --------------------------------------------------------------------------------------------

COMMIT_BYTES = 64 * 1024  # bytes pending between messages that are written without a flush
RESERVE_SUFFIX = ".reserve"  # run.mcap.reserve: the space held to close a log on a full disk
RESERVE_STEP = 64 * 1024  # the reserve grows in steps of this many bytes
METRICS_KEEP = 16 * 1024  # bytes of the reserve kept back for metrics.json at a failure

Opener = Callable[[Path], BinaryIO]


def open_new(path: Path) -> BinaryIO:
    """A new, empty file for reading and writing, unbuffered (each write is one system call)."""
    return open(path, "w+b", buffering=0)


def _write_all(fh: BinaryIO, data: bytes | bytearray | memoryview) -> None:
    view = memoryview(data)
    while view:
        n = fh.write(view)
        if not n:  # a disk that takes nothing and says nothing: as good as full
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        view = view[n:]


def provisional_end() -> bytes:
    """The end of a log that is still being written: DataEnd, a Footer with no summary
    (``summary_start = 0``), the closing magic -- made by the mcap library's own records."""
    from mcap.data_stream import RecordBuilder
    from mcap.records import DataEnd, Footer
    from mcap.writer import MCAP0_MAGIC

    rb = RecordBuilder()
    DataEnd(data_section_crc=0).write(rb)
    Footer(summary_start=0, summary_offset_start=0, summary_crc=0).write(rb)
    return rb.end() + MCAP0_MAGIC


class DiskReserve:
    """Disk space held in a file of zeros beside the log (``run.mcap.reserve``), so that a log
    whose disk fills up can still be closed: given back when a write fails, it takes the
    retried write, the stop event, the summary and ``metrics.json``. Sizes in bytes."""

    def __init__(self, path: Path, opener: Opener = open_new) -> None:
        self.path = Path(path)
        self._fh: BinaryIO | None = opener(self.path)
        self.size = 0

    def grow(self, nbytes: int) -> None:
        """Hold at least ``nbytes``; raises :class:`OSError` (ENOSPC) when the disk has not
        got them (what it did get stays held)."""
        if self._fh is None or nbytes <= self.size:
            return
        try:
            self._fh.seek(self.size)
            _write_all(self._fh, bytes(nbytes - self.size))
        finally:
            self.size = self._fh.seek(0, os.SEEK_END)

    def shrink(self, keep: int) -> int:
        """Give back all but ``keep`` bytes; returns how many were given back."""
        if self._fh is None or self.size <= keep:
            return 0
        freed = self.size - keep
        try:
            self._fh.truncate(keep)
        except OSError:
            return 0
        self.size = keep
        return freed

    def release(self) -> None:
        """Give back everything and remove the file (idempotent)."""
        if self._fh is not None:
            with contextlib.suppress(OSError):
                self._fh.close()
            self._fh = None
            self.size = 0
        with contextlib.suppress(OSError):
            self.path.unlink()


class LogFile:
    """What the MCAP writer writes to: buffers the bytes it is given and writes them at each
    :meth:`commit` in one go, over the previous provisional end and ended by a new one
    (:func:`provisional_end`), so that after every commit the file on disk is a valid MCAP the
    stock reader reads to its end. The final commit (``final=True``) writes the writer's own
    summary and footer instead. A SIGKILL between commits leaves a valid file; one during a
    commit's single write can leave a torn tail (``rig recover``).

    A failed write (an :class:`OSError`: ENOSPC, EIO...) is never raised to the writer: the file
    is put back to its last commit, the :class:`DiskReserve` is given back and the write
    retried; if that fails too the log is :attr:`dead` (the file stays as it was at its last
    commit, nothing more is written). :attr:`error` is the first error. Sizes in bytes.
    """

    def __init__(self, fh: BinaryIO, reserve: DiskReserve | None = None) -> None:
        self._fh = fh
        self.reserve = reserve
        self._end_bytes = provisional_end()
        self._pending = bytearray()
        self._pos = 0  # bytes of MCAP on disk, without the provisional end
        self._end = 0  # size of the file after the last commit
        self._largest = 0  # largest commit so far
        self.error: OSError | None = None
        self.dead = False
        self.final = False
        self._hold()  # the first step: a nearly full disk is found before the run starts

    # -- what mcap.writer.Writer uses ------------------------------------------------------------
    def write(self, data: bytes | bytearray | memoryview) -> int:
        if not self.dead:
            self._pending += data
        return len(data)

    def tell(self) -> int:
        return self._pos + len(self._pending)

    def flush(self) -> None:
        self.commit()

    # -- commits -----------------------------------------------------------------------------------
    @property
    def pending(self) -> int:
        """Bytes given by the writer and not yet on disk."""
        return len(self._pending)

    def commit(self, final: bool = False) -> bool:
        """Put what is pending on disk (ended by the provisional end, or as it is if
        ``final``); True if it is there. Never raises :class:`OSError` (see the class)."""
        if self.dead or self.final:
            return False
        try:
            self._put(final)
        except OSError as exc:
            if self.error is None:
                self.error = exc.with_traceback(None)
            self._restore()
        else:
            self._hold()
            return True
        for keep in (METRICS_KEEP, 0):  # space given back: the log first, then metrics.json
            if self.reserve is not None and self.reserve.shrink(keep) > 0:
                try:
                    self._put(final)
                except OSError:
                    self._restore()
                else:
                    return True
        self.dead = True
        self._pending.clear()
        return False

    def _put(self, final: bool) -> None:
        data = bytes(self._pending) if final else bytes(self._pending + self._end_bytes)
        self._fh.seek(self._pos)
        _write_all(self._fh, data)
        end = self._pos + len(data)
        if end < self._end:  # the final footer is shorter than the provisional end it replaces
            self._fh.truncate(end)
        self._largest = max(self._largest, len(self._pending))
        self._pos += len(self._pending)
        self._end = end
        self._pending.clear()
        self.final = final

    def _restore(self) -> None:
        """After a failed write: the file as it was after the last commit (best effort)."""
        with contextlib.suppress(OSError):
            self._fh.truncate(self._end)  # gives back what the failed write took
            if self._end:
                self._fh.seek(self._pos)
                _write_all(self._fh, self._end_bytes)  # within the old size: no new space

    def _hold(self) -> None:
        """Keep the reserve at twice the largest commit plus 1 % of the log (the summary) plus
        a step; a disk that cannot give that is full: noted now, before anything is lost."""
        if self.reserve is None or self.error is not None or self.final:
            return
        want = 2 * self._largest + self._pos // 100 + RESERVE_STEP
        want = -(-want // RESERVE_STEP) * RESERVE_STEP
        try:
            self.reserve.grow(want)
        except OSError as exc:
            self.error = exc.with_traceback(None)

    def give_back(self, keep: int) -> None:
        """Give back the reserve but ``keep`` bytes (the log will need the space)."""
        if self.reserve is not None:
            self.reserve.shrink(keep)

    def close(self) -> None:
        """Close the file and remove the reserve."""
        with contextlib.suppress(OSError):
            self._fh.close()
        if self.reserve is not None:
            self.reserve.release()


# --------------------------------------------------------------------------------------------
# writer
# --------------------------------------------------------------------------------------------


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

    The file is a :class:`LogFile` (a valid MCAP after every flush) with a :class:`DiskReserve`
    beside it (``reserve=False``: none). A write that fails does not raise: :attr:`failure`
    becomes ``"recording failed: <reason>"`` and ``on_failure`` is called once with it (from the
    thread that wrote). From then on rows are not recorded (counted in
    :attr:`rows_not_recorded`); events and the summary still are, as far as the disk takes
    them. :attr:`rows_recorded` and :attr:`recorded_until_t` [s] say what is on disk.

    ``standard`` (a :class:`rig.run.foxglove_schemas.StandardTopics` of the same layout) adds
    the standard topics, made from each batch of rows (its ``t0_ns`` is set to the writer's).
    ``tee`` (optional) is called with ``(topic, log_time_ns, data)`` of every message written,
    under the writer's lock, from the writing thread: how the live view
    (:mod:`rig.run.live_view`) serves the same messages without encoding them again. It must
    not block; an exception it raises is counted in :attr:`tee_errors`, never raised.
    """

    def __init__(
        self,
        path: Path | str,
        layout: RecordLayout,
        *,
        flush_interval_s: float = 0.5,
        chunk_size: int = 256 * 1024,
        reserve: bool = True,
        opener: Opener = open_new,
        on_failure: Callable[[str], None] | None = None,
        standard: StandardTopics | None = None,
        tee: Callable[[str, int, bytes], None] | None = None,
    ) -> None:
        from mcap.writer import CompressionType, Writer

        self.path = Path(path)
        self.layout = layout
        self.flush_interval_s = flush_interval_s
        self.on_failure = on_failure
        fh = opener(self.path)
        disk_reserve = None
        if reserve:
            try:
                disk_reserve = DiskReserve(
                    self.path.with_name(self.path.name + RESERVE_SUFFIX), opener
                )
            except OSError:
                fh.close()
                raise
        self._file = LogFile(fh, disk_reserve)
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._lock = threading.Lock()
        self.t0_ns = time.time_ns()
        self._last_t = 0.0
        self._last_flush = time.monotonic()
        self._closed = False
        self.cycles_written = 0
        self.rows_recorded = 0
        self.recorded_until_t: float | None = None
        self.rows_not_recorded = 0
        self.failure: str | None = None
        self.failure_errno: int | None = None
        self._told = False
        self._t_index = layout.index.get("t")
        self._cycle_index = layout.index.get("cycle")
        self.standard = standard
        if standard is not None:
            standard.t0_ns = self.t0_ns
        self.tee = tee
        self.tee_errors = 0
        with self._lock:
            self._writer.start(profile=PROFILE, library="rig.run.runlog")
            ids = {}
            for topic, schema in self.channels():
                sid = self._writer.register_schema(
                    name=schema["title"], encoding="jsonschema", data=json.dumps(schema).encode()
                )
                ids[topic] = self._writer.register_channel(
                    topic=topic, message_encoding="json", schema_id=sid
                )
        self._ids = ids
        self._cycle_ch = ids[CYCLE_TOPIC]
        self._event_ch = ids[EVENT_TOPIC]
        self._config_ch = ids[CONFIG_TOPIC]
        self._seq = 0
        self._seqs: dict[int, int] = {}
        self.flush()

    def channels(self) -> list[tuple[str, dict[str, Any]]]:
        """(topic, JSON schema) of every channel this writer writes, in registration order
        (the schema's ``title`` is its name): also what the live view advertises."""
        out = [
            (CYCLE_TOPIC, self.layout.json_schema()),
            (EVENT_TOPIC, EVENT_SCHEMA),
            (CONFIG_TOPIC, CONFIG_SCHEMA),
        ]
        if self.standard is not None:
            out += self.standard.channels()
        return out

    def _add(self, topic: str, log_time: int, data: bytes, publish_time: int, seq: int = 0) -> None:
        """(Under the lock.) One message into the MCAP writer, and to the tee."""
        self._writer.add_message(
            self._ids[topic], log_time=log_time, data=data, publish_time=publish_time, sequence=seq
        )
        if self.tee is not None:
            try:
                self.tee(topic, log_time, data)
            except Exception:  # the live view never disturbs the recording
                self.tee_errors += 1

    # -- failure -----------------------------------------------------------------------------------
    @property
    def dead(self) -> bool:
        """True once nothing more can be written (the file stays as at its last flush)."""
        return self._file.dead

    def _check(self) -> None:
        """(Under the lock.) Turn a write error of the file into :attr:`failure`."""
        err = self._file.error
        if err is not None and self.failure is None:
            self.failure = f"recording failed: {err.strerror or err}"
            self.failure_errno = err.errno
            self._file.give_back(METRICS_KEEP)  # the stop event and the summary will need it

    def _tell(self) -> None:
        """(Outside the lock.) Call ``on_failure`` once."""
        if self.failure is not None and not self._told:
            self._told = True
            if self.on_failure is not None:
                self.on_failure(self.failure)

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
            if self._file.dead:
                return
            now = time.time_ns()
            self._add(
                CONFIG_TOPIC,
                self._log_time(0.0),
                json.dumps(msg, default=_json_default).encode(),
                now,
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
        """Append per-cycle records (shape (m, width)); flushes when the interval has passed.
        After a :attr:`failure` the rows are counted in :attr:`rows_not_recorded` instead."""
        if rows.size == 0:
            self.maybe_flush()
            return
        with self._lock:
            if self.failure is not None or self._closed:
                self.rows_not_recorded += len(rows)
                return
            now = time.time_ns()
            ti = self._t_index
            times = rows[:, ti].tolist() if ti is not None else [None] * len(rows)
            for i, (t, data) in enumerate(zip(times, self.layout.encode_rows(rows), strict=True)):
                if t is not None and math.isfinite(t):
                    self._last_t = t
                self._seq += 1
                self._add(CYCLE_TOPIC, self._log_time(t), data, now, self._seq)
                self.cycles_written += 1
                if self._file.pending >= COMMIT_BYTES:  # whole records: a valid file again
                    self._file.commit()
                    self._check()
                    if self.failure is not None:
                        self.rows_not_recorded += len(rows) - i - 1
                        break
            if self.standard is not None and self.failure is None:
                seqs = self._seqs
                for topic, log_time, data in self.standard.messages(rows):
                    seqs[self._ids[topic]] = seq = seqs.get(self._ids[topic], 0) + 1
                    self._add(topic, log_time, data, now, seq)
                if self._file.pending >= COMMIT_BYTES:
                    self._file.commit()
                    self._check()
        self._tell()
        self.maybe_flush()

    def event(
        self,
        kind: str,
        message: str,
        t: float | None = None,
        cycle: int | None = None,
        **data: Any,
    ) -> None:
        """Log an event (``start``, ``fault``, ``warning``, ``info``, ``stop``) as a
        ``foxglove.Log`` message with the rig's fields
        (:func:`rig.run.foxglove_schemas.event_message`)."""
        with self._lock:
            if self._file.dead or self._closed:
                return
            log_time = self._log_time(t)
            msg = event_message(kind, message, t, cycle, _clean(data), log_time)
            self._add(
                EVENT_TOPIC,
                log_time,
                json.dumps(_clean(msg), default=_json_default).encode(),
                time.time_ns(),
            )
        self.flush()

    def maybe_flush(self) -> None:
        if time.monotonic() - self._last_flush >= self.flush_interval_s:
            self.flush()

    def _on_disk(self) -> None:
        """(Under the lock, after the writer's flush or finish.) Note what is on disk."""
        self._check()
        if not self._file.dead and self._file.pending == 0:
            self.rows_recorded = self.cycles_written
            if self.rows_recorded:
                self.recorded_until_t = self._last_t

    def flush(self) -> None:
        """Close the chunk in progress and push everything to the OS (survives a SIGKILL): the
        file is then a valid MCAP up to here (with a provisional end)."""
        with self._lock:
            if self._closed or self._file.dead:
                return
            self._writer.flush()
            self._last_flush = time.monotonic()
            self._on_disk()
        self._tell()

    def close(self) -> None:
        """Write the summary and footer, close the file and give back the reserve
        (idempotent). On a failed write the file stays as at its last flush."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            if not self._file.dead:
                self._writer.finish()
                self._file.commit(final=True)
                self._on_disk()
            self._file.close()
        self._tell()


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
    complete: bool  # footer with a summary present (the writer closed the file)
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


def iter_records(path: Path | str) -> tuple[list[Any], bool]:
    """All readable MCAP records of a possibly truncated file, and whether it is complete: a
    Footer with a summary was seen (the writer closed the file; the provisional end of a
    log still being written, or killed, has a Footer without one). Reading stops at the first
    record that does not read (a torn tail)."""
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
                    complete = rec.summary_start != 0
        except Exception:  # truncated: a torn record at the end (EndOfFile, zstd, struct ...)
            pass
    return records, complete


def cycle_columns(messages: list[bytes], layout: list[str]) -> dict[str, np.ndarray]:
    """The ``/rig/cycle`` messages (JSON documents of nested groups) as float64 columns named
    ``"group.field"``, NaN where a value is null or absent: the layout's names first, in its
    order, then any other field in the order the reader meets it. One pass of pyarrow's JSON
    reader (C++) with the layout's fields declared float64 -- an integer field is its float
    value, exact up to 2**53 -- about 10x faster than ``json.loads`` per message and a Python
    flatten (5000 cycles of 78 fields: ~40 ms)."""
    import pyarrow as pa
    import pyarrow.json as pajson

    if not messages:
        return {name: np.empty(0) for name in layout}
    groups: dict[str, list[str]] = {}
    for name in layout:
        group, _, leaf = name.rpartition(".")
        groups.setdefault(group, []).append(leaf)
    fields = []
    for group, leaves in groups.items():
        members = [pa.field(leaf, pa.float64()) for leaf in leaves]
        fields += members if not group else [pa.field(group, pa.struct(members))]
    opts = pajson.ParseOptions(explicit_schema=pa.schema(fields), unexpected_field_behavior="infer")
    table = pajson.read_json(pa.py_buffer(b"\n".join(messages)), parse_options=opts)
    while any(pa.types.is_struct(f.type) for f in table.schema):
        table = table.flatten()
    found = {name: table.column(name) for name in table.column_names}
    names = [*layout, *(n for n in found if n not in set(layout))]
    out: dict[str, np.ndarray] = {}
    for name in names:
        col = found.get(name)
        if col is None:
            out[name] = np.full(len(messages), np.nan)
        else:
            out[name] = np.asarray(
                col.cast(pa.float64()).to_numpy(zero_copy_only=False), dtype=np.float64
            )
    return out


def read_run(path: Path | str) -> RunData:
    """Read ``run.mcap`` (or a run directory) into columns; works on a SIGKILLed run too."""
    from mcap.records import Channel, Message, Metadata

    path = Path(path)
    if path.is_dir():
        path = path / "run.mcap"
    records, complete = iter_records(path)
    channels: dict[int, str] = {}
    cycles: list[bytes] = []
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
                cycles.append(rec.data)
                last_pub = rec.publish_time
            elif topic == EVENT_TOPIC:
                ev = json.loads(rec.data)
                for key in LOG_ONLY_KEYS:  # the foxglove.Log form; the rig's event is the rest
                    ev.pop(key, None)
                events.append(ev)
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
    columns = cycle_columns(cycles, layout)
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
