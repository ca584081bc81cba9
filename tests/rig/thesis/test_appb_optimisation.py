"""rig simulate appB: the Appendix B zeta/omega_n optimisation vs the thesis and brute force."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest
from typer.testing import CliRunner

from rig.cli import app
from rig.config import ConfigError, load_config
from rig.thesis import appendix_b

runner = CliRunner()


def brute_force_points(cfg: appendix_b.Config) -> np.ndarray:
    """The listing, point by point, with scipy.signal's tf2ss / step / lsim as Matlab does it:
    rows (zeta, omega_n, max(x_d), cost) for every grid point in the listing's loop order."""
    import scipy.signal as sig

    t = appendix_b.matlab_range(cfg.t_start, cfg.t_step, cfg.t_end)
    c1, c3, c5 = cfg.spline
    s = t - cfg.spline_offset
    xr = c1 * s + c3 * s**3 + c5 * s**5
    xr_dot = c1 + 3 * c3 * s**2 + 5 * c5 * s**4
    xr_2dot = 6 * c3 * s + 20 * c5 * s**3
    lam, F_d, k = cfg.lam, cfg.F_d, cfg.k
    rows = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # tf2ss's "badly conditioned numerator" for [0 0 wn^2]
        sys_xd = sig.tf2ss([0, 0, 1], [1, 2 * lam, lam**2])
        for zeta in appendix_b.matlab_range(cfg.zeta_min, cfg.zeta_step, cfg.zeta_max):
            for wn in appendix_b.matlab_range(cfg.wn_min, cfg.wn_step, cfg.wn_max):
                sys_gate = sig.tf2ss([0, 0, wn**2], [1, 2 * zeta * wn, wn**2])
                _, lpf_gate = sig.step(sys_gate, T=t)
                input_Xd = -((lam**2) * F_d / k) * lpf_gate - (
                    xr_2dot + 2 * lam * xr_dot + lam**2 * xr
                ) * (lpf_gate - 1)
                _, x_d, _ = sig.lsim(sys_xd, input_Xd, t, X0=[cfg.x_d_dot0, cfg.x_d0])
                cost = np.sum(((-x_d - (F_d / k)) ** 2) * t * cfg.cost_factor)
                rows.append((zeta, wn, max(x_d), cost))
    return np.array(rows)


def brute_force(cfg: appendix_b.Config, points: np.ndarray | None = None):
    """The listing's optimum: (zeta, omega_n, cost, number of feasible points)."""
    rows = brute_force_points(cfg) if points is None else points
    rows = rows[rows[:, 2] < (-cfg.feasibility_factor * cfg.F_d / cfg.k)]  # if max(x_d) < ...
    i = int(np.argmin(rows[:, 3]))
    return rows[i, 0], rows[i, 1], rows[i, 3], len(rows)


#: a coarse lambda = 20 grid (brute force costs ~25 ms per point) that still holds the thesis's
#: optimum (0.80, 29.75) and infeasible points (low zeta)
COARSE = ["lambda=20", "zeta_min=0.5", "zeta_step=0.05", "wn_min=20.75", "wn_step=1.5"]


@pytest.fixture(scope="module")
def coarse():
    """The COARSE config and its brute-force points, computed once for the tests below."""
    cfg = load_config(appendix_b.Config, None, COARSE)
    return cfg, brute_force_points(cfg)


def _run(tmp_path, *sets):
    args = ["simulate", "appB", "--out", str(tmp_path)]
    for s in sets:
        args += ["--set", s]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    return json.loads((tmp_path / "metrics.json").read_text()), result.output


def test_thesis_optimum(tmp_path):
    metrics, output = _run(tmp_path)
    assert metrics["zeta"] == pytest.approx(0.80, abs=1e-9)
    assert metrics["omega_n"] == pytest.approx(29.75, abs=1e-9)
    assert metrics["cost"] == pytest.approx(9.87, rel=0.01)
    assert metrics["feasible_points"] > 0
    assert "zeta = 0.80" in output
    for name in ("fig_B1_cost_vs_zeta.png", "fig_B2_wn_vs_zeta.png"):
        assert (tmp_path / name).stat().st_size > 10_000
    assert (tmp_path / "config.toml").exists()


def test_tf2ss_initial_state_order():
    """[0.9649 -0.10] is tf2ss's [x_d_dot; x_d]: x_d starts at -0.10 m moving at 0.9649 m/s."""
    cfg = load_config(appendix_b.Config, None, ["zeta_max=0.3", "wn_max=20"])
    grid = appendix_b.evaluate_grid(cfg)
    assert grid["max_x_d"].shape == (1, 1)
    import scipy.signal as sig

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        A, B, C, D = sig.tf2ss([0, 0, 1], [1, 50, 625])
    np.testing.assert_allclose(A, [[-50, -625], [1, 0]])
    np.testing.assert_allclose(C, [[0, 1]])  # output = second state, so state 1 = its derivative
    t = np.linspace(0, 0.01, 11)
    _, y, _ = sig.lsim((A, B, C, D), np.zeros_like(t), t, X0=[0.9649, -0.10])
    assert y[0] == pytest.approx(-0.10)
    assert (y[1] - y[0]) / 1e-3 == pytest.approx(0.9649, rel=0.05)


def test_vectorised_grid_equals_brute_force_on_a_coarse_grid(coarse):
    cfg, points = coarse
    grid = appendix_b.evaluate_grid(cfg)
    zeta, wn, cost = appendix_b.optimum(grid)
    bz, bw, bc, n = brute_force(cfg, points)
    assert (zeta, wn) == pytest.approx((bz, bw), abs=1e-12)
    assert cost == pytest.approx(bc, rel=1e-9)
    assert int(grid["feasible"].sum()) == n
    assert 0 < n < len(points)  # feasible and infeasible points on this grid
    # and every point, not only the optimum (same loop order: zeta-major)
    np.testing.assert_allclose(grid["max_x_d"].ravel(), points[:, 2], rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(grid["cost"].ravel(), points[:, 3], rtol=1e-9)


def test_lambda_20_run_equals_brute_force(tmp_path, coarse):
    """``rig simulate appB --set lambda=20`` (on the COARSE grid, to keep brute force short)."""
    cfg, points = coarse
    metrics, _ = _run(tmp_path, *COARSE)
    assert (metrics["zeta"], metrics["omega_n"]) != pytest.approx((0.80, 29.75), abs=1e-6)
    bz, bw, bc, n = brute_force(cfg, points)
    assert metrics["zeta"] == pytest.approx(bz, abs=1e-9)
    assert metrics["omega_n"] == pytest.approx(bw, abs=1e-9)
    assert metrics["cost"] == pytest.approx(bc, rel=1e-9)
    assert metrics["feasible_points"] == n


def test_lambda_20_gives_another_optimum(tmp_path):
    metrics, _ = _run(tmp_path, "lambda=20")
    assert (metrics["zeta"], metrics["omega_n"]) != pytest.approx((0.80, 29.75), abs=1e-6)
    assert metrics["cost"] != pytest.approx(9.868, rel=1e-3)


def test_no_feasible_point_is_reported(tmp_path):
    metrics, output = _run(tmp_path, "zeta_min=0.3", "zeta_max=0.4")
    assert metrics["feasible_points"] == 0
    assert metrics["zeta"] is None
    assert "no feasible" in output


@pytest.mark.parametrize(
    ("setting", "fragment"),
    [
        ("bogus=1", "unknown key 'bogus'"),
        ("lambda=-5", "lambda"),
        ("lambda=abc", "lambda"),
        ("F_d=3", "F_d"),
        ("wn_step=0", "wn_step"),
        ("zeta_max=0.1", "zeta_max"),
        ("t_end=-1", "t_end"),
        ("spline=[1, 2]", "spline"),
        ("k", "key=value"),
    ],
)
def test_bad_key_or_value_is_refused(tmp_path, setting, fragment):
    result = runner.invoke(app, ["simulate", "appB", "--out", str(tmp_path), "--set", setting])
    assert result.exit_code != 0
    assert fragment in " ".join(result.output.split())
    assert not (tmp_path / "metrics.json").exists()


def test_config_defaults_come_from_the_toml():
    from importlib import resources

    path = resources.files("rig") / "scenarios" / appendix_b.DEFAULT_CONFIG
    cfg = load_config(appendix_b.Config, path)
    assert cfg.lam == 25 and cfg.F_d == -10 and cfg.k == 1e9
    assert (cfg.x_d_dot0, cfg.x_d0) == (0.9649, -0.10)
    assert appendix_b.matlab_range(cfg.zeta_min, cfg.zeta_step, cfg.zeta_max).size == 61
    assert appendix_b.matlab_range(cfg.wn_min, cfg.wn_step, cfg.wn_max).size == 61
    assert appendix_b.matlab_range(cfg.t_start, cfg.t_step, cfg.t_end).size == 751
    with pytest.raises(ConfigError, match="lambda"):
        load_config(appendix_b.Config, path, ["lambda=0"])
