"""The cycle records of a run as ``rig run`` receives them, kept for the end-of-run metrics on
disk rather than in memory.

A record is ``layout.width`` float64 (78 for the 2-link arm: 624 bytes), so a run held in memory
grows by 0.6 MB a second at 1 kHz: 2.2 GB an hour, and the 24 GiB of a lab PC in ten hours,
before the end of the run copied it once more. :class:`RowStore` appends each batch to an
anonymous file in the run directory (``tempfile.TemporaryFile``: no name, so nothing is left
behind however the process ends), which the page cache holds while memory allows, and
:meth:`RowStore.table` maps it read-only for the metrics. A file that cannot take a batch (a
full disk: the log fails too, and says so) leaves the rest of the run's rows in memory.
"""

from __future__ import annotations

import contextlib
import tempfile
from pathlib import Path
from typing import IO

import numpy as np

__all__ = ["RowStore"]


class RowStore:
    """Append-only ``(n, width)`` float64 table: on disk in ``directory``, in memory once a
    write to it failed (see the module docstring)."""

    def __init__(self, directory: Path, width: int) -> None:
        self.width = int(width)
        self._file: IO[bytes] | None = None
        self._on_disk = 0  # rows in the file
        self._in_memory: list[np.ndarray] = []
        with contextlib.suppress(OSError):  # kept open for the run: closed by close()
            self._file = tempfile.TemporaryFile(dir=directory, prefix=".rows-")  # noqa: SIM115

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
            try:
                self._file.write(rows.tobytes())
                self._on_disk += len(rows)
                return
            except OSError:
                # a partial write leaves the file longer than the rows counted: they are cut
                # off by table(); this batch and the rest go to memory
                pass
        self._in_memory.append(rows.copy())

    def table(self) -> np.ndarray:
        """Every row so far, ``(n, width)``: the file mapped read-only (and what memory holds
        after it, concatenated)."""
        parts: list[np.ndarray] = []
        if self._on_disk:
            f = self._file
            assert f is not None
            f.flush()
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
