"""A run against the thesis's own measurements (Lanzon 1997, Figs. 5.5/5.6, Section 5.3).

The features that could be read of the thesis's figures and text are the table
``rig/thesis/features.toml`` (each with its value, tolerance interval, source and how it was
read). This module measures the same features on a run (:func:`run_features`), compares them
(:func:`compare`: feature | thesis | run | difference | within tolerance), and draws the run's
panels of Figs. 5.5 and 5.6 over the thesis's bounds (:func:`thesis_figures`): `rig report RUN
--thesis`. The rig identification (``rig.studies.identify``) fits the virtual rig to the same
table.

Run-side definitions (SI units; windows of :mod:`rig.results.metrics`):

* ``force_first_peak_N``: min F1 from the first impact to 0.5 s after it (the first impact
  transient, ``force_settle_s``); ``force_min_N`` / ``force_max_N``: min / max F1 of the run;
* ``force_adapted_mean_N`` / ``force_adapted_std_N``: metrics' force windows after the first
  contact;
* ``ringing_after_release_N``: for each release (F1 leaves the contact band F1 < F_d/10 for good,
  i.e. not back within 0.1 s), the largest F1 in the 0.3 s after it, averaged over releases
  (Section 5.3: the plate "swings slightly after the manipulator loses contact");
* ``tracking_rms_x{1,2}_m``: metrics' ``tracking_rms_m``; ``x*_min/max``, ``q*``, ``u*``,
  ``tau*``: extremes of the run's columns (``state.x*``, ``measurement.q*``, ``command.u*``,
  ``command.tau*``) over the 25 s drawn in the thesis's panels.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from drivers.host.paths import replace_file
from rig.run.run_dir import THESIS_COMPARE_FILE

__all__ = [
    "Feature",
    "compare",
    "comparison_table",
    "load_features",
    "run_features",
    "run_values",
    "thesis_figures",
    "thesis_report",
]

#: the time span the thesis plots [s] (Figs. 5.5/5.6: 0..25 s)
THESIS_SPAN_S = 25.0
#: how long after a release the plate's swing is looked for [s]
RINGING_WINDOW_S = 0.3
#: a contact that comes back within this long was not a release [s]
RELEASE_GAP_S = 0.1


@dataclass(frozen=True)
class Feature:
    """One row of ``rig/thesis/features.toml``: the tolerance interval [low, high] (SI units),
    the value read (``thesis``, None when only bounds could be read) and how it was read."""

    name: str
    description: str
    low: float
    high: float
    unit: str
    source: str
    how: str
    thesis: float | None = None
    fit: bool = False
    acceptance: bool = False

    @property
    def target(self) -> float:
        """The value a fit aims at: ``thesis``, or the middle of the interval."""
        return self.thesis if self.thesis is not None else 0.5 * (self.low + self.high)

    def within(self, value: float | None) -> bool:
        """Whether ``value`` lies in [low, high] (None or NaN never does)."""
        return value is not None and math.isfinite(value) and self.low <= value <= self.high

    def excess(self, value: float | None) -> float:
        """How far ``value`` lies outside [low, high], in units of the interval's width
        (0 inside; inf for None or NaN)."""
        if value is None or not math.isfinite(value):
            return math.inf
        width = max(self.high - self.low, 1e-12)
        if value < self.low:
            return (self.low - value) / width
        if value > self.high:
            return (value - self.high) / width
        return 0.0


def load_features(path: Path | str | None = None) -> dict[str, Feature]:
    """The feature table (default: the packaged ``rig/thesis/features.toml``), by name."""
    if path is None:
        text = (resources.files("rig.thesis") / "features.toml").read_text()
    else:
        text = Path(path).read_text()
    raw = tomllib.loads(text)["feature"]
    out: dict[str, Feature] = {}
    for name, d in raw.items():
        out[name] = Feature(
            name=name,
            description=str(d["description"]),
            low=float(d["low"]),
            high=float(d["high"]),
            unit=str(d["unit"]),
            source=str(d["source"]),
            how=" ".join(str(d["how"]).split()),
            thesis=float(d["thesis"]) if "thesis" in d else None,
            fit=bool(d.get("fit", False)),
            acceptance=bool(d.get("acceptance", False)),
        )
    return out


def _col(cols: Mapping[str, np.ndarray], name: str, keep: np.ndarray) -> np.ndarray | None:
    v = cols.get(name)
    if v is None:
        return None
    a = np.asarray(v, dtype=float)[keep]
    return a[np.isfinite(a)]


def _ext(a: np.ndarray | None, fn) -> float | None:
    return float(fn(a)) if a is not None and a.size else None


def _releases(t: np.ndarray, contact: np.ndarray) -> list[int]:
    """Indices of the first sample out of contact after each contact that does not come back
    within RELEASE_GAP_S."""
    out = []
    idx = np.flatnonzero(contact[:-1] & ~contact[1:]) + 1
    for i in idx:
        later = np.flatnonzero(contact[i:] & (t[i:] <= t[i] + RELEASE_GAP_S))
        if later.size == 0:
            out.append(int(i))
    return out


def run_features(
    cols: Mapping[str, np.ndarray], metrics: Mapping[str, Any], *, F_d: float = -3.0
) -> dict[str, float | None]:
    """The table's features measured on a run (see the module docstring for each definition).

    ``cols``: the flat columns of :func:`rig.run.runlog_reader.read_run`; ``metrics``: its metrics
    (:func:`rig.results.metrics.compute_metrics`). Units as the table's (N, m, rad, m/s^2, N m).
    """
    t_all = np.asarray(cols["t"], dtype=float)
    valid = np.isfinite(t_all)
    if "valid" in cols:
        valid &= np.asarray(cols["valid"], dtype=float) > 0.5
    t = t_all[valid]
    keep = valid.copy()
    if t.size:
        keep &= t_all <= t[0] + THESIS_SPAN_S
    tk = t_all[keep]
    F = _col(cols, "measurement.F1", keep)
    out: dict[str, float | None] = {}
    impacts = list(metrics.get("impact_times_s") or [])
    if F is not None and F.size and impacts:
        w = (tk >= impacts[0]) & (tk < impacts[0] + 0.5)
        out["force_first_peak_N"] = float(F[w].min()) if w.any() else None
    else:
        out["force_first_peak_N"] = None
    out["force_min_N"] = _ext(F, np.min)
    out["force_max_N"] = _ext(F, np.max)
    for k in ("force_adapted_mean_N", "force_adapted_std_N"):
        v = metrics.get(k)
        out[k] = float(v) if v is not None else None
    ring = []
    if F is not None and F.size == tk.size and F.size > 1:
        contact = F_d / 10.0 > F
        for i in _releases(tk, contact):
            w = (tk >= tk[i]) & (tk < tk[i] + RINGING_WINDOW_S)
            ring.append(float(F[w].max()))
    out["ringing_after_release_N"] = float(np.mean(ring)) if ring else None
    rms = metrics.get("tracking_rms_m") or [None, None]
    if isinstance(rms, str):
        import json

        rms = json.loads(rms)
    out["tracking_rms_x1_m"] = rms[0] if len(rms) > 0 else None
    out["tracking_rms_x2_m"] = rms[1] if len(rms) > 1 else None
    for name, col in (
        ("x1", "state.x1"),
        ("x2", "state.x2"),
        ("q1", "measurement.q1"),
        ("q2", "measurement.q2"),
    ):
        a = _col(cols, col, keep)
        suffix = "_rad" if name.startswith("q") else "_m"
        out[f"{name}_min{suffix}"] = _ext(a, np.min)
        out[f"{name}_max{suffix}"] = _ext(a, np.max)
    for name in ("u1", "u2"):
        a = _col(cols, f"command.{name}", keep)
        out[f"{name}_min"] = _ext(a, np.min)
        out[f"{name}_max"] = _ext(a, np.max)
    for name in ("tau1", "tau2"):
        a = _col(cols, f"command.{name}", keep)
        out[f"{name}_min_Nm"] = _ext(a, np.min)
        out[f"{name}_max_Nm"] = _ext(a, np.max)
    return out


def compare(
    values: Mapping[str, float | None], features: Mapping[str, Feature] | None = None
) -> list[dict[str, Any]]:
    """One row per feature: feature, thesis (value or interval), run, difference (run minus the
    thesis value, or the distance outside the interval), within (bool), unit."""
    feats = features if features is not None else load_features()
    rows = []
    for name, f in feats.items():
        v = values.get(name)
        if v is None or not math.isfinite(v):
            diff = None
        elif f.thesis is not None:
            diff = v - f.thesis
        else:
            diff = (v - f.high) if v > f.high else (v - f.low) if v < f.low else 0.0
        rows.append({
            "feature": name, "thesis": f.thesis, "low": f.low, "high": f.high,
            "run": v, "difference": diff, "within": f.within(v), "unit": f.unit,
            "source": f.source,
        })  # fmt: skip
    return rows


def _num(v: float | None) -> str:
    if v is None:
        return "-"
    return f"{v:.4g}"


def comparison_table(rows: list[dict[str, Any]]) -> str:
    """The rows of :func:`compare` as a text table: feature | thesis | run | difference | ok
    (yes, NO, or n/a for a feature the run does not have: a short run, no contact)."""
    head = ("feature", "thesis [low, high]", "run", "difference", "ok", "unit")
    body = []
    for r in rows:
        th = f"[{_num(r['low'])}, {_num(r['high'])}]"
        if r["thesis"] is not None:
            th = f"{_num(r['thesis'])} {th}"
        measured = r["run"] is not None and math.isfinite(r["run"])
        ok = "yes" if r["within"] else "NO" if measured else "n/a"
        body.append((r["feature"], th, _num(r["run"]), _num(r["difference"]), ok, r["unit"]))
    widths = [max(len(h), *(len(b[i]) for b in body)) for i, h in enumerate(head)]
    lines = ["  ".join(h.ljust(w) for h, w in zip(head, widths, strict=True))]
    lines.append("  ".join("-" * w for w in widths))
    lines += ["  ".join(c.ljust(w) for c, w in zip(b, widths, strict=True)) for b in body]
    n_ok = sum(r["within"] for r in rows)
    unmeasured = sum(r["run"] is None or not math.isfinite(r["run"]) for r in rows)
    lines.append(
        f"{n_ok} of {len(rows)} features within the thesis's tolerance"
        + (
            f" ({unmeasured} n/a: not in this run, too short or without contact)"
            if unmeasured
            else ""
        )
    )
    return "\n".join(lines)


#: the thesis's panels: (letter, column, ylabel, (axis low, axis high) as printed; see the table)
_PANELS = {
    "fig5_5": [
        ("a", "reference.x_r1", "x_r1 [m]", (-0.08, 0.08)),
        ("b", "reference.x_r2", "x_r2 [m]", (-0.30, -0.14)),
        ("c", "state.x1", "x1 [m]", (-0.08, 0.01)),
        ("d", "state.x2", "x2 [m]", (-0.30, -0.12)),
        ("e", "measurement.q1", "q1 [rad]", (0.8, 1.5)),
        ("f", "measurement.q2", "q2 [rad]", (0.6, 1.4)),  # lowest label 0.7, axis below it
    ],
    "fig5_6": [
        ("a", "command.u1", "u1 [m/s^2]", (-10.0, 15.0)),
        ("b", "command.u2", "u2 [m/s^2]", (-25.0, 20.0)),
        ("c", "command.tau1", "tau1 [N m]", (-5.0, 5.0)),
        ("d", "command.tau2", "tau2 [N m]", (-2.0, 1.0)),
        ("e", "measurement.F1", "F1 [N]", (-4.0, 2.0)),
        ("f", None, "x1 [m]", (-0.08, 0.0)),
    ],
}


def thesis_figures(
    cols: Mapping[str, np.ndarray],
    values: Mapping[str, float | None],
    out_dir: Path | str,
    features: Mapping[str, Feature] | None = None,
) -> list[Path]:
    """``thesis_fig5_5.png`` and ``thesis_fig5_6.png``: the run's panels of Figs. 5.5/5.6 on
    the thesis's own axis limits (grey band: the region the thesis's panel shows, i.e. where its
    curve lies), with the feature table's intervals drawn where they apply (F1: the first-peak
    and contact-mean bands). Returns the paths."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    feats = features if features is not None else load_features()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t_all = np.asarray(cols["t"], dtype=float)
    ok = np.isfinite(t_all)
    t0 = float(t_all[ok][0]) if ok.any() else 0.0
    keep = ok & (t_all <= t0 + THESIS_SPAN_S)
    t = t_all[keep] - t0
    paths = []
    for fig_name, panels in _PANELS.items():
        fig, axes = plt.subplots(3, 2, figsize=(11, 10), constrained_layout=True)
        fig.suptitle(f"{'Fig. 5.5' if fig_name == 'fig5_5' else 'Fig. 5.6'}: run (blue) on the "
                     "thesis's axes (grey: the range its panel shows)")  # fmt: skip
        for ax, (letter, col, ylabel, (lo, hi)) in zip(axes.ravel(), panels, strict=True):
            ax.axhspan(lo, hi, color="0.9", zorder=0)
            if col is None:  # the x1-x2 path
                x1 = cols.get("state.x1")
                x2 = cols.get("state.x2")
                if x1 is not None and x2 is not None:
                    ax.plot(np.asarray(x2)[keep], np.asarray(x1)[keep], lw=0.6)
                ax.axvspan(-0.30, -0.14, color="0.9", zorder=0)
                ax.set_xlabel("x2 [m]")
                ax.set_title(f"({letter}) end-effector motion in x1-x2", fontsize=10)
            else:
                y = cols.get(col)
                if y is not None:
                    ax.plot(t, np.asarray(y, dtype=float)[keep], lw=0.6)
                ax.set_xlabel("Time [s]")
                ax.set_title(f"({letter}) {ylabel}", fontsize=10)
            if col == "measurement.F1":
                fp = feats.get("force_first_peak_N")
                fm = feats.get("force_adapted_mean_N")
                if fp is not None:
                    ax.axhspan(fp.low, fp.high, color="tab:red", alpha=0.12,
                               label="first-contact peak (thesis)")  # fmt: skip
                if fm is not None:
                    ax.axhspan(fm.low, fm.high, color="tab:green", alpha=0.18,
                               label="contact level (thesis)")  # fmt: skip
                ax.legend(fontsize=7, loc="upper right")
            ax.axhline(lo, color="0.4", lw=0.5, ls="--")
            ax.axhline(hi, color="0.4", lw=0.5, ls="--")
            ax.set_ylabel(ylabel)
            ax.grid(True, lw=0.3)
        p = out / f"thesis_{fig_name}.png"
        replace_file(p, lambda tmp, fig=fig: fig.savefig(tmp, dpi=110, format="png"))
        plt.close(fig)
        paths.append(p)
    return paths


def run_values(run: Path | str) -> tuple[dict[str, float | None], dict[str, Any], Any]:
    """Read a run (its directory or run.mcap): its features (:func:`run_features`), its metrics
    (:func:`rig.results.metrics.compute_metrics`, with the run's own F_d and mu) and the
    :class:`rig.run.runlog_reader.RunData` read."""
    from rig.results.metrics import compute_metrics
    from rig.run.runlog_reader import read_run

    data = read_run(Path(run))
    cfg: dict[str, Any] = tomllib.loads(data.config_toml) if data.config_toml else {}
    ctrl = cfg.get("controller", {})
    run_cfg = cfg.get("run", {})
    F_d = float(ctrl.get("F_d", -3.0))
    mu = float(ctrl.get("mu", 9.7))
    m = compute_metrics(data.columns, F_d=F_d, mu=mu, rate_hz=run_cfg.get("rate_hz"),
                        mode=run_cfg.get("mode"))  # fmt: skip
    return run_features(data.columns, m, F_d=F_d), m, data


def thesis_report(
    run: Path | str,
    out_dir: Path | str | None = None,
    *,
    figures: bool = True,
    features: Mapping[str, Feature] | None = None,
) -> dict[str, Any]:
    """Compare a run (its directory or run.mcap) with the thesis: reads the log, computes its
    metrics and features, writes ``thesis_compare.json`` (and the two figures) into ``out_dir``
    (default: the run directory) and returns {"rows", "table", "paths", "values"}."""
    import json

    run = Path(run)
    values, _, data = run_values(run)
    feats = features if features is not None else load_features()
    rows = compare(values, feats)
    out = Path(out_dir) if out_dir is not None else (run if run.is_dir() else run.parent)
    out.mkdir(parents=True, exist_ok=True)
    (out / THESIS_COMPARE_FILE).write_text(json.dumps(rows, indent=1))
    paths = thesis_figures(data.columns, values, out, feats) if figures else []
    return {"rows": rows, "table": comparison_table(rows), "paths": paths, "values": values}
