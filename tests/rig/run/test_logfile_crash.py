"""The run log's file at every instant a process death can cut its writes at.

A real :class:`mcap.writer.Writer` writes through :class:`rig.run.logfile.LogFile` (as
:class:`rig.run.runlog.RunLogWriter` does: the writer's ``flush`` commits, the end is
``finish`` and ``commit(final=True)``) into :class:`_Mortal`, a real file in ``tmp_path`` that
dies at a chosen cut, as a SIGKILLed process would: every operation before the cut is done,
the write the cut falls in gets through only up to a page boundary of the file (Linux copies a
write page by page, in order, and checks for a fatal signal between pages; the file's size
grows with each page copied), nothing after it. One recording run lists the operations; the
run is then repeated to die at every cut: before every write and truncate and at every page
boundary inside every write. At each, the stock reader (``make_reader``, the SeekingReader)
must read the file without an error, with every message of the last completed commit. The
same file raising ``OSError`` at any operation instead checks that a failed commit is undone.
"""

from __future__ import annotations

import errno
import io
import json
import os
import random
import shutil
import struct
from pathlib import Path

import pytest
from mcap.reader import NonSeekingReader, make_reader
from mcap.writer import MCAP0_MAGIC, CompressionType, Writer

from rig.run.logfile import RESERVE_SUFFIX, DiskReserve, LogFile
from rig.run.runlog_reader import iter_records

PAGE = 4096
TOPIC = "/test/data"


class _Killed(BaseException):
    """The process died (not an OSError: nothing in the writer may handle it)."""


class _Mortal(io.FileIO):
    """A real, unbuffered file that dies at ``cut = (i, m)``: operations (writes and truncates)
    ``0 .. i-1`` are done, ``m`` bytes of operation ``i`` (a page boundary of the file, or 0),
    then :class:`_Killed`. Or, given ``fail = i``, operation ``i`` raises ``OSError(EIO)``
    without doing anything (``late``: after doing it), and so does every one after it if
    ``persist``. ``ops`` records every operation as ``(kind, offset, length)``."""

    def __init__(
        self,
        path: Path,
        ops: list,
        cut: tuple[int, int] | None = None,
        fail: int | None = None,
        persist: bool = False,
        late: bool = False,
    ) -> None:
        super().__init__(path, "w+b")
        self.ops = ops
        self.cut = cut
        self.fail = fail
        self.persist = persist
        self.late = late

    def _op(self, kind: str, offset: int, length: int, late: bool = False) -> None:
        """Note an operation (``late``: after it is done); raise if it fails or dies here."""
        if not late:
            self.ops.append((kind, offset, length))
        i = len(self.ops) - 1
        failing = self.fail is not None and (i == self.fail or (self.persist and i > self.fail))
        if failing and late == self.late:
            raise OSError(errno.EIO, os.strerror(errno.EIO))

    def write(self, b) -> int:
        b = memoryview(b).cast("B")
        pos = self.tell()
        self._op("write", pos, len(b))
        if self.cut is not None and len(self.ops) - 1 == self.cut[0]:
            m = self.cut[1]
            assert m == 0 or (pos + m) % PAGE == 0, "a write is cut at a page boundary"
            if m:
                super().write(b[:m])
            raise _Killed
        n = super().write(b)
        self._op("write", pos, len(b), late=True)
        return n

    def truncate(self, size=None) -> int:
        size = self.tell() if size is None else size
        self._op("truncate", size, 0)
        if self.cut is not None and len(self.ops) - 1 == self.cut[0]:
            raise _Killed
        super().truncate(size)
        self._op("truncate", size, 0, late=True)
        return size


def _payload(rng: random.Random, n: int) -> bytes:
    return bytes(rng.getrandbits(8) for _ in range(n))  # noise: chunks stay their size


def _metadata_to(writer: Writer, log: LogFile, residue: int) -> None:
    """A metadata record (written at once) sized so that the pending data ends at ``residue``
    of a page: where the commit's provisional end would go, the place to test."""
    need = (residue - log.tell()) % PAGE
    fixed = 9 + 4 + 3 + 4 + 4 + 1 + 4  # record header, name "pad", map length, key "k", value
    if need < fixed:
        need += PAGE
    writer.add_metadata("pad", {"k": "x" * (need - fixed)})
    assert log.dead or log.tell() % PAGE == residue % PAGE


def _run(
    fh: _Mortal, committed: list[int], reserve: DiskReserve | None = None
) -> tuple[int, LogFile]:
    """Write the test log into ``fh``; ``committed`` gets the messages on disk after each
    commit. Returns the messages written and the file (raises :class:`_Killed` at a cut)."""
    rng = random.Random(7)
    log = LogFile(fh, reserve)
    writer = Writer(log, chunk_size=3000, compression=CompressionType.ZSTD)
    n = 0

    def flush() -> None:
        writer.flush()  # the chunk closed, then the file's flush: a commit
        assert log.pending == 0
        if not log.dead:
            committed.append(n)

    def messages(k: int, size: int = 150) -> None:
        nonlocal n
        for _ in range(k):
            writer.add_message(
                channel, log_time=1000 + n, publish_time=n, data=_payload(rng, size), sequence=n
            )
            n += 1

    writer.start(profile="test", library="test_logfile_crash")
    schema = json.dumps({"title": "big", "description": _payload(rng, 3500).hex()}).encode()
    sid = writer.register_schema("big", "jsonschema", schema)
    channel = writer.register_channel(TOPIC, "json", sid)
    for k in (30, 1, 60):  # the first commit is of 3 pages
        messages(k)
        flush()
    flush()  # nothing pending
    # the data ending where the provisional end just fits in the page, crosses it by 1 byte
    # (a gap of 49 bytes), by 49 (a gap of 1: too small for a padding record), by 41 (a gap of
    # 9: an empty padding record), by 42, at a page start, anywhere
    for residue in (PAGE - 50, PAGE - 49, PAGE - 1, PAGE - 9, PAGE - 8, 0, 100):
        messages(3)
        flush()
        _metadata_to(writer, log, residue)
        flush()
    messages(40)
    log.commit()  # as RunLogWriter does every COMMIT_BYTES: closed chunks only
    messages(25, size=400)
    flush()
    messages(12)
    writer.finish()
    if log.commit(final=True):
        committed.append(n)
    log.close()
    return n, log


def _messages(reader) -> list[tuple[str, int, int, bytes]]:
    return [(ch.topic, m.log_time, m.sequence, m.data) for _, ch, m in reader.iter_messages()]


def _check(path: Path, copy: Path, committed: list[int], cut) -> None:
    """The stock reader reads the file as the death left it, with every message of the last
    completed commit (a first commit not completed: not an MCAP yet, never a torn one)."""
    shutil.copyfile(path, copy)
    data = copy.read_bytes()
    if not committed:
        assert data[:8] != MCAP0_MAGIC, cut
        return
    with open(copy, "rb") as fh:
        reader = make_reader(fh)
        reader.get_summary()
        got = _messages(reader)
    seqs = [s for _, _, s, _ in got]
    assert seqs == list(range(len(seqs))), cut
    assert len(seqs) >= committed[-1], cut
    records, _ = iter_records(copy)  # rig's own reader (rig recover, read_run) too
    assert sum(type(r).__name__ == "Message" for r in records) >= committed[-1], cut


def _layout(data: bytes) -> list[tuple[int, int, int]]:
    """(offset, opcode, length) of every record of a finished file, read by hand."""
    out, pos = [], 8
    while pos < len(data) - 8:
        op, length = struct.unpack_from("<BQ", data, pos)
        out.append((pos, op, length))
        pos += 9 + length
    assert data[pos:] == MCAP0_MAGIC
    return out


def test_a_death_at_any_point_of_any_write_leaves_a_file_the_stock_reader_reads(tmp_path: Path):
    path, copy = tmp_path / "run.mcap", tmp_path / "copy.mcap"
    ops: list = []
    total, _ = _run(_Mortal(path, ops), [])
    finished = path.read_bytes()
    cuts = []
    for i, (kind, pos, length) in enumerate(ops):
        cuts.append((i, 0))
        if kind == "write":
            first = (pos // PAGE + 1) * PAGE
            cuts += [(i, b - pos) for b in range(first, pos + length, PAGE)]
    assert sum(m > 0 for _, m in cuts) >= 15  # writes cut inside
    for cut in cuts:
        os.unlink(path)
        committed: list[int] = []
        try:
            _run(_Mortal(path, [], cut=cut), committed)
        except _Killed:
            pass
        else:
            raise AssertionError(f"no death at {cut}")
        _check(path, copy, committed, cut)

    # the finished file: the same messages through its summary and read linearly
    os.unlink(path)
    _run(_Mortal(path, []), [])
    assert path.read_bytes() == finished  # the runs are the same up to their cuts
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count == total
        indexed = _messages(reader)
    with open(path, "rb") as fh:
        linear = _messages(NonSeekingReader(fh))
    assert indexed == linear
    assert [s for _, _, s, _ in indexed] == list(range(total))
    records, complete = iter_records(path)
    assert complete and sum(type(r).__name__ == "Message" for r in records) == total

    # what the commits left between the writer's records: application records (opcode 0x80),
    # every provisional end within one page
    pads = [(o, n) for o, op, n in _layout(finished) if op >= 0x80]
    ends = [o for o, n in pads if n == 41]
    assert ends and all(o // PAGE == (o + 49) // PAGE for o in ends)
    assert {n for _, n in pads} - {41}  # gaps padded where an end would have crossed a page


def _put_back(data: bytes) -> bool:
    """Whether the file is exactly as a commit leaves it: empty, or read through (by hand: every
    record's length) to a Footer and the magic that end it."""
    if not data:
        return True
    pos = 8
    while pos + 9 <= len(data):
        op, length = struct.unpack_from("<BQ", data, pos)
        pos += 9 + length
        if op == 0x02:  # Footer
            return data[pos:] == MCAP0_MAGIC
    return False


@pytest.mark.parametrize(
    ("persist", "late", "reserve"),
    [(False, False, True), (False, False, False), (False, True, False), (True, False, False)],
    ids=["once-retried", "once-dead", "once-done-dead", "for-good"],
)
def test_a_failed_write_at_any_step_is_undone(
    tmp_path: Path, persist: bool, late: bool, reserve: bool
):
    """An OSError at any write or truncate of any commit never reaches the writer: the file is
    put back to its last commit, which the stock reader reads. With a reserve to give back, the
    write is retried and the log ends complete; without, the log is dead and the file as put
    back -- exactly, when the undoing works (``once``; ``done``: the failed operation was done
    all the same), or as far as it goes (``for-good``: nothing works any more) -- with every
    message of its last commit."""
    path, copy = tmp_path / "run.mcap", tmp_path / "copy.mcap"
    ops: list = []
    total, _ = _run(_Mortal(path, ops), [])
    for i in range(len(ops)):
        os.unlink(path)
        committed: list[int] = []
        fh = _Mortal(path, [], fail=i, persist=persist, late=late)
        held = DiskReserve(tmp_path / ("run.mcap" + RESERVE_SUFFIX)) if reserve else None
        _, log = _run(fh, committed, held)
        assert log.error is not None and log.error.errno == errno.EIO, i
        assert log.dead != reserve, i
        _check(path, copy, committed, i)
        if not reserve and not persist:
            assert _put_back(path.read_bytes()), i
        if reserve:
            assert committed[-1] == total, i
            with open(path, "rb") as f:
                reader = make_reader(f)
                assert reader.get_summary() is not None, i
                assert [s for _, _, s, _ in _messages(reader)] == list(range(total)), i


def test_each_commit_is_on_the_disk_before_its_link(tmp_path: Path, monkeypatch):
    """Against a power cut (the disk writes pages in any order): every link -- the first
    commit's magic at offset 0, each later one's two bytes over the old provisional end -- comes
    right after an ``fdatasync`` of the new end and the data, and the final truncate is synced
    too. A sync that fails (EIO) undoes the commit like a failed write."""
    ops: list = []
    import rig.run.logfile as logfile

    monkeypatch.setattr(logfile.os, "fdatasync", lambda fd: ops.append(("sync", fd, 0)))
    fh = _Mortal(tmp_path / "run.mcap", ops)
    _run(fh, [])
    links = [
        i
        for i, (kind, off, n) in enumerate(ops)
        if kind == "write" and (n == 2 or (off, n) == (0, 8))
    ]
    assert len(links) >= 10
    for i in links:
        assert ops[i - 1][0] == "sync", ops[i - 3 : i + 1]
    last_truncate = max(i for i, op in enumerate(ops) if op[0] == "truncate")
    assert ops[last_truncate + 1][0] == "sync"

    def eio(fd: int) -> None:
        raise OSError(errno.EIO, os.strerror(errno.EIO))

    monkeypatch.setattr(logfile.os, "fdatasync", eio)
    log = LogFile(_Mortal(tmp_path / "eio.mcap", []))
    log.write(b"x" * 100)
    assert log.commit() is False and log.dead and isinstance(log.error, OSError)
    assert (tmp_path / "eio.mcap").stat().st_size == 0  # put back: nothing half-committed
