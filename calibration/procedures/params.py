"""The types of the procedures' parameters, and checking a value against one.

A procedure's parameters are its dataclass fields; their annotations carry the bounds a value
must meet (pydantic ``Field`` constraints in ``Annotated``, e.g. :data:`Count`), so that
``rig calibrate --set`` (:func:`calibration.procedures.registry.check_option`) refuses a bad
value before anything runs and says what it must be (:func:`describe`). The dataclasses
themselves do not validate: a procedure built in code takes its arguments as given.
"""

from __future__ import annotations

import types
from typing import Annotated, Any, Literal, Union, get_args, get_origin

from pydantic import ConfigDict, Field, TypeAdapter, ValidationError

#: a number of samples, presses, contacts (at least one)
Count = Annotated[int, Field(ge=1)]
#: a number >= 0 (a wait [s], a gap [rad], a damping)
NonNegative = Annotated[float, Field(ge=0)]
#: a number > 0 (a ramp time [s], a load [N])
Positive = Annotated[float, Field(gt=0)]

#: no string for a number, no bool for an integer, no NaN or inf
_STRICT = ConfigDict(strict=True, allow_inf_nan=False)
_BOUNDS = (("gt", ">"), ("ge", ">="), ("lt", "<"), ("le", "<="))
_NOUNS: dict[Any, tuple[str, str]] = {
    int: ("an integer", "integers"),
    float: ("a number", "numbers"),
    str: ("a string", "strings"),
    bool: ("true or false", "booleans"),
}


def check_value(hint: Any, value: Any) -> Any:
    """``value`` checked against the type ``hint`` (a field's annotation), a list taken as a
    tuple; a :class:`ValueError` ``must be ...`` (:func:`describe`) when it does not fit."""
    if isinstance(value, list):
        value = tuple(value)
    try:
        return TypeAdapter(hint, config=_STRICT).validate_python(value)
    except ValidationError:
        raise ValueError(f"must be {describe(hint)}") from None


def describe(hint: Any) -> str:
    """What a value of the type ``hint`` is, in words: ``an integer >= 1``, ``a list of at least
    3 numbers > 0``, ``one of 'rate', 'pot'``."""
    return _words(hint)[0]


def _words(hint: Any) -> tuple[str, str]:
    """(singular, plural) of :func:`describe`."""
    meta: list[Any] = []
    if get_origin(hint) is Annotated:
        hint, *extra = get_args(hint)
        for m in extra:  # a pydantic Field holds its constraints in .metadata
            meta += getattr(m, "metadata", [m])
    origin, args = get_origin(hint), get_args(hint)
    if origin in (Union, types.UnionType):  # X | None: a --set value is never None
        return _words(next(a for a in args if a is not type(None)))
    if origin is Literal:
        one = "one of " + ", ".join(map(repr, args))
        return one, one
    bounds = " and ".join(
        f"{op} {getattr(m, name)}"
        for m in meta
        for name, op in _BOUNDS
        if getattr(m, name, None) is not None
    )
    if origin is tuple:
        n = max((getattr(m, "min_length", None) or 0 for m in meta), default=0)
        items = _words(args[0])[1]
        return f"a list of {f'at least {n} ' if n else ''}{items}", "lists"
    one, many = _NOUNS.get(hint, (f"a {hint}", f"{hint} values"))
    return (f"{one} {bounds}", f"{many} {bounds}") if bounds else (one, many)
