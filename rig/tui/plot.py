"""Small terminal plots for the TUI: braille line/scatter plots rendered as rich Text.

Each character cell holds a 2 x 4 braille dot matrix, so a 36 x 4 cell plot has 72 x 16 dots -
enough to see a force settle or a circle being tracked at 80 x 24. No dependency beyond rich.
:func:`render_plot` draws several series (line or points) with y-axis labels and a legend line;
:class:`Plot` is the textual widget that shows one (``set_series`` from the UI thread).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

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


def _finite(v: float) -> bool:
    return v is not None and math.isfinite(v)


def _fmt(v: float) -> str:
    """A y-axis label of at most 7 characters."""
    if v == 0:
        return "0"
    a = abs(v)
    if a >= 1e4 or a < 1e-2:
        txt = f"{v:.1e}"
        return txt if len(txt) <= 7 else f"{v:.0e}"
    if a >= 100:
        return f"{v:.0f}"
    if a >= 10:
        return f"{v:.1f}"
    return f"{v:.2f}"


def render_plot(
    series: Sequence[Series],
    width: int,
    height: int,
    *,
    title: str = "",
    y_range: tuple[float, float] | None = None,
    x_range: tuple[float, float] | None = None,
    label_width: int = 7,
) -> Text:
    """A braille plot of ``series`` in ``width`` x ``height`` cells (title and legend included)."""
    width = max(label_width + 4, width)
    pw = width - label_width - 1
    ph = max(1, height - 1)  # one row for the title/legend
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
        return out
    x0, x1 = x_range if x_range else (min(xs), max(xs))
    y0, y1 = y_range if y_range else (min(ys), max(ys))
    if x1 <= x0:
        x0, x1 = x0 - 0.5, x0 + 0.5
    if y1 <= y0:
        pad = abs(y0) * 0.1 or 1.0
        y0, y1 = y0 - pad, y1 + pad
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
    labels = {0: _fmt(y1), ph - 1: _fmt(y0)}
    if ph >= 5:
        labels[ph // 2] = _fmt(0.5 * (y0 + y1))
    for r in range(ph):
        lab = labels.get(r, "")
        out.append(lab[:label_width].rjust(label_width), style="dim")
        out.append("│", style="dim")
        for c in range(pw):
            bits = grid[r][c]
            if bits:
                out.append(chr(0x2800 + bits), style=color[r][c])
            else:
                out.append(" ")
        if r < ph - 1:
            out.append("\n")
    return out


class Plot(Static):
    """A braille plot widget; call :meth:`set_series` to redraw."""

    DEFAULT_CSS = """
    Plot { height: 6; min-width: 20; }
    """

    def __init__(self, title: str = "", **kwargs) -> None:
        super().__init__("", **kwargs)
        self.title_text = title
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
        )

    @property
    def series(self) -> list[Series]:
        return self._series
