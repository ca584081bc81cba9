"""Calibration file: per-signal gain and offset on top of the Appendix D.1 defaults (TOML).

Format (``format_version = 1``; every key below is required, no other key is allowed)::

    format_version = 1
    rig_id = "lanzon-arm"            # which rig this file belongs to
    operator = "A. Lanzon"
    date = 1997-06-01                # TOML date or date-time

    [signals.F1]                     # one table per signal: F1 q1 q1_dot q2 q2_dot tau1 tau2
    gain = 9.0                       # > 0, in `unit`
    offset = 0.0                     # in the physical unit (DA signals: volts)
    unit = "N/V"                     # must equal drivers.signals.UNITS[signal]
    date = 1997-06-01
    residual = 0.02                  # >= 0: rms fit residual, physical unit (DA: N m)
    method = "bench press_gauge"     # optional free text (how the value was obtained)

Units (the gain's unit; see ``drivers/signals.py`` for the formulas): F1 ``"N/V"``, q1 and q2
``"rad/V"``, q1_dot and q2_dot ``"rad/s/V"``, tau1 and tau2 ``"V/Nm"``.

:func:`load_calibration` refuses a missing file, broken TOML, a missing or unknown signal or key, a
wrong unit, a non-positive or non-finite gain, ... with a :class:`CalibrationError` whose message
names the file and the field (``signals.F1.gain``). :attr:`Calibration.content_hash` is the sha256
of the canonical content (sorted-key JSON of the validated model), so formatting and comments do not
change it but any value does; runs record it.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import json
import math
import tomllib
from collections.abc import Iterator
from pathlib import Path
from typing import Any, Literal

import tomli_w
from pydantic import BaseModel, ConfigDict, Field, ValidationError, ValidationInfo, field_validator

from drivers.errors import CalibrationError
from drivers.host.paths import replace_file
from drivers.signals import DEFAULT_SCALES, SIGNALS, UNITS

FORMAT_VERSION = 1


#: a calibrated gain lies within this factor of Appendix D's nominal one (either way): a file
#: with 1e300 N/V, or a unit slip of 1000, is refused rather than driving the arm
GAIN_RANGE = 100.0


class SignalCalibration(BaseModel):
    """Calibration of one signal (gain in ``unit``, offset in the physical unit)."""

    model_config = ConfigDict(extra="forbid", strict=True)

    gain: float
    offset: float
    unit: str
    date: dt.datetime | dt.date
    residual: float
    method: str = ""

    @field_validator("gain")
    @classmethod
    def _gain_positive(cls, v: float) -> float:
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"gain = {v!r} must be finite and > 0")
        return v

    @field_validator("offset")
    @classmethod
    def _offset_finite(cls, v: float) -> float:
        if not math.isfinite(v):
            raise ValueError(f"offset = {v!r} must be finite")
        return v

    @field_validator("residual")
    @classmethod
    def _residual_nonneg(cls, v: float) -> float:
        if not (math.isfinite(v) and v >= 0):
            raise ValueError(f"residual = {v!r} must be finite and >= 0")
        return v


class Signals(BaseModel):
    """One :class:`SignalCalibration` per signal of ``drivers.signals.SIGNALS``."""

    model_config = ConfigDict(extra="forbid", strict=True)

    F1: SignalCalibration
    q1: SignalCalibration
    q1_dot: SignalCalibration
    q2: SignalCalibration
    q2_dot: SignalCalibration
    tau1: SignalCalibration
    tau2: SignalCalibration

    @field_validator("*")
    @classmethod
    def _unit(cls, v: SignalCalibration, info: ValidationInfo) -> SignalCalibration:
        want = UNITS[info.field_name]
        if v.unit != want:
            raise ValueError(f"unit = {v.unit!r} must be {want!r} (unit of the gain)")
        nominal = DEFAULT_SCALES[info.field_name].gain
        if not nominal / GAIN_RANGE <= v.gain <= nominal * GAIN_RANGE:
            raise ValueError(
                f"gain = {v.gain!r} {want} is more than {GAIN_RANGE:g}x from Appendix D's "
                f"{nominal:.6g} {want}: not a calibration of this rig's signal"
            )
        return v


class Calibration(BaseModel):
    """A validated calibration file."""

    model_config = ConfigDict(extra="forbid", strict=True)

    format_version: Literal[1] = FORMAT_VERSION
    rig_id: str = Field(min_length=1)
    operator: str = Field(min_length=1)
    date: dt.datetime | dt.date
    signals: Signals

    def signal_items(self) -> Iterator[tuple[str, SignalCalibration]]:
        """``(name, SignalCalibration)`` in ``drivers.signals.SIGNALS`` order."""
        for name in SIGNALS:
            yield name, getattr(self.signals, name)

    def canonical_json(self) -> str:
        """Sorted-key compact JSON of the content (what :attr:`content_hash` hashes)."""
        return json.dumps(self.model_dump(mode="json"), sort_keys=True, separators=(",", ":"))

    @property
    def content_hash(self) -> str:
        """``sha256:<hex>`` of :meth:`canonical_json`."""
        return "sha256:" + hashlib.sha256(self.canonical_json().encode()).hexdigest()


def _format_errors(exc: ValidationError) -> str:
    lines: list[str] = []
    for err in exc.errors():
        parts = [str(p) for p in err["loc"]]
        loc = ".".join(parts)
        if len(parts) >= 2 and parts[-2] == "date" and parts[-1] in ("datetime", "date"):
            # one reason for the field, not one per branch of ``datetime | date``
            line = (
                f"{'.'.join(parts[:-1])}: must be a TOML date (2026-03-01) or date-time "
                f"(got {err.get('input')!r})"
            )
            if line not in lines:
                lines.append(line)
            continue
        if err["type"] == "value_error":
            msg = str(err.get("ctx", {}).get("error", err["msg"]))
            key = msg.split(" = ", 1)[0]
            if " = " in msg and key.isidentifier():
                # "gain = -1 must be > 0" at loc signals.F1.gain -> "signals.F1.gain = -1 ..."
                head = parts[:-1] if parts and parts[-1] == key else parts
                lines.append(".".join([*head, msg]))
                continue
        elif err["type"] == "missing":
            msg = "missing"
            if err["loc"][:1] == ("signals",) and len(err["loc"]) == 2:
                msg += f" (every signal is required: {', '.join(SIGNALS)})"
        elif err["type"] == "extra_forbidden":
            msg = f"unknown key (value {err.get('input')!r})"
        else:
            msg = f"{err['msg']} (got {err.get('input')!r})"
        lines.append(f"{loc}: {msg}" if loc else msg)
    return "; ".join(lines)


def parse_calibration(data: dict[str, Any], source: str = "<data>") -> Calibration:
    """Validate a parsed TOML document; :class:`CalibrationError` names the field."""
    try:
        return Calibration.model_validate(data)
    except ValidationError as exc:
        raise CalibrationError(f"calibration file {source}: {_format_errors(exc)}") from None


def load_calibration(path: str | Path) -> Calibration:
    """Read and validate a calibration file (see the module docstring for the format)."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except FileNotFoundError:
        raise CalibrationError(f"calibration file {p}: not found") from None
    except OSError as exc:
        raise CalibrationError(f"calibration file {p}: cannot be read ({exc})") from None
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise CalibrationError(f"calibration file {p}: not UTF-8 text ({exc})") from None
    except tomllib.TOMLDecodeError as exc:
        raise CalibrationError(f"calibration file {p}: not valid TOML ({exc})") from None
    return parse_calibration(data, str(p))


def dumps_calibration(cal: Calibration) -> str:
    """The TOML text of a calibration (what :func:`save_calibration` writes)."""
    data = cal.model_dump(mode="python")
    head = (
        "# Rig calibration (drivers/calibration_file.py, format_version 1).\n"
        "# AD: physical = gain*volts + offset; DA: volts = -9.99*sat((gain*tau + offset)/9.99)\n"
    )
    return head + tomli_w.dumps(data)


def save_calibration(cal: Calibration, path: str | Path) -> Path:
    """Write ``cal`` as TOML to ``path`` (atomically: temp file then rename); returns the path."""
    p = Path(path)
    text = dumps_calibration(cal)
    return replace_file(p, lambda tmp: tmp.write_text(text, encoding="utf-8"))


def default_calibration(
    rig_id: str = "default",
    operator: str = "thesis Appendix D.1",
    date: dt.date | None = None,
) -> Calibration:
    """A calibration holding the Appendix D.1 constants (residual 0, method "thesis default")."""
    day = date or dt.date.today()
    signals = {
        name: {
            "gain": DEFAULT_SCALES[name].gain,
            "offset": DEFAULT_SCALES[name].offset,
            "unit": UNITS[name],
            "date": day,
            "residual": 0.0,
            "method": "thesis default (Appendix D.1)",
        }
        for name in SIGNALS
    }
    return Calibration.model_validate(
        {"rig_id": rig_id, "operator": operator, "date": day, "signals": signals}
    )
