"""Simulations that reproduce the thesis's results (``rig simulate SCENARIO``).

A scenario is a module exposing:

- ``Config``: a pydantic model (``extra="forbid"``) of every parameter of the scenario;
- ``DEFAULT_CONFIG``: the file name of its defaults under ``rig/scenarios/``;
- ``run(config, out_dir: Path, progress: Callable[[float, str], None]) -> dict``: runs it, writes
  its thesis-style PNG figures to ``out_dir`` and returns the metrics (docs/design.md §7 keys
  where they apply, plus the scenario's own);
- ``summary(metrics: dict) -> str``: a few human lines for the terminal.
"""

from __future__ import annotations

SCENARIOS: dict[str, str] = {
    "appB": "rig.thesis.appendix_b",
    "ch3": "rig.thesis.chapter3",
    "ch4": "rig.thesis.chapter4",
}
