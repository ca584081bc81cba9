"""What every screen of ``rig tui`` shares: the app handle, number formatting, signal titles."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

from textual.screen import Screen

if TYPE_CHECKING:
    from rig.tui.app import RigTui


SIGNAL_TITLES = {
    "q1": "q1 pot",
    "q2": "q2 pot",
    "q1_dot": "q1 tacho",
    "q2_dot": "q2 tacho",
    "F1": "F1 gauge",
    "tau1": "tau1 motor",
    "tau2": "tau2 motor",
}


def fmt(v: Any, spec: str = "+.4f", none: str = "-") -> str:
    """``v`` formatted with ``spec``, or ``none`` when it is missing or not finite."""
    if v is None:
        return none
    try:
        x = float(v)
    except (TypeError, ValueError):
        return str(v)
    return none if not math.isfinite(x) else format(x, spec)


class RigScreen(Screen):
    """Common chrome: header, footer, the app."""

    @property
    def rig(self) -> RigTui:
        return self.app  # type: ignore[return-value]
