"""``rig simulate ch4``: the Section 4.3 acceptance (run once, 40 s, theta_hat(0) = 1e-8)."""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path

import pytest

from rig.config import load_config
from rig.thesis import chapter4

pytestmark = pytest.mark.slow


def _config(*overrides: str) -> chapter4.Config:
    path = Path(str(resources.files("rig") / "scenarios" / chapter4.DEFAULT_CONFIG))
    return load_config(chapter4.Config, path, list(overrides))


@pytest.fixture(scope="module")
def ch4(tmp_path_factory):
    d = tmp_path_factory.mktemp("ch4")
    return chapter4.run(_config(), d, lambda f, s: None), d


def test_defaults_are_appendix_c(ch4):
    cfg = _config()
    p = cfg.controller
    assert (p.F_d, p.rho, p.gamma, p.theta_hat0, cfg.plant.k, cfg.duration) == (
        -10.0, 20.0, 1.2e-11, 1e-8, 1e7, 40.0,
    )  # fmt: skip
    assert not p.projection and p.adaptation == "sum"


def test_free_motion_tracking_error_of_order_1e4_m(ch4):
    m, _ = ch4
    for i in range(2):
        assert m["free_motion_s"][i] > 5.0
        assert m["tracking_rms_m"][i] < 1e-4
        assert m["tracking_max_m"][i] < 5e-4  # away from impacts
        assert m["tracking_max_coupled_m"][i] < 1e-3  # the other axis hitting/leaving: spikes


def test_k_hat_within_5_percent_by_30_s(ch4):
    m, _ = ch4
    assert m["k_hat_settle_s"] is not None and m["k_hat_settle_s"] <= 30.0
    assert abs(m["k_hat_final_error_pct"]) < 1.0


def test_force_after_k_hat_converged(ch4):
    m, _ = ch4
    conv = [imp for imp in m["impacts"] if imp["after_k_hat_converged"]]
    assert {imp["axis"] for imp in conv} == {1, 2}
    for i in range(2):
        assert m["force_overshoot_converged_pct"][i] <= 1.0
        assert m["force_max_error_converged_N"][i] <= 0.1
        assert m["force_max_error_converged_coupled_N"][i] <= 0.15


def test_control_input_continuous_without_chattering(ch4):
    m, _ = ch4
    for i in range(2):
        assert m["u_max_step"][i] < 3.0
        assert m["u_reversals_per_s"][i] < 20.0


def test_figures_and_json(ch4):
    m, d = ch4
    for name in m["figures"]:
        assert (d / name).stat().st_size > 10_000
    json.dumps(m)


def test_select_adaptation_also_converges(tmp_path):
    """The flip-flop of Fig. C.4 (one axis's term at a time) converges more slowly."""
    m = chapter4.run(
        _config("adaptation=select", "duration=24", "figures=false"), tmp_path, lambda f, s: None
    )
    assert m["k_hat_settle_s"] is not None and m["k_hat_settle_s"] < 24.0
    assert max(m["tracking_max_m"]) < 5e-4


def test_the_summary_says_which_claims_of_the_thesis_hold(ch4):
    """Section 4.3's measurable claims beside the run's numbers, in metrics.json and as the
    summary's last line; a claim not held reads NO (here the force overshoot, 0.75-0.85 %
    against the thesis's < 0.5 %, and k_hat within 5 % of k after 9.3 s, not about 25 s)."""
    m, _ = ch4
    v = m["against_thesis"]
    assert set(v) == {"tracking_max_m", "k_hat_settle_s", "force_overshoot_pct"}
    assert v["tracking_max_m"]["held"] is True
    assert v["tracking_max_m"]["here"] == max(m["tracking_max_m"])
    assert v["force_overshoot_pct"]["held"] == (max(m["force_overshoot_pct"]) < 0.5)
    assert v["k_hat_settle_s"]["held"] == (18.75 <= m["k_hat_settle_s"] <= 31.25)
    line = chapter4.summary(m).splitlines()[-1]
    assert line.startswith("  against the thesis: tracking max ")
    assert ("NO" in line) == (not all(c["held"] for c in v.values()))
    json.dumps(m, allow_nan=False)  # metrics.json stays plain JSON
