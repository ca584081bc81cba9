"""The operator's form fields read as values: a field that cannot be used is said (a
:class:`FormError` the screen shows) and nothing starts, never replaced by a default."""

from __future__ import annotations

import math
from typing import Any

__all__ = ["FormError", "form_number"]


class FormError(ValueError):
    """A form field that cannot be used: said to the operator, nothing is started."""


def form_number(
    text: str,
    what: str,
    default: float | None,
    *,
    integer: bool = False,
    low: float | None = None,
    high: float | None = None,
) -> Any:
    """The number a form field holds: ``default`` when it is empty, :class:`FormError` naming
    the field when it is not a number (or not a whole one, or outside ``low..high``) - never a
    silent default for a mistyped "5s"."""
    text = text.strip()
    if not text:
        return default
    try:
        value: float = int(text) if integer else float(text)
    except ValueError:
        kind = "a whole number" if integer else "a number"
        raise FormError(f"{what}: {text!r} is not {kind}") from None
    if not math.isfinite(value):
        raise FormError(f"{what}: {text!r} is not a finite number")
    if low is not None and value < low:
        raise FormError(f"{what}: {text} is below {low:g}")
    if high is not None and value > high:
        raise FormError(f"{what}: {text} is above {high:g}")
    return value
