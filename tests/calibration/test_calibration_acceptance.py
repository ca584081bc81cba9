"""Acceptance: calibrate a badly calibrated virtual rig, then run the experiment with it.

The rig is ``virtual_hw/rig_off_nominal.toml``, passed explicitly (the DEFAULT virtual rig's
sensors are Appendix D's nominal constants, so it needs no calibration): its true sensor gains and
offsets are off nominal by several percent (the gauge gain by 8 %, the pots and tachos by 3-5 %
with offsets), its motors by 4-5 %. ``rig calibrate`` with the scripted operator, full default
procedures, must recover every sensor gain within 1 % and every offset within 0.01 rad,
0.02 rad/s or 0.05 N of the rig's true values (``VirtualRig.sensors``). The motor ratios are
measured through the gauge, whose reading of each contact is off by up to +-10 % (Chapter 5.3):
their accuracy is bounded by that unrepeatability over the number of contacts, so they must lie
within 3 sigma of the uncertainty the calibration states, and that uncertainty must be at most 1 %.

Then a 1 kHz lockstep run of the thesis experiment with that calibration must have a mean
contact-force error at least three times smaller than the same run (same off-nominal rig) with
the nominal constants, and hold F_d = -3 N within +-0.1 N on average after the first impact.
"Error" is judged against what a perfectly calibrated gauge would read (the logged gauge volts
through the rig's true scaling), and also as the run's own metrics.json reports it.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from drivers.calibration_file import load_calibration

pytestmark = pytest.mark.slow

SEED = 1
#: the shipped off-nominal rig (gauge +8 %, pots/tachos 3-5 % with offsets, motors 4-5 %)
RIG_TOML = Path(str(resources.files("virtual_hw") / "rig_off_nominal.toml"))
OFFSET_TOL = {"F1": 0.05, "q1": 0.01, "q2": 0.01, "q1_dot": 0.02, "q2_dot": 0.02}


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


def start_rig(log: Path, *args: str) -> subprocess.Popen:
    """``python -m rig.cli ARGS`` in the background, its output to ``log``."""
    cmd = [sys.executable, "-m", "rig.cli", *args]
    with open(log, "wb") as fh:  # the child keeps its own descriptor
        return subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT)


def finish(proc: subprocess.Popen, log: Path, timeout: float = 600) -> subprocess.CompletedProcess:
    """Wait for a :func:`start_rig` process (stopped with a timeout whatever happens)."""
    try:
        proc.wait(timeout)
    finally:
        _stop(proc)
    return subprocess.CompletedProcess(proc.args, proc.returncode, log.read_text(), None)


def rig(log: Path, *args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return finish(start_rig(log, *args), log, timeout)


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("acceptance")


@pytest.fixture(scope="module")
def truth():
    from virtual_hw.config import load_rig_config
    from virtual_hw.rig import VirtualRig

    vr = VirtualRig(load_rig_config(RIG_TOML), seed=SEED)
    m = vr.config.motors
    ratios = {f"tau{i + 1}": m.v_tau_ratio[i] / (1 + m.gain_error[i]) for i in range(2)}
    return vr.sensors.true_scaling(), ratios


def run_args(work: Path, label: str, *extra: str) -> list[str]:
    """``rig run`` of the thesis experiment, 1 kHz lockstep, on the off-nominal rig (its rig id:
    a calibration file is refused by a run on another rig)."""
    return [
        "run", "--backend", "sim", "--mode", "lockstep", "--rate", "1000",
        "--virtual-config", str(RIG_TOML), "--seed", str(SEED), "--set", "run.rig_id=off-nominal",
        "--no-figures", "-q", "-o", str(work / f"run-{label}"), *extra,
    ]  # fmt: skip


@pytest.fixture(scope="module")
def nominal_run(work):
    """The run with the nominal constants needs no calibration: it is started at once and runs
    (its own process, the machine's other core) while the calibration does; stopped at the end
    of the module whatever happens."""
    log = work / "run-nominal.log"
    proc = start_rig(log, *run_args(work, "nominal"))
    try:
        yield proc, log
    finally:
        _stop(proc)


@pytest.fixture(scope="module")
def calibration_file(work, nominal_run) -> Path:  # nominal_run: started first, runs alongside
    out = work / "cal.toml"
    r = rig(
        work / "calibrate.log",
        "calibrate", "--backend", "sim", "--virtual-config", str(RIG_TOML),
        "--seed", str(SEED), "--rig-id", "off-nominal", "-o", str(out),
    )  # fmt: skip
    print(r.stdout)
    assert r.returncode == 0, r.stdout
    return out


def test_scripted_calibration_recovers_the_true_scaling(calibration_file, truth):
    sensors, ratios = truth
    cal = load_calibration(calibration_file)
    report = json.loads(calibration_file.with_name("cal.toml.report.json").read_text())
    lines = []
    for name, (g, o) in sensors.items():
        sig = getattr(cal.signals, name)
        gain_err = sig.gain / g - 1
        lines.append(f"{name}: gain {100 * gain_err:+.3f} %, offset {sig.offset - o:+.4f}")
        assert abs(gain_err) < 0.01, lines[-1]
        assert abs(sig.offset - o) < OFFSET_TOL[name], lines[-1]
    for name, true_ratio in ratios.items():
        sig = getattr(cal.signals, name)
        sigma = report["signals"][name]["gain_rel_stderr"]
        err = sig.gain / true_ratio - 1
        lines.append(f"{name}: ratio {100 * err:+.3f} % (stated 1 sigma {100 * sigma:.2f} %)")
        assert sigma <= 0.01, lines[-1]
        assert abs(err) < 3 * sigma, lines[-1]
    print("\n".join(lines))
    assert cal.rig_id == "off-nominal"
    assert set(report["ad_zero"]) == {"F1", "q1", "q1_dot", "q2", "q2_dot"}


def _true_force_error(run_dir: Path, gauge: tuple[float, float]) -> tuple[float, float]:
    """Mean contact-force error of a run against a perfectly calibrated gauge, and the mean
    force after the first impact that gauge reads."""
    from rig.results.metrics import compute_metrics
    from rig.run.runlog_reader import read_run

    data = read_run(run_dir)
    cols = dict(data.columns)
    g, o = gauge
    cols["measurement.F1"] = g * np.asarray(cols["ad_volts.F1"], dtype=float) + o
    m = compute_metrics(cols, F_d=-3.0, rate_hz=1000.0, mode="lockstep")
    return abs(float(m["force_mean_error_N"])), float(m["force_adapted_mean_N"])


def test_calibrated_run_has_a_three_times_smaller_force_error(
    work, nominal_run, calibration_file, truth
):
    sensors, _ = truth
    results = {}
    for label in ("nominal", "calibrated"):
        out = work / f"run-{label}"
        if label == "nominal":  # started before the calibration, see nominal_run
            r = finish(*nominal_run)
        else:
            args = run_args(work, label, "--calibration", str(calibration_file))
            r = rig(work / f"run-{label}.log", *args)
        assert r.returncode == 0, r.stdout
        metrics = json.loads((out / "metrics.json").read_text())
        true_err, true_mean = _true_force_error(out, sensors["F1"])
        results[label] = (
            true_err,
            abs(metrics["force_mean_error_N"]),
            true_mean,
            metrics["force_adapted_mean_N"],
        )
    nom, cal = results["nominal"], results["calibrated"]
    (true_nom, meas_nom, _, _), (true_cal, meas_cal, true_mean_cal, meas_mean_cal) = nom, cal
    print(
        f"mean |F - F_d| vs a true gauge: nominal {true_nom:.3f} N, calibrated {true_cal:.3f} N, "
        f"ratio {true_nom / true_cal:.1f}; as measured: {meas_nom:.3f} N / {meas_cal:.3f} N; "
        f"calibrated mean F after the first impact {meas_mean_cal:.3f} N "
        f"({true_mean_cal:.3f} N by a true gauge)"
    )
    assert math.isfinite(true_cal) and true_nom >= 3 * true_cal
    assert meas_nom >= 3 * meas_cal
    # the calibrated run holds the thesis's force: -3 N +- 0.1 N on average after the first impact
    assert abs(meas_mean_cal - (-3.0)) <= 0.1, cal
    assert abs(true_mean_cal - (-3.0)) <= 0.1, cal
