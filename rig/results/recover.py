"""``rig recover RUN``: make a killed run's ``run.mcap`` a complete MCAP again, keeping the
original.

A run whose ``rig run`` was killed (SIGKILL, a power cut, a full disk) leaves a log without its
summary: it ends in a provisional end (a Footer without a summary), even when killed in the
middle of a flush, and the stock reader reads it linearly; but a power cut (the disk got some
pages and not others) can leave a torn tail that no reader takes. Recovery reads every record
up to the first one that does not read (torn, or a chunk whose CRC fails), writes them with the
mcap library's own :class:`mcap.writer.Writer` -- the same schemas, channels, messages (log and
publish times, sequence numbers) and metadata -- into a new file with a summary and footer, and
only then renames: the original becomes ``run.mcap.orig`` (``.orig-1``, ``-2``... if that name
is taken) and the new file ``run.mcap``. Nothing recorded is destroyed. ``metrics.json`` is
then made from the recovered log (:func:`rig.results.report.make_report`); a leftover
``run.mcap.reserve`` (space a killed writer held for closing its log: zeros) is removed.
"""

from __future__ import annotations

import contextlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rig.run.logfile import RESERVE_SUFFIX
from rig.run.runlog import CYCLE_TOPIC, EVENT_TOPIC, PROFILE


@dataclass
class Recovered:
    """What :func:`recover_run` did: the paths, what the recovered log holds (cycle rows, events,
    the run time of the last cycle [s], the stop event's reason and message if there is one),
    and the bytes of the original that could not be read (a torn tail)."""

    path: Path
    original: Path | None
    rows: int
    events: int
    last_t: float | None
    stop_reason: str | None
    stop_message: str | None
    bytes_read: int
    bytes_dropped: int
    was_complete: bool
    reserve_removed: bool = False
    metrics: dict[str, Any] = field(default_factory=dict)
    report_dir: Path | None = None  # where its metrics.json is (rig.results.report.report_dir)


def _orig_name(path: Path) -> Path:
    candidate = path.with_name(path.name + ".orig")
    n = 0
    while candidate.exists():
        n += 1
        candidate = path.with_name(f"{path.name}.orig-{n}")
    return candidate


def _read(path: Path) -> tuple[list[Any], bool, int]:
    """Every record of ``path`` up to the first that does not read (torn, or a chunk whose CRC
    fails), whether it ends in a Footer with a summary, and the bytes that read."""
    from mcap.records import Footer
    from mcap.stream_reader import StreamReader

    records: list[Any] = []
    complete = False
    good = 0
    with open(path, "rb") as fh:
        reader = StreamReader(fh, validate_crcs=True, record_size_limit=1 << 30)
        try:
            for rec in reader.records:  # a chunk's records come after the whole chunk is read
                records.append(rec)
                good = fh.tell()
                if isinstance(rec, Footer):
                    complete = rec.summary_start != 0
            good = fh.tell()  # the closing magic read too
        except Exception:  # the torn tail (EndOfFile, zstd, CRC, struct...)
            pass
    return records, complete, good


def recover_run(run_dir: Path | str, *, metrics: bool = True) -> Recovered:
    """Rewrite ``RUN/run.mcap`` (or the MCAP file ``run_dir`` names) as a complete MCAP
    (original kept, see the module docstring) and write ``metrics.json`` from it
    (``Recovered.metrics``; for a log not named ``run.mcap`` into
    :func:`rig.results.report.report_dir`), unless it holds no cycle (a run killed before its
    loop ran one has no metrics). A log that is already complete is left as it is,
    and so is its ``metrics.json`` if it has one (``rig run`` wrote it from every cycle the
    loop ran). A path that is not a run log (none there, not an MCAP file) is
    :class:`rig.errors.RunLogError`; an :class:`OSError` while writing leaves the original
    untouched."""
    from mcap.records import Channel, Header, Message, Metadata, Schema
    from mcap.writer import CompressionType, Writer

    from rig.results.runfile import read_run_log

    path, _ = read_run_log(run_dir)  # the log named (a run directory's run.mcap, or the file)
    records, complete, read = _read(path)
    size = path.stat().st_size

    channels: dict[int, Channel] = {}
    rows = events = 0
    last_t: float | None = None
    stop: dict[str, Any] | None = None
    original: Path | None = None
    if not complete:
        tmp = path.with_name(path.name + ".recovering")
        header = next((r for r in records if isinstance(r, Header)), None)
        library = "rig recover" + (f" (was {header.library})" if header else "")
        try:
            with open(tmp, "wb") as fh:
                w = Writer(fh, chunk_size=256 * 1024, compression=CompressionType.ZSTD)
                w.start(profile=header.profile if header else PROFILE, library=library)
                schema_ids: dict[int, int] = {}
                channel_ids: dict[int, int] = {}
                for rec in records:
                    if isinstance(rec, Schema) and rec.id not in schema_ids:
                        schema_ids[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
                    elif isinstance(rec, Channel) and rec.id not in channel_ids:
                        channels[rec.id] = rec
                        channel_ids[rec.id] = w.register_channel(
                            rec.topic,
                            rec.message_encoding,
                            schema_ids.get(rec.schema_id, 0),
                            dict(rec.metadata),
                        )
                    elif isinstance(rec, Message) and rec.channel_id in channel_ids:
                        w.add_message(
                            channel_ids[rec.channel_id],
                            log_time=rec.log_time,
                            data=rec.data,
                            publish_time=rec.publish_time,
                            sequence=rec.sequence,
                        )
                    elif isinstance(rec, Metadata):
                        w.add_metadata(rec.name, dict(rec.metadata))
                w.finish()
                fh.flush()
                os.fsync(fh.fileno())
        except BaseException:
            with contextlib.suppress(OSError):
                tmp.unlink()
            raise
        original = _orig_name(path)
        os.rename(path, original)  # same directory: atomic; the data stays where it was
        os.rename(tmp, path)
    for rec in records:
        if isinstance(rec, Channel):
            channels.setdefault(rec.id, rec)
        elif isinstance(rec, Message):
            topic = channels[rec.channel_id].topic if rec.channel_id in channels else None
            if topic == CYCLE_TOPIC:
                rows += 1
                with contextlib.suppress(ValueError, TypeError):
                    t = json.loads(rec.data).get("t")
                    if isinstance(t, int | float):
                        last_t = float(t)
            elif topic == EVENT_TOPIC:
                events += 1
                with contextlib.suppress(ValueError):
                    ev = json.loads(rec.data)
                    if ev.get("kind") == "stop":
                        stop = ev
    reserve = path.with_name(path.name + RESERVE_SUFFIX)
    removed = False
    if reserve.exists():
        with contextlib.suppress(OSError):
            reserve.unlink()
            removed = True
    result = Recovered(
        path=path,
        original=original,
        rows=rows,
        events=events,
        last_t=last_t,
        stop_reason=((stop or {}).get("data") or {}).get("reason") if stop else None,
        stop_message=stop.get("message") if stop else None,
        bytes_read=read,
        bytes_dropped=size - read,
        was_complete=complete,
        reserve_removed=removed,
    )
    from rig.results.report import make_report, report_dir

    result.report_dir = report_dir(path)
    if metrics and rows and not (complete and (result.report_dir / "metrics.json").exists()):
        extra: dict[str, Any] = {}
        if original is not None:  # what was lost at the kill is lost: the run's log is not whole
            extra = {"log_complete": False, "recovered_from": original.name}
        result.metrics = make_report(path, figures=False, extra=extra)
    return result


__all__ = ["Recovered", "recover_run"]
