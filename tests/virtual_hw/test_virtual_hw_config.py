"""VirtualRigConfig: TOML sections, defaults, errors that name the key."""

from __future__ import annotations

import pytest

from virtual_hw.config import VirtualRigConfig, load_rig_config, validate_rig_config
from virtual_hw.errors import VirtualRigConfigError


def test_defaults_are_the_thesis_rig():
    c = VirtualRigConfig()
    # identified from the thesis's Figs. 5.5/5.6 (issue 11; rig/thesis/features.toml)
    assert (c.wall.stiffness, c.wall.damping) == (1e3, 11.5)
    assert (c.wall.plate_frequency_hz, c.wall.plate_damping_ratio) == (20.0, 0.38)
    assert c.wall.unrepeatability == 0.10
    assert c.watchdog.timeout_ms == 50
    assert c.plant.step_s <= 1e-4
    assert c.motors.v_tau_ratio == (0.5, 2.0)
    assert c.wall.co == (-0.532, -0.210)


def test_toml_file(tmp_path):
    f = tmp_path / "rig.toml"
    f.write_text(
        "[wall]\nstiffness = 2e4\n[sensors.F1]\ngain_error = 0.08\n[watchdog]\ntimeout_ms = 20\n"
    )
    c = load_rig_config(f)
    assert c.wall.stiffness == 2e4
    assert c.sensors.F1.gain_error == 0.08
    assert c.watchdog.timeout_ms == 20
    c2 = load_rig_config(f, overrides={"watchdog.timeout_ms": 75, "rig_id": "bench-2"})
    assert c2.watchdog.timeout_ms == 75 and c2.rig_id == "bench-2"
    assert c2.wall.stiffness == 2e4


@pytest.mark.parametrize(
    ("data", "key"),
    [
        ({"wall": {"stiffness": 1e9}}, "wall.stiffness = 1000000000.0"),
        ({"wall": {"stiffnes": 1e4}}, "wall.stiffnes"),
        ({"plant": {"step_s": 1e-3}}, "plant.step_s"),
        ({"sensors": {"q1": {"ad_gain": 3}}}, "sensors.q1.ad_gain = 3"),
        ({"faults": {"drop_share": 1.5}}, "faults.drop_share"),
        ({"plant": {"coulomb": [0.1, 0.1], "stiction": [0.05, 0.2]}}, "stiction"),
        ({"watchdog": {"timeout_ms": 0}}, "watchdog.timeout_ms"),
        # the arm's URDF is read when the config is checked, not when the plant is built
        ({"plant": {"urdf": "/no/such/arm.urdf"}}, "plant.urdf = '/no/such/arm.urdf'"),
        ({"plant": {"urdf": "no_such_arm.urdf"}}, "a relative path is from the working"),
        ({"plant": {"urdf": __file__}}, "not a URDF model Pinocchio reads"),
    ],
)
def test_errors_name_the_key(data, key):
    with pytest.raises(VirtualRigConfigError) as err:
        validate_rig_config(data)
    assert key in str(err.value)


def test_bad_files(tmp_path):
    with pytest.raises(VirtualRigConfigError, match="does not exist"):
        load_rig_config(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[wall\n")
    with pytest.raises(VirtualRigConfigError, match="not valid TOML"):
        load_rig_config(bad)


def test_shipped_default_toml_is_the_default_config():
    from importlib import resources

    path = resources.files("virtual_hw") / "rig_default.toml"
    assert load_rig_config(str(path)) == VirtualRigConfig()


def test_the_stiff_wall_rig_is_the_former_default_with_only_its_wall_changed():
    from importlib import resources

    stiff = load_rig_config(str(resources.files("virtual_hw") / "rig_stiff_wall.toml"))
    w = stiff.wall
    assert (w.stiffness, w.damping, w.plate_frequency_hz, w.plate_damping_ratio) == (
        1e4, 10.0, 100.0, 0.1,
    )  # fmt: skip
    c = VirtualRigConfig()
    assert stiff.model_copy(update={"wall": c.wall}) == c


def test_default_sensors_are_nominal_and_off_nominal_toml_is_several_percent_off():
    from importlib import resources

    c = VirtualRigConfig()
    assert c.sensors.gain_error_spread == 0 and c.sensors.offset_error_spread_v == 0
    off = load_rig_config(str(resources.files("virtual_hw") / "rig_off_nominal.toml"))
    gains = {s: off.sensors.channel(s).gain_error for s in ("F1", "q1", "q1_dot", "q2", "q2_dot")}
    assert gains["F1"] == 0.08  # the gauge gain 8 % off
    assert all(0.03 <= abs(g) <= 0.06 for s, g in gains.items() if s != "F1"), gains
    assert all(off.sensors.channel(s).offset_error for s in gains)  # every offset set, non-zero
    assert 0.03 <= min(map(abs, off.motors.gain_error)) <= max(map(abs, off.motors.gain_error))
    assert off.wall == c.wall and off.plant == c.plant  # otherwise the default rig


@pytest.mark.parametrize(
    ("data", "said"),
    [
        ({"wall": {"stifness": 1e4}},
         "wall.stifness = 10000.0: unknown key (did you mean stiffness?)"),
        ({"wal": {}}, "wal: unknown key (did you mean wall?)"),
        ({"sensors": {"F1": {"gain_eror": 0.1}}},
         "sensors.F1.gain_eror = 0.1: unknown key (did you mean gain_error?)"),
        ({"wall": {"zzz": 1}}, "wall.zzz = 1: unknown key"),
    ],
)  # fmt: skip
def test_a_misspelt_key_is_shown_its_near_names(data, said):
    """As `rig run --set lamda=20` is: the section's keys that look like it."""
    with pytest.raises(VirtualRigConfigError) as err:
        validate_rig_config(data)
    assert str(err.value) == said


@pytest.mark.parametrize(
    ("data", "said"),
    [
        ({"wall": {"stiffness": "1e4"}}, "wall.stiffness = '1e4': must be a number, not a string"),
        ({"watchdog": {"timeout_ms": "50"}}, "watchdog.timeout_ms = '50': must be a number"),
    ],
)
def test_a_number_given_as_a_string_is_refused_not_converted(data, said):
    """pydantic converts "1e4" to 1e4 and "yes" to true; a TOML file says 1e4 and true."""
    with pytest.raises(VirtualRigConfigError, match=said):
        validate_rig_config(data)
    assert validate_rig_config({"wall": {"stiffness": 10000}}).wall.stiffness == 1e4  # an int
