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


def test_unknown_format(tmp_path):
    with pytest.raises(ValueError, match="control-dat"):
        export(_cols(), "xlsx", tmp_path / "r.xlsx")
