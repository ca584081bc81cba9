"""A backend from a separately installed distribution (tests/plugins/loopback_daq) by name."""

from __future__ import annotations

from importlib.metadata import distribution, entry_points

import numpy as np
import pytest

from drivers.backends import BackendError, IoBackend, available_backends, load_backend
from drivers.card import code_to_volts, volts_to_code


def test_builtin_backends_registered():
    assert {"can", "sim"} <= set(available_backends())


def test_third_party_backend_selected_by_name():
    eps = {ep.name: ep for ep in entry_points(group="rig.io_backends")}
    assert "loopback_daq" in eps, "run `make setup` (installs tests/plugins/*) first"
    assert eps["loopback_daq"].dist.name == "rig-loopback-daq"  # its own distribution
    assert distribution("rig-loopback-daq").version == "0.1.0"
    b = load_backend("loopback_daq", device="Dev7")
    assert isinstance(b, IoBackend) and b.name == "loopback_daq" and b.device == "Dev7"
    with b:
        b.write_da(np.array([1.5, -2.0]))
        b.request_sample(0.001)
        s = b.read_sample(0.1)
        assert s is not None and s.seq == 0
        want1, want2 = (code_to_volts(volts_to_code(v)) for v in (1.5, -2.0))
        assert s.volts == pytest.approx([want1, want1, want2, want2, want2], abs=20 / 4096)
        with pytest.raises(ValueError):
            b.write_da(np.array([np.nan, 0.0]))


def test_unknown_backend_lists_available():
    with pytest.raises(BackendError) as info:
        load_backend("nidaq-not-installed")
    msg = str(info.value)
    assert "nidaq-not-installed" in msg and "can" in msg and "sim" in msg
    assert "loopback_daq" in msg


def test_a_backend_name_registered_twice_is_refused_never_guessed(monkeypatch):
    """Two packages declaring the same backend name: which one loaded depended on the order
    packages are found in, which can differ between processes (a study's workers ran an
    operator's ``sim`` while the main process checked the built-in). It is refused, naming
    both; the same target declared twice (one package found twice) is still one backend."""
    from importlib.metadata import EntryPoint

    import drivers.backends as backends

    builtin = [ep for ep in entry_points(group="rig.io_backends") if ep.name == "sim"]
    other = EntryPoint("sim", "my_daq.backend:FakeSim", "rig.io_backends")
    monkeypatch.setattr(backends, "entry_points", lambda group: [*builtin, other])
    with pytest.raises(BackendError) as info:
        load_backend("sim")
    msg = str(info.value)
    assert "registered more than once" in msg
    assert "virtual_hw.sim_backend:SimBackend" in msg and "my_daq.backend:FakeSim" in msg
    monkeypatch.setattr(backends, "entry_points", lambda group: [*builtin, *builtin])
    assert backends.backend_class("sim").__name__ == "SimBackend"


def test_a_backend_that_does_not_load_is_refused_before_the_run_starts(monkeypatch):
    """A broken plug-in (its import fails) or a name two packages claim was found once the loop
    process had started (exit 1, a run directory made); the preflight refuses it as
    configuration, naming the backend."""
    from importlib.metadata import EntryPoint

    import drivers.backends as backends
    from rig.errors import ConfigError
    from rig.run.experiment import load_experiment
    from rig.run.preflight import check_startable

    broken = EntryPoint("brokendaq", "no_such_module_here:Backend", "rig.io_backends")
    real = list(entry_points(group="rig.io_backends"))
    monkeypatch.setattr(backends, "entry_points", lambda group: [*real, broken])
    cfg = load_experiment(overrides=["backend.name=brokendaq"])
    with pytest.raises(ConfigError, match=r"backend.name = 'brokendaq': .* failed to load"):
        check_startable(cfg)
