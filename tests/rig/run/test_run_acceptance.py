"""The thesis experiment end to end, lockstep so the numbers are exact.

* 1 kHz lockstep, 25 s, the Appendix D experiment against the DEFAULT virtual rig (seed 1, the
  wall identified from the thesis's figures, 1e3 N/m; issue 11) with Appendix D's NOMINAL
  constants (no calibration file): after the first impact the contact force averages F_d = -3 N
  within +-0.1 N with a standard deviation of at most 0.3 N, the free-motion tracking error
  stays below 1 mm and k_hat finds the wall.
* 250 Hz lockstep (the thesis's rate), same rig and constants: stable for the whole 25 s
  (tests/system/test_thesis_twin.py holds it to the thesis's features for every seed).
* The same experiment over Zenoh, over udp_multicast and in-process (``sim``) gives the same
  samples, and a lockstep run repeats bit for bit for a seed.

Why no calibration: the default virtual rig's true sensor gains and offsets equal Appendix D's
nominal constants (virtual_hw/config.py, ``SensorsConfig``): the thesis's constants were its
rig's calibration. The loop is sensitive to that (at 1e3 N/m the 3 N target penetration is
3 mm, at 1e4 N/m 0.3 mm, and 0.1 % of potentiometer gain error moves x1 by ~0.15 mm); a rig
whose sensors are off nominal needs ``rig calibrate`` first
(tests/calibration/test_calibration_acceptance.py, virtual_hw/rig_off_nominal.toml).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from drivers.host.processes import stop_process
from rig.results.report import run_and_report
from rig.run.experiment import resolve_config
from rig.run.runlog_reader import read_run
from virtual_hw.config import VirtualRigConfig

pytestmark = pytest.mark.slow


def _thesis_run(tmp_path, rate: int):
    """25 s lockstep run of the Appendix D experiment: default rig, seed 1, nominal constants."""
    cfg = resolve_config(
        None,
        ["telemetry.enabled=false"],
        backend="sim",
        mode="lockstep",
        rate=rate,
        duration=25.0,
        seed=1,
    )
    return run_and_report(cfg, tmp_path / f"run-{rate}", figures=False)


_BACKGROUND = """
import sys
from pathlib import Path
sys.path.insert(0, sys.argv[1])
from test_run_acceptance import _thesis_run
for rate in (1000, 250):
    _thesis_run(Path(sys.argv[2]), rate)
"""


@pytest.fixture(scope="module")
def thesis_runs(background_thesis_runs):
    """``thesis_runs(rate)`` -> the metrics of that 25 s run (see background_thesis_runs)."""
    proc, out, log = background_thesis_runs
    try:
        code = proc.wait(600)
    finally:
        stop_process(proc)
    assert code == 0, log.read_text()
    return lambda rate: json.loads((out / f"run-{rate}" / "metrics.json").read_text())


@pytest.fixture(scope="module", autouse=True)
def background_thesis_runs(tmp_path_factory):
    """The two 25 s thesis runs (1 kHz, then 250 Hz: ``_thesis_run`` in a process of their own)
    need nothing from the other tests, so they start with the module and run on the machine's
    other core while the transport test runs (it comes first in this file). Stopped at the end
    of the module whatever happens."""
    out = tmp_path_factory.mktemp("thesis")
    log = out / "runs.log"
    with open(log, "wb") as fh:
        cmd = [sys.executable, "-c", _BACKGROUND, str(Path(__file__).parent), str(out)]
        proc = subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT)
    try:
        yield proc, out, log
    finally:
        stop_process(proc)


def _lockstep(tmp_path, name: str, **opts):
    cfg = resolve_config(
        None, ["telemetry.enabled=false"], mode="lockstep", rate=1000, duration=1.5, **opts
    )
    m = run_and_report(cfg, tmp_path / name, figures=False)
    assert m["stop_reason"] == "end", m
    return m, read_run(tmp_path / name).columns


def test_transports_give_the_same_run_and_lockstep_repeats_bit_for_bit(tmp_path):
    runs = {
        "sim": _lockstep(tmp_path, "sim", backend="sim"),
        "udp": _lockstep(tmp_path, "udp"),
        "udp-again": _lockstep(tmp_path, "udp-again"),
        "zenoh": _lockstep(tmp_path, "zenoh", transport="zenoh"),
    }
    m_ref, ref = runs["sim"]
    # everything but wall-clock timing and the carrier's sample numbering
    keys = [k for k in ref if not k.startswith("timing.") and k != "hw.seq"]
    assert len(ref["t"]) == 1500 and m_ref["impact_times_s"]  # through the first impact
    for name, (m, cols) in runs.items():
        if m["missed_samples"] == 0:  # every frame arrived: the very same run, bit for bit
            for k in keys:
                assert np.array_equal(ref[k], cols[k], equal_nan=True), f"{name}: {k} differs"
        else:  # a carrier that drops frames (Zenoh uses CongestionControl.DROP): same within noise
            assert name == "zenoh", f"{name} lost {m['missed_samples']} samples in lockstep"
            for key in ("tracking_rms_m", "tracking_max_m"):
                np.testing.assert_allclose(m[key], m_ref[key], rtol=0.25, err_msg=key)
            assert m["force_peak_N"] == pytest.approx(m_ref["force_peak_N"], rel=0.25)
            assert m["impact_times_s"] == pytest.approx(m_ref["impact_times_s"], abs=0.01)
    # udp twice: the determinism of a lockstep run for a seed
    assert runs["udp"][0]["missed_samples"] == runs["udp-again"][0]["missed_samples"] == 0


def test_thesis_experiment_at_1khz_lockstep_meets_the_force_and_tracking_acceptance(thesis_runs):
    m = thesis_runs(1000)
    assert m["stop_reason"] == "end"
    assert m["cycles"] == 25000
    assert len(m["impact_times_s"]) == 6  # one impact per 4 s period
    assert abs(m["force_adapted_mean_N"] - (-3.0)) <= 0.1, m
    assert m["force_adapted_std_N"] <= 0.3, m
    assert max(m["tracking_rms_m"]) < 1e-3
    assert max(m["tracking_max_smoothed_m"]) < 1e-3
    k_wall = VirtualRigConfig().wall.stiffness  # the identified default rig: 1e3 N/m (issue 11)
    assert 0.8 * k_wall < m["k_hat_final"] < 1.2 * k_wall  # the adaptation found the wall
    assert m["missed_samples"] == 0 and m["deadline_misses"] == 0


def test_thesis_experiment_at_250hz_lockstep_stays_stable_for_25s(thesis_runs):
    m = thesis_runs(250)
    assert m["stop_reason"] == "end", m
    assert m["cycles"] == 6250
    assert len(m["impact_times_s"]) == 6
    # a mean force of the right sign and size (the thesis's rate; on the stiff-wall rig,
    # virtual_hw/rig_stiff_wall.toml, it swings by ~+-1.5 N near its stability edge)
    assert -3.5 <= m["force_adapted_mean_N"] <= -1.5, m
    assert m["force_adapted_std_N"] <= 2.5, m
    assert max(m["tracking_rms_m"]) < 1e-3
