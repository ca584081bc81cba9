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


def test_report_out_into_another_recorded_run_is_refused(mix, tmp_path):
    """--out naming another run's directory wrote over its metrics.json and figures."""
    import shutil

    other = tmp_path / "other"
    other.mkdir()
    shutil.copyfile(mix / "run.mcap", other / "run.mcap")
    (other / "metrics.json").write_text("its own")
    r = _invoke("report", mix / "realtime_run.mcap", "--out", other, "--no-figures")
    assert r.exit_code == 2, r.output
    assert f"--out {other} holds another recorded run" in r.output
    assert sorted(p.name for p in other.iterdir()) == ["metrics.json", "run.mcap"]
    assert (other / "metrics.json").read_text() == "its own"
    r = _invoke("report", other, "--out", other, "--no-figures")  # its own log: written
    assert r.exit_code == 0, r.output


def test_report_out_into_a_simulation_or_another_report_is_refused(mix, tmp_path):
    """--out naming a simulation's directory replaced its metrics.json and mixed the run's
    figures with its own; the same for another log's report. The same log's report again, and
    an empty or new directory, are written."""
    sim = tmp_path / "appB"
    sim.mkdir()
    (sim / "config.toml").write_text("[x]\n")
    (sim / "metrics.json").write_text('{"cost": 1.0}\n')
    r = _invoke("report", mix, "--out", sim, "--no-figures")
    assert r.exit_code == 2, r.output
    assert f"--out {sim} holds the metrics.json of a simulation" in r.output.replace("\n", " ")
    assert (sim / "metrics.json").read_text() == '{"cost": 1.0}\n'
    rep = tmp_path / "rep"
    assert _invoke("report", mix, "--out", rep, "--no-figures").exit_code == 0
    assert _invoke("report", mix, "--out", rep, "--no-figures").exit_code == 0  # the same log
    r = _invoke("report", mix / "realtime_run.mcap", "--out", rep, "--no-figures")
    assert r.exit_code == 2, r.output
    assert f"holds the metrics.json of {(mix / 'run.mcap').resolve()}" in r.output.replace("\n", "")


def test_a_killed_log_named_by_file_is_reported_as_killed(mix, tmp_path):
    data = (mix / "run.mcap").read_bytes()
    torn = tmp_path / "torn.mcap"
    torn.write_bytes(data[: len(data) // 2])  # what a SIGKILL between flushes can leave
    r = _invoke("report", torn, "--no-figures")
    assert r.exit_code == 0, r.output
    m = json.loads((tmp_path / "torn.report" / "metrics.json").read_text())
    assert m["stop_reason"] == "killed" and 0 < m["cycles"] < 250 and m["log_complete"] is False


def test_report_in_a_run_whose_recording_failed_keeps_the_runs_own_metrics(mix, tmp_path):
    """The run wrote metrics.json of every cycle its loop ran, and its log holds only those
    written before the disk filled: ``rig report`` there (what the run's last line advises, for
    the figures) draws the figures and keeps that metrics.json; elsewhere (``--out``) it writes
    the log's own."""
    import shutil

    run = tmp_path / "full_disk"
    shutil.copytree(mix, run)
    own = json.loads((run / "metrics.json").read_text())
    own.update(cycles=1000, recording_failed="the log could not be written: No space left on "
               "device", rows_recorded=250, recorded_until_s=0.996, log_complete=False)  # fmt: skip
    (run / "metrics.json").write_text(json.dumps(own))
    r = _invoke("report", run)
    assert r.exit_code == 0, r.output
    assert json.loads((run / "metrics.json").read_text()) == own
    assert (run / "fig5_5.png").is_file()
    assert "kept " in r.output and "of its 1000 cycles (the log holds 250" in r.output
    r = _invoke("report", run, "--out", tmp_path / "elsewhere", "--no-figures")
    assert r.exit_code == 0, r.output
    assert json.loads((tmp_path / "elsewhere" / "metrics.json").read_text())["cycles"] == 250


def test_report_keeps_the_keys_a_run_writes(mix, tmp_path):
    """The report's metrics.json has the run's keys (``started`` too); whether figures were
    drawn is said on the console, not written into the file."""
    r = _invoke("report", mix, "--out", tmp_path / "a", "--no-figures")
    assert r.exit_code == 0, r.output
    m = json.loads((tmp_path / "a" / "metrics.json").read_text())
    assert m["started"] is True and "figures_drawn" not in m
    assert "and figures" not in r.output


def test_the_summary_of_a_run_without_a_cycle_has_no_none():
    from rig.results.metrics import summary_lines

    text = "\n".join(summary_lines({"cycles": 0, "faults": []}))
    assert "None" not in text and "deadline misses -, missed samples -, stale -" in text


def test_a_disk_that_filled_at_the_end_with_nothing_lost_is_a_warning(tmp_path):
    """The write that failed was retried in the reserve's space and the log has every cycle
    and its summary: a warning, not a failed recording (it said rows were lost and to recover
    a file that needed nothing); with a row missing, or a run stopped by the failure, it is
    still a failed recording."""
    import dataclasses

    from rig.results.report import report_run
    from rig.run.experiment import load_experiment
    from rig.run.supervise import execute_run

    cfg = load_experiment(overrides=[
        "backend.name=sim", "mode=lockstep", "rate_hz=250", "duration_s=0.5",
        "telemetry.enabled=false",
    ])  # fmt: skip
    outcome = execute_run(cfg, tmp_path / "run", status=False, loop_process=False)
    n = len(outcome.table)
    full = "recording failed: No space left on device"
    whole = dataclasses.replace(outcome, recording_failure=full, rows_recorded=n, log_complete=True)
    m = report_run(whole, figures=False)
    assert "recording_failed" not in m and m["log_complete"] is True, m
    assert m["recording_warning"].startswith(f"{full} at the end of the run")
    assert m["stop_reason"] == "end"
    short = dataclasses.replace(whole, rows_recorded=n - 1)
    m = report_run(short, figures=False)
    assert m["recording_failed"] == full and m["rows_recorded"] == n - 1
    assert m["log_complete"] is False and "recording_warning" not in m
