"""rig.results.export: CSV, Parquet and Appendix D's control.dat from run columns."""

from __future__ import annotations

import numpy as np
import pytest

from rig.results.export import CONTROL_DAT_COLUMNS, export


def _cols(n: int = 5) -> dict[str, np.ndarray]:
    cols = {src: np.arange(n, dtype=float) + i for i, (_, src) in enumerate(CONTROL_DAT_COLUMNS)}
    cols["cycle"] = np.arange(n, dtype=float)
    cols["valid"] = np.ones(n)
    cols["valid"][2] = 0  # a missed tick
    cols["measurement.F1"][2] = np.nan
    cols["timing.missed"] = np.array([0, 0, 1, 1, 1], dtype=float)[:n]
    return cols


def test_control_dat_is_appendix_d_order_without_missed_ticks(tmp_path):
    assert [c for c, _ in CONTROL_DAT_COLUMNS] == [
        "x_r1", "x_r2", "x1", "x2", "q1", "q2", "u1", "u2", "tau1", "tau2", "F1", "t",
    ]  # fmt: skip
    p = export(_cols(), "control-dat", tmp_path / "control.dat")
    rows = np.loadtxt(p)
    assert rows.shape == (4, 12)
    np.testing.assert_allclose(rows[:, 0], [0, 1, 3, 4])  # x_r1 column first, tick 2 left out
    np.testing.assert_allclose(rows[:, 11], [11, 12, 14, 15])  # t last
    line = p.read_text().splitlines()[0]
    assert "E+" in line and len(line.split()) == 12


def test_control_dat_needs_its_columns(tmp_path):
    cols = _cols()
    del cols["command.tau2"]
    with pytest.raises(KeyError, match="tau2"):
        export(cols, "control-dat", tmp_path / "c.dat")


def test_csv_has_every_column_and_blank_nan(tmp_path):
    p = export(_cols(), "csv", tmp_path / "r.csv")
    lines = p.read_text().splitlines()
    header = lines[0].split(",")
    assert "measurement.F1" in header and "timing.missed" in header and len(lines) == 6
    f1 = header.index("measurement.F1")
    assert lines[3].split(",")[f1] == ""  # the missed tick's F1


def test_parquet_types_and_nulls(tmp_path):
    import pyarrow.parquet as pq

    p = export(_cols(), "parquet", tmp_path / "r.parquet", metadata={"calibration_hash": "x"})
    t = pq.read_table(p)
    assert t.num_rows == 5
    assert str(t.schema.field("cycle").type) == "int64"
    assert str(t.schema.field("timing.missed").type) == "int64"
    assert t.column("measurement.F1").null_count == 1
    assert t.schema.metadata[b"calibration_hash"] == b"x"


def test_parquet_keeps_integer_fields_integers_with_nulls_and_units(tmp_path):
    """hw.status, hw.rx_errors, timing.seq_gap, timing.log_dropped... are int64 (a missed
    tick's hw fields null, not a float NaN); measured fields are float64 with their unit."""
    import pyarrow.parquet as pq

    cols = _cols()
    for name in ("hw.seq", "hw.status", "hw.rx_errors", "hw.refused"):
        cols[name] = np.array([3, 4, np.nan, 6, 7], dtype=float)  # tick 2 had no sample
    for name in ("timing.seq_gap", "timing.log_dropped", "timing.skipped"):
        cols[name] = np.array([0, 0, 1, 1, 2], dtype=float)
    t = pq.read_table(export(cols, "parquet", tmp_path / "r.parquet"))
    ints = ("cycle", "valid", "hw.seq", "hw.status", "hw.rx_errors", "hw.refused",
            "timing.seq_gap", "timing.log_dropped", "timing.skipped", "timing.missed")  # fmt: skip
    for name in ints:
        assert str(t.schema.field(name).type) == "int64", name
    assert t.column("hw.status").to_pylist() == [3, 4, None, 6, 7]
    assert str(t.schema.field("measurement.F1").type) == "double"
    units = {f.name: (f.metadata or {}).get(b"unit") for f in t.schema}
    assert units["measurement.F1"] == b"N" and units["t"] == b"s"
    assert units["state.x1"] == b"m" and units["command.tau1"] == b"N m"
    assert units["measurement.q1"] == b"rad" and units["hw.status"] is None  # a count
    assert b"description" in t.schema.field("hw.status").metadata


def test_a_missing_calibration_hash_is_null_not_the_string_none(tmp_path):
    import json

    import pyarrow.parquet as pq

    meta = {"calibration_hash": None, "log_complete": True}
    t = pq.read_table(export(_cols(), "parquet", tmp_path / "r.parquet", metadata=meta))
    kv = t.schema.metadata
    assert b"calibration_hash" not in kv  # absent, not b"None"
    assert b"None" not in kv.values()
    run = json.loads(kv[b"rig.run"])
    assert run["calibration_hash"] is None and run["log_complete"] is True
    assert kv[b"log_complete"] == b"true"


def test_csv_floats_round_trip_bit_for_bit_and_integers_stay_integers(tmp_path):
    import pyarrow as pa
    import pyarrow.csv as pacsv

    rng = np.random.default_rng(7)
    cols = _cols(200)
    cols["timing.missed"] = np.zeros(200)
    hard = np.array([0.1, 1 / 3, -0.0, 5e-324, 1e-300, 1.7976931348623157e308, 2.0, -2.5e-10])
    x = rng.standard_normal(200) * 10.0 ** rng.integers(-12, 12, 200)
    x[: hard.size] = hard
    cols["measurement.F1"] = x
    cols["measurement.F1"][50] = np.nan
    cols["hw.status"] = np.arange(200, dtype=float)
    cols["state.x1"] = np.arange(200, dtype=float)  # a float field of whole values
    p = export(cols, "csv", tmp_path / "r.csv")
    back = pacsv.read_csv(
        p, convert_options=pacsv.ConvertOptions(column_types={n: pa.float64() for n in cols})
    )
    for name, col in cols.items():
        a = np.asarray(col, dtype=np.float64)
        b = back.column(name).to_numpy(zero_copy_only=False)
        fin = np.isfinite(a)
        assert np.array_equal(np.isfinite(b), fin), name  # null exactly where the log has none
        assert np.array_equal(a[fin].view(np.int64), b[fin].view(np.int64)), name  # bit for bit
    lines = p.read_text().splitlines()
    header = lines[0].split(",")
    row = lines[1].split(",")
    assert row[header.index("hw.status")] == "0" and row[header.index("cycle")] == "0"
    assert lines[51].split(",")[header.index("measurement.F1")] == ""  # the NaN
    # a float column of whole values reads back as floats (it read as int64), -0.0 as -0.0
    assert row[header.index("state.x1")] == "0.0"
    assert lines[3].split(",")[header.index("measurement.F1")] == "-0.0"
    inferred = pacsv.read_csv(p)
    assert inferred.schema.field("state.x1").type == pa.float64()
    assert inferred.schema.field("hw.status").type == pa.int64()


def test_a_failed_write_leaves_no_partial_file(tmp_path, monkeypatch):
    import pyarrow.csv as pacsv

    target = tmp_path / "r.csv"
    target.write_text("the previous export\n")

    def broken(table, path, write_options=None):
        with open(path, "w") as fh:
            fh.write("half a fi")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(pacsv, "write_csv", broken)
    with pytest.raises(OSError, match="No space"):
        export(_cols(), "csv", target)
    assert target.read_text() == "the previous export\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.csv"]


def test_unknown_format(tmp_path):
    with pytest.raises(ValueError, match="control-dat"):
        export(_cols(), "xlsx", tmp_path / "r.xlsx")
