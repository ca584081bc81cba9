"""The per-cycle record ring between the loop and its logger: single producer, single consumer,
in a shared, file-backed ``mmap``. Storing a record is a numpy slice assignment: no lock, no
system call, no allocation, nothing that waits for another thread's GIL slice; the consumer (the
parent process ``rig run``, or a thread) drains it off the loop's core."""

from __future__ import annotations

import contextlib
import mmap
import os
import tempfile
import time

import numpy as np

_MAGIC = 0x31474E4952474952  # "RIGRING1" little-endian
_HEADER_WORDS = 8  # magic, width, capacity, written, read, overflow, closed, spare
_H_MAGIC, _H_WIDTH, _H_CAP, _H_WRITTEN, _H_READ, _H_OVERFLOW, _H_CLOSED = range(7)
_HEADER_BYTES = _HEADER_WORDS * 8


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
        except OSError as exc:  # no file left behind; the message names it and its size
            with contextlib.suppress(OSError):
                os.unlink(path)
            raise OSError(
                exc.errno, f"the record ring {path} ({size / 2**20:.1f} MiB): {exc.strerror}"
            ) from exc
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
