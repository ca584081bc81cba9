"""rig.control.trajectory user trajectories: tabulated (cubic spline), expression (safe eval)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rig.control.trajectory import expression, tabulated


def test_tabulated_reproduces_a_smooth_signal_and_its_derivatives():
    t = np.linspace(0.0, 4.0, 201)
    traj = tabulated(t, 0.07 * np.sin(2 * math.pi * t / 4))
    for tq in (0.51, 1.234, 2.0, 3.3):
        w = 2 * math.pi / 4
        x, v, a = traj(tq)
        assert x == pytest.approx(0.07 * math.sin(w * tq), abs=1e-8)
        assert v == pytest.approx(0.07 * w * math.cos(w * tq), abs=1e-6)
        assert a == pytest.approx(-0.07 * w * w * math.sin(w * tq), abs=1e-3)
        h = 1e-6
        assert v == pytest.approx((traj(tq + h)[0] - traj(tq - h)[0]) / (2 * h), abs=1e-7)
        assert a == pytest.approx((traj(tq + h)[1] - traj(tq - h)[1]) / (2 * h), abs=1e-5)


def test_tabulated_interpolates_samples_and_holds_outside():
    t = [0.0, 1.0, 2.0, 3.5]
    x = [0.0, 0.1, -0.05, 0.02]
    traj = tabulated(t, x, bc_type="clamped")
    for ti, xi in zip(t, x, strict=True):
        assert traj(ti)[0] == pytest.approx(xi, abs=1e-15)
    np.testing.assert_allclose(traj(-1.0), [0.0, 0.0, 0.0])
    np.testing.assert_allclose(traj(9.0), [0.02, 0.0, 0.0])


def test_tabulated_periodic():
    t = np.linspace(0, 2, 41)
    traj = tabulated(t, np.cos(math.pi * t), bc_type="periodic", outside="periodic")
    np.testing.assert_allclose(traj(0.3), traj(4.3), atol=1e-12)


def test_tabulated_refuses_bad_tables():
    with pytest.raises(ValueError, match="increasing"):
        tabulated([0, 1, 1, 2], [0, 1, 2, 3])
    with pytest.raises(ValueError, match="equal length"):
        tabulated([0, 1, 2], [0, 1])
    with pytest.raises(ValueError, match="finite"):
        tabulated([0, 1, 2], [0, float("nan"), 1])


def test_expression_numerical_derivatives_are_accurate():
    traj = expression("-0.07*cos(2*pi*t/4)")
    w = 2 * math.pi / 4
    for t in (0.0, 0.3, 1.7, 3.9, 12.0):
        np.testing.assert_allclose(
            traj(t),
            [-0.07 * math.cos(w * t), 0.07 * w * math.sin(w * t), 0.07 * w * w * math.cos(w * t)],
            atol=1e-9,
        )


def test_expression_with_given_derivatives_is_exact():
    traj = expression("t**3", velocity="3*t**2", acceleration="6*t")
    np.testing.assert_array_equal(traj(2.0), [8.0, 12.0, 12.0])


def test_expression_time_scale_for_fast_signals():
    traj = expression("0.001*sin(200*t)", time_scale=0.005)
    _, v, a = traj(0.0123)
    assert v == pytest.approx(0.2 * math.cos(200 * 0.0123), abs=1e-9)
    assert a == pytest.approx(-40 * math.sin(200 * 0.0123), abs=1e-6)


@pytest.mark.parametrize(
    "bad",
    [
        "__import__('os').system('true')",
        "t.__class__",
        "open('x')",
        "lambda: 1",
        "[t for t in (1, 2)]",
        "np.sin(t)",
        "sin(t, out=t)",
        "'abc'",
        "x + 1",
        "sin(t",
        "",
    ],
)
def test_expression_refuses_anything_but_arithmetic(bad):
    with pytest.raises(ValueError):
        expression(bad)


def test_expression_conditionals_and_numpy_functions():
    traj = expression("where(t < 1, 0.1*t**2, 0.1*(2*t - 1))")
    assert traj(0.5)[0] == pytest.approx(0.025)
    assert traj(2.0)[0] == pytest.approx(0.3)
    assert traj(2.0)[1] == pytest.approx(0.2, abs=1e-9)
