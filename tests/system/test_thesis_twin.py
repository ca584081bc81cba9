"""The default virtual rig as a twin of the thesis's rig (issue 11; Lanzon 1997 Chapter 5).

The default rig (virtual_hw/rig_default.toml) is the one identified from the thesis's Figs. 5.5
and 5.6 (rig.studies.identify against rig/thesis/features.toml). In lockstep, the default
250 Hz experiment (Appendix D, nominal constants, 25 s) must finish for every seed, each seed's
first-contact peak, contact-force mean and std, and tracking errors within the feature table's
tolerances (the table's ``acceptance = true`` features).

CI runs seeds 0-3 (about 4 x 3 s); ``THESIS_TWIN_SEEDS=20`` runs 0-19 (the acceptance of issue
11, the README gives that table as measured). Lockstep runs are deterministic for a seed, so
nothing here depends on the machine's speed.
"""

from __future__ import annotations

import os

import pytest

from rig.results.report import run_and_report
from rig.results.thesis_compare import compare, comparison_table, load_features, run_values
from rig.run.experiment import resolve_config

pytestmark = pytest.mark.slow

SEEDS = range(int(os.environ.get("THESIS_TWIN_SEEDS", "4")))


def _run(tmp_path, seed: int, rate: int = 250):
    cfg = resolve_config(
        None,
        ["telemetry.enabled=false", "timing.sched_fifo=false", "timing.mlockall=false"],
        backend="sim",
        mode="lockstep",
        rate=rate,
        duration=25.0,
        seed=seed,
    )
    out = tmp_path / f"seed{seed}-{rate}"
    m = run_and_report(cfg, out, status=False, figures=False, loop_process=False)
    return m, out


@pytest.mark.parametrize("seed", SEEDS)
def test_every_seed_finishes_the_250hz_experiment_within_the_thesis_tolerances(tmp_path, seed):
    m, out = _run(tmp_path, seed)
    assert m["stop_reason"] == "end", m
    values, _, _ = run_values(out)
    feats = load_features()
    rows = [r for r in compare(values, feats) if feats[r["feature"]].acceptance]
    assert {r["feature"] for r in rows} == {
        "force_first_peak_N",
        "force_adapted_mean_N",
        "force_adapted_std_N",
        "tracking_rms_x1_m",
        "tracking_rms_x2_m",
    }
    bad = [r for r in rows if not r["within"]]
    assert not bad, comparison_table(rows)
