"""rig.control.trajectory: derivatives vs finite differences, the Appendix B spline, the joins."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rig.control.trajectory import (
    Chapter3Reference,
    Trajectory,
    chapter3_test_reference,
    chapter4_axis2_reference,
    circle_axis1,
    circle_axis2,
    expression,
)


def _fd_check(traj, times, h=1e-5, tol_v=1e-7, tol_a=1e-5):
    for t in times:
        x = traj(t)
        assert x.shape == (3,)
        xp, xm = traj(t + h), traj(t - h)
        np.testing.assert_allclose(x[1], (xp[0] - xm[0]) / (2 * h), atol=tol_v)
        np.testing.assert_allclose(x[2], (xp[1] - xm[1]) / (2 * h), atol=tol_a)


TIMES = np.linspace(0.013, 31.7, 97)


@pytest.mark.parametrize(
    "traj",
    [
        circle_axis1(),
        circle_axis2(),
        circle_axis1(0.05, 2.0),
        chapter3_test_reference(),
        chapter4_axis2_reference(),
        chapter3_test_reference(sine_period=1.0, sine_cycles=4),
    ],
    ids=repr,
)
def test_derivatives_match_finite_differences(traj):
    assert isinstance(traj, Trajectory)
    _fd_check(traj, TIMES)


def test_circle_is_appendix_d_ref_sig():
    amp, T = 0.07, 4.0
    for t in (0.0, 0.37, 1.0, 2.9):
        w = 2 * math.pi / T
        np.testing.assert_allclose(
            circle_axis1()(t),
            [-amp * math.cos(w * t), amp * w * math.sin(w * t), amp * w * w * math.cos(w * t)],
        )
        np.testing.assert_allclose(
            circle_axis2()(t),
            [-3 * amp + amp * math.sin(w * t), amp * w * math.cos(w * t),
             -amp * w * w * math.sin(w * t)],
        )  # fmt: skip


def test_array_input_gives_stacked_output():
    t = np.linspace(0, 5, 11)
    for traj in (circle_axis1(), chapter3_test_reference(), expression("sin(t)")):
        out = traj(t)
        assert out.shape == (3, 11)
        np.testing.assert_allclose(out[:, 4], traj(t[4]), atol=1e-12)


def test_appendix_b_spline_crosses_zero_at_one_metre_per_second():
    ref = chapter3_test_reference()
    x, v, a = ref(ref.crossing_in)
    assert x == pytest.approx(0.0, abs=1e-12)
    assert v == pytest.approx(1.0, abs=1e-12)
    assert a == pytest.approx(0.0, abs=1e-12)
    x, v, _ = ref(ref.crossing_out)
    assert x == pytest.approx(0.0, abs=1e-12)
    assert v == pytest.approx(-1.0, abs=1e-12)
    # Appendix B's t = 0 is 0.1012 s before the crossing: x_r = -0.1000, x_r_dot = 0.9649.
    x, v, _ = ref(ref.crossing_in - 0.1012)
    assert x == pytest.approx(-0.1000, abs=5e-5)
    assert v == pytest.approx(0.9649, abs=5e-5)
    # The spline piece is exactly Appendix B's polynomial.
    for s in (-0.5, -0.1012, 0.05, 0.3, 0.6):
        x, v, a = ref(ref.crossing_in + s)
        assert x == pytest.approx(s - 1.1510 * s**3 + 0.5633 * s**5, abs=1e-13)
        assert v == pytest.approx(1 - 3.4530 * s**2 + 2.8165 * s**4, abs=1e-13)
        assert a == pytest.approx(-6.9060 * s + 11.2660 * s**3, abs=1e-12)


def test_reconstructed_timing_and_amplitudes():
    ref = chapter3_test_reference()
    assert isinstance(ref, Chapter3Reference)
    assert math.isclose(ref.T, 0.68489, abs_tol=1e-5)
    assert ref.peak == pytest.approx(0.4, abs=1e-5)
    assert ref.amplitude == pytest.approx(0.1125, abs=1e-4)
    assert ref.period == pytest.approx(10.7396, abs=1e-4)
    assert ref.crossing_in == pytest.approx(2.6849, abs=1e-4)  # Fig. 3.11(e): 2.6-2.95 s
    assert ref.crossing_out == pytest.approx(8.0547, abs=1e-4)  # Fig. 3.11(f): 7.9-8.25 s
    np.testing.assert_allclose(ref(0.0), [-ref.peak, 0.0, ref.amplitude * math.pi**2], atol=1e-12)
    # periodic, and impacts again inside Fig. 3.21(b)'s 34.6-35.8 s window
    np.testing.assert_allclose(ref(1.234), ref(1.234 + 3 * ref.period), atol=1e-10)
    assert 34.6 < ref.crossing_in + 3 * ref.period < 35.8
    t = np.linspace(0, 3 * ref.period, 30001)
    x = ref(t)
    assert x[0].max() == pytest.approx(0.4, abs=1e-5)
    assert x[0].min() == pytest.approx(-0.4, abs=1e-5)
    assert np.abs(x[1]).max() == pytest.approx(1.0, abs=1e-6)
    # Outside the wall the gate test x_r_dot + mu x_r >= 0 (mu = 9.7) fires only on the spline
    sines = np.abs(x[0]) > ref.peak - 2 * ref.amplitude - 1e-9
    outside = sines & (x[0] < 0)
    assert np.all(x[1][outside] + 9.7 * x[0][outside] < 0)
    # The inner sine stays inside (x_r > 0), the outer one outside.
    assert np.all(x[0][sines & (x[1] ** 2 < 0.2)] != 0)


def test_pieces_join_with_continuous_position_velocity_acceleration():
    ref = chapter3_test_reference()
    To, T = ref.segment, ref.T
    joins = [To / 2, To / 2 + 2 * T, 3 * To / 2 + 2 * T, 3 * To / 2 + 4 * T]
    for tj in joins:
        left, right = ref(tj - 1e-9), ref(tj + 1e-9)
        np.testing.assert_allclose(left, right, atol=1e-7)
        assert abs(left[1]) < 1e-7  # all joins are rest points


def test_axis2_is_axis1_a_quarter_period_later():
    r1, r2 = chapter3_test_reference(), chapter4_axis2_reference()
    d = r1.period / 4
    for t in (0.0, 1.0, 3.3, 7.7, 12.0, 25.0):
        np.testing.assert_allclose(r2(t + d), r1(t), atol=1e-12)
    # Fig. 4.5(b): axis 2 starts "just after leaving" the wall at 1 m/s; Fig. 4.1(e): impact ~5.4 s
    np.testing.assert_allclose(r2(0.0), [0.0, -1.0, 0.0], atol=1e-12)
    assert 5.3 < r2.crossing_in < 5.7
    assert 10.7 < r2.crossing_out < 11.2


def test_bad_reference_parameters_are_refused():
    with pytest.raises(ValueError, match="sine_cycles"):
        chapter3_test_reference(sine_cycles=3)
    with pytest.raises(ValueError, match="sine_period"):
        chapter3_test_reference(sine_period=-1)
    with pytest.raises(ValueError, match="amp"):
        circle_axis1(amp=0)
    with pytest.raises(ValueError, match="period"):
        circle_axis2(period=0)
