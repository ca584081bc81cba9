"""virtual_hw.sim_backend: the virtual rig in-process through the wire codec (lockstep)."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("virtual_hw.rig")

from drivers.backends import load_backend
from drivers.card import code_to_volts, volts_to_code
from drivers.signals import SignalMap
from virtual_hw.sim_backend import SimBackend


def _run(b, n, da=(0.0, 0.0), step=0.001):
    out = []
    for _ in range(n):
        b.request_sample(step)
        s = b.read_sample(0.1)
        out.append(s)
        b.write_da(np.array(da))
    return out


def test_load_by_name_and_lockstep():
    b = load_backend("sim", seed=3)
    assert isinstance(b, SimBackend) and b.timing == "lockstep"
    with b:
        samples = _run(b, 20)
    assert [s.seq for s in samples] == list(range(1, 21))  # seq 0: the step-0 sample of open()
    assert [s.hw_time_s for s in samples] == pytest.approx([0.001 * (k + 1) for k in range(20)])
    assert all(s.status.lockstep for s in samples)
    m = SignalMap().ad_to_physical(samples[-1].volts)
    # the default start pose (contracts: q = (0.9818, 1.2533) rad), through seeded sensor errors
    assert m.q1 == pytest.approx(0.9818, abs=0.2) and m.q2 == pytest.approx(1.2533, abs=0.2)


def test_same_seed_same_samples():
    def codes(seed):
        with SimBackend(seed=seed) as b:
            return np.array([s.codes for s in _run(b, 50, da=(0.3, -0.2))])

    assert np.array_equal(codes(5), codes(5))


def test_da_goes_through_codes_and_close_zeroes():
    b = SimBackend(seed=1)
    with b:
        _run(b, 2, da=(1.234, -0.5))
        r = b.maintenance("read_da")
        assert r["volts"] == [
            code_to_volts(volts_to_code(1.234)),
            code_to_volts(volts_to_code(-0.5)),
        ]
        with pytest.raises(ValueError):
            b.write_da(np.array([math.nan, 0.0]))
    assert np.all(b.rig.true_state()["da_volts"] == 0.0)
    b.close()  # idempotent


def test_frame_drop_fault_is_a_miss():
    with SimBackend(seed=2) as b:
        _run(b, 3)
        b.maintenance("set_fault", kind="drop", value=1.0)
        b.request_sample(0.001)
        assert b.read_sample(0.05) is None
        b.maintenance("clear_faults")
        s = _run(b, 1)[0]
        assert s is not None and s.seq == 5  # 0 (open), 1-3, the missed 4, 5
        st = b.stats()
        assert st["timeouts"] == 1 and st["dropped_replies"] >= 2


def test_options_used_by_the_rig_loop():
    with pytest.raises(ValueError, match="lockstep only"):
        SimBackend(mode="realtime")
    with SimBackend(seed=1, mode="lockstep", watchdog_ms=5.0) as b:
        assert b.rig.config.watchdog.timeout_ms == 5.0
        _run(b, 1)
        b.request_sample(0.02)  # 20 ms without a command: the 5 ms watchdog trips
        s = b.read_sample(0.1)
        assert s.status.watchdog_tripped
