"""A study's figures: a heat map (two axes) or a curve (one axis) per metric, the points that
stopped marked, and for a wall-stiffness x rate study the stability map.

Over the axes that are not drawn (a seed, say) a cell shows the mean, and counts as stopped if
any of its runs stopped (not ``end``). Stability (``stability.png``, ``stability.txt``): a cell
holds when every run in it ended normally with the mean force error after the first contact
(``force_adapted_mean_error_N``) within the study's ``tolerance_N`` of F_d.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from rig.studies.study import Study

#: the metrics drawn (metrics.json keys): force regulation, tracking, adaptation
METRICS = (
    "force_adapted_mean_error_N",
    "force_rms_error_N",
    "force_overshoot_pct",
    "force_overshoot_first_pct",
    "force_overshoot_later_pct",
    "tracking_rms_m",
    "k_hat_final",
)


def _label(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.3g}"
    return str(v)


def _cells(study: Study, rows: list[dict[str, Any]], keys: list[str]):
    values = {k: next(a.points() for a in study.axes if a.key == k) for k in keys}
    groups: dict[tuple, list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault(tuple(r.get(f"param.{k}") for k in keys), []).append(r)
    return values, groups


def _mean(rs: list[dict[str, Any]], metric: str) -> float:
    vals = [r.get(metric) for r in rs]
    vals = [float(v) for v in vals if isinstance(v, int | float) and math.isfinite(v)]
    return float(np.mean(vals)) if vals else math.nan


def _stopped(rs: list[dict[str, Any]]) -> bool:
    return any(r.get("stop_reason") != "end" for r in rs)


def verdict(rs: list[dict[str, Any]], tolerance_N: float) -> str:
    """A stability cell in one word: ``held`` (every run ended with the force within
    ``tolerance_N``), ``off`` (every run ended, but the force was not held), or the stop reason
    of a run that stopped (``limit``: a safety limit, e.g. |F1| > 40 N at first contact)."""
    if not rs:
        return "-"
    stops = sorted({str(r.get("stop_reason")) for r in rs if r.get("stop_reason") != "end"})
    if stops:
        return "/".join(stops)
    return "held" if holds(rs, tolerance_N) else "off"


def holds(rs: list[dict[str, Any]], tolerance_N: float) -> bool:
    """Every run of a cell ended normally with the force held within ``tolerance_N``."""
    if not rs or _stopped(rs):
        return False
    errs = [r.get("force_adapted_mean_error_N") for r in rs]
    return all(isinstance(e, int | float) and abs(e) <= tolerance_N for e in errs)


def stability_table(study: Study, rows: list[dict[str, Any]]) -> str | None:
    """Wall stiffness x rate: :func:`verdict` per cell, as text (None for other studies)."""
    keys = _stiffness_rate_keys(study)
    if keys is None:
        return None
    values, groups = _cells(study, rows, keys)
    ks, rates = values[keys[0]], values[keys[1]]
    lines = [f"{'k [N/m]':>10} | " + " ".join(f"{_label(r) + ' Hz':>9}" for r in rates)]
    for k in ks:
        cells = []
        for r in rates:
            rs = groups.get((k, r), [])
            cells.append(f"{verdict(rs, study.tolerance_N):>9}")
        lines.append(f"{_label(k):>10} | " + " ".join(cells))
    lines.append(
        f"held: every run ended with the force within {study.tolerance_N:g} N; off: every run "
        "ended, the force outside it; else the stop reason (limit: a safety limit)"
    )
    return "\n".join(lines)


def _stiffness_rate_keys(study: Study) -> list[str] | None:
    keys = [a.key for a in study.axes]
    k = next((x for x in keys if x.endswith("stiffness")), None)
    r = next((x for x in keys if x.endswith("rate_hz")), None)
    return [k, r] if k and r else None


def study_figures(study: Study, rows: list[dict[str, Any]], out: Path) -> list[Path]:
    """Write the figures into ``out``; returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    varying = [a.key for a in study.axes if len(a.points()) > 1]
    drawn = varying[:2]
    paths: list[Path] = []
    for metric in METRICS:
        fig, ax = plt.subplots(figsize=(6.4, 4.2))
        if len(drawn) == 2:
            values, groups = _cells(study, rows, drawn)
            xs, ys = values[drawn[1]], values[drawn[0]]
            grid = np.full((len(ys), len(xs)), math.nan)
            for i, y in enumerate(ys):
                for j, x in enumerate(xs):
                    rs = groups.get((y, x), [])
                    grid[i, j] = _mean(rs, metric)
                    if rs and _stopped(rs):
                        ax.plot(j, i, "kx", ms=10, mew=2)
            im = ax.imshow(grid, origin="lower", aspect="auto", cmap="viridis")
            for i, j in zip(*np.nonzero(np.isfinite(grid)), strict=True):
                # dark on the colormap's light (yellow) end, white on its dark end
                light = im.norm(grid[i, j]) > 0.6 if np.ptp(grid[np.isfinite(grid)]) else False
                ax.text(j, i + 0.25, f"{grid[i, j]:.3g}", ha="center", va="center",
                        color="k" if light else "w", fontsize=8)  # fmt: skip
            fig.colorbar(im, ax=ax, label=metric)
            ax.set_xticks(range(len(xs)), [_label(x) for x in xs])
            ax.set_yticks(range(len(ys)), [_label(y) for y in ys])
            ax.set_xlabel(drawn[1])
            ax.set_ylabel(drawn[0])
        elif len(drawn) == 1:
            values, groups = _cells(study, rows, drawn)
            xs = values[drawn[0]]
            ys = [_mean(groups.get((x,), []), metric) for x in xs]
            ax.plot(range(len(xs)), ys, "o-")
            for j, x in enumerate(xs):
                if _stopped(groups.get((x,), [])):
                    ax.plot(j, ys[j], "kx", ms=10, mew=2)
            ax.set_xticks(range(len(xs)), [_label(x) for x in xs])
            ax.set_xlabel(drawn[0])
            ax.set_ylabel(metric)
        ax.set_title(f"{study.name}: {metric} (x: stopped)")
        fig.tight_layout()
        p = out / f"{metric}.png"
        fig.savefig(p, dpi=100)
        plt.close(fig)
        paths.append(p)
    table = stability_table(study, rows)
    if table is not None:
        keys = _stiffness_rate_keys(study)
        values, groups = _cells(study, rows, keys)
        ks, rates = values[keys[0]], values[keys[1]]
        grid = np.array([[1.0 if holds(groups.get((k, r), []), study.tolerance_N) else 0.0
                          for r in rates] for k in ks])  # fmt: skip
        fig, ax = plt.subplots(figsize=(6.4, 4.2))
        ax.imshow(grid, origin="lower", aspect="auto", cmap="RdYlGn", vmin=0, vmax=1)
        for i in range(len(ks)):
            for j in range(len(rates)):
                rs = groups.get((ks[i], rates[j]), [])
                ax.text(j, i, verdict(rs, study.tolerance_N), ha="center", va="center")
        ax.set_xticks(range(len(rates)), [f"{_label(r)} Hz" for r in rates])
        ax.set_yticks(range(len(ks)), [_label(k) for k in ks])
        ax.set_xlabel("loop rate")
        ax.set_ylabel("wall stiffness [N/m]")
        ax.set_title(f"force held within {study.tolerance_N:g} N of F_d")
        fig.tight_layout()
        p = out / "stability.png"
        fig.savefig(p, dpi=100)
        plt.close(fig)
        paths.append(p)
        (out / "stability.txt").write_text(table + "\n")
        paths.append(out / "stability.txt")
    return paths
