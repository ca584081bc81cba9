"""``rig calibrate`` checks its options before anything runs: ``--set`` keys and values against
the procedures' own fields (their types and bounds), ``--rate`` and ``--rt-priority``; a bad one
is a one-line usage error, exit status 2, nothing run and nothing written."""

from __future__ import annotations

import json
from dataclasses import fields
from pathlib import Path

import pytest
from typer.testing import CliRunner

from calibration.procedures import PROCEDURES, Procedure, default_procedures
from calibration.procedures.params import check_value
from calibration.procedures.registry import check_option, options
from rig.cli import app


def invoke(*args: str):
    return CliRunner().invoke(app, ["calibrate", "--backend", "sim", *args], catch_exceptions=False)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--set", "F1.repeats=abc"], "F1.repeats = abc must be an integer >= 1"),
        (["--set", "F1.repeats=-5"], "F1.repeats = -5 must be an integer >= 1"),
        (["--set", "F1.repeats=2.5"], "F1.repeats = 2.5 must be an integer >= 1"),
        (
            ["--set", "F1.repeatz=5"],
            "unknown key 'F1.repeatz' (keys of F1: loads, repeats, repeat_load, repeat_count, "
            "samples, settle_s, release_s, zero_samples)",
        ),
        (["--set", "q1.angles=[0.5]"], "q1.angles = [0.5] must be a list of at least 3 numbers"),
        (["--set", "q1.joint=2"], "unknown key 'q1.joint'"),
        (["--set", "q1_dot.method=foo"], "q1_dot.method = foo must be one of 'rate', 'pot'"),
        (
            ["--set", "F1.loads=[2,-4,6]"],
            "F1.loads = [2,-4,6] must be a list of at least 3 numbers > 0",
        ),
        (["--set", "tau1.skip=1"], "tau1.skip = 1 must be a number >= 0 and < 1"),
        (["--set", "tau1.tau_lo=3"], "tau1.tau_lo = 3 must be < tau1.tau_hi = 2 N m"),
        (["--set", "F3.repeats=5"], "unknown signal 'F3'"),
        (["-s", "tau1", "--set", "tau1.clamp_angle=3"], "tau1: with joint 2 clamped at 3.000 rad"),
        (["--rate", "0"], "--rate 0 must be a number in 1..100000 Hz"),
        (["--rate", "nan"], "--rate nan must be a number in 1..100000 Hz"),
        (["--rt-priority", "120"], "--rt-priority 120 must be 0 (off) or in 1..99"),
        (["--connect"], "--connect is for a rig that is already running"),  # it ran sim
        (["--backend", "nosuch"], "config error: --backend: unknown I/O backend 'nosuch'"),  # 3
        (["--auth-key", "/no/rig.key"], "config error: --auth-key: auth key file /no/rig.key"),
        # refused with no tacho among the signals too (it was taken, and ignored)
        (["-s", "q1", "--tacho-method", "[x]"], "--tacho-method '[x]' must be rate or pot"),
    ],
)
def test_a_bad_option_is_a_one_line_usage_error_and_nothing_runs(tmp_path, args, message):
    out = tmp_path / "cal.toml"
    r = invoke(*args, "-o", str(out))
    assert r.exit_code == 2, r.output
    assert message in r.output
    assert "Traceback" not in r.output and "rig:" not in r.output  # the rig was never opened
    assert len(r.output.strip().splitlines()) == 1, r.output
    assert not out.exists()


def test_a_good_set_reaches_the_procedure(tmp_path):
    out = tmp_path / "cal.toml"
    r = invoke(
        "-s", "q1", "-o", str(out), "--set", "q1.angles=[0.6, 1.0, 1.4]", "--set", "q1.samples=50",
        "--set", "F1.repeats=3",
    )  # fmt: skip
    assert r.exit_code == 0, r.output
    # a setting for a procedure this calibration does not run is said (it was taken silently)
    assert "not used: --set F1.repeats: this calibration runs q1 (--signals chooses)" in r.output
    report = json.loads(Path(f"{out}.report.json").read_text())
    assert len(report["signals"]["q1"]["fit_points"]) == 3


def test_the_keys_are_the_procedures_fields_and_every_default_passes_its_own_check():
    """The settable keys come from the dataclasses; no default breaks the bounds it declares."""
    for proc in default_procedures(["zero", *PROCEDURES]):
        signal = proc.signal
        opts = options(signal)
        names = {f.name for f in fields(proc)} - set(Procedure.__annotations__)
        assert set(opts) == names - set(PROCEDURES.get(signal, (None, {}))[1])
        for key, hint in opts.items():
            check_value(hint, getattr(proc, key))


def test_check_option_converts_a_list_and_default_procedures_checks_too():
    assert check_option("q2", "angles", [0.5, 1, 1.5]) == (0.5, 1.0, 1.5)
    with pytest.raises(ValueError, match=r"F1\.repeats = -5 must be an integer >= 1"):
        default_procedures(["F1"], overrides={"F1": {"repeats": -5}})


@pytest.mark.parametrize(
    ("where", "message"),
    [
        ("no/dir/cal.toml", "--out: cannot write {out}: the directory {parent} does not exist"),
        ("a-dir", "--out: cannot write {out}: it is a directory"),
        ("a-file/cal.toml", "--out: cannot write {out}: {parent} is not a directory"),
    ],
    ids=["missing-directory", "a-directory", "parent-is-a-file"],
)
def test_an_out_that_cannot_be_written_is_refused_before_anything_runs(tmp_path, where, message):
    (tmp_path / "a-dir").mkdir()
    (tmp_path / "a-file").write_text("")
    out = tmp_path / where
    r = invoke("-s", "q1", "-o", str(out))
    assert r.exit_code == 2, r.output
    assert message.format(out=out, parent=out.parent) in r.output, r.output
    assert "rig:" not in r.output  # the rig was never opened
    assert len(r.output.strip().splitlines()) == 1, r.output
    assert not (tmp_path / "no").exists()  # no directory is made
    assert (tmp_path / "a-dir").is_dir() and not any((tmp_path / "a-dir").iterdir())


def test_an_existing_out_file_is_kept_unless_overwrite(tmp_path):
    """As ``rig run`` keeps a recorded run: an existing calibration file is refused up front
    (exit 2, one line) and left as it is; ``--overwrite`` replaces it and its report."""
    out = tmp_path / "cal.toml"
    out.write_text("# the previous calibration\n")
    r = invoke("-s", "q1", "-o", str(out))
    assert r.exit_code == 2, r.output
    assert f"--out: {out} exists already; nothing is overwritten" in r.output
    assert "--overwrite" in r.output and "rig:" not in r.output
    assert len(r.output.strip().splitlines()) == 1, r.output
    assert out.read_text() == "# the previous calibration\n"
    assert not (tmp_path / "cal.toml.report.json").exists()

    r = invoke("-s", "q1", "-o", str(out), "--overwrite")
    assert r.exit_code == 0, r.output
    assert "format_version = 1" in out.read_text()
    assert json.loads((tmp_path / "cal.toml.report.json").read_text())["ok"] is True
