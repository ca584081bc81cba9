"""Identify the virtual rig's unknown parameters from the thesis's measurements (issue 11).

The data are the features of the thesis's own experiment (Lanzon 1997, Figs. 5.5/5.6 and
Section 5.3) that could be read of its text: ``rig/thesis/features.toml``. The parameters are
what the thesis leaves unknown about its rig (Section 5.1: the compound stiffness is "unknown
... but of the order of 1e4 N/m"; Section 5.3: the environment's inertia filters the force the
gauges see, and the plate "swings slightly" after release):

========================== ============ ======================================================
key                        search range why that range
========================== ============ ======================================================
wall.stiffness [N/m]       1e3 .. 1e4   the text's order 1e4 and below it, down to 1e3, the
                                        rig's (and k_hat's projection's) lower bound; searched
                                        in log10
wall.damping [N s/m]       0 .. 30      perspex on gauges: little; 30 N s/m is a ~0.5 % loss
                                        at the contact's rates
wall.plate_frequency_hz    5 .. 100     the plate's resonance behind the contact: slow enough
                                        to be one of "three major sources" of delay (Section
                                        5.3), faster than the 4 s reference
wall.plate_damping_ratio   0.05 .. 1.0  lightly damped (it rings) to critically damped
========================== ============ ======================================================

The procedure (what ``python -m rig.studies.identify`` does):

1. **coarse grid**: the study ``rig/studies/identify_rig.toml`` (4 stiffnesses x 3 plate
   frequencies x 2 plate damping ratios, seed 0, wall damping at 10 N s/m) run with
   :func:`rig.studies.sweep.run_sweep` (lockstep thesis experiment, 250 Hz, 25 s), each point's
   features measured from its run.mcap (:func:`rig.results.thesis_compare.run_values`) and
   scored (:func:`score`, mean and worst over its seeds);
2. **local refinement**: :func:`scipy.optimize.minimize` (Nelder-Mead) over the four keys above
   in normalised coordinates (each range mapped to [0, 1], clipped to it), from the best grid
   point, each evaluation the mean + worst :func:`score` of ``fit_seeds`` (default 0 and 1) run
   with :func:`rig.studies.point.run_point`, at most ``maxfev`` (16) evaluations; seeds 2..19
   are held out for the acceptance.

Everything else of the rig (friction, sensors, motors) stays at its default: the features do not
constrain it (friction changes the tracking error by tenths of a mm, far inside the figure's
resolution). The result (``identify.json`` in the output directory) is what the default rig
(``virtual_hw/rig_default.toml``) ships.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import tomllib
from collections.abc import Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from rig.results.thesis_compare import Feature, load_features, run_values

__all__ = ["FIT_KEYS", "evaluate", "identify", "score"]

#: the fitted keys: (key, low, high, log10 scale)
FIT_KEYS: tuple[tuple[str, float, float, bool], ...] = (
    ("wall.stiffness", 1e3, 1e4, True),
    ("wall.damping", 0.0, 30.0, False),
    ("wall.plate_frequency_hz", 5.0, 100.0, False),
    ("wall.plate_damping_ratio", 0.05, 1.0, False),
)
#: a run that stops (a safety limit) or whose feature cannot be measured
STOP_PENALTY = 1000.0
#: weight of a feature outside its interval (per interval width, squared) against the pull
#: towards the thesis value inside it
OUTSIDE_WEIGHT = 25.0
#: excess counted for a feature the run did not produce (e.g. no contact)
MISSING_EXCESS = 10.0


def score(
    values: Mapping[str, float | None],
    stop_reason: str | None,
    features: Mapping[str, Feature] | None = None,
) -> float:
    """The misfit of one run to the thesis (0 = every fitted feature at its thesis value).

    Sum over the table's ``fit = true`` features of OUTSIDE_WEIGHT * excess^2 (excess: the
    distance outside [low, high] in interval widths) plus, where the thesis gives a value,
    ((run - thesis) / width)^2; a run that did not end normally adds STOP_PENALTY."""
    feats = features if features is not None else load_features()
    total = 0.0 if stop_reason == "end" else STOP_PENALTY
    for name, f in feats.items():
        if not f.fit:
            continue
        v = values.get(name)
        ex = f.excess(v)
        if not math.isfinite(ex):
            total += OUTSIDE_WEIGHT * MISSING_EXCESS**2
            continue
        total += OUTSIDE_WEIGHT * ex * ex
        if f.thesis is not None:
            total += ((float(v) - f.thesis) / (f.high - f.low)) ** 2  # type: ignore[arg-type]
    return total


def _default_rig() -> dict[str, Any]:
    return tomllib.loads((resources.files("virtual_hw") / "rig_default.toml").read_text())


def _rig_with(params: Mapping[str, float]) -> dict[str, Any]:
    rig = _default_rig()
    for key, value in params.items():
        node = rig
        *head, last = key.split(".")
        for part in head:
            node = node.setdefault(part, {})
        node[last] = float(value)
    return rig


def _evaluate_point(spec: dict[str, Any]) -> dict[str, Any]:
    """Worker: one run (:func:`rig.studies.point.run_point`, its log kept), its features
    measured from run.mcap, the log then removed. Returns the row + ``features``."""
    from rig.studies.point import run_point

    row = run_point({**spec, "keep_logs": True})
    run_dir = Path(spec["dir"])
    try:
        values, _, _ = run_values(run_dir)
    except Exception as exc:  # a run with no usable log scores as missing
        values = {}
        row["features_error"] = f"{type(exc).__name__}: {exc}"
    row["features"] = values
    mcap = run_dir / "run.mcap"
    if mcap.exists() and not spec.get("keep_logs"):
        mcap.unlink()
    return row


def evaluate(
    params: Mapping[str, float],
    seeds: Sequence[int],
    out: Path,
    pool: ProcessPoolExecutor,
    tag: str,
    sets: Sequence[str] = ("run.duration_s=25", "rate_hz=250"),
) -> dict[str, Any]:
    """Run the thesis experiment on the default rig with ``params`` for each seed (in
    ``pool``); returns {"params", "cost" (mean + worst score), "scores", "rows"}."""
    rig = _rig_with(params)
    specs = [{
        "id": f"{tag}-s{s}", "params": dict(params), "base": None,
        "sets": [*sets, f"seed={s}"], "rig": rig, "dir": str(out / f"{tag}-s{s}"),
        "keep_logs": False,
    } for s in seeds]  # fmt: skip
    rows = list(pool.map(_evaluate_point, specs))
    feats = load_features()
    scores = [score(r.get("features", {}), r.get("stop_reason"), feats) for r in rows]
    for r in rows:
        shutil.rmtree(out / r["point_id"], ignore_errors=True)
    return {
        "params": dict(params),
        "cost": float(np.mean(scores) + np.max(scores)),
        "scores": scores,
        "rows": [{k: r.get(k) for k in ("seed", "stop_reason", "features")} for r in rows],
    }


def _to_unit(params: Mapping[str, float]) -> np.ndarray:
    z = []
    for key, lo, hi, log in FIT_KEYS:
        v = params[key]
        z.append((math.log10(v) - math.log10(lo)) / (math.log10(hi) - math.log10(lo)) if log
                 else (v - lo) / (hi - lo))  # fmt: skip
    return np.asarray(z)


def _from_unit(z: np.ndarray) -> dict[str, float]:
    out = {}
    for (key, lo, hi, log), zi in zip(FIT_KEYS, np.clip(z, 0.0, 1.0), strict=True):
        if log:
            v = 10 ** (math.log10(lo) + zi * (math.log10(hi) - math.log10(lo)))
        else:
            v = lo + zi * (hi - lo)
        out[key] = float(round(v, 6))
    return out


def _grid_best(grid_out: Path, rows: list[dict[str, Any]]) -> tuple[dict[str, float], list]:
    """Score each grid point's run (its run.mcap, then removed; the score is kept in
    ``scores/<id>.json`` so a resumed grid is scored again without its logs); the grid cells
    (parameters) ranked by mean + worst score over their seeds."""
    feats = load_features()
    cells: dict[tuple, list[float]] = {}
    (grid_out / "scores").mkdir(exist_ok=True)
    for r in rows:
        cached = grid_out / "scores" / f"{r['point_id']}.json"
        run_dir = grid_out / "points" / r["point_id"]
        if cached.is_file():
            sc = json.loads(cached.read_text())["score"]
        else:
            try:
                values, _, _ = run_values(run_dir)
            except Exception:
                values = {}
            sc = score(values, r.get("stop_reason"), feats)
            cached.write_text(json.dumps({"score": sc, "features": values}))
        params = tuple((k, r.get(f"param.{k}")) for k, *_ in FIT_KEYS if f"param.{k}" in r)
        cells.setdefault(params, []).append(sc)
        mcap = run_dir / "run.mcap"
        if mcap.exists():
            mcap.unlink()
    ranked = sorted(
        ((float(np.mean(s) + np.max(s)), dict(p)) for p, s in cells.items()),
        key=lambda c: c[0],
    )
    best = dict(ranked[0][1])
    best.setdefault("wall.damping", 10.0)
    return best, ranked


def identify(
    out: Path | str,
    *,
    quick: bool = False,
    workers: int = 2,
    fit_seeds: Sequence[int] = (0, 1),
    maxfev: int = 16,
) -> dict[str, Any]:
    """The whole procedure of the module docstring; writes ``identify.json`` into ``out`` and
    returns it: the grid's ranking, every refinement evaluation, and ``params`` (the result)."""
    from scipy.optimize import minimize

    from rig.studies.sweep import run_sweep

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    study = resources.files("rig.studies") / "identify_rig.toml"
    grid_out = out / "grid"
    res = run_sweep(Path(str(study)), grid_out, quick=quick, workers=workers, keep_logs=True,
                    figures=False, resume=(grid_out / "study.json").is_file())  # fmt: skip
    start, ranked = _grid_best(grid_out, res["rows"])
    history: list[dict[str, Any]] = []
    seeds = list(fit_seeds)[:1] if quick else list(fit_seeds)
    with ProcessPoolExecutor(max_workers=workers) as pool:

        def cost(z: np.ndarray) -> float:
            params = _from_unit(z)
            ev = evaluate(params, seeds, out / "refine", pool, f"e{len(history):03d}")
            history.append(ev)
            print(f"identify: {len(history):3d} {params} cost {ev['cost']:.4g}", flush=True)
            return ev["cost"]

        z0 = _to_unit(start)
        simplex = [z0] + [np.clip(z0 + d, 0.0, 1.0) if z0[i] < 0.9 else z0 - d
                          for i, d in enumerate(np.eye(len(z0)) * 0.15)]  # fmt: skip
        opt = minimize(cost, z0, method="Nelder-Mead",
                       options={"maxfev": 4 if quick else maxfev, "xatol": 0.01, "fatol": 0.05,
                                "initial_simplex": np.asarray(simplex)})  # fmt: skip
    best = min(history, key=lambda e: e["cost"])
    result = {
        "features": "rig/thesis/features.toml",
        "fit_seeds": seeds,
        "grid": [{"cost": c, "params": p} for c, p in ranked],
        "start": start,
        "refinement": history,
        "nelder_mead": {"nfev": int(opt.nfev), "message": str(opt.message)},
        "params": best["params"],
        "cost": best["cost"],
    }
    (out / "identify.json").write_text(json.dumps(result, indent=1, default=str))
    return result


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m rig.studies.identify -o DIR [--quick] [--workers N]``."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("-o", "--out", type=Path, default=Path("studies/identify"))
    ap.add_argument("--quick", action="store_true", help="the study's [quick] grid, 4 steps")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--maxfev", type=int, default=16)
    a = ap.parse_args(argv)
    r = identify(a.out, quick=a.quick, workers=a.workers, maxfev=a.maxfev)
    print(json.dumps({"params": r["params"], "cost": r["cost"]}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
