"""The file under the run log's MCAP writer: a valid MCAP after every flush, and disk space held
for the end.

:class:`LogFile` buffers what the writer gives it and writes it at each commit in one system
call, over the previous provisional end and ended by a new one (:func:`provisional_end`: a
DataEnd and a Footer without summary, then the magic), so the stock reader
(``mcap.reader.make_reader``) reads a killed run's file up to its last flush. A write that fails
(disk full, an I/O error) never raises: the file is put back to its last commit, the space held
by a :class:`DiskReserve` beside it (``run.mcap.reserve``) is given back and the write retried.
Sizes in bytes.
"""

from __future__ import annotations

import contextlib
import errno
import os
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO

__all__ = [
    "COMMIT_BYTES",
    "METRICS_KEEP",
    "RESERVE_STEP",
    "RESERVE_SUFFIX",
    "DiskReserve",
    "LogFile",
    "Opener",
    "open_new",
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
