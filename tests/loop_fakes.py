"""Test helpers for the loop/safety/run tests: an in-process lockstep backend over VirtualRig.

Records every DA command it is asked to send, so tests can check that nothing non-finite or
unsaturated ever reaches the "wire", and can drop samples or raise fault flags on demand.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from drivers.backends.base import AdSample, IoBackend, check_da_volts
from drivers.card import code_to_volts


class RigFake(IoBackend):
    """Lockstep backend: ``request_sample`` advances the in-process VirtualRig by ``step_s``."""

    name = "fake"
    timing = "lockstep"

    def __init__(self, seed: int = 1, config=None) -> None:
        from virtual_hw.rig import VirtualRig

        self.rig = VirtualRig(config, seed=seed)
        self.rig.lockstep = True
        self.seq = 0
        self.armed = False
        self.writes: list[np.ndarray] = []
        self.zeroed = 0
        self.closed = False
        self.drop_after_s: float | None = None  # no samples from this rig time on
        self.fault_after_s: float | None = None  # amplifier fault flag from this rig time on
        self.override_volts: dict[int, float] = {}  # AD channel -> volts (e.g. a rail)
        self.override_after_s: float = 0.0

    def open(self) -> None:
        pass

    def request_sample(self, step_s: float) -> None:
        self.rig.advance(step_s)

    def read_sample(self, timeout_s: float):
        t = self.rig.time_s
        if self.drop_after_s is not None and t >= self.drop_after_s:
            return None
        codes, hw, status = self.rig.sample()
        if self.fault_after_s is not None and t >= self.fault_after_s:
            status = dataclasses.replace(status, amplifier_fault=True)
        volts = np.array([code_to_volts(int(c)) for c in codes])
        if self.override_volts and t >= self.override_after_s:
            for ch, v in self.override_volts.items():
                volts[ch] = v
        self.seq += 1
        return AdSample(self.seq, hw, np.asarray(codes), volts, status, time.perf_counter_ns())

    def write_da(self, volts) -> None:
        v = check_da_volts(volts)
        self.writes.append(v.copy())
        self.rig.apply_da(v, arm=not self.armed)
        self.armed = True

    def zero_outputs(self) -> None:
        self.zeroed += 1
        self.rig.apply_da((0.0, 0.0), zero=True)

    def close(self) -> None:
        if not self.closed:
            self.zero_outputs()
        self.closed = True

    def maintenance(self, op: str, **kwargs):
        raise NotImplementedError


def exact_calibration(path, seed: int = 1, config=None):
    """A calibration file with the virtual rig's TRUE sensor scaling for ``seed`` (an oracle:
    what a perfect calibration would find). Returns the path."""
    import datetime as dt

    from drivers.calibration_file import Calibration, save_calibration
    from drivers.signals import DEFAULT_SCALES, UNITS
    from virtual_hw.rig import VirtualRig

    rig = VirtualRig(config, seed=seed)
    true = rig.sensors.true_scaling()
    today = dt.date(2026, 1, 1)
    signals = {}
    for name in ("F1", "q1", "q1_dot", "q2", "q2_dot", "tau1", "tau2"):
        gain, offset = true.get(name, (DEFAULT_SCALES[name].gain, DEFAULT_SCALES[name].offset))
        signals[name] = {
            "gain": float(gain),
            "offset": float(offset),
            "unit": UNITS[name],
            "date": today,
            "residual": 0.0,
            "method": "virtual rig true scaling (test oracle)",
        }
    cal = Calibration.model_validate(
        {
            "format_version": 1,
            "rig_id": "virtual",
            "operator": "test oracle",
            "date": today,
            "signals": signals,
        }
    )
    save_calibration(cal, path)
    return path
