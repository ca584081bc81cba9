"""The run's records for the end-of-run metrics: on disk, not in memory (rig.run.row_store)."""

from __future__ import annotations

import errno
import os

import numpy as np

from rig.run.experiment import ExperimentConfig
from rig.run.record import RecordColumns, columns_from_rows, record_layout
from rig.run.row_store import RowStore


def test_rows_go_to_an_unnamed_file_and_come_back_as_they_were(tmp_path):
    store = RowStore(tmp_path, 3, min_free_bytes=1)
    batches = [np.arange(i, i + 3 * n, dtype=float).reshape(n, 3) for i, n in ((0, 2), (9, 5))]
    buf = batches[0]
    store.append(buf)
    buf[:] = -1.0  # the caller reuses its buffer: what was kept is a copy
    store.append(batches[1].astype(np.float32))
    assert len(store) == 7 and store.on_disk
    assert os.listdir(tmp_path) == []  # nothing named in the run directory
    table = store.table()
    assert isinstance(table, np.memmap) and table.shape == (7, 3)
    want = np.vstack([np.arange(0, 6.0).reshape(2, 3), np.arange(9, 24.0).reshape(5, 3)])
    assert np.array_equal(table, want)
    store.close()
    assert np.array_equal(table, want)  # the mapping outlives the file object
    assert RowStore(tmp_path, 3).table().shape == (0, 3)


def test_a_nearly_full_disk_is_left_to_the_log(tmp_path, monkeypatch):
    """Below min_free_bytes free no file is made, and a disk that fills while the run goes is
    looked at every 64 batches: from then on the rows stay in memory."""
    free = os.statvfs(tmp_path).f_bavail * os.statvfs(tmp_path).f_frsize
    store = RowStore(tmp_path, 2, min_free_bytes=free * 2)
    store.append(np.ones((1, 2)))
    assert not store.on_disk and np.array_equal(store.table(), np.ones((1, 2)))
    store = RowStore(tmp_path, 2, min_free_bytes=1)
    for _ in range(63):
        store.append(np.ones((1, 2)))
    assert store.on_disk
    monkeypatch.setattr(store, "min_free_bytes", free * 2)
    store.append(np.zeros((1, 2)))  # the 64th: the disk is looked at
    assert not store.on_disk and len(store) == 64
    assert np.array_equal(store.table(), np.vstack([np.ones((63, 2)), np.zeros((1, 2))]))


def test_a_file_that_fails_keeps_the_rest_in_memory(tmp_path):
    store = RowStore(tmp_path, 2, min_free_bytes=1)
    store.append(np.ones((3, 2)))

    class Full:
        def __init__(self, f):
            self.f = f

        def write(self, data):
            self.f.write(data[:5])  # a partial write, then the disk is full
            raise OSError(errno.ENOSPC, "No space left on device")

        def __getattr__(self, name):
            return getattr(self.f, name)

    store._file = Full(store._file)
    store.append(np.full((2, 2), 2.0))
    store.append(np.full((1, 2), 3.0))
    assert len(store) == 6 and not store.on_disk
    assert np.array_equal(store.table(), np.array([[1.0, 1.0]] * 3 + [[2.0, 2.0]] * 2 + [[3, 3]]))


def test_record_columns_are_the_columns_copied_out_when_asked_for():
    layout = record_layout(ExperimentConfig())
    rows = np.random.default_rng(1).normal(size=(50, layout.width))
    cols = RecordColumns(layout, rows)
    ref = columns_from_rows(layout, rows)
    assert list(cols) == list(ref) and len(cols) == len(ref)
    assert "t" in cols and "nope" not in cols and cols.get("nope") is None
    assert not cols._copied  # membership asks for no copy
    for name in ("t", "measurement.F1", "timing.rtt_us"):
        assert np.array_equal(cols[name], ref[name]) and cols[name].flags.c_contiguous
    assert set(cols._copied) == {"t", "measurement.F1", "timing.rtt_us"}
