"""Configuration of the virtual rig: :class:`VirtualRigConfig` (pydantic, TOML).

A TOML file has the sections ``[plant]``, ``[motors]``, ``[wall]``, ``[sensors]`` (with one
sub-table per AD signal: ``[sensors.F1]``, ``[sensors.q1]``, ``[sensors.q1_dot]``, ``[sensors.q2]``,
``[sensors.q2_dot]``), ``[faults]`` and ``[watchdog]``; every key is optional and defaults to the
thesis rig (Chapter 5, Appendix D). Unknown keys are refused (``extra="forbid"``) and every refused
value is reported as ``key = value: reason`` (:class:`VirtualRigConfigError`), e.g.
``wall.stiffness = 1e9: must satisfy 1e3 <= k <= 1e8 N/m``.

SI units throughout: s, m, rad, N, N m, V. ``virtual_hw`` does not import ``rig``; this module has
its own tiny loader (:func:`load_rig_config`).

Example (a rig off nominal, to calibrate; the full one is ``virtual_hw/rig_off_nominal.toml``)::

    [sensors.F1]
    gain_error = 0.08        # true gauge amplifier gain 8 % above the nominal 9 N/V
    [sensors.q1]
    gain_error = -0.04
    offset_error = 0.03      # rad
    [wall]
    stiffness = 2e4
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from rig.config import quoted_scalars
from virtual_hw.errors import VirtualRigConfigError

__all__ = [
    "SIGNALS",
    "FaultsConfig",
    "MotorsConfig",
    "PlantConfig",
    "SensorChannelConfig",
    "SensorsConfig",
    "VirtualRigConfig",
    "VirtualRigConfigError",
    "WallConfig",
    "WatchdogConfig",
    "load_rig_config",
    "validate_rig_config",
]

#: AD signal names in channel order (docs/design.md §4, Appendix D.1 ``AD_convert``).
SIGNALS: tuple[str, ...] = ("F1", "q1", "q1_dot", "q2", "q2_dot")
_AD_GAINS = (1, 2, 4, 8)


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", populate_by_name=True, frozen=True)


def _pair_nonneg(name: str, v: tuple[float, float]) -> tuple[float, float]:
    for x in v:
        if not (math.isfinite(x) and x >= 0):
            raise ValueError(f"{name} = {list(v)} must be finite and >= 0 per joint")
    return v


class PlantConfig(_Model):
    """The arm and its joint friction (Chapter 5.1; Karnopp stick-slip, ``virtual_hw.friction``).

    step_s [s]: fixed integration step (<= 1e-4 s, i.e. >= 10 kHz). q0 [rad]: initial joint
    angles; None = the pose whose tip is at the start of the thesis reference circle,
    x = (-0.07, -0.21) m in the compliance frame (``ref_sig1``, ``ref_sig2`` at t = 0), elbow
    q2 > 0. viscous [N m s/rad], coulomb [N m], stiction [N m] (breakaway, >= coulomb) per joint;
    stick_velocity [rad/s]: the Karnopp band inside which a joint may stick.
    """

    urdf: str | None = None
    step_s: float = 1e-4
    q0: tuple[float, float] | None = None
    viscous: tuple[float, float] = (0.010, 0.004)
    coulomb: tuple[float, float] = (0.040, 0.015)
    stiction: tuple[float, float] = (0.060, 0.020)
    stick_velocity: float = 1e-3

    @field_validator("urdf")
    @classmethod
    def _urdf(cls, v: str | None) -> str | None:
        if v is not None:
            from virtual_hw.plant import load_arm_model

            load_arm_model(v)  # ValueError: missing, unreadable, not this arm
        return v

    @field_validator("step_s")
    @classmethod
    def _step(cls, v: float) -> float:
        if not (math.isfinite(v) and 0 < v <= 1e-4):
            raise ValueError(f"step_s = {v} must satisfy 0 < step_s <= 1e-4 s (>= 10 kHz)")
        return v

    @field_validator("viscous", "coulomb", "stiction")
    @classmethod
    def _nonneg(cls, v: tuple[float, float], info) -> tuple[float, float]:
        return _pair_nonneg(info.field_name, v)

    @field_validator("stick_velocity")
    @classmethod
    def _dv(cls, v: float) -> float:
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"stick_velocity = {v} must be > 0 rad/s")
        return v

    @model_validator(mode="after")
    def _stiction_ge_coulomb(self) -> PlantConfig:
        for i in range(2):
            if self.stiction[i] < self.coulomb[i]:
                raise ValueError(
                    f"stiction = {list(self.stiction)} must be >= coulomb = {list(self.coulomb)} "
                    f"(joint {i + 1}; breakaway torque >= sliding torque)"
                )
        return self


class MotorsConfig(_Model):
    """Power amplifiers and d.c. motors (Appendix D.1 ``DA_convert``, ``v_tau_ratio``).

    The loop sends V = -9.99 sat(tau ratio / 9.99); the amplifier and motor turn it back into
    tau = -(1 + gain_error) V / ratio, saturated at +-torque_limit [N m], through an optional
    first-order lag lag_s [s] (0 = none). v_tau_ratio [V/(N m)]: Appendix D's 10/20 and 10/5.
    command_delay_s [s, rig time]: a DA command takes effect this long after the sample it
    answers (0 = when it arrives), so that lockstep runs can study the delay sources of Section
    5.3 (the loop's computation and the card's conversion); a zero command is never delayed.
    """

    v_tau_ratio: tuple[float, float] = (10 / 20, 10 / 5)
    gain_error: tuple[float, float] = (0.0, 0.0)
    torque_limit: tuple[float, float] = (20.0, 5.0)
    lag_s: float = 0.0
    command_delay_s: float = 0.0

    @field_validator("command_delay_s")
    @classmethod
    def _delay(cls, v: float) -> float:
        if not (math.isfinite(v) and 0 <= v <= 0.1):
            raise ValueError(f"command_delay_s = {v} must satisfy 0 <= delay <= 0.1 s")
        return v

    @field_validator("v_tau_ratio", "torque_limit")
    @classmethod
    def _pos(cls, v: tuple[float, float], info) -> tuple[float, float]:
        for x in v:
            if not (math.isfinite(x) and x > 0):
                raise ValueError(f"{info.field_name} = {list(v)} must be finite and > 0 per axis")
        return v

    @field_validator("gain_error")
    @classmethod
    def _gerr(cls, v: tuple[float, float]) -> tuple[float, float]:
        for x in v:
            if not (math.isfinite(x) and -0.5 < x < 0.5):
                raise ValueError(f"gain_error = {list(v)} must satisfy -0.5 < e < 0.5 per axis")
        return v

    @field_validator("lag_s")
    @classmethod
    def _lag(cls, v: float) -> float:
        if not (math.isfinite(v) and 0 <= v <= 0.1):
            raise ValueError(f"lag_s = {v} must satisfy 0 <= lag_s <= 0.1 s")
        return v


class WallConfig(_Model):
    """The perspex wall and the strain gauges behind it (Chapter 5.1 and 5.3, Figure 5.7).

    The wall is the line x1 = 0 of the compliance frame (beta [rad], co [m] as Appendix D
    ``JointToTask``); x1 > 0 is penetration. Contact force on the tool, compliance frame:
    F1 = min(0, -stiffness x1 - damping x1_dot) while x1 > 0, else 0 (unilateral, never pulls);
    stiffness [N/m] in 1e3..1e8 (thesis: "of the order of 1e4"), damping [N s/m].
    The gauges see F1 through the wall plate, a second-order low-pass (unit DC gain) of natural
    frequency plate_frequency_hz [Hz] and damping ratio plate_damping_ratio, times a gain factor
    drawn uniformly in 1 +- unrepeatability for each new contact (a contact is new after the
    force has been zero for recontact_s [s]); thesis footnote 2 p. 69: +-10 %.
    """

    enabled: bool = True
    # identified from the thesis's Figs. 5.5/5.6 (issue 11, rig.studies.identify, README "The
    # default rig is the thesis's rig"); virtual_hw/rig_stiff_wall.toml keeps 1e4 N/m, 10 N s/m,
    # 100 Hz, 0.1
    stiffness: float = 1e3
    damping: float = 11.5
    beta: float = -math.pi / 2
    co: tuple[float, float] = (-0.532, -0.210)
    plate_frequency_hz: float = 20.0
    plate_damping_ratio: float = 0.38
    unrepeatability: float = 0.10
    recontact_s: float = 0.1

    @field_validator("stiffness")
    @classmethod
    def _k(cls, v: float) -> float:
        if not (math.isfinite(v) and 1e3 <= v <= 1e8):
            raise ValueError(f"stiffness = {v} must satisfy 1e3 <= k <= 1e8 N/m")
        return v

    @field_validator("damping", "recontact_s")
    @classmethod
    def _nonneg(cls, v: float, info) -> float:
        if not (math.isfinite(v) and v >= 0):
            raise ValueError(f"{info.field_name} = {v} must be finite and >= 0")
        return v

    @field_validator("plate_frequency_hz")
    @classmethod
    def _fp(cls, v: float) -> float:
        if not (math.isfinite(v) and 1.0 <= v <= 1e4):
            raise ValueError(f"plate_frequency_hz = {v} must satisfy 1 <= f <= 1e4 Hz")
        return v

    @field_validator("plate_damping_ratio")
    @classmethod
    def _zp(cls, v: float) -> float:
        if not (math.isfinite(v) and 0 < v <= 2.0):
            raise ValueError(f"plate_damping_ratio = {v} must satisfy 0 < zeta <= 2")
        return v

    @field_validator("unrepeatability")
    @classmethod
    def _u(cls, v: float) -> float:
        if not (math.isfinite(v) and 0 <= v < 0.5):
            raise ValueError(f"unrepeatability = {v} must satisfy 0 <= u < 0.5 (relative)")
        return v


class SensorChannelConfig(_Model):
    """One AD signal's true sensor: physical = (1 + gain_error) nominal_gain volts + offset.

    gain_error (relative) and offset_error (physical units: N, rad, rad/s, added to the nominal
    offset) of the TRUE sensor with respect to the nominal scaling of docs/design.md §4; None =
    drawn (seeded) uniformly within the sensors' spreads. noise_rms_v [V]: white noise at the
    sensor output. ad_gain: the card's programmable gain on this channel (1, 2, 4, 8).
    """

    gain_error: float | None = None
    offset_error: float | None = None
    noise_rms_v: float = 0.002
    ad_gain: int = 1

    @field_validator("gain_error")
    @classmethod
    def _g(cls, v: float | None) -> float | None:
        if v is not None and not (math.isfinite(v) and -0.5 < v < 0.5):
            raise ValueError(f"gain_error = {v} must satisfy -0.5 < e < 0.5 (relative)")
        return v

    @field_validator("offset_error")
    @classmethod
    def _o(cls, v: float | None) -> float | None:
        if v is not None and not math.isfinite(v):
            raise ValueError(f"offset_error = {v} must be finite")
        return v

    @field_validator("noise_rms_v")
    @classmethod
    def _n(cls, v: float) -> float:
        if not (math.isfinite(v) and 0 <= v <= 5.0):
            raise ValueError(f"noise_rms_v = {v} must satisfy 0 <= noise <= 5 V")
        return v

    @field_validator("ad_gain")
    @classmethod
    def _adg(cls, v: int) -> int:
        if v not in _AD_GAINS:
            raise ValueError(f"ad_gain = {v} must be one of {_AD_GAINS} (DT2801 gains)")
        return v


class SensorsConfig(_Model):
    """The five AD signals' sensors (potentiometers, tachos, gauge amplifier), Chapter 5.1.

    gain_error_spread (relative) and offset_error_spread_v [V at the sensor output]: the half-width
    of the uniform seeded draw used for every gain_error / offset_error left at None.

    By default both are 0: the default rig's TRUE sensor gains and offsets EQUAL the nominal ones
    of Appendix D.1 (``AD_convert``): the thesis's constants are this rig's calibration, as they
    were the thesis rig's. Noise, the 12-bit card, the gauge's +-10 % unrepeatability per contact,
    friction and the distributed-mass mismatch all stay. A rig with sensors off nominal (for
    calibration work) sets gain_error / offset_error per channel or these spreads:
    ``virtual_hw/rig_off_nominal.toml``. The force loop is hypersensitive to it: at 1e4 N/m the
    3 N target penetration is 0.3 mm, and 0.1 % of potentiometer gain error moves x1 by ~0.15 mm.
    """

    gain_error_spread: float = 0.0
    offset_error_spread_v: float = 0.0
    F1: SensorChannelConfig = SensorChannelConfig(noise_rms_v=0.01)
    q1: SensorChannelConfig = SensorChannelConfig(noise_rms_v=0.002)
    q1_dot: SensorChannelConfig = SensorChannelConfig(noise_rms_v=0.01)
    q2: SensorChannelConfig = SensorChannelConfig(noise_rms_v=0.002)
    q2_dot: SensorChannelConfig = SensorChannelConfig(noise_rms_v=0.01)

    @field_validator("gain_error_spread")
    @classmethod
    def _gs(cls, v: float) -> float:
        if not (math.isfinite(v) and 0 <= v < 0.5):
            raise ValueError(f"gain_error_spread = {v} must satisfy 0 <= s < 0.5")
        return v

    @field_validator("offset_error_spread_v")
    @classmethod
    def _os(cls, v: float) -> float:
        if not (math.isfinite(v) and 0 <= v <= 1.0):
            raise ValueError(f"offset_error_spread_v = {v} must satisfy 0 <= s <= 1 V")
        return v

    def channel(self, name: str) -> SensorChannelConfig:
        """The channel config of signal ``name`` (one of :data:`SIGNALS`)."""
        return getattr(self, name)


class FaultsConfig(_Model):
    """Faults active from the start, and the parameters of faults injected later.

    drop_share, corrupt_share in [0, 1]: share of cyclic frames dropped / corrupted (one random
    bit flipped) by the server; delay_ms [ms]: extra delay of every sample reply; stuck_channel:
    AD channel whose code freezes; disconnected_channel: AD channel that reads the rail
    disconnect_rail_v [V]; amplifier_fault: both amplifiers output 0; noise_burst_rms_v [V] and
    noise_burst_s [s]: amplitude and duration of a noise burst on every AD channel (noise_burst:
    one starts with the others); start_s [s]: the rig time at which these faults begin (0: from
    the start; later: a cable that fails mid-run, for the fault tests: maintenance ops that
    inject faults are only obeyed from the lease holder).
    """

    drop_share: float = 0.0
    delay_ms: float = 0.0
    corrupt_share: float = 0.0
    stuck_channel: int | None = None
    disconnected_channel: int | None = None
    disconnect_rail_v: float = 10.0
    amplifier_fault: bool = False
    noise_burst_rms_v: float = 0.5
    noise_burst_s: float = 0.5
    noise_burst: bool = False
    start_s: float = 0.0

    @field_validator("start_s")
    @classmethod
    def _start(cls, v: float) -> float:
        if not (math.isfinite(v) and 0 <= v <= 86_400):
            raise ValueError(f"start_s = {v} must satisfy 0 <= start_s <= 86400 s")
        return v

    @field_validator("drop_share", "corrupt_share")
    @classmethod
    def _share(cls, v: float, info) -> float:
        if not (math.isfinite(v) and 0 <= v <= 1):
            raise ValueError(f"{info.field_name} = {v} must satisfy 0 <= share <= 1")
        return v

    @field_validator("delay_ms")
    @classmethod
    def _delay(cls, v: float) -> float:
        if not (math.isfinite(v) and 0 <= v <= 10_000):
            raise ValueError(f"delay_ms = {v} must satisfy 0 <= delay <= 10000 ms")
        return v

    @field_validator("stuck_channel", "disconnected_channel")
    @classmethod
    def _ch(cls, v: int | None, info) -> int | None:
        if v is not None and not 0 <= v < len(SIGNALS):
            raise ValueError(f"{info.field_name} = {v} must be an AD channel 0..{len(SIGNALS) - 1}")
        return v

    @field_validator("disconnect_rail_v")
    @classmethod
    def _rail(cls, v: float) -> float:
        if not (math.isfinite(v) and abs(v) <= 10.0):
            raise ValueError(f"disconnect_rail_v = {v} must satisfy |v| <= 10 V")
        return v

    @field_validator("noise_burst_rms_v", "noise_burst_s")
    @classmethod
    def _burst(cls, v: float, info) -> float:
        if not (math.isfinite(v) and 0 <= v <= 100):
            raise ValueError(f"{info.field_name} = {v} must satisfy 0 <= value <= 100")
        return v


class WatchdogConfig(_Model):
    """No DA command for longer than timeout_ms [ms] -> both DA outputs 0 V, flag set, latched.

    The trip is latched until re-armed by the maintenance op ``rearm_watchdog`` or by a DA command
    carrying the arm flag (``virtual_hw.watchdog``).
    """

    enabled: bool = True
    timeout_ms: float = 50.0

    @field_validator("timeout_ms")
    @classmethod
    def _t(cls, v: float) -> float:
        if not (math.isfinite(v) and 0 < v <= 60_000):
            raise ValueError(f"timeout_ms = {v} must satisfy 0 < timeout <= 60000 ms")
        return v


class LeaseConfig(_Model):
    """Command authority (``virtual_hw.lease``): the lease holder loses the rig after timeout_s
    [s, wall time] without a frame from it (its heartbeat included); the outputs go to 0 V."""

    timeout_s: float = 0.5

    @field_validator("timeout_s")
    @classmethod
    def _t(cls, v: float) -> float:
        if not (math.isfinite(v) and 0.05 <= v <= 60):
            raise ValueError(f"timeout_s = {v} must satisfy 0.05 <= timeout <= 60 s")
        return v


class VirtualRigConfig(_Model):
    """The whole virtual rig (docs/design.md §5): plant, motors, wall, sensors, faults, watchdog,
    lease.

    rig_id names the rig (heartbeats, logs, Zenoh liveliness token)."""

    rig_id: str = "virtual"  # rig run's run.rig_id default: a loop finds it by name
    plant: PlantConfig = Field(default_factory=PlantConfig)
    motors: MotorsConfig = Field(default_factory=MotorsConfig)
    wall: WallConfig = Field(default_factory=WallConfig)
    sensors: SensorsConfig = Field(default_factory=SensorsConfig)
    faults: FaultsConfig = Field(default_factory=FaultsConfig)
    watchdog: WatchdogConfig = Field(default_factory=WatchdogConfig)
    lease: LeaseConfig = Field(default_factory=LeaseConfig)


def _near_keys(loc: tuple[Any, ...]) -> list[str]:
    """The keys of the section at ``loc[:-1]`` that look like the unknown ``loc[-1]``."""
    import difflib

    model: Any = VirtualRigConfig
    for part in loc[:-1]:
        field = getattr(model, "model_fields", {}).get(part)
        ann = getattr(field, "annotation", None)
        if not isinstance(ann, type) or not issubclass(ann, BaseModel):
            return []  # a table of tables (sensors.F1): its keys are the entry model's
        model = ann
    keys = list(getattr(model, "model_fields", {}))
    return difflib.get_close_matches(str(loc[-1]), keys, n=2, cutoff=0.7)


def _format(err: ValidationError, data: dict[str, Any]) -> str:
    lines = []
    for e in err.errors():
        loc = ".".join(str(p) for p in e["loc"])
        value: Any = data
        found = True
        for p in e["loc"]:
            in_dict = isinstance(value, dict) and p in value
            in_list = isinstance(value, list | tuple) and isinstance(p, int) and p < len(value)
            if in_dict or in_list:
                value = value[p]
            else:
                found = False
                break
        msg = e["msg"].removeprefix("Value error, ")
        if e["type"] == "extra_forbidden":
            near = _near_keys(tuple(e["loc"]))
            msg = "unknown key" + (f" (did you mean {' or '.join(near)}?)" if near else "")
        if loc and found and not isinstance(value, dict):
            lines.append(f"{loc} = {value!r}: {msg}")
        elif loc:
            lines.append(f"{loc}: {msg}")
        else:
            lines.append(msg)
    return "; ".join(lines)


def validate_rig_config(data: dict[str, Any]) -> VirtualRigConfig:
    """Validate a dict (e.g. parsed TOML) into :class:`VirtualRigConfig` (raises
    :class:`VirtualRigConfigError`); a boolean or a number given as a string is refused, not
    converted (:func:`rig.config.quoted_scalars`)."""
    quoted = quoted_scalars(VirtualRigConfig, data)
    if quoted:
        raise VirtualRigConfigError("; ".join(quoted))
    try:
        return VirtualRigConfig.model_validate(data)
    except ValidationError as err:
        raise VirtualRigConfigError(_format(err, data)) from None


def load_rig_config(
    path: str | Path | None = None, overrides: dict[str, Any] | None = None
) -> VirtualRigConfig:
    """Load a TOML file (None = all defaults), then apply ``overrides`` given by dotted key
    (``{"watchdog.timeout_ms": 20, "rig_id": "bench-2"}``), and validate."""
    data: dict[str, Any] = {}
    if path is not None:
        try:
            with open(path, "rb") as fh:
                data = tomllib.load(fh)
        except FileNotFoundError:
            raise VirtualRigConfigError(f"config file {path} does not exist") from None
        except IsADirectoryError:
            raise VirtualRigConfigError(f"config file {path} is a directory") from None
        except OSError as err:
            raise VirtualRigConfigError(f"config file {path} cannot be read: {err}") from None
        except UnicodeDecodeError:
            raise VirtualRigConfigError(f"config file {path} is not a text (TOML) file") from None
        except tomllib.TOMLDecodeError as err:
            raise VirtualRigConfigError(f"config file {path} is not valid TOML: {err}") from None
    for key, value in (overrides or {}).items():
        node = data
        *parents, leaf = key.split(".")
        for part in parents:
            child = node.setdefault(part, {})
            if not isinstance(child, dict):
                raise VirtualRigConfigError(f"{key}: '{part}' is not a section")
            node = child
        node[leaf] = value
    return validate_rig_config(data)
