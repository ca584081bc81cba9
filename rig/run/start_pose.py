"""Where the arm starts: at the trajectory's start x_r(0), before the first command.

Appendix D starts wherever the arm is, and the controller then drives the whole distance in
its first cycles, at saturation (measured on the virtual rig: 0.29 m away, +-9.99 V on both
motors and |q1_dot| > 8 rad/s within 16 ms). So:

- a virtual rig ``rig run`` started is put at x_r(0) (``virtual_rig.start_at_reference``,
  the maintenance op ``reset_plant``);
- a rig the run connects to (``--connect``, the TUI's runs) or an operator's backend must
  have its arm within ``safety.start_distance_max_m`` of x_r(0): a virtual one farther away
  is put there (it answers ``reset_plant``); any other rig is refused before its first
  command (a ``limit`` stop, 0 V), saying how far and where to move it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from rig.control.geometry import pose_for_task_point
from rig.run.safety import SafetyStop


def place_arm(
    config: Any,
    backend: Any,
    x_meas: tuple[float, float],
    x_start: tuple[float, float],
    event: Callable[..., None],
) -> None:
    """Put the arm at ``x_start`` [m] or refuse the run (see the module docstring);
    ``x_meas``: where the first sample has it [m]."""
    limit = config.safety.start_distance_max_m
    ours = not config.backend.connect and config.backend.name in ("can", "sim")
    d = math.dist(x_meas, x_start)
    if ours and not config.virtual_rig.start_at_reference:
        return  # a virtual rig started where its TOML says (plant.q0), as asked
    if not ours and d <= limit:
        return
    q0 = pose_for_task_point(np.array(x_start))
    try:
        backend.maintenance("reset_plant", q1=float(q0[0]), q2=float(q0[1]))
    except Exception as exc:
        if ours:
            event("warning", f"reset_plant failed: {type(exc).__name__}: {exc}")
            return
        at, to = (", ".join(f"{v:+.4f}" for v in p) for p in (x_meas, x_start))
        raise SafetyStop(
            "limit",
            f"the arm starts {d * 1e3:.0f} mm from the trajectory's start (x = ({at}) m, "
            f"x_r(0) = ({to}) m; safety.start_distance_max_m = {limit:g} m): move it there "
            "first (the controller would drive the whole distance at once, at saturation)",
            distance_m=d,
        ) from None
    where = "" if ours else f" (its arm was {d * 1e3:.0f} mm away)"
    event("info", f"virtual rig reset to q = {q0.round(4).tolist()} rad{where}")
