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


def test_a_login_password_is_not_recorded():
    """A Zenoh login's password was written in clear into the run's config.toml and log (shared
    as results are); they record ``***``, and the run itself keeps the password."""
    from rig.config import dump_toml
    from rig.connection.backends import without_secrets

    cfg = load_experiment(
        overrides=["backend.transport=zenoh", 'backend.options={user="loop1", password="s3cret"}']
    )
    text = dump_toml(without_secrets(cfg))
    assert "s3cret" not in text and 'password = "***"' in text and 'user = "loop1"' in text
    assert cfg.backend.options["password"] == "s3cret"
    plain = load_experiment(overrides=["backend.transport=zenoh"])
    assert without_secrets(plain) is plain
