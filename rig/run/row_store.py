"""The cycle records of a run as ``rig run`` receives them, kept for the end-of-run metrics on
disk rather than in memory.

A record is ``layout.width`` float64 (78 for the 2-link arm: 624 bytes), so a run held in memory
grows by 0.6 MB a second at 1 kHz: 2.2 GB an hour, and the 24 GiB of a lab PC in ten hours,
before the end of the run copied it once more. :class:`RowStore` appends each batch to an
anonymous file in the run directory (``tempfile.TemporaryFile``: no name, so nothing is left
behind however the process ends), which the page cache holds while memory allows, and
:meth:`RowStore.table` maps it read-only for the metrics. The file never takes the log's space:
it is used only while the disk has ``min_free_bytes`` free (1 GiB; looked at every 64 batches),
and once it has not, or a write to it fails, the rest of the run's rows stay in memory, as
before.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path
from typing import IO

import numpy as np

__all__ = ["RowStore"]


class RowStore:
    """Append-only ``(n, width)`` float64 table: on disk in ``directory`` while it has room,
    in memory once it has not or a write failed (see the module docstring)."""

    def __init__(self, directory: Path, width: int, min_free_bytes: int = 1 << 30) -> None:
        self.width = int(width)
        self.min_free_bytes = int(min_free_bytes)
        self._file: IO[bytes] | None = None
        self._on_disk = 0  # rows in the file
        self._in_memory: list[np.ndarray] = []
        self._appends = 0
        if self._room(Path(directory)):
            with contextlib.suppress(OSError):  # kept open for the run: closed by close()
                self._file = tempfile.TemporaryFile(  # noqa: SIM115
                    dir=directory, prefix=".rows-", buffering=0
                )

    def _room(self, where: Path | int) -> bool:
        """Whether the disk of ``where`` (a directory, or an open file's descriptor) has
        ``min_free_bytes`` free."""
        try:
            st = os.fstatvfs(where) if isinstance(where, int) else os.statvfs(where)
        except OSError:
            return False
        return st.f_bavail * st.f_frsize >= self.min_free_bytes

    def __len__(self) -> int:
        return self._on_disk + sum(len(b) for b in self._in_memory)

    @property
    def on_disk(self) -> bool:
        """Whether every row so far went to the file."""
        return self._file is not None and not self._in_memory

    def append(self, batch: np.ndarray) -> None:
        """Keep ``batch`` (rows, width) [any float dtype]: a copy, never a view of the caller's
        buffer."""
        rows = np.ascontiguousarray(batch, dtype=np.float64).reshape(-1, self.width)
        if self._file is not None and not self._in_memory:
            self._appends += 1
            data = rows.tobytes()
            try:
                if self._appends % 64 == 0 and not self._room(self._file.fileno()):
                    raise OSError("the disk is nearly full: the log has the rest of it")
                written = self._file.write(data)  # unbuffered: one system call, all or less
            except OSError:
                written = None
            if written == len(data):
                self._on_disk += len(rows)
                return
            # a short write leaves the file longer than the rows counted (table() maps those
            # only): this batch and the rest go to memory
        self._in_memory.append(rows.copy())

    def table(self) -> np.ndarray:
        """Every row so far, ``(n, width)``: the file mapped read-only (and what memory holds
        after it, concatenated)."""
        parts: list[np.ndarray] = []
        if self._on_disk:
            f = self._file
            assert f is not None
            parts.append(
                np.memmap(f, dtype=np.float64, mode="r", shape=(self._on_disk, self.width))
            )
        parts.extend(self._in_memory)
        if not parts:
            return np.empty((0, self.width))
        return parts[0] if len(parts) == 1 else np.concatenate(parts)

    def close(self) -> None:
        """Drop the file (a table mapped from it stays readable until it is dropped)."""
        f, self._file = self._file, None
        if f is not None:
            with contextlib.suppress(OSError):
                f.close()
