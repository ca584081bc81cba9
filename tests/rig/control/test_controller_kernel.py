"""The compiled controller cycle (rig.control.kernel) against its own source run interpreted."""

from __future__ import annotations

from dataclasses import fields

import numpy as np
import pytest
from compile_notice import stderr_cold_then_warm

from rig.control import kernel as kn
from rig.control.controller import AdaptiveSlidingModeController, AxisState
from rig.control.params import ControllerParams


def test_state_layout_is_axis_state():
    assert tuple(f.name for f in fields(AxisState)) == kn.AXIS_FIELDS


def _circle(t: float) -> tuple[tuple[float, float, float], ...]:
    w, a = 2 * np.pi / 4.0, 0.07
    c, s = float(np.cos(w * t)), float(np.sin(w * t))
    return ((-a * c, a * w * s, a * w * w * c), (-3 * a + a * s, a * w * c, -a * w * w * s))


@pytest.mark.parametrize("adaptation", ["sum", "select", "off"])
@pytest.mark.parametrize("projection", [True, False])
def test_compiled_step_is_its_source_bit_for_bit(adaptation, projection):
    """The same cycles through the compiled kernel and its interpreted twin give identical
    floats (state and u) in every step: impact, contact with adaptation, leaving."""
    ctrl = AdaptiveSlidingModeController(
        ControllerParams(adaptation=adaptation, projection=projection)
    )
    rng = np.random.default_rng(7)
    t = 0.3
    xr = _circle(t)
    ctrl.reset(t, [xr[0][0], xr[1][0]], [xr[0][1], xr[1][1]], xr)
    args = (ctrl._P, ctrl._Ua, ctrl._Va, ctrl._Wa)
    S_compiled, S_interpreted = ctrl._S.copy(), ctrl._S.copy()
    adapted = 0
    for _ in range(1500):
        dt = float(rng.uniform(1e-3, 5e-3))
        xr = _circle(t)
        x = (xr[0][0] + 2e-3 * rng.standard_normal(), xr[1][0] + 2e-3 * rng.standard_normal())
        xd = (xr[0][1] + 0.01 * rng.standard_normal(), xr[1][1] + 0.01 * rng.standard_normal())
        F = (float(rng.uniform(-6.0, 0.0)) if rng.random() < 0.7 else 0.0, 0.0)
        u_c = kn.step(S_compiled, *args, t, dt, x, xd, F, xr)
        u_i = kn.interpreted.step(S_interpreted, *args, t, dt, x, xd, F, xr)
        assert u_c.tolist() == u_i.tolist()
        assert S_compiled.tolist() == S_interpreted.tolist()
        adapted += int(S_compiled[kn.axis_base(0) + kn.A_GATE_ADAPT])
        t += dt
    assert adapted > 50  # the run went through contact with the adaptation gate on


def test_one_axis_kernel_matches_its_source():
    p = ControllerParams(n_axes=1, projection=False, F_d=-10.0, theta_hat0=1e-6)
    ctrl = AdaptiveSlidingModeController(p)
    S_i = ctrl._S.copy()
    args = (ctrl._P, ctrl._Ua, ctrl._Va, ctrl._Wa)
    rng = np.random.default_rng(1)
    for k in range(800):
        t = k * 1e-3
        xr = ((0.1 * np.sin(t), 0.1 * np.cos(t), -0.1 * np.sin(t)),)
        x = (xr[0][0] + 1e-3 * float(rng.standard_normal()),)
        F = (float(rng.uniform(-20.0, 0.0)) if x[0] > 0 else 0.0,)
        xd = (xr[0][1],)
        u = kn.step(ctrl._S, *args, t, 1e-3, x, xd, F, xr)
        assert u.tolist() == kn.interpreted.step(S_i, *args, t, 1e-3, x, xd, F, xr).tolist()
    assert ctrl._S.tolist() == S_i.tolist()


def test_step_checks_its_inputs():
    """The kernel does no bounds checks: the controller refuses vectors of the wrong size."""
    ctrl = AdaptiveSlidingModeController(ControllerParams())
    xr = [[0.0, 0.0, 0.0]] * 2
    with pytest.raises(ValueError, match="x has 1 entries"):
        ctrl.step(0.0, 1e-3, [0.0], [0.0, 0.0], [0.0, 0.0], xr)
    with pytest.raises(ValueError, match="x_r must be 2 rows"):
        ctrl.step(0.0, 1e-3, [0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [[0.0, 0.0]] * 2)
    with pytest.raises(ValueError, match="x_r must be 2 rows"):
        ctrl.step(0.0, 1e-3, [0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [[0.0, 0.0, 0.0]])
    # integers and arrays are taken as floats (one compiled signature per axis count)
    u = ctrl.step(0, 1e-3, np.zeros(2), [0, 0], (0, 0), np.zeros((2, 3)))
    assert u.shape == (2,) and np.isfinite(u).all()


def test_one_compile_notice_on_a_cold_cache_none_when_warm(tmp_path):
    cold, warm = stderr_cold_then_warm(
        "from rig.control.controller import AdaptiveSlidingModeController as C;"
        "from rig.control.params import ControllerParams as P; C(P())",
        tmp_path,
    )
    assert cold.count("compiling the controller kernel") == 1
    assert "compiling" not in warm
