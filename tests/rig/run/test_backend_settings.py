"""A loop's Zenoh session settings are checked with its configuration (rig run refuses them in
a line, exit 2), not found by a bus that fails to open until the start-up timeout."""

from __future__ import annotations

import pytest

from rig.config import ConfigError
from rig.run.experiment import load_experiment


@pytest.mark.parametrize(
    ("options", "said"),
    [
        ('{tls_cert="/no/cert.pem", tls_key="/no/key.pem"}',
         "backend.options.tls_cert = '/no/cert.pem': no such file"),
        (f'{{tls_root_ca="{__file__}"}}', "backend.options.tls_root_ca (transport/link/tls/"
         f"root_ca_certificate) = '{__file__}' is not a PEM certificate file"),
        ('{tls_cert="/no/cert.pem"}', "tls_cert and tls_key go together"),
        ('{acl_usernames="loop1"}', "backend.options.acl_cert_common_names/acl_usernames need "
         "acl_node"),
    ],
)  # fmt: skip
def test_zenoh_session_settings_that_cannot_work_are_a_config_error(options, said):
    with pytest.raises(ConfigError) as err:
        load_experiment(overrides=["backend.transport=zenoh", f"backend.options={options}"])
    assert said in str(err.value)


def test_good_zenoh_session_settings_pass():
    cfg = load_experiment(overrides=["backend.transport=zenoh", "backend.options={lease_ms=500}"])
    assert cfg.backend.options == {"lease_ms": 500}


def test_a_login_password_is_not_recorded(tmp_path):
    """A Zenoh login's password was written in clear into the run's config.toml and log (shared
    as results are); they record ``***``, and the run itself keeps the password."""
    from rig.config import dump_toml
    from rig.connection.backends import recorded_config

    cfg = load_experiment(
        overrides=["backend.transport=zenoh", 'backend.options={user="loop1", password="s3cret"}']
    )
    text = dump_toml(recorded_config(cfg))
    assert "s3cret" not in text and 'password = "***"' in text and 'user = "loop1"' in text
    assert cfg.backend.options["password"] == "s3cret"
    # a run again from that config.toml: refused at once, not a login that fails after 20 s
    again = tmp_path / "config.toml"
    again.write_text(text)
    with pytest.raises(ConfigError, match=r"password = '\*\*\*' is what a run's config.toml"):
        load_experiment(again)


def test_a_recorded_config_runs_again_from_anywhere_with_the_same_calibration(
    tmp_path, monkeypatch
):
    """config.toml named its files as typed (``t/cal.toml``), so a run again from it worked only
    in the directory it was started from, and took a calibration file edited since: it now
    names them by absolute path with the calibration's content hash, which a run again checks."""
    from drivers.calibration_file import default_calibration, save_calibration
    from drivers.errors import CalibrationError
    from rig.config import dump_toml
    from rig.connection.backends import load_signal_map, recorded_config

    here = tmp_path / "lab"
    (here / "t").mkdir(parents=True)
    monkeypatch.chdir(here)
    save_calibration(default_calibration(rig_id="virtual"), "t/cal.toml")
    cfg = load_experiment(overrides=["backend.calibration='t/cal.toml'"])
    _, digest = load_signal_map(cfg)
    (tmp_path / "run.toml").write_text(dump_toml(recorded_config(cfg, digest)))
    monkeypatch.chdir(tmp_path)  # elsewhere
    again = load_experiment(tmp_path / "run.toml")
    assert again.backend.calibration == str(here / "t" / "cal.toml")
    assert again.backend.calibration_hash == digest
    assert load_signal_map(again)[1] == digest
    save_calibration(default_calibration(rig_id="virtual", operator="someone"), here / "t/cal.toml")
    with pytest.raises(CalibrationError, match=r"the file changed since that run"):
        load_signal_map(again)


@pytest.mark.parametrize(
    ("override", "said"),
    [
        ("run.rate_hz='500'", "run.rate_hz = '500': must be a number, not a string (write it"),
        ("projection='yes'", "controller.projection = 'yes': must be true or false, not a string"),
        ("lambda=abc", "controller.lambda = 'abc': must be a number, not a string"),
    ],
)
def test_a_boolean_or_number_given_as_a_string_is_refused(override, said):
    """pydantic's lax mode made ``rate_hz = "500"`` a number and ``projection = "yes"`` true."""
    with pytest.raises(ConfigError) as err:
        load_experiment(overrides=[override])
    assert str(err.value).startswith(said), err.value
    assert load_experiment(overrides=["run.rate_hz=500"]).run.rate_hz == 500.0


def test_a_bad_value_in_a_file_is_refused_even_where_an_option_replaces_it(tmp_path):
    """``rate_hz = "fast"`` in an experiment file ran at ``--rate`` (the TUI always passes one):
    the option replaced the bad value before anything looked at it. The file is checked on its
    own first, and the message names it; chapter configs (``rig simulate``) alike."""
    from rig.config import load_config
    from rig.run.experiment import resolve_config
    from rig.thesis.chapter4 import Config as Chapter4

    bad = tmp_path / "exp.toml"
    bad.write_text('[run]\nrate_hz = "fast"\n')
    said = f"{bad}: run.rate_hz = 'fast': must be a number, not a string"
    with pytest.raises(ConfigError) as err:
        resolve_config(bad, rate=250.0)
    assert str(err.value).startswith(said), err.value
    with pytest.raises(ConfigError) as err:
        resolve_config(bad, sets=["run.rate_hz=250"])
    assert str(err.value).startswith(said), err.value
    with pytest.raises(ConfigError, match=r"exp\.toml: run\.rate_hz = 'fast'"):
        load_experiment(bad, overrides=["run.rate_hz=250"])
    good = tmp_path / "good.toml"
    good.write_text("[run]\nrate_hz = 500.0\n")
    assert resolve_config(good, rate=250.0).run.rate_hz == 250.0  # a good file: options win
    ch4 = tmp_path / "ch4.toml"
    ch4.write_text('duration = "long"\n')
    with pytest.raises(ConfigError, match=r"ch4\.toml: duration = 'long'"):
        load_config(Chapter4, ch4, ["duration=5"])


def test_a_calibration_file_edited_since_its_report_is_said(tmp_path):
    """A calibration file edited by hand (F1's gain +5 %) was used without a word: its report,
    written with it, records the content hash it was made with; a file that no longer has it
    is said to be edited (and used as given: the run's config.toml pins what ran)."""
    import json

    from drivers.calibration_file import default_calibration, load_calibration, save_calibration
    from rig.connection.backends import calibration_edited

    cal = tmp_path / "cal.toml"
    save_calibration(default_calibration(rig_id="virtual", operator="someone"), cal)
    made = load_calibration(cal).content_hash
    report = tmp_path / "cal.toml.report.json"
    report.write_text(json.dumps({"content_hash": made}))
    assert calibration_edited(cal, made) is None
    text = cal.read_text().replace("gain = 9.0", "gain = 9.45", 1)
    assert text != cal.read_text()
    cal.write_text(text)
    now = load_calibration(cal).content_hash
    said = calibration_edited(cal, now)
    assert said is not None and "edited since" in said and "cal.toml.report.json" in said
    report.unlink()
    assert calibration_edited(cal, now) is None  # nothing to compare with
