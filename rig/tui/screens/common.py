"""What every screen of ``rig tui`` shares: the E-STOP keys, the footer, labelled fields, the help
screen, number formatting, signal titles.

E-STOP keys (:data:`ESTOP_BINDINGS`, on every screen of the app, the help screen included):

- ``ctrl+e`` always, whatever has focus: a priority binding, checked before the focused widget
  sees the key (also in a text field, where ctrl+e would otherwise move the cursor);
- ``e`` and ``escape`` when no text field has focus. In a text field ``e`` is a letter and
  ``escape`` leaves the field (so the single-key bindings work again).

The footer (:class:`RigFooter`) shows the E-STOP key first, in red, on every screen and with any
focus: ``esc/e`` when no text field has focus, ``^e`` while one has.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import TYPE_CHECKING, Any, ClassVar

from rich.text import Text
from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal
from textual.screen import ModalScreen, Screen
from textual.widget import Widget
from textual.widgets import Footer, Input, Label, Static
from textual.widgets._footer import FooterKey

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

#: the E-STOP keys of every screen (see the module docstring); first, so the footer shows them first
ESTOP_BINDINGS: list[Binding] = [
    Binding("ctrl+e", "app.estop", "E-STOP", priority=True, id="estop"),
    Binding("e", "app.estop", "E-STOP", show=False),
    Binding("escape", "leave_field", "Leave field"),
    Binding("escape", "app.estop", "E-STOP", show=False),
]


def fmt(v: Any, spec: str = "+.4f", none: str = "-") -> str:
    """``v`` formatted with ``spec``, or ``none`` when it is missing or not finite."""
    if v is None:
        return none
    try:
        x = float(v)
    except (TypeError, ValueError):
        return str(v)
    return none if not math.isfinite(x) else format(x + 0.0, spec)  # -0.0 shown as +0.0000


def text_field_focused(screen: Screen) -> bool:
    """True when the focused widget of ``screen`` takes typed letters (a text field, an open
    choice list that searches as one types): there ``e`` is a letter, not an E-STOP."""
    w = screen.focused
    return isinstance(w, Input) or (w is not None and w.check_consume_key("e", "e"))


class EstopKeys:
    """``escape`` on a screen (mixed into every screen of the app, whose BINDINGS begin with
    :data:`ESTOP_BINDINGS`): it leaves a focused text field, and is an E-STOP key otherwise."""

    def check_action(self, action: str, parameters: tuple[object, ...]) -> bool | None:
        """ "Leave field" applies (and is in the footer) only while a text field has focus;
        otherwise escape falls through to its E-STOP binding."""
        if action == "leave_field":
            return text_field_focused(self)  # type: ignore[arg-type]
        return True

    def action_leave_field(self) -> None:
        """Leave the focused text field, so the single-key bindings work again."""
        self.set_focus(None)  # type: ignore[attr-defined]


class RigFooter(Footer):
    """The app's footer: textual's, with the E-STOP entry first and marked (red)."""

    DEFAULT_CSS = """
    RigFooter FooterKey.-estop .footer-key--key { background: $error; color: $text; }
    RigFooter FooterKey.-estop .footer-key--description { color: $text-error; text-style: bold; }
    RigFooter.-compact FooterLabel { margin: 0 1 0 0; }
    """

    def __init__(self) -> None:
        super().__init__(compact=True, show_command_palette=False)

    def compose(self) -> ComposeResult:
        estop = None
        if self._bindings_ready:
            for active in self.screen.active_bindings.values():
                if active.binding.action == "app.estop" and active.binding.show:
                    estop = active.binding
                    break
        if estop is not None:
            yield FooterKey(
                estop.key,
                self.app.get_key_display(estop),
                estop.description,
                estop.action,
                classes="-estop",
            ).data_bind(compact=Footer.compact)
        for w in super().compose():
            if isinstance(w, FooterKey) and w.action == "app.estop":
                continue
            yield w


class RigScreen(EstopKeys, Screen):
    """Common chrome of the four screens: the E-STOP keys, the footer, the app."""

    BINDINGS: ClassVar[list[Binding]] = ESTOP_BINDINGS

    @property
    def rig(self) -> RigTui:
        return self.app  # type: ignore[return-value]


def field(label: str, widget: Widget, *, id: str | None = None) -> Horizontal:
    """A form field: ``label`` (with its unit, e.g. "rate [Hz]") left of ``widget`` on one row."""
    box = Horizontal(
        Label(label, markup=False, classes="field-label"), widget, classes="field", id=id
    )
    return box


FIELD_CSS = """
.field { height: 1; width: 1fr; }
.field .field-label { width: auto; padding: 0 1 0 1; color: $text-muted; }
.field Input { width: 1fr; }
.field Select { width: 1fr; }
"""


def key_rows(bindings: Iterable[Binding], app: Any) -> list[tuple[str, str]]:
    """(keys as shown, what they do) for each binding with a description: the keys of one action
    joined with "/" (e.g. "1/f1"), the keys of one :class:`~textual.binding.Binding.Group` on one
    row ("1234  Screens: Connect, Calibrate, ..."). The E-STOP keys are left out (the help lists
    them first). A binding's tooltip, when it has one, is the longer description."""
    rows: dict[Any, tuple[list[str], list[str]]] = {}
    for b in bindings:
        desc = b.tooltip or b.description
        if (
            not isinstance(b, Binding)
            or not desc
            or b.action in ("estop", "app.estop", "leave_field")
        ):
            continue
        keys, descs = rows.setdefault(b.group or b.action, ([], []))
        shown = b.key_display or app.get_key_display(b)
        if shown not in keys:
            keys.append(shown)
        if desc not in descs:
            descs.append(desc)
    out = []
    for what, (keys, descs) in rows.items():
        if isinstance(what, Binding.Group):
            sep = "" if what.compact else " "
            out.append((sep.join(keys), f"{what.description.lower()} (titles below)"))
        else:
            out.append(("/".join(keys), "; ".join(descs)))
    return out


class HelpScreen(EstopKeys, ModalScreen[None]):
    """``?``: every key of the app, screen by screen (``?``, ``q`` or ``enter`` close it; the
    E-STOP keys work here too)."""

    BINDINGS: ClassVar[list[Binding]] = [
        *ESTOP_BINDINGS,
        Binding("question_mark", "close", "Close help", key_display="?"),
        Binding("q", "close", "Close help", show=False),
        Binding("enter", "close", "Close help", show=False),
    ]
    DEFAULT_CSS = """
    HelpScreen { align: center middle; }
    HelpScreen #helpbox { width: 100%; max-width: 100; height: auto; max-height: 100%;
                          border: round $accent; padding: 0 1; }
    HelpScreen #helpbox > Static { width: 1fr; height: auto; }
    """

    def __init__(self, sections: list[tuple[str, list[tuple[str, str]]]]) -> None:
        super().__init__()
        self.sections = sections

    def compose(self) -> ComposeResult:
        left, right = self.help_text()
        with Horizontal(id="helpbox"):
            yield Static(left, id="help_left")
            yield Static(right, id="help_right")
        yield RigFooter()

    def help_text(self) -> tuple[Text, Text]:
        """The key table in two columns: the E-STOP keys first, then one section per screen
        (the longest section, with the rest after it, in the right column)."""
        left = Text()
        left.append("E-STOP: outputs to 0 V, run and\ncalibration stopped\n", style="bold red")
        left.append("  ^e       always, also in a field\n", style="red")
        left.append("  esc, e   outside text fields\n", style="red")
        blocks = []
        for title, rows in self.sections:
            t = Text(f"\n{title}\n", style="bold")
            for key, desc in rows:
                t.append(f"  {key:<8} {desc}\n", style="")
            blocks.append(t)
        longest = max(range(len(blocks)), key=lambda i: len(blocks[i].plain.splitlines()))
        right = Text()
        right.append_text(blocks[longest])
        for i, b in enumerate(blocks):
            if i != longest:
                (right if i > longest else left).append_text(b)
        right.append("\ntab: to the fields and on; in a text\nfield type, esc leaves it", "dim")
        return left, right

    def action_close(self) -> None:
        self.dismiss(None)
