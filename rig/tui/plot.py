"""Small terminal plots for the TUI: braille line/scatter plots rendered as rich Text.

Each character cell holds a 2 x 4 braille dot matrix, so a 36 x 4 cell plot has 72 x 16 dots -
enough to see a force settle or a circle being tracked at 80 x 24. No dependency beyond rich.
:func:`render_plot` draws several series (line or points) with a legend line, y ticks and an x axis
with ticks in the data's units (``t [s]`` on the run's plots); ticks are "nice" values (1, 2, 2.5,
5 x 10^k) written with the digits their step needs (:func:`tick_label`: zero is ``0``).
:class:`Plot` is the textual widget that shows one (``set_series`` from the UI thread).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from rich.text import Text
from textual.widgets import Static

# braille dot bits, indexed [row 0..3][col 0..1]
_DOTS = ((0x01, 0x08), (0x02, 0x10), (0x04, 0x20), (0x40, 0x80))


@dataclass
class Series:
    """One curve: x and y (equal length), a rich colour, ``points`` (scatter) or a line."""

    label: str
    x: Sequence[float]
    y: Sequence[float]
    color: str = "white"
    points: bool = False


#: a y span below this is rounding noise in every unit the TUI plots (m, N, N m, N/m, V)
MIN_SPAN = 1e-9


def _finite(v: float) -> bool:
    return v is not None and math.isfinite(v)


def nice_step(span: float, intervals: int) -> float:
    """A tick step of 1, 2, 2.5 or 5 x 10^k that cuts ``span`` into about ``intervals`` parts."""
    raw = abs(span) / max(1, intervals)
    if raw <= 0 or not math.isfinite(raw):
        return 1.0
    k = math.floor(math.log10(raw))
    for m in (1.0, 2.0, 2.5, 5.0, 10.0):
        if m * 10.0**k >= raw * (1 - 1e-9):
            return m * 10.0**k
    return 10.0 ** (k + 1)


def nice_ticks(lo: float, hi: float, intervals: int) -> tuple[list[float], float]:
    """The multiples of a :func:`nice_step` within [lo, hi], and the step."""
    step = nice_step(hi - lo, intervals)
    first = math.ceil(lo / step - 1e-9)
    last = math.floor(hi / step + 1e-9)
    return [k * step for k in range(first, last + 1)], step


def tick_label(v: float, step: float) -> str:
    """``v`` (a multiple of ``step``) with as many digits as the step needs: ``0`` for zero (never
    ``-4e-10``), fixed point between 1e-4 and 1e5, else a short exponent form (``2.5e4``)."""
    if abs(v) < abs(step) * 1e-6:
        return "0"
    big = max(abs(v), abs(step))
    if big >= 1e5 or abs(step) < 1e-4:
        e = math.floor(math.log10(abs(v)))
        digits = max(0, e - math.floor(math.log10(abs(step)) + 1e-9))
        digits += round(abs(step) / 10.0 ** math.floor(math.log10(abs(step)) + 1e-9), 6) % 1 > 0
        mant = f"{v / 10.0**e:.{digits}f}"
        return f"{mant}e{e}"
    decimals = max(0, -math.floor(math.log10(abs(step)) + 1e-9))
    while decimals < 9 and abs(round(step, decimals) - step) > abs(step) * 1e-6:
        decimals += 1
    return f"{v:.{decimals}f}"


def _fmt(v: float) -> str:
    """A single value for a y-axis label (a tick of its own size)."""
    return tick_label(v, 10.0 ** math.floor(math.log10(abs(v))) / 100 if v else 1.0)


def render_plot(
    series: Sequence[Series],
    width: int,
    height: int,
    *,
    title: str = "",
    y_range: tuple[float, float] | None = None,
    x_range: tuple[float, float] | None = None,
    label_width: int = 7,
    x_label: str = "",
) -> Text:
    """A braille plot of ``series`` in ``width`` x ``height`` cells: a title and legend row, the
    plot with y ticks (nice values, marked ``┤``) left of it and, when ``height`` >= 3, an x axis
    row with ticks in the data's units and ``x_label`` (e.g. ``t [s]``) at its left."""
    width = max(label_width + 4, width)
    pw = width - label_width - 1
    axis = height >= 3
    ph = max(1, height - 1 - int(axis))  # a row for the title/legend, one for the x axis
    xs = [x for s in series for x, y in zip(s.x, s.y, strict=False) if _finite(x) and _finite(y)]
    ys = [y for s in series for x, y in zip(s.x, s.y, strict=False) if _finite(x) and _finite(y)]
    head = Text(title[: max(0, width)], style="bold")
    for s in series:
        if len(head) + len(s.label) + 3 <= width:
            head.append(" ")
            head.append("━" if not s.points else "•", style=s.color)
            head.append(s.label, style=s.color)
    out = Text()
    out.append_text(head)
    out.append("\n")
    if not xs:
        for r in range(ph):
            out.append(" " * label_width + "│" + (" " * pw))
            if r < ph - 1:
                out.append("\n")
        if axis:
            out.append("\n" + x_label[:label_width].rjust(label_width) + "└" + "─" * pw, "dim")
        return out
    x0, x1 = x_range if x_range else (min(xs), max(xs))
    y0, y1 = y_range if y_range else (min(ys), max(ys))
    if x1 <= x0:
        x0, x1 = x0 - 0.5, x0 + 0.5
    if y1 - y0 <= max(1e-4 * max(abs(y0), abs(y1)), MIN_SPAN):
        # constant to the digits a label shows (e.g. -3 N or 0 N with rounding noise of 1e-10)
        mid = 0.5 * (y0 + y1)
        if abs(mid) < MIN_SPAN:
            mid = 0.0
        pad = abs(mid) * 0.1 or 1.0
        y0, y1 = mid - pad, mid + pad
    W, H = pw * 2, ph * 4
    grid = [[0] * pw for _ in range(ph)]
    color = [[""] * pw for _ in range(ph)]

    def dot(px: int, py: int, c: str) -> None:
        if 0 <= px < W and 0 <= py < H:
            row, col = py // 4, px // 2
            grid[row][col] |= _DOTS[py % 4][px % 2]
            color[row][col] = c

    def to_px(x: float, y: float) -> tuple[int, int]:
        px = round((x - x0) / (x1 - x0) * (W - 1))
        py = round((y1 - y) / (y1 - y0) * (H - 1))
        return px, py

    for s in series:
        prev: tuple[int, int] | None = None
        for x, y in zip(s.x, s.y, strict=False):
            if not (_finite(x) and _finite(y)):
                prev = None
                continue
            px, py = to_px(x, min(max(y, y0), y1))
            if s.points or prev is None:
                dot(px, py, s.color)
            else:
                # Bresenham between consecutive points
                ax, ay = prev
                dx, dy = abs(px - ax), -abs(py - ay)
                sx, sy = (1 if ax < px else -1), (1 if ay < py else -1)
                err = dx + dy
                for _ in range(dx - dy + 1):
                    dot(ax, ay, s.color)
                    if ax == px and ay == py:
                        break
                    e2 = 2 * err
                    if e2 >= dy:
                        err += dy
                        ax += sx
                    if e2 <= dx:
                        err += dx
                        ay += sy
            prev = (px, py)
    # y ticks: nice values, each on the row it falls in (at most one per row)
    labels: dict[int, str] = {}
    yticks, ystep = nice_ticks(y0, y1, max(1, min(4, ph - 1)))
    for v in yticks:
        r = round((y1 - v) / (y1 - y0) * (H - 1)) // 4
        if 0 <= r < ph and r not in labels:
            labels[r] = tick_label(v, ystep)
    for r in range(ph):
        lab = labels.get(r)
        out.append((lab or "")[-label_width:].rjust(label_width), style="dim")
        out.append("┤" if lab is not None else "│", style="dim")
        for c in range(pw):
            bits = grid[r][c]
            if bits:
                out.append(chr(0x2800 + bits), style=color[r][c])
            else:
                out.append(" ")
        if r < ph - 1:
            out.append("\n")
    if axis:
        out.append("\n")
        out.append(x_axis(x0, x1, pw, label_width, x_label), style="dim")
    return out


def x_axis(x0: float, x1: float, pw: int, label_width: int, x_label: str = "") -> str:
    """The x-axis row: ``x_label`` in the left margin, then the axis line with each tick's value
    written from the column it falls on (ticks about every 8 columns, none overlapping)."""
    line = ["─"] * pw
    ticks, step = nice_ticks(x0, x1, max(1, pw // 8))
    end = -1
    for v in ticks:
        col = round((v - x0) / (x1 - x0) * (2 * pw - 1)) // 2
        lab = tick_label(v, step)
        if col <= end or col + len(lab) > pw:
            continue
        line[col : col + len(lab)] = lab
        end = col + len(lab)
    return x_label[:label_width].rjust(label_width) + "└" + "".join(line)


class Plot(Static):
    """A braille plot widget; call :meth:`set_series` to redraw."""

    DEFAULT_CSS = """
    Plot { height: 6; min-width: 20; }
    """

    def __init__(self, title: str = "", *, x_label: str = "", **kwargs: Any) -> None:
        super().__init__("", **kwargs)
        self.title_text = title
        self.x_label = x_label
        self._series: list[Series] = []
        self._y_range: tuple[float, float] | None = None
        self._x_range: tuple[float, float] | None = None

    def set_series(
        self,
        series: Sequence[Series],
        *,
        y_range: tuple[float, float] | None = None,
        x_range: tuple[float, float] | None = None,
    ) -> None:
        self._series = list(series)
        self._y_range = y_range
        self._x_range = x_range
        self.refresh(layout=False)

    def render(self) -> Text:
        w = max(12, self.size.width)
        h = max(2, self.size.height)
        return render_plot(
            self._series,
            w,
            h,
            title=self.title_text,
            y_range=self._y_range,
            x_range=self._x_range,
            x_label=self.x_label,
        )

    @property
    def series(self) -> list[Series]:
        return self._series
