"""ControllerParams: Appendix D.1 defaults and validation messages (value, condition, equation)."""

from __future__ import annotations

import pytest
from pydantic import ValidationError
from typer.testing import CliRunner

from rig.config import ConfigError, load_config
from rig.control.params import ControllerParams


def _message(**kw) -> str:
    with pytest.raises(ValidationError) as err:
        ControllerParams(**kw)
    return " ".join(str(err.value).split())


def test_defaults_are_appendix_d1():
    p = ControllerParams()
    assert (p.F_d, p.lam, p.eta, p.mu, p.rho, p.gamma) == (-3, 25, 2, 9.7, 10, 1.2e-6)
    assert p.U == [0.5, 0.5]
    assert p.W == [[0.2, 0.1], [0.1, 0.2]]
    assert p.V == [[1.1, 0.1], [0.1, 1.1]]
    assert (p.zeta, p.omega_n, p.t1, p.t2) == (0.8, 31, 0.29, 0.02)
    assert (p.theta_hat0, p.phi_p0, p.Phi_s0, p.n_axes) == (1e-3, 2.5e-3, 0.1, 2)
    assert p.adaptation == "sum" and p.projection and (p.k_min, p.k_max) == (1e3, 1e8)
    assert p.theta_bounds == (1e-8, 1e-3)


def test_lambda_alias_and_one_axis_defaults():
    p = ControllerParams.model_validate({"lambda": 20, "rho": 30})
    assert p.lam == 20
    assert p.model_dump(by_alias=True)["lambda"] == 20
    one = ControllerParams(n_axes=1)
    assert one.U == [0.5] and one.W == [[0.2]] and one.V == [[1.1]]


def test_extra_key_is_refused():
    with pytest.raises(ValidationError):
        ControllerParams(rho_typo=3)


@pytest.mark.parametrize(
    ("kw", "parts"),
    [
        ({"rho": 60}, ["rho = 60", "rho < 2*lambda = 50", "Lemma 3.3.1", "SPR"]),
        ({"rho": 0}, ["rho = 0", "0 < rho < 2*lambda"]),
        ({"lambda": 20, "rho": 45}, ["rho = 45", "2*lambda = 40"]),
        ({"lam": -1}, ["lambda = -1", "lambda > 0", "(4.10)"]),
        ({"gamma": 0}, ["gamma = 0", "gamma > 0", "(4.16)"]),
        ({"eta": -2}, ["eta = -2", "eta > 0"]),
        ({"zeta": 1.0}, ["zeta = 1", "0 < zeta < 1"]),
        ({"omega_n": 0}, ["omega_n = 0", "omega_n > 0"]),
        ({"t1": -0.1}, ["t1 = -0.1", "t1 >= 0"]),
        ({"t2": -1}, ["t2 = -1", "t2 >= 0"]),
        ({"Phi_s0": 0}, ["Phi_s0 = 0", "Phi(0) > 0", "(4.12)"]),
        ({"phi_p0": -1}, ["phi_p0 = -1", "phi(0) > 0", "(4.13)"]),
        ({"theta_hat0": 0}, ["theta_hat0 = 0", "theta_hat(0) > 0"]),
        ({"F_d": 3}, ["F_d = 3", "F_d < 0"]),
        ({"V": [[0.9, 0.1], [0.1, 1.1]]}, ["V[0][0] = 0.9", "V_ii >= 1"]),
        ({"U": [0.5]}, ["U = [0.5]", "n_axes = 2"]),
        ({"W": [[0.2, 0.1]]}, ["W = ", "2x2"]),
        ({"n_axes": 1, "V": [[1.1, 0.1], [0.1, 1.1]]}, ["1x1"]),
        ({"theta_hat0": 1e-9}, ["theta_hat0 = 1e-09", "[1/k_max, 1/k_min]", "projection"]),
        ({"k_min": 1e9}, ["k_min < k_max"]),
    ],
)
def test_violation_messages_name_value_condition_equation(kw, parts):
    msg = _message(**kw)
    for part in parts:
        assert part in msg, (part, msg)


def test_projection_off_allows_theta_outside_bounds():
    assert ControllerParams(theta_hat0=1e-9, projection=False).theta_hat0 == 1e-9


def test_config_loader_reports_key_and_reason(tmp_path):
    from rig.thesis.chapter4 import Config

    with pytest.raises(ConfigError) as err:
        load_config(Config, None, ["rho=60"])
    msg = " ".join(str(err.value).split())
    assert "controller.rho = 60" in msg and "rho < 2*lambda" in msg


def test_cli_simulate_ch4_rho_60_exits_nonzero(tmp_path):
    from rig.cli import app

    result = CliRunner().invoke(app, ["simulate", "ch4", "--set", "rho=60", "--out", str(tmp_path)])
    assert result.exit_code != 0
    text = " ".join(result.output.split())
    assert "rho < 2*lambda" in text or "rho < 2 lambda" in text
    assert not (tmp_path / "metrics.json").exists()


@pytest.mark.parametrize(
    "setting, key",
    [
        ("safety.force_max_N=inf", "safety.force_max_N"),
        ("safety.q1_max=inf", "safety.q1_max"),
        ("safety.q2_min=-inf", "safety.q2_min"),
        ("safety.q_dot_max=0", "safety.q_dot_max"),
        ("logging.ring_capacity=0", "logging.ring_capacity"),
        ("backend.sample_timeout_s=-1", "backend.sample_timeout_s"),
        ("backend.sample_timeout_s=nan", "backend.sample_timeout_s"),
        ("backend.startup_timeout_s=-1", "backend.startup_timeout_s"),
        ("backend.can_port=70000", "backend.can_port"),
        ("virtual_rig.watchdog_ms=0", "virtual_rig.watchdog_ms"),
    ],
)
def test_run_config_refuses_non_finite_or_non_positive_limits(setting, key):
    from rig.run.experiment import resolve_config

    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        resolve_config(None, [setting])


def test_bad_input_files_are_refused_without_a_traceback(tmp_path):
    from typer.testing import CliRunner

    from rig.cli import app

    binary = tmp_path / "x.toml"
    binary.write_bytes(b"\x00\xff\xfe garbage")
    bad_rig = tmp_path / "rig.toml"
    bad_rig.write_text("[wall]\nstiffness = -5\n")
    cases = [
        (["--config", str(binary)], "not a text"),
        (["--config", str(tmp_path)], "is a directory"),
        (["--virtual-config", str(bad_rig)], "virtual_rig.config"),
        (["--virtual-config", str(tmp_path / "missing.toml")], "does not exist"),
    ]
    for args, words in cases:
        res = CliRunner().invoke(app, ["run", *args, "--out", str(tmp_path / "never")])
        text = " ".join(res.output.split())  # the console wraps long lines
        assert res.exit_code == 2, res.output
        assert words in text, res.output
        assert "Traceback" not in text
        assert not (tmp_path / "never").exists()
