"""``rig simulate ch3 --stage 1|2|3``: the Section 3.1-3.3 behaviour (each stage run once)."""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path

import pytest

from rig.config import load_config
from rig.thesis import chapter3


def _config(*overrides: str) -> chapter3.Config:
    path = Path(str(resources.files("rig") / "scenarios" / chapter3.DEFAULT_CONFIG))
    return load_config(chapter3.Config, path, list(overrides))


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Metrics of the three stages (figures written for stage 3 only)."""
    out = {}
    for stage in (1, 2, 3):
        d = tmp_path_factory.mktemp(f"ch3s{stage}")
        cfg = _config(f"stage={stage}", f"figures={'true' if stage == 3 else 'false'}")
        out[stage] = (chapter3.run(cfg, d, lambda f, s: None), d)
    return out


@pytest.mark.parametrize("stage", [1, 2, 3])
def test_tracking_error_of_order_1e4_m(runs, stage):
    m, _ = runs[stage]
    assert m["free_motion_s"][0] > 5.0
    assert m["tracking_rms_m"][0] < 1.5e-4
    assert m["tracking_max_m"][0] < 5e-4


@pytest.mark.parametrize("stage", [1, 2, 3])
def test_control_input_is_smooth(runs, stage):
    m, _ = runs[stage]
    assert m["u_max_abs"][0] < 20.0  # the impact decelerations, Fig. 3.13(a): about -10
    assert m["u_max_step"][0] < 3.0  # no jump: at most a few m/s^2 change in 1 ms
    assert m["u_reversals_per_s"][0] < 20.0  # no chattering (that would be hundreds per s)


@pytest.mark.parametrize("stage", [1, 2])
def test_known_k_force_settles_at_F_d(runs, stage):
    m, _ = runs[stage]
    assert len(m["impacts"]) >= 2
    assert m["k_hat_final"] == pytest.approx(1e7)
    assert abs(m["force_mean_error_N"][0]) < 0.01
    assert m["force_max_error_N"][0] < 0.05
    assert m["force_overshoot_pct"][0] < 1.0


def test_unknown_k_adapts_and_force_settles(runs):
    m, d = runs[3]
    assert m["k_hat_settle_s"] is not None and m["k_hat_settle_s"] < 30.0
    assert abs(m["k_hat_final_error_pct"]) < 1.0
    assert m["force_max_error_converged_N"][0] < 0.1
    assert m["force_overshoot_converged_pct"][0] < 1.0
    # k_hat starts at 1e8 and only moves in contact: the first impact sees the initial guess
    first = m["impacts"][0]
    assert first["k_hat"] == pytest.approx(1e8, rel=1e-6)
    for name in m["figures"]:
        assert (d / name).stat().st_size > 10_000
    json.dumps(m)


def test_stage_controllers():
    p1, known1 = chapter3.stage_controller(_config("stage=1"))
    p2, known2 = chapter3.stage_controller(_config("stage=2"))
    p3, known3 = chapter3.stage_controller(_config("stage=3"))
    assert known1 and not known2 and not known3
    assert p1.V == [[1.0]] and p2.V == [[1.1]]
    assert p1.adaptation == p2.adaptation == "off" and p3.adaptation == "sum"
    assert p1.theta_hat0 == p2.theta_hat0 == pytest.approx(1e-7) and p3.theta_hat0 == 1e-8
    assert p2.phi_p0 / p2.theta_hat0 == pytest.approx(p3.phi_p0 / p3.theta_hat0)


def test_cli_writes_metrics_and_figures(tmp_path):
    from typer.testing import CliRunner

    from rig.cli import app

    out = tmp_path / "s1"
    args = ["simulate", "ch3", "--stage", "1", "--set", "duration=6", "--out", str(out)]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    m = json.loads((out / "metrics.json").read_text())
    assert m["stage"] == 1 and m["duration_s"] == 6
    assert {"fig3_11.png", "fig3_12.png", "fig3_13.png"} <= {p.name for p in out.iterdir()}
    assert "stage = 1" in (out / "config.toml").read_text()
