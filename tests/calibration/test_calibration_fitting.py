"""Least-squares fits, residuals, repeatability and tolerance checks (calibration.fitting)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from calibration.fitting import (
    Tolerance,
    average,
    check,
    fit_linear,
    fit_proportional,
    repeatability,
)


def test_exact_line_is_recovered_with_zero_residuals():
    x = np.array([-5.0, -2.0, 0.0, 3.0, 7.5])
    fit = fit_linear(x, 0.2094 * x + math.pi / 2)
    assert fit.gain == pytest.approx(0.2094, rel=1e-12)
    assert fit.offset == pytest.approx(math.pi / 2, rel=1e-12)
    assert fit.max_residual < 1e-12
    assert fit.gain_stderr < 1e-12
    assert fit.nonlinearity < 1e-12
    assert fit.inverse(fit.predict(1.25)) == pytest.approx(1.25)


@settings(max_examples=50, deadline=None)
@given(
    gain=st.floats(0.05, 50.0),
    offset=st.floats(-5.0, 5.0),
    noise=st.floats(1e-4, 1e-2),
    seed=st.integers(0, 2**31 - 1),
)
def test_noisy_line_stays_within_its_standard_error(gain, offset, noise, seed):
    rng = np.random.default_rng(seed)
    x = np.linspace(-8, 8, 40)
    y = gain * x + offset + rng.normal(0, noise * gain, x.size)
    fit = fit_linear(x, y)
    assert abs(fit.gain - gain) < 6 * fit.gain_stderr + 1e-12
    assert abs(fit.offset - offset) < 6 * fit.offset_stderr + 1e-12
    assert fit.rms_residual == pytest.approx(np.sqrt(np.mean(np.square(fit.residuals))))


def test_proportional_fit_through_origin():
    fit = fit_proportional([1.0, 2.0, 4.0], [9.0, 18.0, 36.0])
    assert fit.through_origin and fit.offset == 0.0
    assert fit.gain == pytest.approx(9.0)


@pytest.mark.parametrize(
    ("x", "y", "match"),
    [
        ([1.0], [1.0], "at least 2"),
        ([1.0, 1.0, 1.0], [1.0, 2.0, 3.0], "same reading"),
        ([1.0, float("nan")], [1.0, 2.0], "NaN"),
        ([1.0, 2.0], [1.0], "equal length"),
    ],
)
def test_bad_points_are_refused(x, y, match):
    with pytest.raises(ValueError, match=match):
        fit_linear(x, y)


def test_nonlinear_potentiometer_is_rejected_and_says_why():
    x = np.linspace(-7, 7, 7)
    y = 0.2094 * x + 0.004 * x**2  # a bowed track: up to ~0.2 rad off a line
    fit = fit_linear(x, y)
    tol = Tolerance(max_residual=0.005, max_nonlinearity=0.005)
    v = check(fit, tol, signal="q1", unit="rad", nominal_gain=0.2094)
    assert not v.ok
    text = " ".join(v.reasons)
    assert "q1" in text and "non-linearity" in text and "residual" in text


def test_gain_far_from_nominal_is_a_wiring_fault():
    fit = fit_linear([0.0, 1.0, 2.0], [0.0, -9.0, -18.0])  # reversed gauge leads
    v = check(fit, Tolerance(), signal="F1", unit="N", nominal_gain=9.0)
    assert not v.ok and "reversed" in v.reasons[0]


def test_gain_uncertainty_limit():
    rng = np.random.default_rng(0)
    x = np.linspace(0, 1, 4)
    fit = fit_linear(x, 9 * x + rng.normal(0, 0.5, 4))
    v = check(fit, Tolerance(max_gain_rel_stderr=0.001), signal="F1", unit="N", nominal_gain=9)
    assert not v.ok and "uncertainty" in v.reasons[0]


def test_repeatability_of_the_thesis_gauge_test():
    # Chapter 5.3 fn. 2: -3 N applied 20 times, variation up to +-10 %
    values = -3.0 * (1 + np.linspace(-0.1, 0.1, 20))
    rep = repeatability(values)
    assert rep.n == 20
    assert rep.mean == pytest.approx(-3.0)
    assert rep.max_dev_frac == pytest.approx(0.1)
    fit = fit_linear([0, 1, 2], [0, 1, 2])
    tol = Tolerance(max_repeatability=0.05, gain_range=None)
    v = check(fit, tol, signal="F1", unit="N", repeat=rep)
    assert not v.ok and "vary by up to 10 %" in v.reasons[0]


def test_average():
    a = average([1.0, 2.0, 3.0, 4.0])
    assert a.mean == 2.5 and a.n == 4
    assert a.sem == pytest.approx(a.std / 2)
    with pytest.raises(ValueError):
        average([])
