#!/usr/bin/env python3
"""Speed of ``rig export --format csv``: pyarrow's CSV writer and JSON reader against the
Python loops they replaced, side by side on the same run (measures only).

The old code is kept here, and only here, for the comparison: the writer stacked every column
into one float array and wrote each row with ``",".join(repr(float(x)) ...)``; the reader
(``read_run``'s columns) ran ``json.loads`` on each ``/rig/cycle`` message and flattened it in
Python. The new ones are :func:`rig.results.export.write_csv` (``pyarrow.csv.write_csv`` of
the typed Arrow table) and :func:`rig.run.runlog_reader.cycle_columns` (one pass of
``pyarrow.json.read_json``). Both readers get the same messages (the MCAP records are read
once, :func:`rig.run.runlog_reader.iter_records`, timed apart) and must return the same columns bit
for bit; both writers write the same columns. Each step is timed best of ``--repeat`` (after
one warm-up call). The files must hold the same values: every column of the new file, read
back as float64, equals the log bit for bit, and the old file's values equal the new file's.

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


def old_cycle_columns(messages: list[bytes], layout: list[str]) -> dict[str, np.ndarray]:
    """read_run's columns before pyarrow (rig/run/runlog.py up to this benchmark's commit)."""
    import json

    def flatten(msg, prefix=""):
        for k, v in msg.items():
            if isinstance(v, dict):
                yield from flatten(v, f"{prefix}{k}.")
            else:
                yield f"{prefix}{k}", v

    names = list(layout)
    seen = set(names)
    flat_rows = []
    for data in messages:
        flat = dict(flatten(json.loads(data)))
        for k in flat:
            if k not in seen:
                seen.add(k)
                names.append(k)
        flat_rows.append(flat)
    return {
        name: np.array(
            [np.nan if (v := r.get(name)) is None else v for r in flat_rows], dtype=np.float64
        )
        for name in names
    }


def cycle_messages(path: Path) -> tuple[list[bytes], list[str]]:
    """The /rig/cycle message payloads and the logged layout of a run log."""
    import json

    from mcap.records import Channel, Message

    from rig.run.runlog import CONFIG_TOPIC, CYCLE_TOPIC
    from rig.run.runlog_reader import iter_records

    records, _ = iter_records(path)
    topics: dict[int, str] = {}
    messages, layout = [], []
    for rec in records:
        if isinstance(rec, Channel):
            topics[rec.id] = rec.topic
        elif isinstance(rec, Message):
            if topics.get(rec.channel_id) == CYCLE_TOPIC:
                messages.append(rec.data)
            elif topics.get(rec.channel_id) == CONFIG_TOPIC and not layout:
                layout = json.loads(rec.data).get("layout") or []
    return messages, layout


def best_of(n: int, fn) -> float:
    """Shortest wall-clock time [s] of ``n`` calls of ``fn``."""
    fn()  # warm-up: imports, first-call set-up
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
    from rig.results.runfile import run_log_path
    from rig.run.runlog_reader import cycle_columns, iter_records

    with tempfile.TemporaryDirectory() as tmp:
        tmpd = Path(tmp)
        run = Path(args.run) if args.run else make_run(tmpd, args.seconds)
        log = run_log_path(run)
        t_records = best_of(args.repeat, lambda: iter_records(log))
        messages, layout = cycle_messages(log)
        t_old_read = best_of(args.repeat, lambda: old_cycle_columns(messages, layout))
        t_new_read = best_of(args.repeat, lambda: cycle_columns(messages, layout))
        cols = cycle_columns(messages, layout)
        same_read = all(
            np.array_equal(a.view(np.int64), cols[k].view(np.int64))
            for k, a in old_cycle_columns(messages, layout).items()
        )
        rows = len(messages)
        old, new, pq = tmpd / "old.csv", tmpd / "new.csv", tmpd / "new.parquet"
        t_old = best_of(args.repeat, lambda: old_write_csv(cols, old))
        t_new = best_of(args.repeat, lambda: write_csv(cols, new))
        t_pq = best_of(args.repeat, lambda: write_parquet(cols, pq))
        exact, agree = same_values(cols, old, new)
        ms = 1e3
        print(f"run: {log} ({rows} rows x {len(cols)} columns)")
        print(f"MCAP records (the same for both):  {t_records * ms:8.1f} ms")
        print(f"old columns (json.loads, flatten): {t_old_read * ms:8.1f} ms")
        print(
            f"new columns (pyarrow.json):        {t_new_read * ms:8.1f} ms  "
            f"({t_old_read / t_new_read:.1f} x; same bits: {same_read})"
        )
        print(f"old CSV (Python loop, repr):       {t_old * ms:8.1f} ms  {old.stat().st_size} B")
        print(
            f"new CSV (pyarrow.csv):             {t_new * ms:8.1f} ms  {new.stat().st_size} B  "
            f"({t_old / t_new:.1f} x)"
        )
        print(f"new Parquet (pyarrow.parquet):     {t_pq * ms:8.1f} ms  {pq.stat().st_size} B")
        old_all = t_records + t_old_read + t_old
        new_all = t_records + t_new_read + t_new
        print(
            f"export, read + write:              {old_all * ms:8.1f} ms -> {new_all * ms:.1f} ms "
            f"({old_all / new_all:.1f} x)"
        )
        print(f"new CSV equals the log bit for bit: {exact}; old and new hold the same: {agree}")


if __name__ == "__main__":
    main()
