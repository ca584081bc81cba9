"""``rig report`` reads exactly the log it is given and writes where it is told (issue 13,
"Exports and reports are exact"); the ``mix`` fixture (conftest) is a run directory holding
``run.mcap`` (250 cycles) and another run's log ``realtime_run.mcap`` (75 cycles)."""

from __future__ import annotations

import json

from typer.testing import CliRunner

from rig.cli import app


def _invoke(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


def test_report_reads_the_named_file_and_leaves_the_runs_metrics_alone(mix):
    before = (mix / "metrics.json").read_text()
    r = _invoke("report", mix / "realtime_run.mcap", "--no-figures")
    assert r.exit_code == 0, r.output
    m = json.loads((mix / "realtime_run.report" / "metrics.json").read_text())
    assert m["cycles"] == 75 and m["run_log"].endswith("realtime_run.mcap")
    assert (mix / "metrics.json").read_text() == before  # run.mcap's metrics untouched
    assert "read " in r.output and "realtime_run.mcap" in r.output


def test_report_out_puts_metrics_and_figures_where_asked(mix, tmp_path):
    out = tmp_path / "elsewhere" / "report"
    before = sorted(p.name for p in mix.iterdir())
    r = _invoke("report", mix, "--out", out)
    assert r.exit_code == 0, r.output
    assert json.loads((out / "metrics.json").read_text())["cycles"] == 250
    assert (out / "fig5_5.png").is_file() and (out / "fig5_6.png").is_file()
    assert sorted(p.name for p in mix.iterdir()) == before  # nothing written beside the log


def test_a_killed_log_named_by_file_is_reported_as_killed(mix, tmp_path):
    data = (mix / "run.mcap").read_bytes()
    torn = tmp_path / "torn.mcap"
    torn.write_bytes(data[: len(data) // 2])  # what a SIGKILL between flushes can leave
    r = _invoke("report", torn, "--no-figures")
    assert r.exit_code == 0, r.output
    m = json.loads((tmp_path / "torn.report" / "metrics.json").read_text())
    assert m["stop_reason"] == "killed" and 0 < m["cycles"] < 250 and m["log_complete"] is False
