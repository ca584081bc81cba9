"""Simulations that reproduce the thesis's results (``rig simulate SCENARIO``).

A scenario is a module exposing:

- ``Config``: a pydantic model (``extra="forbid"``) of every parameter of the scenario;
- ``DEFAULT_CONFIG``: the file name of its defaults under ``rig/scenarios/``;
- ``run(config, out_dir: Path, progress: Callable[[float, str], None]) -> dict``: runs it, writes
  its thesis-style PNG figures to ``out_dir`` and returns the metrics (docs/design.md §7 keys
  where they apply, plus the scenario's own);
- ``summary(metrics: dict) -> str``: a few human lines for the terminal.

``progress(fraction, description)`` is called as the work goes (fraction of the whole run, 0..1):
the simulation's share first, then each figure (:func:`draw_figures`), so a progress bar's ETA
holds through the figures, which take most of a ch3/ch4 run.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

SCENARIOS: dict[str, str] = {
    "appB": "rig.thesis.appendix_b",
    "ch3": "rig.thesis.chapter3",
    "ch4": "rig.thesis.chapter4",
}


def draw_figures(
    figures: Sequence[tuple[str, Callable[[], object]]],
    progress: Callable[[float, str], None],
    *,
    start: float,
    label: str,
) -> list[str]:
    """Draw each ``(file name, draw)`` in turn; ``progress`` goes from ``start`` to 1.0 in equal
    steps, one per figure, naming the figure being drawn. Returns the file names."""
    n = len(figures)
    for k, (name, draw) in enumerate(figures):
        progress(start + (1.0 - start) * k / n, f"{label}: figure {name} ({k + 1}/{n})")
        draw()
    return [name for name, _ in figures]
