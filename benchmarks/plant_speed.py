#!/usr/bin/env python3
"""Speed of the virtual rig's plant: fine-step rate and real-time factor (measures only).

Integrates 2 s of simulated time at the default 10 kHz step in four situations (free swing,
pressing on the default 1e4 N/m wall, pressing on a 1e8 N/m wall, stuck in stiction) through
``VirtualRig.advance`` in 1 ms chunks with a sample and a DA command every 1 ms, as the server does
for a 1 kHz loop, and prints steps per second and the real-time factor (simulated s per wall s).

    .venv/bin/python benchmarks/plant_speed.py
"""

from __future__ import annotations

import time

from virtual_hw.config import validate_rig_config
from virtual_hw.plant import inverse_kinematics
from virtual_hw.rig import VirtualRig


def run(name: str, data: dict, volts, q0=None, seconds: float = 2.0) -> None:
    if q0 is not None:
        data = {**data, "plant": {**data.get("plant", {}), "q0": list(q0)}}
    rig = VirtualRig(validate_rig_config(data), seed=0)
    n = round(seconds / 1e-3)
    t0 = time.perf_counter()
    for _ in range(n):
        rig.apply_da(volts)
        rig.advance(1e-3)
        rig.sample()
    wall = time.perf_counter() - t0
    steps = rig.step_count
    print(
        f"{name:<28} {steps / wall:>10.0f} steps/s  {seconds / wall:6.1f} x real time  "
        f"({wall / steps * 1e6:.1f} us/step, F1 {rig.true_state()['F_true']:.2f} N)"
    )


def main() -> None:
    near_wall = inverse_kinematics((-0.001, -0.21))
    print("plant step 1e-4 s (10 kHz), sample + DA every 1 ms")
    run("free swing", {}, (-0.2, -0.1))
    run("pressing, wall 1e4 N/m", {}, (0.0, 0.1), q0=near_wall)
    run("pressing, wall 1e8 N/m", {"wall": {"stiffness": 1e8}}, (0.0, 0.1), q0=near_wall)
    run("stuck (torque < stiction)", {}, (-0.01, -0.01))


if __name__ == "__main__":
    main()
