"""Run log on a disk that fills up, and the file a writer leaves at any moment.

The disk is :class:`_Disk`: real files in ``tmp_path`` whose writes raise ``OSError(ENOSPC)``
past a capacity shared by every file opened on it (a write that does not fit writes what fits,
the next one raises -- as a full file system does), so the log and its reserve compete for the
same space. Every file is read back with the stock ``mcap`` reader.
"""

from __future__ import annotations

import errno
import io
import json
import os
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from rig.run.logfile import RESERVE_SUFFIX
from rig.run.record import RecordLayout
from rig.run.runlog import CYCLE_TOPIC, EVENT_TOPIC, RunLogWriter
from rig.run.runlog_reader import read_run

LAYOUT = RecordLayout(("cycle", "t", "measurement.F1", "state.x1", "timing.lateness_us"))


def _rows(n: int, t0: float = 0.0, k0: int = 0) -> np.ndarray:
    k = np.arange(k0, k0 + n, dtype=float)
    rng = np.random.default_rng(k0)  # noise: chunks do not compress to nothing
    return np.column_stack([k, t0 + (k - k0) * 4e-3, rng.normal(-3, 1, n), 0.01 * k, 5.0 + 0 * k])


class _Disk:
    """Files in a real directory that share ``capacity`` bytes."""

    def __init__(self, capacity: int) -> None:
        self.capacity = capacity
        self.files: list[_DiskFile] = []
        self.refused = 0  # writes refused with ENOSPC

    def used(self) -> int:
        return sum(os.path.getsize(f.name) for f in self.files if os.path.exists(f.name))

    def open(self, path: Path) -> _DiskFile:
        f = _DiskFile(self, path)
        self.files.append(f)
        return f


class _DiskFile(io.FileIO):
    def __init__(self, disk: _Disk, path: Path) -> None:
        super().__init__(path, "w+b")
        self.disk = disk

    @property
    def size(self) -> int:
        return os.fstat(self.fileno()).st_size

    def write(self, b) -> int:
        b = memoryview(b).cast("B")
        grow = max(0, self.tell() + len(b) - self.size)
        free = self.disk.capacity - self.disk.used()
        if grow > free:
            n = len(b) - (grow - free)
            if n <= 0:
                self.disk.refused += 1
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
            return super().write(b[:n])
        return super().write(b)


def _stock_read(path: Path) -> tuple[list[dict], list[dict], bool]:
    """Cycles and events through the stock reader (raises if it cannot), and whether the
    file has a summary."""
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        has_summary = reader.get_summary() is not None
        cycles, events = [], []
        for _, channel, msg in reader.iter_messages():
            if channel.topic == CYCLE_TOPIC:
                cycles.append(json.loads(msg.data))
            elif channel.topic == EVENT_TOPIC:
                events.append(json.loads(msg.data))
    return cycles, events, has_summary


def test_every_flush_leaves_a_file_the_stock_reader_reads(tmp_path: Path):
    """The writer is never closed (as after a SIGKILL): after each flush the stock reader reads
    every row flushed so far, and nothing else; the summary only comes with close()."""
    path = tmp_path / "run.mcap"
    w = RunLogWriter(path, LAYOUT, flush_interval_s=1e9)
    w.write_config("[run]\nrate_hz = 250\n", None)
    n = 0
    for i in range(4):
        w.write_rows(_rows(200, t0=n * 4e-3, k0=n))
        n += 200
        w.flush()
        cycles, _, has_summary = _stock_read(path)
        assert [c["cycle"] for c in cycles] == list(range(n)), i
        assert not has_summary
        assert not read_run(path).complete
    w.write_rows(_rows(50, t0=n * 4e-3, k0=n))  # in the open chunk: not on disk, not read
    assert len(_stock_read(path)[0]) == n
    w.close()
    cycles, _, has_summary = _stock_read(path)
    assert len(cycles) == n + 50 and has_summary and read_run(path).complete
    assert not (tmp_path / ("run.mcap" + RESERVE_SUFFIX)).exists()


def test_commits_between_flushes_keep_the_file_valid(tmp_path: Path):
    """A long batch is written in pieces of about COMMIT_BYTES (bounded memory); the file is
    valid after each, with whole chunks only."""
    path = tmp_path / "run.mcap"
    w = RunLogWriter(path, LAYOUT, flush_interval_s=1e9, chunk_size=16 * 1024)
    w.write_rows(_rows(20000))
    assert w._file.pending < 2 * 64 * 1024
    cycles, _, _ = _stock_read(path)  # not flushed, yet most of it is on disk
    assert 10000 < len(cycles) <= 20000
    assert [c["cycle"] for c in cycles] == list(range(len(cycles)))
    w.close()
    assert len(_stock_read(path)[0]) == 20000


def test_disk_full_stops_recording_keeps_the_file_readable_and_logs_the_stop(tmp_path: Path):
    disk = _Disk(capacity=400_000)
    told: list[str] = []
    path = tmp_path / "run.mcap"
    w = RunLogWriter(path, LAYOUT, flush_interval_s=1e9, opener=disk.open, on_failure=told.append)
    w.write_config("[run]\nrate_hz = 250\n", None)
    w.event("start", "loop started", t=0.0, cycle=0)
    n = 0
    while w.failure is None:
        assert n < 200_000, "the disk never filled"
        w.write_rows(_rows(125, t0=n * 4e-3, k0=n))  # 0.5 s at 250 Hz
        n += 125
        w.flush()
    assert w.failure == "recording failed: No space left on device"
    assert w.failure_errno == errno.ENOSPC
    assert told == [w.failure]  # once
    assert disk.used() <= disk.capacity
    recorded = w.rows_recorded
    assert 0 < recorded <= n
    # after the failure: rows are counted, not written, and nothing raises
    w.write_rows(_rows(500, t0=n * 4e-3, k0=n))
    assert w.rows_not_recorded >= 500
    w.event("stop", w.failure, t=n * 4e-3, reason="recording_failed", outputs_zeroed=True)
    w.close()
    assert told == [w.failure]
    cycles, events, has_summary = _stock_read(path)
    assert [c["cycle"] for c in cycles] == list(range(recorded))
    assert cycles[-1]["t"] == pytest.approx(w.recorded_until_t)
    stops = [e for e in events if e["kind"] == "stop"]
    assert stops and stops[-1]["message"] == "recording failed: No space left on device"
    assert has_summary  # the reserve took the stop event and the summary too
    assert not (tmp_path / ("run.mcap" + RESERVE_SUFFIX)).exists()  # given back at close


def test_a_write_that_fails_midway_is_undone_and_retried_in_the_reserve(tmp_path: Path):
    """Another writer takes the disk (the reserve cannot warn first): the flush's write fails
    part way, the file is put back to its last flush, the reserve given back and the flush
    written again -- no row flushed is lost."""
    disk = _Disk(capacity=10_000_000)
    path = tmp_path / "run.mcap"
    w = RunLogWriter(path, LAYOUT, flush_interval_s=1e9, opener=disk.open)
    w.write_rows(_rows(125))
    w.flush()
    assert w.failure is None
    disk.capacity = disk.used() + 1000  # the rest of the disk goes elsewhere
    w.write_rows(_rows(125, t0=0.5, k0=125))
    w.flush()
    assert disk.refused >= 1  # the write did fail ...
    assert w.failure == "recording failed: No space left on device"
    assert w.rows_recorded == 250 and not w.dead  # ... and went in again after the reserve
    w.event("stop", w.failure, reason="recording_failed")
    assert not w.complete
    w.close()
    assert w.complete  # the summary went in too: every row and the stop on disk, whole
    cycles, events, summary = _stock_read(path)
    assert len(cycles) == 250 and summary
    assert events[-1]["message"] == w.failure


class _FailingFile(io.BytesIO):
    """A file that holds at most ``capacity`` bytes: a write past that writes what fits, the
    next one raises ``OSError(ENOSPC)``; written to ``path`` when closed."""

    def __init__(self, path: Path, capacity: int) -> None:
        super().__init__()
        self.path = path
        self.capacity = capacity

    def write(self, b) -> int:
        b = bytes(b)
        room = self.capacity - self.tell()
        if len(b) > room:
            if room <= 0:
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
            b = b[:room]
        return super().write(b)

    def close(self) -> None:
        if not self.closed:
            self.path.write_bytes(self.getvalue())
        super().close()


def test_file_whose_write_raises_enospc_without_reserve(tmp_path: Path):
    """No reserve: the failed flush is undone, the log is dead (nothing more is written), the
    writer never raises, and the file holds exactly the rows of the last good flush."""
    path = tmp_path / "run.mcap"
    files: list[_FailingFile] = []

    def opener(p: Path) -> _FailingFile:
        files.append(_FailingFile(p, capacity=60_000))
        return files[-1]

    told: list[str] = []
    w = RunLogWriter(path, LAYOUT, flush_interval_s=1e9, reserve=False, opener=opener)
    w.on_failure = told.append
    n = 0
    while w.failure is None:
        w.write_rows(_rows(100, t0=n * 4e-3, k0=n))
        n += 100
        w.flush()
    assert w.dead and told == ["recording failed: No space left on device"]
    good = w.rows_recorded
    assert 0 < good < n
    w.write_rows(_rows(100, t0=n * 4e-3, k0=n))
    w.event("stop", w.failure, reason="recording_failed")  # best effort: the disk is full
    w.flush()
    w.close()
    cycles, _, has_summary = _stock_read(path)
    assert [c["cycle"] for c in cycles] == list(range(good)) and not has_summary
