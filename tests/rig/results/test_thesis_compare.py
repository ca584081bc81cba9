"""The thesis feature table (rig/thesis/features.toml) and the comparison of a run with it
(rig.results.thesis_compare; `rig report RUN --thesis`)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from rig.results.thesis_compare import (
    Feature,
    compare,
    comparison_table,
    load_features,
    run_features,
)


def test_the_table_says_for_every_feature_where_it_was_read_and_its_tolerance():
    feats = load_features()
    assert len(feats) >= 20
    for name, f in feats.items():
        assert f.low <= f.high, name
        assert f.source and f.how and f.unit, name
        if f.thesis is not None:
            assert f.low <= f.thesis <= f.high, name
    # the ones the acceptance needs (issue 11) and the fit's force features
    for name in ("force_first_peak_N", "force_adapted_mean_N", "force_adapted_std_N",
                 "tracking_rms_x1_m", "tracking_rms_x2_m"):  # fmt: skip
        assert feats[name].acceptance, name
    # Fig. 5.6(e) is drawn on -4..2 N: the first-contact peak lies in [-4, -3] N, read by a
    # gauge whose reading of a contact is within +-10 % (footnote 2 p. 69)
    assert (feats["force_first_peak_N"].low, feats["force_first_peak_N"].high) == (-4.0, -2.7)
    assert feats["force_max_N"].high == 2.0


def test_excess_is_zero_inside_and_counts_interval_widths_outside():
    f = Feature("f", "", -4.0, -3.0, "N", "s", "h", thesis=-3.5)
    assert f.excess(-3.2) == 0.0 and f.within(-3.2)
    assert f.excess(-5.0) == pytest.approx(1.0) and not f.within(-5.0)
    assert f.excess(None) == float("inf") and not f.within(None)
    assert f.target == -3.5
    assert Feature("g", "", 0.0, 2.0, "N", "s", "h").target == 1.0


def _synthetic_run(peak: float = -3.6, ring: float = 0.8):
    """25 s at 250 Hz of the Appendix D circle with one contact from 1.2 s to 2.9 s: F1 peaks
    at ``peak`` at 1.3 s, holds -3 N, and after release swings up to ``ring`` N."""
    t = np.arange(0, 25.0, 0.004)
    w = 2 * np.pi / 4.0
    xr1 = 0.07 * np.sin(w * (t - 1.0))  # enters the wall at 1 s
    F = np.zeros_like(t)
    on = (t >= 1.2) & (t < 2.9)
    F[on] = -3.0
    F[(t >= 1.28) & (t < 1.32)] = peak
    after = (t >= 2.9) & (t < 3.2)
    F[after] = ring * np.exp(-(t[after] - 2.9) / 0.03) * np.cos(2 * np.pi * 10 * (t[after] - 2.9))
    cols = {
        "t": t, "valid": np.ones_like(t), "measurement.F1": F,
        "reference.x_r1": xr1, "reference.x_r1_dot": np.gradient(xr1, t),
        "state.x1": xr1, "state.x2": -0.21 + 0.07 * np.cos(w * t),
        "measurement.q1": np.full_like(t, 1.0), "measurement.q2": np.full_like(t, 1.0),
        "command.u1": np.sin(t), "command.u2": np.cos(t),
        "command.tau1": np.sin(t), "command.tau2": -np.cos(t) * 0.5,
    }  # fmt: skip
    metrics = {"impact_times_s": [1.2], "force_adapted_mean_N": -3.05,
               "force_adapted_std_N": 0.2, "tracking_rms_m": [1e-4, 3e-4]}  # fmt: skip
    return cols, metrics


def test_run_features_measure_the_first_peak_and_the_ringing_after_release():
    cols, metrics = _synthetic_run(peak=-3.6, ring=0.8)
    v = run_features(cols, metrics)
    assert v["force_first_peak_N"] == pytest.approx(-3.6)
    assert v["force_min_N"] == pytest.approx(-3.6)
    assert v["ringing_after_release_N"] == pytest.approx(0.8, abs=1e-9)
    assert v["force_max_N"] == pytest.approx(0.8, abs=1e-9)
    assert v["tracking_rms_x2_m"] == 3e-4
    rows = {r["feature"]: r for r in compare(v)}
    assert rows["force_first_peak_N"]["within"]
    assert rows["force_first_peak_N"]["difference"] == pytest.approx(-0.1)
    assert rows["force_adapted_mean_N"]["difference"] == pytest.approx(-0.05)
    table = comparison_table(list(rows.values()))
    assert "force_first_peak_N" in table and "features within" in table


def test_a_peak_outside_the_thesis_range_is_flagged_with_its_distance():
    cols, metrics = _synthetic_run(peak=-17.0)
    rows = {r["feature"]: r for r in compare(run_features(cols, metrics))}
    assert not rows["force_first_peak_N"]["within"]
    assert rows["force_first_peak_N"]["difference"] == pytest.approx(-13.5)
    assert rows["force_min_N"]["difference"] == pytest.approx(-13.0)  # outside by 13 N


def test_a_feature_the_run_does_not_have_reads_n_a_not_a_failure():
    """A feature a run cannot measure (too short, no contact) is "n/a" in the table and counted
    apart, not a "NO" beside those that were measured outside the thesis's tolerance."""
    cols, metrics = _synthetic_run(peak=-17.0)
    values = run_features(cols, metrics)
    missing = next(k for k, v in values.items() if k != "force_first_peak_N" and v is not None)
    values[missing] = None
    rows = compare(values)
    table = comparison_table(rows).splitlines()
    line = next(ln for ln in table if ln.startswith(missing + " "))
    assert " n/a " in line and " NO " not in line, line
    peak = next(ln for ln in table if ln.startswith("force_first_peak_N "))
    assert " NO " in peak, peak
    assert "(1 n/a: not in this run" in table[-1], table[-1]


@pytest.mark.slow
def test_rig_report_thesis_prints_the_table_and_draws_the_panels(tmp_path):
    from rig.results.report import run_and_report
    from rig.run.experiment import resolve_config

    cfg = resolve_config(None, ["telemetry.enabled=false"], backend="sim", mode="lockstep",
                         rate=250, duration=3.5, seed=0)  # fmt: skip
    out = tmp_path / "run"
    run_and_report(cfg, out, status=False, figures=False, loop_process=False)
    r = subprocess.run([sys.executable, "-m", "rig.cli", "report", str(out), "--thesis"],
                       capture_output=True, text=True, timeout=120)  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert "feature" in r.stdout and "force_first_peak_N" in r.stdout
    assert "features within the thesis's tolerance" in r.stdout
    for name in ("thesis_fig5_5.png", "thesis_fig5_6.png", "thesis_compare.json"):
        assert (out / name).stat().st_size > 0, name
    rows = json.loads((out / "thesis_compare.json").read_text())
    first = next(x for x in rows if x["feature"] == "force_first_peak_N")
    assert first["run"] is not None and first["run"] < -1.0  # it touched the wall
