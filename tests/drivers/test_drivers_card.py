"""drivers.card: the DT2801 codec of Appendix D.2 and the Card interface."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers import card


def test_d2_constants():
    assert card.volts_to_code(0.0) == 2048 == card.CODE_ZERO
    assert card.volts_to_code(-10.0) == 0
    assert card.volts_to_code(10.0) == 4095  # 4096 clamped (the Pascal would overflow High)
    assert card.volts_to_code(9.99) == 4093  # TRUNC(19.99*204.8 = 4093.95)
    assert card.volts_to_code(-9.99) == 2  # TRUNC(0.01*204.8 = 2.048)
    assert card.volts_to_code(-20.0) == 0
    assert card.volts_to_code(20.0) == 4095
    assert card.code_to_volts(0) == -10.0
    assert card.code_to_volts(2048) == 0.0
    assert card.code_to_volts(4095) == pytest.approx(10 - 20 / 4096)


def test_da_code_is_trunc_not_round():
    """The DA direction is D.2 Out_Voltage's TRUNC."""
    lsb = 20 / 4096
    assert card.volts_to_code(0.99 * lsb) == 2048
    assert card.volts_to_code(-0.01 * lsb) == 2047


def test_ad_code_is_nearest_mid_tread():
    """The AD direction is an ADC's conversion: transitions at +-1/2 LSB around code * LSB."""
    lsb = 20 / 4096
    assert card.volts_to_code_nearest(0.0) == 2048
    assert card.volts_to_code_nearest(0.49 * lsb) == 2048
    assert card.volts_to_code_nearest(-0.49 * lsb) == 2048
    assert card.volts_to_code_nearest(0.51 * lsb) == 2049
    assert card.volts_to_code_nearest(-0.51 * lsb) == 2047
    assert card.volts_to_code_nearest(-10.0) == 0
    assert card.volts_to_code_nearest(-10.0 - 0.4 * lsb) == 0
    assert card.volts_to_code_nearest(10.0) == 4095  # clamped
    assert card.volts_to_code_nearest(-20.0) == 0 and card.volts_to_code_nearest(20.0) == 4095
    assert card.volts_to_code_nearest(0.5 / 8, 8) == card.volts_to_code_nearest(0.5)
    with pytest.raises(ValueError, match="gain"):
        card.volts_to_code_nearest(0.0, 3)
    for bad in (math.nan, math.inf, -math.inf):
        with pytest.raises(ValueError, match="finite"):
            card.volts_to_code_nearest(bad)
        with pytest.raises(ValueError, match="finite"):
            card.volts_to_codes_nearest([0.0, bad])


@given(st.floats(-10, 10 - 20 / 4096, allow_nan=False), st.sampled_from(card.AD_GAINS))
def test_ad_read_back_within_half_an_lsb(v, gain):
    v = v / gain
    back = card.code_to_volts(card.volts_to_code_nearest(v, gain), gain)
    assert abs(back - v) <= 0.5 * 20 / 4096 / gain + 1e-12


@given(st.integers(0, 4095), st.sampled_from(card.AD_GAINS))
def test_every_code_round_trips_through_the_adc(code, gain):
    assert card.volts_to_code_nearest(card.code_to_volts(code, gain), gain) == code


def test_ad_conversion_is_unbiased_and_da_is_half_an_lsb_low():
    """Over a dense sweep the mean read-back error of the ADC is ~0; TRUNC's is -1/2 LSB."""
    lsb = 20 / 4096
    v = np.linspace(-5.0, 5.0, 200_001)
    ad = card.codes_to_volts(card.volts_to_codes_nearest(v)) - v
    da = card.codes_to_volts(card.volts_to_codes(v)) - v
    assert abs(ad.mean()) < 0.01 * lsb and np.abs(ad).max() <= 0.5 * lsb + 1e-12
    assert da.mean() == pytest.approx(-0.5 * lsb, abs=0.01 * lsb)


@pytest.mark.parametrize("gain", card.AD_GAINS)
def test_gains(gain):
    assert card.code_to_volts(4095, gain) == pytest.approx((10 - 20 / 4096) / gain)
    assert card.volts_to_code(1.0 / gain, gain) == card.volts_to_code(1.0)
    with pytest.raises(ValueError, match="gain"):
        card.volts_to_code(0.0, 3)


@given(st.integers(0, 4095), st.sampled_from(card.AD_GAINS))
def test_every_code_round_trips(code, gain):
    assert card.volts_to_code(card.code_to_volts(code, gain), gain) == code


@given(st.floats(-10, 10 - 20 / 4096, allow_nan=False), st.sampled_from(card.AD_GAINS))
def test_read_back_within_one_lsb_below(v, gain):
    v = v / gain
    back = card.code_to_volts(card.volts_to_code(v, gain), gain)
    assert v - 20 / 4096 / gain - 1e-12 <= back <= v + 1e-12


def test_non_finite_refused():
    for bad in (math.nan, math.inf, -math.inf):
        with pytest.raises(ValueError, match="finite"):
            card.volts_to_code(bad)
        with pytest.raises(ValueError, match="finite"):
            card.volts_to_codes([0.0, bad])
    with pytest.raises(ValueError):
        card.code_to_volts(4096)


def test_vectorised_matches_scalar():
    v = np.linspace(-12, 12, 2001)
    codes = card.volts_to_codes(v)
    assert codes.tolist() == [card.volts_to_code(float(x)) for x in v]
    nearest = card.volts_to_codes_nearest(v, 2)
    assert nearest.tolist() == [card.volts_to_code_nearest(float(x), 2) for x in v]
    assert np.allclose(card.codes_to_volts(codes), [card.code_to_volts(int(c)) for c in codes])


def test_code_card_exchange():
    c = card.CodeCard()
    for ch, v in enumerate([1.0, -2.0, 3.0, 9.0, -9.5]):
        c.set_input(ch, v)
    ad = c.exchange([1.0, -1.0])
    assert ad.shape == (5,)
    assert np.all(np.abs(ad - [1.0, -2.0, 3.0, 9.0, -9.5]) <= 0.5 * 20 / 4096)  # nearest code
    assert c.da_codes.tolist() == [card.volts_to_code(1.0), card.volts_to_code(-1.0)]
    assert c.read_volts(3, 8) == card.code_to_volts(4095, 8)  # 9 V in: saturates at gain 8
    with pytest.raises(ValueError):
        c.exchange([1.0])
