"""The file under the run log's MCAP writer: a valid MCAP at every instant after the first
flush, even if the process is killed in the middle of a write, and disk space held for the end.

:class:`LogFile` buffers what the writer gives it and puts it on disk at each commit after the
previous provisional end and ended by a new one (:func:`provisional_end`: a DataEnd and a Footer
without summary, then the magic), so the stock reader (``mcap.reader.make_reader``) reads a
killed run's file up to its last flush. A commit relies only on writes of at most a page within
one page being whole or not at all at a process death: the new end first, beyond the file, then
the data before it, then a two-byte write that turns the old end into a padding record readers
skip -- so a SIGKILL anywhere leaves the file as at the last commit or at this one, never torn
(:class:`LogFile`); against a power cut each commit is synced to the disk before its link. A
write that fails (disk full, an I/O error) never raises: the file is put back to its last
commit, the space held by a :class:`DiskReserve` beside it (``run.mcap.reserve``) is given back
and the write retried. Sizes in bytes.
"""

from __future__ import annotations

import contextlib
import errno
import os
import struct
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO

__all__ = [
    "COMMIT_BYTES",
    "METRICS_KEEP",
    "PAD_OPCODE",
    "PAGE",
    "RESERVE_STEP",
    "RESERVE_SUFFIX",
    "DiskReserve",
    "LogFile",
    "Opener",
    "end_offset",
    "open_new",
    "padding",
    "provisional_end",
]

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


PAGE = 4096  # bytes of a page: a write within one is whole or not at all at a process death
PAD_OPCODE = 0x80  # an application record (0x80-0xFF): readers skip it
PAD_MIN = 9  # the smallest padding record: opcode and length, no content
_HEAD = 8  # the first commit's link: its first bytes, the opening magic
_END_SIZE = 50  # len(provisional_end()): DataEnd 13, Footer 29, magic 8
# the link: the provisional end's DataEnd header (0x0F, length 4) made the header of a padding
# record over the whole provisional end (0x80, length 41); the other bytes stay as they are
_UNLINK = bytes([PAD_OPCODE, _END_SIZE - PAD_MIN])


def padding(nbytes: int) -> bytes:
    """A record of ``nbytes`` (0, or at least :data:`PAD_MIN`) that readers skip: an
    application opcode, its length, zeros."""
    if not nbytes:
        return b""
    if nbytes < PAD_MIN:
        raise ValueError(f"no padding record of {nbytes} bytes")
    return struct.pack("<BQ", PAD_OPCODE, nbytes - PAD_MIN) + bytes(nbytes - PAD_MIN)


def end_offset(stop: int) -> int:
    """Where the provisional end goes after data ending at ``stop``, so that it lies within one
    page: right there if it fits in that page, else at the start of the next one -- or
    :data:`PAD_MIN` bytes after ``stop`` if that is later, as the gap must take a padding record
    (the end then still lies within the next page)."""
    if stop // PAGE == (stop + _END_SIZE - 1) // PAGE:
        return stop
    return max(-(-stop // PAGE) * PAGE, stop + PAD_MIN)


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
    """What the MCAP writer writes to: buffers the bytes it is given and puts them on disk at
    each :meth:`commit`, ended by a new provisional end (:func:`provisional_end`), so that after
    every commit the file on disk is a valid MCAP the stock reader reads to its end. The final
    commit (``final=True``) ends it with the writer's own summary and footer instead.

    A SIGKILL at any point of a commit leaves the file as at the previous commit or as at this
    one, never torn. Linux copies a write to a regular file page by page and checks for a fatal
    signal only between pages, so a write of at most a page that crosses no 4 KiB page boundary
    happens whole or not at all (its growth of the file too); only such small writes are relied
    upon, in this order (:meth:`_put`):

    1. the new provisional end, beyond the end of the file, in one page (:func:`end_offset`:
       moved on if it would cross one, the gap then taking a padding record, :func:`padding`);
    2. the data (and padding) into the hole between the old end and the new one: this write may
       be torn, but it stays inside the hole, which no reader reaches -- the old provisional end
       still stops the linear read, the new one is at the end of the file for the seeking one;
    3. the link, two bytes: the old provisional end's DataEnd header becomes the header of a
       padding record over all of it (an application opcode, :data:`PAD_OPCODE`, which readers
       skip), so the file now reads through to the new end. The first commit has no old end:
       its first bytes (the magic) are its link: until then the file is not an MCAP at all
       (as the empty file before it is not), never a torn one;
    4. at the final commit, the provisional end of step 1 is truncated away, leaving the
       writer's footer at the end of the file.

    From step 1 to step 3 (4) the file has bytes after the footer the linear read stops at; the
    stock reader never looks at them (its seeking read finds the new provisional end at the end
    of the file: no summary, so it reads linearly from the start). Each commit's data goes after
    the previous provisional end, and :meth:`tell` says so: the writer's offsets (chunk
    indexes, the summary) are where the bytes are. (The padding records are not in a
    data-section CRC; the writer computes none unless ``enable_data_crcs``.)

    A power cut: the disk may write a file's pages in any order, so steps 1-2 are put on the
    disk (``fdatasync``) before the link of step 3, and the final commit after step 4. The link,
    two bytes in one sector, is on the disk or not; either way the file reads to the old end or
    the new one, as after a kill (the link of the last commit before the cut may be lost: that
    commit's data, synced, is then beyond the end the file reads to; ``rig recover`` reads a
    file up to its first unreadable record). One sync per commit (every
    ``flush_interval_s``, 0.5 s), in the log writer, off the loop's CPU.

    A failed write (an :class:`OSError`: ENOSPC, EIO...) is never raised to the writer: the file
    is put back to its last commit (truncated to its old size: the old provisional end is only
    touched by the link), the :class:`DiskReserve` is given back and the write retried; if that
    fails too the log is :attr:`dead` (the file stays as it was at its last commit, nothing more
    is written). :attr:`error` is the first error. Sizes in bytes.
    """

    def __init__(self, fh: BinaryIO, reserve: DiskReserve | None = None) -> None:
        self._fh = fh
        self.reserve = reserve
        self._end_bytes = provisional_end()
        assert len(self._end_bytes) == _END_SIZE and self._end_bytes[:2] == b"\x0f\x04"
        self._pending = bytearray()
        self._pos = 0  # size of the file after the last commit: where the pending bytes go
        self._live: int | None = None  # offset of the provisional end the file reads to
        self._linking = False  # the link of a commit written (or tried): its old end may be gone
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
        """Put what is pending on disk (ended by a provisional end, or as it is if ``final``);
        True if it is there. Never raises :class:`OSError` (see the class)."""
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

    def _write_at(self, offset: int, data: bytes | memoryview) -> None:
        self._fh.seek(offset)
        _write_all(self._fh, data)

    def _put(self, final: bool) -> None:
        """One commit, in the order the class describes (each step leaves a valid file)."""
        if not self._pending:  # the file already ends where it should
            self.final = final
            return
        data = bytes(self._pending)
        start = self._pos  # the end of the file: the data goes after the old provisional end
        stop = start + len(data)
        end_at = end_offset(stop)
        if not final:
            data += padding(end_at - stop)
        self._write_at(end_at, self._end_bytes)  # 1. beyond the file, in one page
        if self._live is None:  # 2. the data into the hole; 3. the link
            link_at, link = start, data[:_HEAD]  # the first commit: the magic goes last
            self._write_at(start + len(link), memoryview(data)[len(link) :])
        else:
            link_at, link = self._live, _UNLINK
            self._write_at(start, data)
        self._sync()  # on the disk before the link that makes the file read through to them
        self._linking = True
        self._write_at(link_at, link)
        if final:
            self._fh.truncate(stop)  # 4. the writer's footer at the end of the file
            self._sync()
        self._linking = False
        self._largest = max(self._largest, len(self._pending))
        self._pos = stop if final else end_at + len(self._end_bytes)
        self._live = None if final else end_at
        self._pending.clear()
        self.final = final

    def _sync(self) -> None:
        """``fdatasync``: what was written is on the disk (a file without a descriptor, as in
        tests, is left as it is)."""
        try:
            fd = self._fh.fileno()
        except (AttributeError, OSError, ValueError):  # io.UnsupportedOperation is an OSError
            return
        os.fdatasync(fd)

    def _restore(self) -> None:
        """After a failed write: the file as it was after the last commit (best effort). The old
        provisional end is untouched unless the link was written: then it is put back first; if
        that fails the file is left as it is (it reads to the old end or to the new one)."""
        linking, self._linking = self._linking, False
        with contextlib.suppress(OSError):
            if linking and self._live is not None:
                self._write_at(self._live, self._end_bytes[: len(_UNLINK)])
            self._fh.truncate(self._pos)  # gives back what the failed commit took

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
