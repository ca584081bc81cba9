#!/usr/bin/env python3
"""Speed of ``rig export --format csv``: pyarrow's CSV writer against the Python loop it
replaced, side by side on the same run (measures only).

The old writer (kept here, and only here, for the comparison) stacked every column into one
float array and wrote each row with ``",".join(repr(float(x)) ...)``. The new one is
:func:`rig.results.export.write_csv` (``pyarrow.csv.write_csv`` of the typed Arrow table). Both
write the same run's columns (read once with :func:`rig.run.runlog.read_run`); each is timed
best of ``--repeat`` runs, and the reading is timed apart (it is the same for both). The files
must hold the same values: every float column of the new file, read back as float64, equals the
log bit for bit, and the old file's values equal the new file's.

    .venv/bin/python benchmarks/export_speed.py [RUN_DIR_OR_MCAP] [--seconds S] [--repeat N]

Without a run, one is made first: ``rig run --backend sim --mode lockstep --rate 1000`` for
``--seconds`` (default 5 s: 5000 rows, 77 columns) into a temporary directory.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from collections.abc import Mapping
from pathlib import Path

import numpy as np


def old_write_csv(cols: Mapping[str, np.ndarray], path: Path) -> Path:
    """The CSV writer before pyarrow (rig/results/export.py up to this benchmark's commit)."""
    names = list(cols)
    data = np.column_stack([np.asarray(cols[n], dtype=float) for n in names])
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(",".join(names) + "\n")
        for row in data:
            fh.write(",".join("" if not np.isfinite(x) else repr(float(x)) for x in row) + "\n")
    return path


def best_of(n: int, fn) -> float:
    """Shortest wall-clock time [s] of ``n`` calls of ``fn``."""
    best = float("inf")
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def make_run(where: Path, seconds: float) -> Path:
    out = where / "run"
    cmd = [
        sys.executable, "-m", "rig.cli", "run", "--backend", "sim", "--mode", "lockstep",
        "--rate", "1000", "--duration", str(seconds), "--no-figures", "--no-telemetry", "-q",
        "--out", str(out),
    ]  # fmt: skip
    subprocess.run(cmd, check=True, capture_output=True, timeout=600)
    return out


def same_values(cols: Mapping[str, np.ndarray], old: Path, new: Path) -> tuple[bool, bool]:
    """(new file == log bit for bit, old file == new file) over every column, NaN as null."""
    import pyarrow as pa
    import pyarrow.csv as pacsv

    types = {n: pa.float64() for n in cols}
    read = pacsv.ConvertOptions(column_types=types)
    t_new = pacsv.read_csv(new, convert_options=read)
    t_old = pacsv.read_csv(old, convert_options=read)
    exact = True
    agree = True
    for name, col in cols.items():
        a = np.asarray(col, dtype=np.float64)
        n = t_new.column(name).to_numpy(zero_copy_only=False)
        o = t_old.column(name).to_numpy(zero_copy_only=False)
        fin = np.isfinite(a)
        exact &= bool(np.array_equal(np.isfinite(n), fin))
        exact &= bool(np.array_equal(a[fin].view(np.int64), n[fin].view(np.int64)))
        agree &= bool(np.array_equal(n, o, equal_nan=True))
    return exact, agree


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", nargs="?", help="run directory or MCAP log (default: make one)")
    ap.add_argument("--seconds", type=float, default=5.0, help="length of the run made [s]")
    ap.add_argument("--repeat", type=int, default=3, help="best of this many writes")
    args = ap.parse_args()

    from rig.results.export import write_csv, write_parquet
    from rig.run.runlog import read_run

    with tempfile.TemporaryDirectory() as tmp:
        tmpd = Path(tmp)
        run = Path(args.run) if args.run else make_run(tmpd, args.seconds)
        t0 = time.perf_counter()
        cols = read_run(run).columns
        t_read = time.perf_counter() - t0
        rows = len(next(iter(cols.values())))
        old, new, pq = tmpd / "old.csv", tmpd / "new.csv", tmpd / "new.parquet"
        t_old = best_of(args.repeat, lambda: old_write_csv(cols, old))
        t_new = best_of(args.repeat, lambda: write_csv(cols, new))
        t_pq = best_of(args.repeat, lambda: write_parquet(cols, pq))
        exact, agree = same_values(cols, old, new)
        print(f"run: {run} ({rows} rows x {len(cols)} columns)")
        print(f"read_run (the same for both):   {t_read * 1e3:9.1f} ms")
        print(f"old CSV (Python loop, repr):    {t_old * 1e3:9.1f} ms  {old.stat().st_size} B")
        print(f"new CSV (pyarrow.csv):          {t_new * 1e3:9.1f} ms  {new.stat().st_size} B")
        print(f"new Parquet (pyarrow.parquet):  {t_pq * 1e3:9.1f} ms  {pq.stat().st_size} B")
        print(f"CSV writer speed-up:            {t_old / t_new:9.1f} x")
        print(
            f"whole export (read + write):    {(t_read + t_old) / (t_read + t_new):9.1f} x "
            f"({(t_read + t_old) * 1e3:.0f} ms -> {(t_read + t_new) * 1e3:.0f} ms)"
        )
        print(f"new CSV equals the log bit for bit: {exact}; old and new hold the same: {agree}")


if __name__ == "__main__":
    main()
