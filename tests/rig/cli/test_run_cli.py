"""``rig run``, ``rig report``, ``rig export`` from the command line."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
from loop_fakes import RigRun, read_json
from typer.testing import CliRunner

from rig.cli import app
from rig.results.export import CONTROL_DAT_COLUMNS

FREE = [
    "--set", "trajectory.kind=expression",
    "--set", "x1=-0.10 - 0.02*cos(2*pi*t/2)",
    "--set", "x2=-0.21 + 0.02*sin(2*pi*t/2)",
    "--set", "max_missed=500",
]  # fmt: skip


@pytest.mark.slow
@pytest.mark.realtime
def test_rig_run_starts_and_stops_its_own_virtual_rig_and_leaves_a_complete_run_dir(tmp_path):
    out = tmp_path / "run"
    run = RigRun(["--duration", "2", "--no-telemetry", "--quiet", *FREE, "--out", str(out)])
    try:
        code = run.wait(120)
    finally:
        run.stop()
    assert code == 0, run.text()
    for name in ("run.mcap", "metrics.json", "config.toml", "fig5_5.png", "fig5_6.png",
                 "controller.png", "timing.png", "virtual_hw.log", "pids.json"):  # fmt: skip
        assert (out / name).exists(), name
    m = read_json(out / "metrics.json")
    assert m["stop_reason"] == "end" and m["mode"] == "realtime" and m["cycles"] >= 400
    assert "force in contact" in run.text() and "run directory" in run.text()
    pid = read_json(out / "pids.json")["virtual_hw"]
    with pytest.raises(ProcessLookupError):  # the virtual rig it started is gone
        os.kill(pid, 0)
    assert "virtual rig stopped (exit code 0)" in run.text()
    # resolved config: the thesis experiment with the overrides
    cfg = (out / "config.toml").read_text()
    assert "rate_hz = 250.0" in cfg and "lambda = 25.0" in cfg and "max_missed = 500" in cfg


def test_bad_config_value_is_refused_with_key_and_reason(tmp_path):
    r = CliRunner().invoke(app, ["run", "--set", "rho=60", "--out", str(tmp_path / "x")])
    assert r.exit_code == 2
    assert "rho" in r.output and "2*lambda" in r.output
    r = CliRunner().invoke(app, ["run", "--set", "no_such_key=1", "--out", str(tmp_path / "x")])
    assert r.exit_code == 2 and "unknown key" in r.output
    # a typo in an experiment file: named as an unknown key, with the keys its section knows
    typo = tmp_path / "typo.toml"
    typo.write_text("[controller]\nlamda = 20\n")
    r = CliRunner().invoke(app, ["run", "-c", str(typo), "--out", str(tmp_path / "x")])
    assert r.exit_code == 2 and "controller.lamda = 20: unknown key" in r.output, r.output
    assert "known here:" in r.output and "lambda" in r.output
    # several unknown keys of one section: one entry naming them all, its known keys once
    typo.write_text("[controller]\nlamda = 20\nrhoo = 3\n")
    r = CliRunner().invoke(app, ["run", "-c", str(typo), "--out", str(tmp_path / "x")])
    said = r.output.replace("\n", " ")
    assert "controller.lamda = 20, controller.rhoo = 3: unknown keys (known here:" in said, said
    assert said.count("known here") == 1, said
    assert not (tmp_path / "x").exists()


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("finished") / "run"
    r = CliRunner().invoke(
        app,
        [
            "run",
            "--backend",
            "sim",
            "--mode",
            "lockstep",
            "--rate",
            "500",
            "--duration",
            "1.5",
            "--no-telemetry",
            "--quiet",
            "--no-figures",
            "--out",
            str(out),
        ],
    )
    assert r.exit_code == 0, r.output
    return out


def test_report_remakes_metrics_and_figures(finished_run):
    first = read_json(finished_run / "metrics.json")
    (finished_run / "metrics.json").unlink()
    r = CliRunner().invoke(app, ["report", str(finished_run)])
    assert r.exit_code == 0, r.output
    again = read_json(finished_run / "metrics.json")
    for key in ("cycles", "force_peak_N", "tracking_rms_m", "k_hat_final", "stop_reason"):
        assert again[key] == first[key], key
    assert (finished_run / "fig5_5.png").exists() and (finished_run / "fig5_6.png").exists()


def test_export_formats(finished_run, tmp_path):
    cli = CliRunner()
    n = read_json(finished_run / "metrics.json")["cycles"]
    r = cli.invoke(
        app, ["export", str(finished_run), "-f", "control-dat", "-o", str(tmp_path / "c.dat")]
    )
    assert r.exit_code == 0, r.output
    dat = np.loadtxt(tmp_path / "c.dat")
    assert dat.shape == (n, len(CONTROL_DAT_COLUMNS)) == (n, 12)
    assert [c for c, _ in CONTROL_DAT_COLUMNS] == [
        "x_r1",
        "x_r2",
        "x1",
        "x2",
        "q1",
        "q2",
        "u1",
        "u2",
        "tau1",
        "tau2",
        "F1",
        "t",
    ]
    assert np.all(np.diff(dat[:, 11]) > 0)  # t, last column
    np.testing.assert_allclose(dat[:, 0], -0.07 * np.cos(2 * np.pi * dat[:, 11] / 4), atol=1e-9)
    r = cli.invoke(app, ["export", str(finished_run), "-f", "csv", "-o", str(tmp_path / "r.csv")])
    assert r.exit_code == 0, r.output
    header = (tmp_path / "r.csv").read_text().splitlines()[0].split(",")
    assert "measurement.F1" in header and "timing.lateness_us" in header
    r = cli.invoke(
        app, ["export", str(finished_run), "-f", "parquet", "-o", str(tmp_path / "r.pq")]
    )
    assert r.exit_code == 0, r.output
    import pyarrow.parquet as pq

    table = pq.read_table(tmp_path / "r.pq")
    assert table.num_rows >= n and "controller.k_hat" in table.column_names
    r = cli.invoke(app, ["export", str(finished_run), "-f", "xlsx"])
    assert r.exit_code == 2


def test_run_log_has_the_config_calibration_hash_and_events(finished_run):
    from rig.run.runlog_reader import read_run

    log = read_run(finished_run)
    assert log.complete
    assert "[controller]" in log.config_toml
    kinds = [e["kind"] for e in log.events]
    assert kinds[0] in ("info", "start") and "start" in kinds and kinds[-1] == "stop"
    for group in ("reference", "ad_volts", "measurement", "state", "controller", "command", "hw",
                  "timing"):  # fmt: skip
        assert any(k.startswith(group + ".") for k in log.columns), group
    for leaf in (
        "alpha1",
        "s1",
        "minus_kp1",
        "Phi_s1",
        "k_phi_p1",
        "gate_L1",
        "theta_hat",
        "k_hat",
    ):
        assert f"controller.{leaf}" in log.columns
    json.dumps(log.info)


def test_nothing_recorded_is_overwritten(tmp_path):
    """An --out that already holds files is refused (exit 2, untouched) unless --overwrite;
    default run directories are new, also for two runs started in the same second."""
    from typer.testing import CliRunner

    from rig.cli import app
    from rig.errors import RunDirectoryError
    from rig.run.run_dir import PREVIOUS_RUN_DIR, claim_out_dir, default_out_dir

    out = tmp_path / "old-run"
    out.mkdir()
    (out / "run.mcap").write_bytes(b"recorded")
    res = CliRunner().invoke(app, ["run", "--backend", "sim", "--out", str(out)])
    assert res.exit_code == 2
    assert "nothing is overwritten" in res.output and "--overwrite" in res.output
    assert sorted(p.name for p in out.iterdir()) == ["run.mcap"]
    assert (out / "run.mcap").read_bytes() == b"recorded"
    # --overwrite sets the old run (its log, logs, metrics, figures, the originals rig recover
    # kept) aside and keeps other files
    old = ("loop.log", "virtual_hw.log", "metrics.json", "fig5_5.png", "run.csv", "control.dat",
           "run.mcap.orig", "run.mcap.orig-1")  # fmt: skip
    for name in (*old, "notes.txt", "run.mcap.original"):
        (out / name).write_text("old run")
    assert claim_out_dir(out, overwrite=True) == out
    assert sorted(p.name for p in out.iterdir()) == [PREVIOUS_RUN_DIR, "notes.txt",
                                                     "run.mcap.original"]  # fmt: skip
    assert sorted(p.name for p in (out / PREVIOUS_RUN_DIR).iterdir()) == sorted(("run.mcap", *old))
    with pytest.raises(RunDirectoryError, match="an earlier --overwrite set aside"):
        claim_out_dir(out, overwrite=True)  # killed meanwhile: that run is not lost either
    a, b = default_out_dir(tmp_path / "runs"), default_out_dir(tmp_path / "runs")
    assert a != b and a.is_dir() and b.is_dir() and not any(a.iterdir())


def test_overwrite_keeps_the_old_run_until_the_new_one_has_started(tmp_path):
    """--overwrite: a new run that fails to start (no rig where --connect looks) puts the old
    run back as it was; one that runs replaces it and leaves nothing set aside."""
    from typer.testing import CliRunner

    from rig.cli import app
    from rig.run.run_dir import PREVIOUS_RUN_DIR

    out = tmp_path / "run"
    res = CliRunner().invoke(app, ["run", "--backend", "sim", "--duration", "0.2", "--quiet",
                                   "--no-figures", "--out", str(out)])  # fmt: skip
    assert res.exit_code == 0, res.output
    (out / "notes.txt").write_text("mine")
    old = {p.name: p.read_bytes() for p in out.iterdir()}
    from drivers.backends.carrier import free_udp_multicast_config

    nobody = free_udp_multicast_config()  # a rig that is not there: the start fails in ~1 s
    res = CliRunner().invoke(app, ["run", "--connect", "--can-channel", nobody["channel"],
                                   "--can-port", str(nobody["port"]), "--set",
                                   "backend.startup_timeout_s=1", "--out", str(out),
                                   "--overwrite"])  # fmt: skip
    assert res.exit_code == 1, res.output
    assert "the run --overwrite was to replace is kept" in res.output
    assert {p.name: p.read_bytes() for p in out.iterdir()} == old
    res = CliRunner().invoke(app, ["run", "--backend", "sim", "--duration", "0.3", "--quiet",
                                   "--no-figures", "--out", str(out), "--overwrite"])  # fmt: skip
    assert res.exit_code == 0, res.output
    assert not (out / PREVIOUS_RUN_DIR).exists()
    assert (out / "notes.txt").read_text() == "mine"
    assert (out / "metrics.json").read_bytes() != old["metrics.json"]
