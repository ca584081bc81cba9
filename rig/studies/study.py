"""A study file (``rig sweep STUDY.toml``): a base experiment, overrides, and axes.

::

    [study]
    name = "stiffness_rate"
    base = ""                       # experiment TOML (as rig run --config), relative to this file
    set = ["run.duration_s=25"]     # --set overrides of every point
    samples = 0                     # 0: the whole grid; N: N points drawn from it (seeded)
    sample_seed = 1
    tolerance_N = 1.0               # stability map: |mean force error after contact| within

    [[axis]]
    key = "wall.stiffness"          # an experiment key, or a virtual rig key (virtual.<key>)
    range = { start = 1e3, stop = 1e8, num = 6, scale = "log" }

    [[axis]]
    key = "rate_hz"
    values = [250, 500, 1000]

    [quick]                         # rig sweep --quick: these replace the settings above
    set = ["run.duration_s=10"]
    [[quick.axis]]
    key = "wall.stiffness"
    values = [1e3, 1e4, 1e5]

An axis key names either a key of the experiment (``rig run --set``: a full dotted path or a
bare name that is unique, ``rho``, ``rate_hz``, ``seed``) or, when the experiment has no such
key, a key of the virtual rig (``virtual_hw.config``: ``wall.stiffness``,
``motors.command_delay_s``, ``sensors.gain_error_spread``; ``virtual.`` in front forces it).
Every point's experiment and virtual rig config are validated when the study is loaded, so a
bad study (an unknown key, an empty axis, a value the validation refuses) is refused before any
point runs, naming the key and the condition.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import random
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from rig.config import near_keys, parse_value, resolve_key, validate
from rig.errors import ConfigError
from rig.run.experiment import ExperimentConfig, resolve_config

__all__ = ["Axis", "Point", "Study", "load_study"]

_CFG = ConfigDict(extra="forbid")


class RangeSpec(BaseModel):
    """``num`` values from ``start`` to ``stop`` (both included), linear or log spaced."""

    model_config = _CFG
    start: float
    stop: float
    num: int = Field(..., ge=1)
    scale: Literal["linear", "log"] = "linear"

    @model_validator(mode="after")
    def _check(self) -> RangeSpec:
        for name in ("start", "stop"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"range.{name} must be finite")
        if self.scale == "log" and not (self.start > 0 and self.stop > 0):
            raise ValueError("a log range needs start > 0 and stop > 0")
        return self

    def values(self) -> list[float]:
        if self.num == 1:
            return [self.start]
        if self.scale == "log":
            a, b = math.log10(self.start), math.log10(self.stop)
            return [10 ** (a + (b - a) * i / (self.num - 1)) for i in range(self.num)]
        return [self.start + (self.stop - self.start) * i / (self.num - 1) for i in range(self.num)]


class Axis(BaseModel):
    """One axis: a key and its values (a list or a range)."""

    model_config = _CFG
    key: str
    values: list[Any] | None = None
    range: RangeSpec | None = None

    @model_validator(mode="after")
    def _check(self) -> Axis:
        if (self.values is None) == (self.range is None):
            raise ValueError(f"axis {self.key!r}: give exactly one of values or range")
        if self.values is not None and not self.values:
            raise ValueError(f"axis {self.key!r}: values is empty")
        seen: list[Any] = []
        for v in self.points():
            if v in seen:  # the same point twice: run twice, one row
                raise ValueError(f"axis {self.key!r}: the value {v!r} is given twice")
            seen.append(v)
        return self

    def points(self) -> list[Any]:
        return list(self.values) if self.values is not None else self.range.values()


class QuickSection(BaseModel):
    model_config = _CFG
    set: list[str] = Field(default_factory=list)
    axis: list[Axis] = Field(default_factory=list)


class StudySection(BaseModel):
    model_config = _CFG
    name: str
    description: str = ""
    base: str = ""
    set: list[str] = Field(default_factory=list)
    samples: int = Field(0, ge=0)
    sample_seed: int = 1
    tolerance_N: float = Field(1.0, gt=0)


class StudyFile(BaseModel):
    model_config = _CFG
    study: StudySection
    axis: list[Axis] = Field(default_factory=list)
    quick: QuickSection | None = None


@dataclass(frozen=True)
class Point:
    """One run of a study: its parameters (axis key -> value) and where each goes."""

    params: dict[str, Any]
    experiment_sets: tuple[str, ...]
    rig_overrides: dict[str, Any]

    @property
    def id(self) -> str:
        """A stable id from the parameters (the same point has the same id in every run)."""
        text = json.dumps(self.params, sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:12]


@dataclass
class Study:
    """A loaded, validated study (see the module docstring)."""

    name: str
    path: Path
    base: Path | None
    sets: list[str]
    axes: list[Axis]
    samples: int
    sample_seed: int
    tolerance_N: float
    description: str = ""
    quick: bool = False
    points: list[Point] = field(default_factory=list)

    def experiment(self, point: Point) -> ExperimentConfig:
        """The experiment of ``point`` (lockstep over the in-process virtual rig)."""
        return resolve_config(self.base, [*self.sets, *point.experiment_sets])


def _where(key: str) -> tuple[str, str]:
    """('experiment', full key) or ('rig', dotted key of the virtual rig config)."""
    from virtual_hw.config import VirtualRigConfig

    if key.startswith("virtual."):
        bare = key.removeprefix("virtual.")
        return "rig", ".".join(resolve_key(VirtualRigConfig, bare))
    try:
        return "experiment", ".".join(resolve_key(ExperimentConfig, key))
    except ConfigError as exp_err:
        try:
            return "rig", ".".join(resolve_key(VirtualRigConfig, key))
        except ConfigError:
            # a typo: the near keys of either kind (all the experiment keys when none is near)
            near = [f"{n} (experiment)" for n in near_keys(ExperimentConfig, key)]
            near += [f"{n} (virtual rig)" for n in near_keys(VirtualRigConfig, key)]
            why = f"did you mean {' or '.join(near)}?" if near else str(exp_err)
            raise ConfigError(
                f"axis key {key!r} is neither an experiment key nor a virtual rig key ({why})"
            ) from None


def _grid(axes: list[Axis], samples: int, seed: int) -> list[dict[str, Any]]:
    combos = [dict(zip([a.key for a in axes], vals, strict=True)) for vals in
              itertools.product(*(a.points() for a in axes))]  # fmt: skip
    if samples and samples < len(combos):
        combos = random.Random(seed).sample(combos, samples)
    return combos


def _literal(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    return repr(v)


def load_study(path: Path | str, quick: bool = False, base: Path | None = None) -> Study:
    """Read, expand and validate a study; :class:`ConfigError` names the key and condition.
    ``base`` overrides the study's base experiment (a resumed study's copy)."""
    from virtual_hw.config import validate_rig_config
    from virtual_hw.errors import VirtualRigConfigError

    path = Path(path)
    try:
        raw = tomllib.loads(path.read_text())
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"study {path}: cannot read it ({exc})") from None
    try:  # unknown keys with the keys known there, values with the reason
        sf = validate(StudyFile, raw)
    except ConfigError as exc:
        raise ConfigError(f"study {path}: {exc}") from None
    s = sf.study
    axes = list(sf.axis)
    sets = list(s.set)
    if quick:
        if sf.quick is None:
            raise ConfigError(f"study {path}: --quick needs a [quick] section")
        sets += sf.quick.set
        by_key = {a.key: a for a in axes}
        for a in sf.quick.axis:
            by_key[a.key] = a
        axes = list(by_key.values())
    if not axes:
        raise ConfigError(f"study {path}: no [[axis]]")
    if base is None:
        base = (path.parent / s.base) if s.base else None
    if base is not None and not base.is_file():
        raise ConfigError(f"study {path}: base experiment {base} does not exist")
    where = {a.key: _where(a.key) for a in axes}
    _check_keys(path, axes, where, sets)
    size = math.prod(len(a.points()) for a in axes)
    if s.samples > size and not quick:  # (a --quick grid is run whole)
        raise ConfigError(
            f"study {path}: samples = {s.samples} is more than its grid's {size} points: give "
            f"at most {size}, 0 for the whole grid, or more points on an axis"
        )
    study = Study(s.name, path, base, sets, axes, s.samples, s.sample_seed, s.tolerance_N,
                  s.description, quick)  # fmt: skip
    for params in _grid(axes, s.samples, s.sample_seed):
        exp_sets, rig_over = [], {}
        for key, value in params.items():
            kind, full = where[key]
            if kind == "experiment":
                exp_sets.append(f"{full}={_literal(value)}")
            else:
                rig_over[full] = value
        point = Point(params, tuple(exp_sets), rig_over)
        try:
            cfg = study.experiment(point)
        except ConfigError as exc:
            raise ConfigError(f"study {path}: point {params}: {exc}") from None
        if rig_over:
            data = _rig_data(cfg, rig_over)
            try:
                validate_rig_config(data)
            except VirtualRigConfigError as exc:
                raise ConfigError(f"study {path}: point {params}: {exc}") from None
        study.points.append(point)
    return study


def _check_keys(
    path: Path, axes: list[Axis], where: dict[str, tuple[str, str]], sets: list[str]
) -> None:
    """Refuse what a point would not run as recorded: two axes on one key (``rate_hz`` and
    ``run.rate_hz``: the row would give both, the run one of them), and an axis, or a ``set``
    of another value, on a key every point is run with (``rig.studies.point.POINT_SETS``:
    lockstep over the in-process rig), which would be recorded but not applied."""
    from rig.studies.point import POINT_SETS

    fixed = dict(entry.split("=", 1) for entry in POINT_SETS)
    seen: dict[tuple[str, str], str] = {}
    for a in axes:
        at = where[a.key]
        if at in seen:
            raise ConfigError(
                f"study {path}: axes {seen[at]!r} and {a.key!r} are the same key ({at[1]}); "
                "give it one axis"
            )
        seen[at] = a.key
        if at[0] == "experiment" and at[1] in fixed:
            raise ConfigError(
                f"study {path}: axis {a.key!r}: every point of a study runs with "
                f"{at[1]} = {fixed[at[1]]} (lockstep over the in-process virtual rig); it cannot "
                "be an axis"
            )
    for entry in sets:
        key, _, value = entry.partition("=")
        try:
            full = ".".join(resolve_key(ExperimentConfig, key.strip()))
        except ConfigError:
            continue  # refused with the experiment's own message when the points are made
        if full in fixed and parse_value(value.strip()) != parse_value(fixed[full]):
            raise ConfigError(
                f"study {path}: set {entry!r}: every point of a study runs with "
                f"{full} = {fixed[full]} (lockstep over the in-process virtual rig)"
            )


def _rig_data(cfg: ExperimentConfig, overrides: dict[str, Any]) -> dict[str, Any]:
    """The virtual rig config of a point: the experiment's virtual rig TOML + the overrides."""
    data: dict[str, Any] = {}
    if cfg.virtual_rig.config:
        data = tomllib.loads(Path(cfg.virtual_rig.config).read_text())
    for key, value in overrides.items():
        node = data
        *head, last = key.split(".")
        for part in head:
            node = node.setdefault(part, {})
        node[last] = parse_value(value) if isinstance(value, str) else value
    return data


rig_data = _rig_data
