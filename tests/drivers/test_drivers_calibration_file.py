"""drivers.calibration_file: TOML format, refusals naming the field, hash, round trip."""

from __future__ import annotations

import datetime as dt
from pathlib import Path

import pytest
import tomli_w

from drivers.calibration_file import (
    CalibrationError,
    default_calibration,
    dumps_calibration,
    load_calibration,
    save_calibration,
)
from drivers.signals import SIGNALS, UNITS, SignalMap


@pytest.fixture
def cal():
    return default_calibration(rig_id="arm-1", operator="tester", date=dt.date(2024, 5, 1))


def _write(tmp_path: Path, data: dict) -> Path:
    p = tmp_path / "cal.toml"
    p.write_text(tomli_w.dumps(data))
    return p


def test_round_trip(tmp_path, cal):
    p = save_calibration(cal, tmp_path / "c.toml")
    back = load_calibration(p)
    assert back == cal
    assert back.content_hash == cal.content_hash
    assert cal.content_hash.startswith("sha256:") and len(cal.content_hash) == 71
    assert [n for n, _ in back.signal_items()] == list(SIGNALS)
    assert SignalMap.from_calibration(back).scales == SignalMap().scales


def test_hash_ignores_formatting_not_values(tmp_path, cal):
    text = dumps_calibration(cal)
    p = tmp_path / "a.toml"
    p.write_text("# a comment\n\n" + text.replace(" = ", "   =   "))
    assert load_calibration(p).content_hash == cal.content_hash
    p.write_text(text.replace("gain = 9.0", "gain = 9.01"))
    assert load_calibration(p).content_hash != cal.content_hash


def test_datetime_and_method_accepted(tmp_path, cal):
    data = cal.model_dump(mode="python")
    data["date"] = dt.datetime(2024, 5, 1, 12, 30)
    del data["signals"]["q1"]["method"]
    back = load_calibration(_write(tmp_path, data))
    assert back.signals.q1.method == ""
    assert back.date == dt.datetime(2024, 5, 1, 12, 30)


def test_missing_file(tmp_path):
    with pytest.raises(CalibrationError, match="not found"):
        load_calibration(tmp_path / "nope.toml")


def test_broken_toml(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("rig_id = 'x'\n[signals.F1\ngain = 1\n")
    with pytest.raises(CalibrationError, match="not valid TOML"):
        load_calibration(p)
    p.write_bytes(b"\xff\xfe\x00")
    with pytest.raises(CalibrationError, match=r"bad\.toml"):
        load_calibration(p)


def _mutated(cal, path: tuple[str, ...], value=None, delete=False) -> dict:
    data = cal.model_dump(mode="python")
    node = data
    for key in path[:-1]:
        node = node[key]
    if delete:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return data


@pytest.mark.parametrize(
    ("path", "value", "delete", "field", "words"),
    [
        (("signals", "q2"), None, True, "signals.q2", "missing"),
        (("signals",), None, True, "signals", "missing"),
        (("rig_id",), None, True, "rig_id", "missing"),
        (("operator",), "", False, "operator", "at least 1"),
        (("format_version",), 2, False, "format_version", "1"),
        (("signals", "F1", "unit"), "V/N", False, "signals.F1.unit", "'N/V'"),
        (("signals", "q1_dot", "unit"), "rad/V", False, "signals.q1_dot.unit", "'rad/s/V'"),
        (("signals", "tau1", "unit"), "Nm/V", False, "signals.tau1.unit", "'V/Nm'"),
        (("signals", "F1", "gain"), 0.0, False, "signals.F1.gain", "> 0"),
        (("signals", "tau2", "gain"), -2.0, False, "signals.tau2.gain", "> 0"),
        (("signals", "q1", "gain"), float("nan"), False, "signals.q1.gain", "finite"),
        (("signals", "q1", "gain"), "0.2", False, "signals.q1.gain", "number"),
        (("signals", "q1", "offset"), float("inf"), False, "signals.q1.offset", "finite"),
        (("signals", "q2", "residual"), -1.0, False, "signals.q2.residual", ">= 0"),
        (("signals", "q2", "date"), None, True, "signals.q2.date", "missing"),
        (("signals", "q2", "date"), "yesterday", False, "signals.q2.date: must be", "date-time"),
        (("signals", "q2", "gain"), None, True, "signals.q2.gain", "missing"),
        (("signals", "q3"), {"gain": 1.0}, False, "signals.q3", "unknown key"),
        (("signals", "F1", "scale"), 1.0, False, "signals.F1.scale", "unknown key"),
    ],
)
def test_refusals_name_the_field(tmp_path, cal, path, value, delete, field, words):
    p = _write(tmp_path, _mutated(cal, path, value, delete))
    with pytest.raises(CalibrationError) as info:
        load_calibration(p)
    msg = str(info.value)
    assert str(p) in msg
    assert field in msg
    assert words in msg
    assert msg.count(field) == 1  # one reason a field (a date is not said once per type)


def test_units_documented():
    assert UNITS == {
        "F1": "N/V",
        "q1": "rad/V",
        "q1_dot": "rad/s/V",
        "q2": "rad/V",
        "q2_dot": "rad/s/V",
        "tau1": "V/Nm",
        "tau2": "V/Nm",
    }


def test_a_gain_far_from_appendix_d_is_refused(tmp_path):
    from drivers.calibration_file import (
        CalibrationError,
        default_calibration,
        dumps_calibration,
        load_calibration,
    )

    text = dumps_calibration(default_calibration())
    assert "gain = 9.0" in text
    path = tmp_path / "cal.toml"
    path.write_text(text.replace("gain = 9.0", "gain = 1e300", 1))
    with pytest.raises(CalibrationError, match=r"F1.*Appendix D"):
        load_calibration(path)
    load_calibration_ok = tmp_path / "ok.toml"
    load_calibration_ok.write_text(text.replace("gain = 9.0", "gain = 9.72", 1))  # +8 %: fine
    assert load_calibration(load_calibration_ok).signals.F1.gain == 9.72
