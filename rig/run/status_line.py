"""The live status line of a run (``rig run``), drawn by the supervising process from the records
it drains (:mod:`rig.run.supervise`)."""

from __future__ import annotations

import time
from typing import Any

__all__ = ["StatusLine", "row_view"]


class StatusLine:
    """The live status line of ``rig run`` (rich, from the supervising process; never from the
    loop): run time, cycles per second over the last 2 s, missed samples, deadline misses, F1
    [N], k_hat [N/m]; four times a second on a terminal, every 5 s otherwise."""

    def __init__(self, console: Any, duration_s: float, enabled: bool) -> None:
        self.console = console
        self.duration_s = duration_s
        self.enabled = enabled
        self.live = None
        self._last = 0.0
        self._last_print = 0.0
        self._rate: list[tuple[float, float]] = []

    def __enter__(self) -> StatusLine:
        if self.enabled and self.console is not None and self.console.is_terminal:
            from rich.live import Live

            self.live = Live("", console=self.console, refresh_per_second=4, transient=False)
            self.live.__enter__()
        return self

    def __exit__(self, *exc: Any) -> None:
        if self.live is not None:
            self.live.__exit__(None, None, None)

    def update(self, row: dict[str, float | None]) -> None:
        if not self.enabled or self.console is None:
            return
        now = time.monotonic()
        if now - self._last < 0.25:
            return
        self._last = now
        cyc = row.get("cycle") or 0.0
        self._rate.append((now, cyc))
        while len(self._rate) > 2 and now - self._rate[0][0] > 2.0:
            self._rate.pop(0)
        rate = None
        if len(self._rate) >= 2 and self._rate[-1][0] > self._rate[0][0]:
            (w0, c0), (w1, c1) = self._rate[0], self._rate[-1]
            rate = (c1 - c0) / (w1 - w0)

        def f(v: Any, fmt: str) -> str:
            return "-" if v is None else format(v, fmt)

        text = (
            f"t {f(row.get('t'), '6.2f')}/{self.duration_s:g} s | "
            f"{f(rate, '7.1f')} cycles/s | misses {int(row.get('missed') or 0)} | "
            f"deadline misses {int(row.get('skipped') or 0)} | F1 {f(row.get('F1'), '6.2f')} N | "
            f"k_hat {f(row.get('k_hat'), '.3g')} N/m"
        )
        if self.live is not None:
            self.live.update(text)
        elif now - self._last_print >= 5.0:
            self._last_print = now
            self.console.print(text, highlight=False)


def row_view(layout: Any, row: Any) -> dict[str, float | None]:
    """The fields of :class:`StatusLine` from one record ``row`` of ``layout`` (None: NaN or
    absent)."""
    ix = layout.index

    def g(name: str) -> float | None:
        i = ix.get(name)
        if i is None:
            return None
        v = float(row[i])
        return v if v == v else None

    return {
        "t": g("t"),
        "cycle": g("cycle"),
        "F1": g("measurement.F1"),
        "k_hat": g("controller.k_hat"),
        "missed": g("timing.missed"),
        "skipped": g("timing.skipped"),
    }
