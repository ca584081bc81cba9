"""``rig export``: a run log as CSV, Parquet, or the thesis's own ``control.dat``.

* ``csv`` / ``parquet``: every column of the log (``group.field`` names, SI units, timing in
  us), one row per tick, missed ticks included (``valid = 0``, empty/NaN data fields).
* ``control-dat``: Appendix D.1's ``writeln(DataFile, X_r1[0], X_r2[0], x1, x2, q1, q2, u1, u2,
  tau1, tau2, F1, t)`` -- space-separated, computed cycles only, no header, in the thesis's
  units (m, rad, m/s^2, N m, N, s).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

#: Appendix D.1 main loop, ``writeln(DataFile, ...)`` argument order.
CONTROL_DAT_COLUMNS: tuple[tuple[str, str], ...] = (
    ("x_r1", "reference.x_r1"),
    ("x_r2", "reference.x_r2"),
    ("x1", "state.x1"),
    ("x2", "state.x2"),
    ("q1", "measurement.q1"),
    ("q2", "measurement.q2"),
    ("u1", "command.u1"),
    ("u2", "command.u2"),
    ("tau1", "command.tau1"),
    ("tau2", "command.tau2"),
    ("F1", "measurement.F1"),
    ("t", "t"),
)

FORMATS = ("csv", "parquet", "control-dat")
SUFFIX = {"csv": ".csv", "parquet": ".parquet", "control-dat": ".dat"}


def _valid_mask(cols: Mapping[str, np.ndarray]) -> np.ndarray:
    t = np.asarray(cols["t"], dtype=float)
    v = cols.get("valid")
    return np.isfinite(t) if v is None else (np.asarray(v) > 0.5) & np.isfinite(t)


def write_csv(cols: Mapping[str, np.ndarray], path: Path) -> Path:
    """All columns, one header line; NaN written as an empty field."""
    names = list(cols)
    data = np.column_stack([np.asarray(cols[n], dtype=float) for n in names])
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(",".join(names) + "\n")
        for row in data:
            fh.write(",".join("" if not np.isfinite(x) else repr(float(x)) for x in row) + "\n")
    return path


def write_parquet(cols: Mapping[str, np.ndarray], path: Path, metadata: dict | None = None) -> Path:
    """All columns as float64 (``cycle`` and counters as int64) in one Parquet table."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    arrays = {}
    for name, col in cols.items():
        a = np.asarray(col, dtype=float)
        integral = name in ("cycle", "valid", "hw.seq") or (
            name.startswith("timing.")
            and (
                name.split(".")[-1]
                in ("missed", "stale", "skipped", "overruns", "consecutive_missed")
            )
        )
        if integral and np.all(np.isfinite(a)):
            arrays[name] = pa.array(a.astype(np.int64))
        else:
            arrays[name] = pa.array(a, mask=~np.isfinite(a))
    table = pa.table(arrays)
    if metadata:
        table = table.replace_schema_metadata({k: str(v) for k, v in metadata.items()})
    pq.write_table(table, path)
    return path


def write_control_dat(cols: Mapping[str, np.ndarray], path: Path) -> Path:
    """Appendix D.1 ``control.dat``: x_r1 x_r2 x1 x2 q1 q2 u1 u2 tau1 tau2 F1 t."""
    missing = [src for _, src in CONTROL_DAT_COLUMNS if src not in cols]
    if missing:
        raise KeyError(f"the log lacks the control.dat columns {missing}")
    mask = _valid_mask(cols)
    data = np.column_stack(
        [np.asarray(cols[src], dtype=float)[mask] for _, src in CONTROL_DAT_COLUMNS]
    )
    # Borland Pascal writes a real as " d.dddddddddE+xx"; the same precision here.
    np.savetxt(path, data, fmt="% .10E", delimiter=" ")
    return path


def export(
    cols: Mapping[str, np.ndarray],
    fmt: str,
    out: Path,
    metadata: dict | None = None,
) -> Path:
    """Write ``cols`` in format ``fmt`` to the file ``out``."""
    if fmt == "csv":
        return write_csv(cols, out)
    if fmt == "parquet":
        return write_parquet(cols, out, metadata)
    if fmt == "control-dat":
        return write_control_dat(cols, out)
    raise ValueError(f"format {fmt!r} is not one of {', '.join(FORMATS)}")
