"""``rig calibrate`` end to end: the file it writes, what it refuses, the virtual rig process."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import pytest
from typer.testing import CliRunner

from drivers.calibration_file import load_calibration
from rig.cli import app

VR_TOML = """
[sensors.F1]
gain_error = 0.08
offset_error = 0.1
[sensors.q1]
gain_error = -0.04
offset_error = 0.03
[sensors.q2]
gain_error = 0.03
offset_error = -0.02
[sensors.q1_dot]
gain_error = 0.05
offset_error = 0.02
[sensors.q2_dot]
gain_error = -0.05
offset_error = -0.015
"""


@pytest.fixture
def vr_config(tmp_path: Path) -> Path:
    p = tmp_path / "rig.toml"
    p.write_text(VR_TOML)
    return p


def true_scaling(path: Path, seed: int = 1) -> dict[str, tuple[float, float]]:
    from virtual_hw.config import load_rig_config
    from virtual_hw.rig import VirtualRig

    return VirtualRig(load_rig_config(path), seed=seed).sensors.true_scaling()


def invoke(*args: str):
    return CliRunner().invoke(app, ["calibrate", *args], catch_exceptions=False)


def test_calibrate_sim_writes_a_loadable_file_with_the_true_scaling(tmp_path, vr_config):
    out = tmp_path / "cal.toml"
    r = invoke(
        "--backend", "sim", "--virtual-config", str(vr_config), "-s", "q1,q2", "-o", str(out)
    )
    assert r.exit_code == 0, r.output
    cal = load_calibration(out)
    truth = true_scaling(vr_config)
    for s in ("q1", "q2"):
        sig = getattr(cal.signals, s)
        assert sig.gain == pytest.approx(truth[s][0], rel=1e-3)
        assert abs(sig.offset - truth[s][1]) < 0.002
        assert "known angles" in sig.method
    assert cal.signals.F1.gain == 9.0 and "thesis default" in cal.signals.F1.method
    assert cal.operator == "scripted operator" and cal.rig_id == "virtual"
    report = json.loads((tmp_path / "cal.toml.report.json").read_text())
    assert report["content_hash"] == cal.content_hash
    assert len(report["signals"]["q1"]["fit_points"]) == 6


def test_failed_tolerance_writes_nothing_and_says_why(tmp_path, vr_config):
    out = tmp_path / "cal.toml"
    r = invoke(
        "--backend", "sim", "--virtual-config", str(vr_config), "-s", "F1", "-o", str(out),
        "--set", "F1.repeats=1", "--set", "F1.repeat_count=3",
    )  # fmt: skip
    assert r.exit_code == 1
    assert not out.exists()
    assert "NOT written" in r.output and "F1: gain uncertainty" in r.output


def test_base_file_keeps_the_signals_not_recalibrated(tmp_path, vr_config):
    first = tmp_path / "a.toml"
    assert invoke("--backend", "sim", "-s", "q1", "-o", str(first)).exit_code == 0
    second = tmp_path / "b.toml"
    r = invoke(
        "--backend", "sim", "--virtual-config", str(vr_config), "-s", "q2", "--base", str(first),
        "-o", str(second),
    )  # fmt: skip
    assert r.exit_code == 0, r.output
    a, b = load_calibration(first), load_calibration(second)
    assert b.signals.q1 == a.signals.q1
    assert b.signals.q2.gain != a.signals.q2.gain


def test_a_base_file_of_another_rig_is_refused(tmp_path):
    """``--base`` of rig 'arm-2' for a calibration of another rig (``--rig-id``, default
    virtual) used to merge arm-2's other signals into that rig's file without a word (with no
    ``--rig-id`` the file even took arm-2's id for signals measured on the virtual rig). It is
    refused before anything runs; ``--rig-id arm-2`` says that this is that rig."""
    first = tmp_path / "a.toml"
    made = invoke("--backend", "sim", "-s", "q1", "--rig-id", "arm-2", "-o", str(first))
    assert made.exit_code == 0, made.output
    out = tmp_path / "b.toml"
    for other in (["--rig-id", "arm-1"], []):
        r = invoke("--backend", "sim", "-s", "q2", "--base", str(first), *other, "-o", str(out))
        assert r.exit_code == 2, r.output
        said = " ".join(r.output.split())
        rig = other[1] if other else "virtual"
        assert f"is of rig 'arm-2', this calibration is of rig '{rig}'" in said
        assert not out.exists()
    r = invoke("--backend", "sim", "-s", "q2", "--base", str(first), "--rig-id", "arm-2",
               "-o", str(out))  # fmt: skip
    assert r.exit_code == 0, r.output
    assert load_calibration(out).rig_id == "arm-2"


def _valid_text(tmp_path: Path) -> str:
    out = tmp_path / "ok.toml"
    assert invoke("--backend", "sim", "-s", "q1", "-o", str(out)).exit_code == 0
    return out.read_text()


@pytest.mark.parametrize(
    ("mutate", "field"),
    [
        (lambda t: t.replace("[signals.tau2]", "[ignored_tau2]"), "signals"),
        (lambda t: t.replace("gain = 9.0", "gain = -9.0"), "signals.F1.gain"),
        (lambda t: t.replace('unit = "N/V"', 'unit = "V/N"'), "signals.F1.unit"),
        (lambda t: t + "\n[[[ broken\n", "not valid TOML"),
    ],
    ids=["missing-signal", "negative-gain", "wrong-unit", "broken-toml"],
)
def test_bad_calibration_file_is_refused_naming_the_field(tmp_path, mutate, field):
    bad = tmp_path / "bad.toml"
    bad.write_text(mutate(_valid_text(tmp_path)))
    r = invoke("--backend", "sim", "-s", "q1", "--base", str(bad), "-o", str(tmp_path / "x.toml"))
    assert r.exit_code == 2
    assert field in r.output
    assert not (tmp_path / "x.toml").exists()


@pytest.mark.parametrize(
    ("mutate", "field"),
    [
        (lambda t: t.replace("[signals.q2]", "[ignored_q2]"), "signals.q2"),
        (lambda t: t.replace("gain = 9.0", "gain = 0.0"), "signals.F1.gain"),
        (lambda t: t.replace('unit = "rad/V"', 'unit = "deg/V"', 1), "signals.q1.unit"),
        (lambda t: t.replace("[signals.F1]", "[signals.F1"), "not valid TOML"),
    ],
    ids=["missing-signal", "zero-gain", "wrong-unit", "broken-toml"],
)
def test_rig_run_refuses_a_bad_calibration_file_naming_the_field(tmp_path, mutate, field):
    """End to end through `rig run --calibration` (stream E's loop, stream C's loader)."""
    import subprocess
    import sys

    bad = tmp_path / "bad.toml"
    bad.write_text(mutate(_valid_text(tmp_path)))
    cmd = [
        sys.executable, "-m", "rig.cli", "run", "--backend", "sim", "--mode", "lockstep",
        "--duration", "0.1", "--calibration", str(bad), "-q", "--no-figures",
        "-o", str(tmp_path / "run"),
    ]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        out, _ = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
    assert proc.returncode != 0
    assert field in " ".join(out.split()), out


def test_unknown_signal_is_a_usage_error(tmp_path):
    r = invoke("--backend", "sim", "-s", "q3", "-o", str(tmp_path / "x.toml"))
    assert r.exit_code == 2 and "unknown signal" in r.output


@pytest.mark.parametrize("transport", ["can", "zenoh"])
def test_calibrate_against_a_virtual_rig_process(tmp_path, vr_config, transport):
    """`rig calibrate` starts virtual-hw as its own process (like `rig run`), calibrates
    through the drivers only, and stops it."""
    out = tmp_path / "cal.toml"
    r = invoke(
        "--transport", transport, "--virtual-config", str(vr_config), "-s", "q1,q2_dot",
        "-o", str(out), "--set", "q2_dot.rates=[1.0,-1.0,2.0,-2.0]",
    )  # fmt: skip
    assert r.exit_code == 0, r.output
    cal = load_calibration(out)
    truth = true_scaling(vr_config)
    assert cal.signals.q1.gain == pytest.approx(truth["q1"][0], rel=1e-3)
    assert cal.signals.q2_dot.gain == pytest.approx(truth["q2_dot"][0], rel=3e-3)
    assert abs(cal.signals.q2_dot.offset - truth["q2_dot"][1]) < 0.02
    with open(out, "rb") as fh:
        assert tomllib.load(fh)["format_version"] == 1


def _interrupted(cmd: list[str], when: str, env: dict[str, str], wait_s: float) -> tuple[int, str]:
    """Run ``cmd``, SIGINT it once a line starts with or holds ``when``; (exit status, output).
    The process is killed at the end whatever happens."""
    import signal
    import subprocess
    import threading

    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env
    )
    lines: list[str] = []
    seen = threading.Event()

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.append(line)
            if when in line:
                seen.set()

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        assert seen.wait(wait_s), "".join(lines)
        proc.send_signal(signal.SIGINT)
        proc.wait(60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
    reader.join(5)
    return proc.returncode, "".join(lines)


def test_sigint_stops_the_calibration_zeroes_the_outputs_and_writes_nothing(tmp_path):
    """Ctrl-C (or SIGTERM) is taken by a sigwait thread, not a Python handler (a handler inside
    the Zenoh bus's queue wait can hang CPython 3.11): the procedure stops at the next exchange,
    the outputs go to 0 V, the virtual rig process is stopped, nothing is written, exit 4."""
    import os
    import sys

    out = tmp_path / "cal.toml"
    cmd = [sys.executable, "-m", "rig.cli", "calibrate", "-s", "F1", "-o", str(out)]
    # the rig process is up and the gauge procedure has started (it presses for ~25 s)
    code, text = _interrupted(cmd, "Strain gauge", dict(os.environ, PYTHONUNBUFFERED="1"), 60)
    assert code == 4, text
    assert "aborted (SIGINT)" in text and "outputs at 0 V" in text
    assert not out.exists()


def test_sigint_stops_an_in_process_sim_calibration_like_a_rig_process_one(tmp_path):
    """With ``--backend sim`` the rig runs in this process and numpy's BLAS worker threads,
    started on import before the stop signals are blocked, may be handed the SIGINT: it still
    stops the calibration in order (outputs at 0 V, nothing written, exit 4), not with
    ``KeyboardInterrupt``. OPENBLAS_NUM_THREADS=2 makes such a worker exist on any machine."""
    import os
    import sys

    out = tmp_path / "cal.toml"
    # many presses: the gauge procedure is still running when the signal comes, however fast
    cmd = [
        sys.executable, "-m", "rig.cli", "calibrate", "--backend", "sim", "-s", "F1",
        "--set", "F1.repeats=5000", "-o", str(out),
    ]  # fmt: skip
    env = dict(os.environ, PYTHONUNBUFFERED="1", OPENBLAS_NUM_THREADS="2")
    code, text = _interrupted(cmd, "calibrate F1", env, 120)
    assert code == 4, text
    assert "aborted (SIGINT): stopped by a signal: outputs at 0 V; nothing written" in text, text
    assert not out.exists() and not (tmp_path / "cal.toml.report.json").exists()


def test_the_printed_hashes_are_the_files_sha256sum_and_the_labelled_content_hash(tmp_path):
    """The output line gives the file's own sha256 (what ``sha256sum`` prints, and what a run
    records as ``calibration_file_sha256``) and, labelled as such, the canonical-JSON content
    hash that a run records as ``calibration_hash``; the report holds both."""
    import hashlib

    from rig.run.supervise import _file_sha256

    out = tmp_path / "cal.toml"
    r = invoke("--backend", "sim", "-s", "q1", "-o", str(out))
    assert r.exit_code == 0, r.output
    digest = hashlib.sha256(out.read_bytes()).hexdigest()
    cal = load_calibration(out)
    assert cal.content_hash != f"sha256:{digest}"  # two different hashes: both must be named
    line = next(ln for ln in r.output.splitlines() if ln.startswith("wrote "))
    assert f"sha256sum {digest}" in line, line
    assert f"content hash, canonical JSON, as runs record it: {cal.content_hash}" in line, line
    report = json.loads((tmp_path / "cal.toml.report.json").read_text())
    assert report["file_sha256"] == f"sha256:{digest}" == _file_sha256(str(out))
    assert report["content_hash"] == cal.content_hash


@pytest.mark.parametrize("backend", ["can", "sim"])
def test_a_bad_virtual_rig_file_is_refused_before_anything_starts(tmp_path, backend):
    """A virtual rig TOML with a misspelt key (or no such file) used to start a rig that exited
    at once, and the calibration then waited 5 s for it and blamed a rig that never answered
    (exit 3). It is refused first, naming the file and the key, exit 2, as ``rig run`` does."""
    typo = tmp_path / "typo.toml"
    typo.write_text("[wall]\nstifness = 1e4\n")
    out = tmp_path / "cal.toml"
    for given, why in ((typo, "wall.stifness = 10000.0: unknown key"),
                       (tmp_path / "none.toml", "does not exist")):  # fmt: skip
        r = invoke("--backend", backend, "--virtual-config", str(given), "-o", str(out))
        assert r.exit_code == 2, r.output
        said = " ".join(r.output.split())
        assert "config error:" in said and why in said and "no rig" not in said
        assert not out.exists()
