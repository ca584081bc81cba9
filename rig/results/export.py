"""``rig export``: a run log as CSV, Parquet, or the thesis's own ``control.dat``.

* ``csv`` / ``parquet``: every column of the log (``group.field`` names, SI units, timing in
  us), one row per tick, missed ticks included (``valid = 0``, empty/null data fields). Both are
  written by pyarrow from one Arrow table (:func:`run_table`): the integer fields of the record
  (:func:`rig.run.record.describe_field`: ``cycle``, ``valid``, ``hw.seq``, ``hw.status``,
  ``hw.rx_errors``, ``hw.refused``, the gates and the ``timing`` counters) are ``int64``, every
  other field ``float64``; a value the log does not have (a missed tick) is null.

  - CSV (``pyarrow.csv.write_csv``): integers as integers, floats in their shortest round-trip
    decimal form, so reading a field back as float64 gives the logged value bit for bit; null
    is an empty field.
  - Parquet: each field carries its unit and description as field metadata (``unit``,
    ``description``); the schema metadata holds the run's facts (calibration hash, whether the
    log is complete, the log read) as strings, with a missing value (no calibration file) left
    out, and all of them as one JSON document under ``rig.run`` (there a missing value is
    ``null``).

* ``control-dat``: Appendix D.1's ``writeln(DataFile, X_r1[0], X_r2[0], x1, x2, q1, q2, u1, u2,
  tau1, tau2, F1, t)`` -- space-separated, computed cycles only, no header, in the thesis's
  units (m, rad, m/s^2, N m, N, s).

Every file is written beside its destination first and renamed into place, so a failed export
(a full disk) never leaves a partial file under the name asked for.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from drivers.host.paths import replace_file
from rig.errors import RunLogError
from rig.results.runfile import MCAP_MAGIC, RUN_LOG, output_file, read_run_log
from rig.run.record import describe_field
from rig.run.run_dir import RUN_EXPORTS
from rig.run.runlog_reader import RunData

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


def _column(name: str, values: np.ndarray) -> Any:
    """One Arrow column: ``int64`` for an integer field whose every value is a whole number
    (null where missing), ``float64`` otherwise (null where not finite)."""
    import pyarrow as pa

    a = np.asarray(values, dtype=np.float64)
    missing = ~np.isfinite(a)
    if describe_field(name).integer:
        whole = np.where(missing, 0.0, a)
        if np.all(whole == np.round(whole)) and np.all(np.abs(whole) < 2.0**63):
            return pa.array(whole.astype(np.int64), mask=missing)
    return pa.array(a, mask=missing)


def run_table(cols: Mapping[str, np.ndarray], metadata: Mapping[str, Any] | None = None) -> Any:
    """The columns as one ``pyarrow.Table`` (see the module docstring): typed columns, each
    field's unit and description as field metadata, the run's facts as schema metadata."""
    import pyarrow as pa

    fields, arrays = [], []
    for name, values in cols.items():
        arr = _column(name, values)
        doc = describe_field(name)
        meta = {"description": doc.description}
        if doc.unit:
            meta["unit"] = doc.unit
        fields.append(pa.field(name, arr.type, nullable=True, metadata=meta))
        arrays.append(arr)
    schema_meta: dict[str, str] = {}
    if metadata:
        for k, v in metadata.items():
            if v is None:
                continue  # absent, not the string "None"
            schema_meta[k] = v if isinstance(v, str) else json.dumps(v, default=str)
        schema_meta["rig.run"] = json.dumps(dict(metadata), default=str)
    return pa.Table.from_arrays(arrays, schema=pa.schema(fields, metadata=schema_meta or None))


def write_csv(
    cols: Mapping[str, np.ndarray], path: Path, metadata: Mapping[str, Any] | None = None
) -> Path:
    """All columns, one header line (``pyarrow.csv.write_csv``): integers as integers, floats
    in their shortest round-trip form with a decimal point (``0.0``, ``-0.0``: a float column
    of whole values reads back as floats, its zeros' signs kept), null (NaN in the log) as an
    empty field."""
    import pyarrow as pa
    import pyarrow.compute as pc
    import pyarrow.csv as pacsv

    table = run_table(cols)
    columns = []
    for col in table.columns:
        if pa.types.is_floating(col.type):
            text = pc.cast(col, pa.string())
            whole = pc.match_substring_regex(text, r"^-?[0-9]+$")
            col = pc.if_else(whole, pc.binary_join_element_wise(text, ".0", ""), text)
        columns.append(col)
    table = pa.table(columns, names=table.column_names)
    opts = pacsv.WriteOptions(quoting_header="none", quoting_style="none")  # numbers only
    return replace_file(path, lambda p: pacsv.write_csv(table, str(p), write_options=opts))


def write_parquet(
    cols: Mapping[str, np.ndarray], path: Path, metadata: Mapping[str, Any] | None = None
) -> Path:
    """All columns in one Parquet table: int64 for the integer fields, float64 for the rest,
    null where the log has no value; units as field metadata, ``metadata`` as schema metadata
    (module docstring)."""
    import pyarrow.parquet as pq

    table = run_table(cols, metadata)
    return replace_file(path, lambda p: pq.write_table(table, str(p)))


def write_control_dat(
    cols: Mapping[str, np.ndarray], path: Path, metadata: Mapping[str, Any] | None = None
) -> Path:
    """Appendix D.1 ``control.dat``: x_r1 x_r2 x1 x2 q1 q2 u1 u2 tau1 tau2 F1 t."""
    missing = [src for _, src in CONTROL_DAT_COLUMNS if src not in cols]
    if missing:
        raise KeyError(f"the log lacks the control.dat columns {missing}")
    mask = _valid_mask(cols)
    data = np.column_stack(
        [np.asarray(cols[src], dtype=float)[mask] for _, src in CONTROL_DAT_COLUMNS]
    )
    # Borland Pascal writes a real as " d.dddddddddE+xx"; the same precision here.
    return replace_file(path, lambda p: np.savetxt(p, data, fmt="% .10E", delimiter=" "))


_WRITERS = {"csv": write_csv, "parquet": write_parquet, "control-dat": write_control_dat}


def export(
    cols: Mapping[str, np.ndarray],
    fmt: str,
    out: Path,
    metadata: Mapping[str, Any] | None = None,
) -> Path:
    """Write ``cols`` in format ``fmt`` to the file ``out``."""
    writer = _WRITERS.get(fmt)
    if writer is None:
        raise ValueError(f"format {fmt!r} is not one of {', '.join(FORMATS)}")
    return writer(cols, Path(out), metadata)


def rows_written(cols: Mapping[str, np.ndarray], fmt: str) -> int:
    """How many rows :func:`export` writes of ``cols`` in format ``fmt``: every row, but for
    ``control-dat`` only the cycles with a sample (valid = 1), as the Pascal program wrote."""
    if fmt == "control-dat":
        return int(np.count_nonzero(_valid_mask(cols)))
    return len(next(iter(cols.values()), ()))


def default_name(log: Path, fmt: str) -> str:
    """The export's file name: ``run.csv`` / ``run.parquet`` / ``control.dat`` for a run
    directory's ``run.mcap``, ``NAME.csv`` / ``NAME.parquet`` / ``NAME.control.dat`` for another
    log ``NAME.mcap``."""
    if log.name == RUN_LOG:
        return RUN_EXPORTS[fmt]
    return f"{log.stem}.control.dat" if fmt == "control-dat" else f"{log.stem}{SUFFIX[fmt]}"


def export_run(
    path: Path | str, fmt: str, out: Path | str | None = None, *, overwrite: bool = False
) -> tuple[Path, Path, RunData]:
    """Export the run log ``path`` names (a run directory's ``run.mcap``, or the MCAP file
    itself: :func:`rig.results.runfile.read_run_log`) in format ``fmt`` to ``out`` (a file, or
    a directory for :func:`default_name`; default: beside the log). Returns (log read, file
    written, run). A bad input or output path is :class:`rig.errors.RunLogError`, checked
    before anything is written: among them a file that exists, unless ``overwrite``, a run
    log (an MCAP file) whatever ``overwrite`` says, and a name with another format's suffix. A
    write that fails (a full disk) is ``OSError``, and leaves no partial file."""
    if fmt not in FORMATS:
        raise ValueError(f"format {fmt!r} is not one of {', '.join(FORMATS)}")
    log, run = read_run_log(path)
    name = default_name(log, fmt)
    target = output_file(log.parent / name if out is None else out, name)
    if target.resolve() == log.resolve():
        raise RunLogError(f"cannot write {target}: it is the log being exported")
    named = [f for f, sfx in SUFFIX.items() if f != fmt and target.suffix.lower() == sfx]
    if named:  # CSV in a file called .parquet: whatever reads it by its name fails
        raise RunLogError(
            f"cannot write {fmt} to {target}: its name says {named[0]} (give -f {named[0]}, or a "
            f"name ending in {SUFFIX[fmt]})"
        )
    if target.exists():
        if _is_run_log(target):
            raise RunLogError(f"cannot write {target}: it is a run log (an MCAP file)")
        if not overwrite:
            raise RunLogError(
                f"{target} exists; nothing is overwritten: give --overwrite, or -o another file"
            )
    meta = {
        "calibration_hash": run.calibration_hash,
        "log_complete": run.complete,
        "log": str(log),
    }
    try:
        export(run.columns, fmt, target, metadata=meta)
    except KeyError as exc:
        raise RunLogError(f"{log}: {exc.args[0]}") from None
    return log, target, run


def _is_run_log(path: Path) -> bool:
    """Whether ``path`` begins with the MCAP magic (a recording, never an export's target)."""
    try:
        with open(path, "rb") as fh:
            return fh.read(len(MCAP_MAGIC)) == MCAP_MAGIC
    except OSError:
        return False


__all__ = [
    "CONTROL_DAT_COLUMNS",
    "FORMATS",
    "SUFFIX",
    "default_name",
    "export",
    "export_run",
    "rows_written",
    "run_table",
    "write_control_dat",
    "write_csv",
    "write_parquet",
]
