"""``rig export`` / ``rig report`` / ``rig recover`` read exactly the log they are given, and
refuse a bad path by name, without a traceback (issue 13, "Exports and reports are exact").

Two real runs (sim backend, lockstep) share one directory as in the issue (the ``mix`` fixture,
conftest.py): ``run.mcap`` (250 cycles) and ``realtime_run.mcap`` beside it (75 cycles, another
run's log copied in). ``rig report``'s own cases: test_report_paths.py.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from typer.testing import CliRunner

from rig.cli import app


def _invoke(*args: str):
    return CliRunner().invoke(app, [str(a) for a in args])


def test_export_reads_the_named_file_not_the_run_mcap_beside_it(mix, tmp_path):
    r = _invoke("export", mix / "realtime_run.mcap", "-o", tmp_path / "rt.csv")
    assert r.exit_code == 0, r.output
    lines = (tmp_path / "rt.csv").read_text().splitlines()
    assert len(lines) == 1 + 75  # header + the named log's 75 cycles, not run.mcap's 250
    assert "75 rows" in r.output and "realtime_run.mcap" in r.output
    r = _invoke("export", mix, "-o", tmp_path / "run.csv")  # the directory: its run.mcap
    assert r.exit_code == 0, r.output
    assert len((tmp_path / "run.csv").read_text().splitlines()) == 1 + 250


def test_export_of_a_named_file_defaults_beside_it_under_its_own_name(mix):
    r = _invoke("export", mix / "realtime_run.mcap", "-f", "parquet")
    assert r.exit_code == 0, r.output
    import pyarrow.parquet as pq

    assert pq.read_table(mix / "realtime_run.parquet").num_rows == 75
    assert not (mix / "run.parquet").exists()


def test_export_into_an_existing_directory_uses_the_default_name(mix, tmp_path):
    r = _invoke("export", mix, "-f", "control-dat", "-o", tmp_path)
    assert r.exit_code == 0, r.output
    assert len((tmp_path / "control.dat").read_text().splitlines()) == 250


def test_an_existing_file_is_not_overwritten_unless_asked_and_a_run_log_never(mix, tmp_path):
    """Nothing recorded is lost: an export onto a file that exists is refused (exit 2) unless
    --overwrite, and onto a run log (another run's run.mcap) even with it; both untouched."""
    target = tmp_path / "a.csv"
    assert _invoke("export", mix, "-o", target).exit_code == 0
    target.write_text("kept")
    r = _invoke("export", mix, "-o", target)
    assert r.exit_code == 2 and "exists; nothing is overwritten: give --overwrite" in r.output
    assert target.read_text() == "kept"
    r = _invoke("export", mix, "-o", target, "--overwrite")
    assert r.exit_code == 0, r.output
    assert len(target.read_text().splitlines()) == 1 + 250
    other = mix / "realtime_run.mcap"
    before = other.read_bytes()
    for extra in ((), ("--overwrite",)):
        r = _invoke("export", mix, "-o", other, *extra)
        assert r.exit_code == 2 and "it is a run log (an MCAP file)" in r.output, r.output
    assert other.read_bytes() == before


def _mcap_of_another_program(path):
    from mcap.writer import Writer

    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start(profile="", library="not the rig")
        sid = w.register_schema("x.Y", "jsonschema", b'{"type": "object"}')
        ch = w.register_channel("/other/topic", "json", sid)
        w.add_message(ch, log_time=1, data=b"{}", publish_time=1)
        w.finish()


def _bad_inputs(tmp_path, mix):
    """(path, what the message must say) of paths that are not a rig run log."""
    (tmp_path / "bad.mcap").write_bytes(bytes(range(256)) * 12)
    (tmp_path / "empty.mcap").write_bytes(b"")
    (tmp_path / "magic_only.mcap").write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 5)
    (tmp_path / "a_dir").mkdir()
    (tmp_path / "as_dir.mcap").mkdir()
    _mcap_of_another_program(tmp_path / "other.mcap")
    return [
        (tmp_path / "bad.mcap", "is not an MCAP file"),
        (tmp_path / "empty.mcap", "is empty"),
        (tmp_path / "magic_only.mcap", "holds no rig run"),
        (tmp_path / "other.mcap", "holds no rig run"),
        (tmp_path / "missing.mcap", "no such file or directory"),
        (tmp_path / "a_dir", "no run.mcap in"),
        (tmp_path / "as_dir.mcap", "no run.mcap in"),
    ]


@pytest.mark.parametrize("command", ["export", "report", "recover"])
def test_a_path_that_is_not_a_run_log_is_refused_by_name_without_a_traceback(
    command, mix, tmp_path
):
    for path, says in _bad_inputs(tmp_path, mix):
        r = _invoke(command, path)
        assert r.exit_code == 2, (path, r.output)
        assert isinstance(r.exception, SystemExit), (path, r.exception)  # not a crash
        assert says in r.output and path.name in r.output, (path, r.output)
        assert "Traceback" not in r.output
    assert not (tmp_path / "bad.report").exists()  # nothing written for a refused log


def test_bad_output_paths_are_refused_before_anything_is_written(mix, tmp_path):
    r = _invoke("export", mix, "-f", "csv", "-o", "/missing/dir/a.csv")
    assert r.exit_code == 2 and isinstance(r.exception, SystemExit), r.output
    assert "/missing/dir does not exist" in r.output
    log = mix / "run.mcap"
    size = log.stat().st_size
    r = _invoke("export", log, "-f", "csv", "-o", log)  # never over the log itself
    assert r.exit_code == 2 and "the log being exported" in r.output
    assert log.stat().st_size == size
    (tmp_path / "file").write_text("x")
    r = _invoke("report", mix, "--no-figures", "--out", tmp_path / "file" / "sub")
    assert r.exit_code == 2 and isinstance(r.exception, SystemExit), r.output
    r = _invoke("export", mix, "-f", "xlsx")
    assert r.exit_code == 2 and "csv, parquet, control-dat" in r.output
    r = _invoke("export", mix, "-f", "csv", "-o", f"{tmp_path}/exp1/")  # a directory, not a file
    assert r.exit_code == 2 and "no such directory" in r.output, r.output
    assert not (tmp_path / "exp1").exists()
    for fmt, name, says in (("csv", "a.parquet", "parquet"), ("parquet", "a.CSV", "csv")):
        r = _invoke("export", mix, "-f", fmt, "-o", tmp_path / name)  # its name says another
        assert r.exit_code == 2 and f"its name says {says} (give -f {says}" in r.output, r.output
        assert not (tmp_path / name).exists()
    r = _invoke("export", mix, "-f", "csv", "-o", tmp_path / "a.txt")  # any other name is fine
    assert r.exit_code == 0, r.output


def test_the_real_command_says_one_line_on_stderr(tmp_path):
    """The installed entry point (not the test runner): a garbage file and a missing output
    directory each give one line naming the path, exit status 2, no traceback."""
    (tmp_path / "bad.mcap").write_bytes(b"garbage, not a log" * 100)
    for args in (
        ["export", str(tmp_path / "bad.mcap")],
        ["report", str(tmp_path / "bad.mcap")],
    ):
        p = subprocess.run(
            [sys.executable, "-m", "rig.cli", *args], capture_output=True, text=True, timeout=60
        )
        assert p.returncode == 2, p.stderr
        assert "Traceback" not in p.stderr and p.stderr.count("\n") == 1, p.stderr
        assert "bad.mcap is not an MCAP file" in p.stderr


def _reference_columns(log) -> dict:
    """The /rig/cycle messages of ``log`` as read by the stock mcap reader and ``json.loads``,
    flattened to ``group.field`` (None for null)."""
    from mcap.reader import make_reader

    rows = []
    with open(log, "rb") as fh:
        for _, channel, message in make_reader(fh).iter_messages(topics=["/rig/cycle"]):
            assert channel.topic == "/rig/cycle"
            flat = {}
            for key, value in json.loads(message.data).items():
                if isinstance(value, dict):
                    flat.update({f"{key}.{k}": v for k, v in value.items()})
                else:
                    flat[key] = value
            rows.append(flat)
    return {name: [r.get(name) for r in rows] for name in rows[0]}


def test_the_csv_export_holds_the_logged_values_bit_for_bit(mix, tmp_path):
    """What run.mcap says (the stock reader, json.loads) is what read_run returns and what the
    CSV holds, read back as float64: every value, bit for bit, null where the log has null."""
    import numpy as np
    import pyarrow as pa
    import pyarrow.csv as pacsv

    from rig.run.runlog_reader import read_run

    ref = _reference_columns(mix / "run.mcap")
    cols = read_run(mix).columns
    assert set(ref) <= set(cols)
    r = _invoke("export", mix, "-o", tmp_path / "r.csv")
    assert r.exit_code == 0, r.output
    types = {n: pa.float64() for n in cols}
    back = pacsv.read_csv(
        tmp_path / "r.csv", convert_options=pacsv.ConvertOptions(column_types=types)
    )
    for name, values in ref.items():
        want = np.array([np.nan if v is None else float(v) for v in values])
        for got in (cols[name], back.column(name).to_numpy(zero_copy_only=False)):
            assert np.array_equal(np.isnan(got), np.isnan(want)), name
            ok = ~np.isnan(want)
            assert np.array_equal(got[ok].view(np.int64), want[ok].view(np.int64)), name


def test_the_rows_said_are_the_rows_written():
    """control.dat leaves out the ticks without a sample (valid = 0), as the Pascal program
    wrote only its cycles: "wrote ... (3405 rows" said the rows read, the file had 3404."""
    import numpy as np

    from rig.results.export import rows_written

    cols = {"t": np.arange(5.0) * 4e-3, "valid": np.array([1.0, 1.0, 0.0, 1.0, 1.0])}
    assert rows_written(cols, "control-dat") == 4
    assert rows_written(cols, "csv") == rows_written(cols, "parquet") == 5
