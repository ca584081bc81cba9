"""drivers.signals: Appendix D.1 channel map and scaling, calibration override."""

from __future__ import annotations

import datetime as dt
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers import signals as sg
from drivers.calibration_file import default_calibration, parse_calibration


def _d1_ad_convert(v):
    """AD_convert of Appendix D.1, literally."""
    F_v_ratio1 = 9 / 1
    q_v_ratio1 = (math.pi / 2) / 7.5
    q_dot_v_ratio1 = 5 / 3
    q_v_ratio2 = (math.pi / 2) / 7.5
    q_dot_v_ratio2 = 5 / 3
    return (
        v[0] * F_v_ratio1,
        v[1] * q_v_ratio1 + math.pi / 2,
        v[2] * q_dot_v_ratio1,
        v[3] * q_v_ratio2,
        v[4] * q_dot_v_ratio2,
    )


def _d1_da_convert(tau1, tau2):
    def sat(a):
        return 1 if a > 1 else (-1 if a < -1 else a)

    return (-9.99 * sat(tau1 * (10 / 20) / 9.99), -9.99 * sat(tau2 * (10 / 5) / 9.99))


def test_channel_map():
    assert sg.AD_SIGNALS == ("F1", "q1", "q1_dot", "q2", "q2_dot")
    assert [sg.CHANNELS[s] for s in sg.AD_SIGNALS] == [0, 1, 2, 3, 4]
    assert sg.CHANNELS["tau1"] == 0 and sg.CHANNELS["tau2"] == 1


@given(st.lists(st.floats(-10, 10), min_size=5, max_size=5))
def test_defaults_are_ad_convert(v):
    m = sg.SignalMap().ad_to_physical(np.array(v))
    assert (m.F1, m.q1, m.q1_dot, m.q2, m.q2_dot) == pytest.approx(_d1_ad_convert(v), abs=1e-12)


def test_default_values():
    m = sg.SignalMap().ad_to_physical([1.0, 7.5, 3.0, -7.5, -3.0])
    assert m.F1 == 9.0
    assert m.q1 == pytest.approx(math.pi)
    assert m.q1_dot == pytest.approx(5.0)
    assert m.q2 == pytest.approx(-math.pi / 2)
    assert m.q2_dot == pytest.approx(-5.0)
    assert m.q.tolist() == [m.q1, m.q2]
    assert m.q_dot.tolist() == [m.q1_dot, m.q2_dot]


@given(st.floats(-1e6, 1e6), st.floats(-1e6, 1e6))
def test_torque_to_da_is_da_convert(t1, t2):
    v = sg.SignalMap().torque_to_da(np.array([t1, t2]))
    assert tuple(v) == _d1_da_convert(t1, t2)
    assert np.all(np.abs(v) <= 9.99)


def test_torque_to_da_values():
    smap = sg.SignalMap()
    assert smap.torque_to_da([1.0, 1.0]).tolist() == pytest.approx([-0.5, -2.0])
    assert smap.torque_to_da([100.0, -100.0]).tolist() == [-9.99, 9.99]
    assert smap.torque_to_da([1e308, -1e308]).tolist() == [-9.99, 9.99]
    assert smap.da_to_torque(smap.torque_to_da([1.5, -0.7])) == pytest.approx([1.5, -0.7])


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_torque_refused(bad):
    smap = sg.SignalMap()
    with pytest.raises(sg.NonFiniteOutputError, match="not finite"):
        smap.torque_to_da([bad, 0.0])
    with pytest.raises(sg.NonFiniteOutputError):
        smap.torque_to_da(np.array([0.0, bad]))


def test_physical_to_ad_inverts():
    smap = sg.SignalMap()
    v = np.array([0.3, -2.0, 1.0, 4.0, -0.5])
    assert smap.physical_to_ad(smap.ad_to_physical(v)) == pytest.approx(v)


def test_calibration_overrides_defaults():
    cal = default_calibration(date=dt.date(2024, 1, 1))
    data = cal.model_dump(mode="python")
    data["signals"]["F1"]["gain"] = 10.0
    data["signals"]["F1"]["offset"] = -0.5
    data["signals"]["q2"]["offset"] = 0.01
    data["signals"]["tau2"]["gain"] = 2.5
    data["signals"]["tau2"]["offset"] = 0.1
    cal2 = parse_calibration(data)
    smap = sg.SignalMap.from_calibration(cal2)
    m = smap.ad_to_physical([1.0, 0.0, 0.0, 0.0, 0.0])
    assert abs(m.F1 - 9.5) < 1e-12
    assert m.q2 == pytest.approx(0.01)
    assert m.q1 == pytest.approx(math.pi / 2)  # untouched signal: same as the default
    assert smap.torque_to_da([0.0, 1.0])[1] == pytest.approx(-2.6)
    assert smap.calibration_hash == cal2.content_hash != cal.content_hash
    assert sg.SignalMap().calibration_hash is None


def test_scale_refuses_bad_gain():
    with pytest.raises(ValueError, match="gain"):
        sg.SignalScale(0.0)
    with pytest.raises(ValueError, match="unknown signal"):
        sg.SignalMap({"F3": sg.SignalScale(1.0)})
