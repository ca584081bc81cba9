"""Experiment and rig configuration: TOML files, ``--set key=value`` overrides, validation.

Every configuration is a pydantic model with ``extra="forbid"``. A TOML file gives values; each
``--set`` override names a key either with its full dotted path (``controller.rho=20``) or by its
bare name when that name is unique in the model (``rho=20``). Values are parsed as TOML literals
(``1e-6``, ``[0.5, 0.5]``, ``true``, ``"select"``); anything that is not a TOML literal is taken
as a string. Errors name the key, the value and the reason, and are raised as :class:`ConfigError`.
"""

from __future__ import annotations

import difflib
import tomllib
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

import tomli_w
from pydantic import BaseModel, ValidationError

from rig.errors import ConfigError

M = TypeVar("M", bound=BaseModel)

#: the sample rates [Hz] a loop may run at (``run.rate_hz``, ``rig calibrate --rate``)
RATE_RANGE_HZ = (1.0, 100_000.0)


def _field_names(model: type[BaseModel]) -> dict[str, str]:
    """Map each field's external name (alias if set) to its attribute name."""
    return {(f.alias or name): name for name, f in model.model_fields.items()}


def _submodel(model: type[BaseModel], key: str) -> type[BaseModel] | None:
    name = _field_names(model).get(key)
    if name is None:
        return None
    annotation = model.model_fields[name].annotation
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    return None


def _leaf_paths(model: type[BaseModel], prefix: tuple[str, ...] = ()) -> list[tuple[str, ...]]:
    paths: list[tuple[str, ...]] = []
    for key in _field_names(model):
        sub = _submodel(model, key)
        if sub is not None:
            paths.extend(_leaf_paths(sub, (*prefix, key)))
        else:
            paths.append((*prefix, key))
    return paths


def parse_value(text: str) -> Any:
    """Parse a ``--set`` value as a TOML literal, falling back to the raw string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def near_keys(model: type[BaseModel], key: str) -> list[str]:
    """The keys of ``model`` (dotted or bare) that ``key`` is a typo of, nearest first."""
    leaves = _leaf_paths(model)
    names = [".".join(p) for p in leaves]
    candidates = list(dict.fromkeys(names + [p[-1] for p in leaves]))  # each name once
    return difflib.get_close_matches(key, candidates, n=3, cutoff=0.75)


def resolve_key(model: type[BaseModel], key: str) -> tuple[str, ...]:
    """Resolve a dotted or bare override key to its full path in ``model``."""
    parts = tuple(key.split("."))
    leaves = _leaf_paths(model)
    if parts in leaves:
        return parts
    matches = [p for p in leaves if p[-len(parts) :] == parts]
    if len(matches) == 1:
        return matches[0]
    if not matches:
        near = near_keys(model, key)
        if near:  # a typo: the keys it is close to, not the whole list
            raise ConfigError(f"unknown key '{key}' (did you mean {' or '.join(near)}?)")
        names = [".".join(p) for p in leaves]
        raise ConfigError(f"unknown key '{key}' (known keys: {', '.join(names)})")
    options = ", ".join(".".join(p) for p in matches)
    raise ConfigError(f"key '{key}' is ambiguous: say one of {options}")


def apply_overrides(
    model: type[BaseModel], data: dict[str, Any], overrides: list[str]
) -> dict[str, Any]:
    """Return a copy of ``data`` with each ``key=value`` override applied."""
    out: dict[str, Any] = _deep_copy(data)
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"override '{item}' is not of the form key=value")
        key, _, raw = item.partition("=")
        path = resolve_key(model, key.strip())
        node = out
        for part in path[:-1]:
            node = node.setdefault(part, {})
        node[path[-1]] = parse_value(raw.strip())
    return out


def _deep_copy(data: dict[str, Any]) -> dict[str, Any]:
    return {k: _deep_copy(v) if isinstance(v, dict) else v for k, v in data.items()}


def _section_keys(model: type[BaseModel] | None, loc: tuple[Any, ...]) -> list[str]:
    """The keys ``model`` knows in the section at ``loc`` ([] if that is not a model)."""
    for part in loc:
        model = _submodel(model, part) if model is not None and isinstance(part, str) else None
    return list(_field_names(model)) if model is not None else []


def format_validation_error(
    err: ValidationError, data: dict[str, Any], model: type[BaseModel] | None = None
) -> str:
    """One line per refused value: ``key = value: reason``; the unknown keys of one section in
    one entry, with the section's known keys when ``model`` is given."""
    lines: list[str | tuple[Any, ...]] = []  # an entry, or the section of unknown keys there
    unknown: dict[tuple[Any, ...], list[str]] = {}  # section -> its unknown keys, in order
    for e in err.errors():
        if e["type"] == "extra_forbidden":
            section = tuple(e["loc"][:-1])
            if section not in unknown:
                unknown[section] = []
                lines.append(section)
            found: Any = data
            for p in e["loc"]:
                found = found.get(p) if isinstance(found, dict) else None
            key = ".".join(str(p) for p in e["loc"])
            shown = key if found is None or isinstance(found, dict) else f"{key} = {found!r}"
            unknown[section].append(shown)
            continue
        loc = ".".join(str(p) for p in e["loc"] if p != "__root__")
        value: Any = data
        for p in e["loc"]:
            value = value.get(p) if isinstance(value, dict) else None
        msg = e["msg"].removeprefix("Value error, ")
        if not loc or (isinstance(value, dict) and msg.startswith(f"{loc}.")):
            where = ""  # a check across sections, or one that names its own key
        elif isinstance(value, dict):
            where = f"{loc}: "  # a section: its reason, not its whole table
        else:
            where = (
                f"{loc} = {value!r}: " if loc and value is not None else (f"{loc}: " if loc else "")
            )
        lines.append(f"{where}{msg}")

    def unknown_keys(section: tuple[Any, ...]) -> str:
        keys, known = unknown[section], _section_keys(model, section)
        what = "unknown key" if len(keys) == 1 else "unknown keys"
        return f"{', '.join(keys)}: {what}" + (
            f" (known here: {', '.join(known)})" if known else ""
        )

    return "; ".join(x if isinstance(x, str) else unknown_keys(x) for x in lines)


_SCALARS = {bool: "true or false", int: "a whole number", float: "a number"}


def _scalar_kind(annotation: Any) -> str | None:
    """What a field of ``annotation`` takes when that is only booleans or numbers (``float``,
    ``int | None``, ...): ``"a number"``; None for anything that also takes a string."""
    args = (
        typing.get_args(annotation)
        if typing.get_origin(annotation) in (typing.Union, types.UnionType)
        else (annotation,)
    )
    kinds = [a for a in args if a is not type(None)]
    if kinds and all(a in _SCALARS for a in kinds):
        return " or ".join(dict.fromkeys(_SCALARS[a] for a in kinds))
    return None


def quoted_scalars(model: type[BaseModel], data: dict[str, Any], prefix: str = "") -> list[str]:
    """Values of ``data`` given as strings for fields that take booleans or numbers
    (``rate_hz = "500"``, ``projection = "yes"``): pydantic would convert them silently; a TOML
    file says ``500`` and ``true``. One reason per key."""
    out: list[str] = []
    names = _field_names(model)
    for key, value in data.items():
        name = names.get(key)
        if name is None:
            continue
        sub = _submodel(model, key)
        if sub is not None and isinstance(value, dict):
            out += quoted_scalars(sub, value, f"{prefix}{key}.")
        elif isinstance(value, str):
            kind = _scalar_kind(model.model_fields[name].annotation)
            if kind is not None:
                unquoted = (
                    " (write it without quotes)" if not isinstance(parse_value(value), str) else ""
                )
                out.append(f"{prefix}{key} = {value!r}: must be {kind}, not a string{unquoted}")
    return out


def validate(model: type[M], data: dict[str, Any]) -> M:
    """Validate ``data`` against ``model``, raising :class:`ConfigError` with readable reasons;
    a boolean or a number given as a string (:func:`quoted_scalars`) is refused, not converted."""
    quoted = quoted_scalars(model, data)
    if quoted:
        raise ConfigError("; ".join(quoted))
    try:
        return model.model_validate(data)
    except ValidationError as err:
        raise ConfigError(format_validation_error(err, data, model)) from None


def check_file(model: type[BaseModel], data: dict[str, Any], path: Path | None) -> dict[str, Any]:
    """``data`` (defaults with the file ``path`` over them), once it validates on its own: a bad
    value in a file is refused, naming the file, even where a command-line option or ``--set``
    would replace it (``rate_hz = "fast"`` ran at ``--rate``). ``path`` None: unchecked."""
    if path is not None:
        try:
            validate(model, data)
        except ConfigError as err:
            raise ConfigError(f"{path}: {err}") from None
    return data


def read_toml(path: Path) -> dict[str, Any]:
    """Read a TOML file, turning I/O and syntax errors into :class:`ConfigError`."""
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"config file {path} does not exist") from None
    except IsADirectoryError:
        raise ConfigError(f"config file {path} is a directory, not a TOML file") from None
    except OSError as err:
        raise ConfigError(f"config file {path} cannot be read: {err.strerror or err}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"config file {path} is not a text (TOML) file") from None
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"config file {path} is not valid TOML: {err}") from None


def load_config(model: type[M], path: Path | None = None, overrides: list[str] | None = None) -> M:
    """Load ``model`` from an optional TOML file plus ``key=value`` overrides, validated."""
    data = check_file(model, read_toml(path), path) if path is not None else {}
    data = apply_overrides(model, data, overrides or [])
    return validate(model, data)


def dump_toml(config: BaseModel) -> str:
    """The resolved configuration as TOML (by alias, ``None`` values left out)."""
    return tomli_w.dumps(config.model_dump(mode="json", by_alias=True, exclude_none=True))
