"""Run log: the MCAP writer that drains the per-cycle record ring (the reader:
:mod:`rig.run.runlog_reader`; the file under the writer: :mod:`rig.run.logfile`).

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
  turns into a padding record once its own data and end are on disk, and a kill in the middle
  of a flush leaves the file as before it (:class:`rig.run.logfile.LogFile`). So the stock reader
  (``mcap.reader.make_reader``) reads a killed run's file up to its last flush; only
  :meth:`RunLogWriter.close` writes the summary. :func:`rig.run.runlog_reader.read_run` reads a
  finished file and also a truncated one (no summary, no footer, a torn last chunk): it returns
  every record up to the last complete chunk.

* A write that fails (disk full, an I/O error) never raises out of the writer: the file is put
  back to its last flush, the space held by a :class:`rig.run.logfile.DiskReserve` beside it
  (``run.mcap.reserve``) is given back and the write retried, and from then on
  :attr:`RunLogWriter.failure` says why (``"recording failed: No space left on device"``);
  rows are no longer recorded, events (the stop) and the summary still are, if they fit.

Units are SI throughout (s, m, rad, N, N m, V); timing fields are in microseconds (``_us``).
"""

from __future__ import annotations

import json
import math
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from rig.run.foxglove_schemas import (
    CONFIG_SCHEMA,
    EVENT_SCHEMA,
    StandardTopics,
    event_message,
)
from rig.run.jsonable import finite_json, json_default
from rig.run.logfile import (
    COMMIT_BYTES,
    METRICS_KEEP,
    RESERVE_SUFFIX,
    DiskReserve,
    LogFile,
    Opener,
    open_new,
)
from rig.run.record import RecordLayout
from rig.run.ring import RecordRing

CYCLE_TOPIC = "/rig/cycle"
EVENT_TOPIC = "/rig/events"
CONFIG_TOPIC = "/rig/config"
PROFILE = "compliant-rig"


# --------------------------------------------------------------------------------------------
# writer
# --------------------------------------------------------------------------------------------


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

    @property
    def complete(self) -> bool:
        """True once :meth:`close` wrote the summary and footer (also after a failed write whose
        retry, in the reserve's space, succeeded)."""
        return self._closed and self._file.final and not self._file.dead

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
            "info": finite_json(info or {}),
        }
        with self._lock:
            if self._file.dead:
                return
            now = time.time_ns()
            self._add(
                CONFIG_TOPIC,
                self._log_time(0.0),
                json.dumps(msg, default=json_default).encode(),
                now,
            )
            meta = {
                "config_toml": config_toml,
                "calibration_hash": calibration_hash or "",
                "calibration_path": calibration_path or "",
                "layout": json.dumps(list(self.layout.names)),
                "info": json.dumps(finite_json(info or {}), default=json_default),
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
            msg = event_message(kind, message, t, cycle, finite_json(data), log_time)
            self._add(
                EVENT_TOPIC,
                log_time,
                json.dumps(finite_json(msg), default=json_default).encode(),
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
