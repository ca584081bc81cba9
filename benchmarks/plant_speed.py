#!/usr/bin/env python3
"""Speed of the virtual rig's plant: fine-step rate and real-time factor (measures only).

Integrates simulated time at the default 10 kHz step in five situations (free swing, pressing on
the default 1e4 N/m wall, pressing on a 1e8 N/m wall, stuck in stiction, pressing through lagged
amplifiers) through ``VirtualRig.advance`` in 1 ms chunks, with the compiled kernel
(``virtual_hw.kernel.rig_steps``, the default) and with the same source interpreted
(``virtual_hw.kernel.interpreted.rig_steps``: the kernels' ``py_func``, swapped in for the rig's
``rig_steps`` during the measurement), in the same run, and prints steps per second,
microseconds per plant step and the real-time factor (simulated s per wall-clock s) of each, and
their ratio:

* ``loop``: a DA command, ``advance(1 ms)`` and a sample every 1 ms, as the server does for a
  1 kHz loop (the sample and the DA command are the same Python code on both sides);
* ``plant``: ``advance(1 ms)`` only, the DA held: the time-stepping alone.

The final F1 of both must agree to the bit (the same arithmetic).

    .venv/bin/python benchmarks/plant_speed.py [--seconds S]
"""

from __future__ import annotations

import argparse
import time
from unittest import mock

import virtual_hw.rig
from virtual_hw import kernel
from virtual_hw.config import validate_rig_config
from virtual_hw.plant import inverse_kinematics
from virtual_hw.rig import VirtualRig


def measure(data: dict, volts, compiled: bool, seconds: float, loop: bool) -> tuple[float, float]:
    """(wall-clock s per plant step, final F1 [N]) over ``seconds`` of simulated time."""
    steps = kernel.rig_steps if compiled else kernel.interpreted.rig_steps
    with mock.patch.object(virtual_hw.rig, "rig_steps", steps):
        rig = VirtualRig(validate_rig_config(data), seed=0)
        assert rig.plant.use_kernel
        n = round(seconds / 1e-3)
        rig.apply_da(volts)
        t0 = time.perf_counter()
        if loop:
            for _ in range(n):
                rig.apply_da(volts)
                rig.advance(1e-3)
                rig.sample()
        else:
            for k in range(n):
                if k % 40 == 0:
                    rig.apply_da(volts)  # keep the 50 ms watchdog fed
                rig.advance(1e-3)
        wall = time.perf_counter() - t0
    return wall / rig.step_count, rig.plant.force


def _fmt(per_step: float, step_s: float = 1e-4) -> str:
    return f"{1 / per_step:>9.0f} {per_step * 1e6:>7.2f} {step_s / per_step:>7.1f}x"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=1.0, help="simulated s per measurement")
    args = ap.parse_args()
    near_wall = {"plant": {"q0": list(inverse_kinematics((-0.001, -0.21)))}}
    cases = [
        ("free swing", {}, (-0.2, -0.1)),
        ("pressing, wall 1e4 N/m", near_wall, (0.0, 0.1)),
        ("pressing, wall 1e8 N/m", {**near_wall, "wall": {"stiffness": 1e8}}, (0.0, 0.1)),
        ("stuck (torque < stiction)", {}, (-0.01, -0.01)),
        ("pressing, amps lag 2 ms", {**near_wall, "motors": {"lag_s": 0.002}}, (0.0, 0.1)),
    ]
    kernel.ensure_compiled()  # compile (or load from the cache) before timing
    print(
        f"plant step 1e-4 s (10 kHz), advance in 1 ms chunks, {args.seconds:g} s simulated each; "
        "steps/s, us/step, x real time"
    )
    head = f"{'compiled':>27} {'interpreted':>27} {'ratio':>6}"
    print(f"{'case':<27} {'mode':<6}{head}   F1 [N] compiled / interpreted")
    for name, data, volts in cases:
        for loop in (True, False):
            c, fc = measure(data, volts, True, args.seconds, loop)
            i, fi = measure(data, volts, False, args.seconds, loop)
            same = "" if fc == fi else "   DIFFER"
            print(
                f"{name:<27} {'loop' if loop else 'plant':<6}{_fmt(c)}   {_fmt(i)} "
                f"{i / c:>6.1f}   {fc:.3f} / {fi:.3f}{same}"
            )


if __name__ == "__main__":
    main()
