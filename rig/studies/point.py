"""One point of a study: a lockstep run against the in-process virtual rig, through the same
loop, safety supervisor, recorder and metrics as ``rig run`` (``rig.results.report``).

:func:`run_point` runs on a Dask worker: its argument and its result are plain data. A point
that fails or stops is a row with its reason, never an exception.
"""

from __future__ import annotations

import math
import shutil
import time
from pathlib import Path
from typing import Any

import tomli_w

#: what every point runs with: lockstep over the in-process rig, no real-time scheduling (many
#: points share the machine), no telemetry
POINT_SETS = (
    "run.mode=lockstep",
    "backend.name=sim",
    "telemetry.enabled=false",
    "timing.sched_fifo=false",
    "timing.mlockall=false",
    "timing.logger=thread",
)

#: metrics.json keys that measure the host (wall time, scheduling), not the controller;
#: stale_samples too: a lockstep loop whose rig answered late asks again, and the late answer
#: then arrives as a repeat (the same sample, so the run itself is unchanged)
HOST_METRICS = frozenset({
    "compute_p50_us", "compute_p99_us", "lateness_max_us", "lateness_p50_us", "lateness_p99_us",
    "loop_wall_s", "realtime_factor", "realtime_held", "sample_age_p99_us", "out_dir",
    "achieved_rate_hz", "deadline_misses", "overruns", "realtime_note", "stale_samples",
})  # fmt: skip


#: metrics that are records (a list of texts): JSON text in every point, none or some, so the
#: column has one type in every study (an empty list read as numbers made it list<double>)
RECORD_METRICS = frozenset({"faults"})


def _scalar(v: Any, key: str = "") -> Any:
    """A metrics value as a parquet-friendly value: a number or text as it is (a non-finite
    float: None), a list of numbers (per-axis metrics) as a list of floats (non-finite: None),
    anything else (records such as :data:`RECORD_METRICS`, per impact...) as JSON text."""
    if isinstance(v, bool | int | str) or v is None:
        return v
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if (
        key not in RECORD_METRICS
        and isinstance(v, list | tuple)
        and all(x is None or (isinstance(x, int | float) and not isinstance(x, bool)) for x in v)
    ):
        return [None if x is None or not math.isfinite(x) else float(x) for x in v]
    import json

    return json.dumps(v, default=str)


#: the columns a point adds to metrics.json, derived from it (:func:`_contact_overshoots`)
DERIVED_METRICS = ("force_overshoot_first_pct", "force_overshoot_later_pct")


def _contact_overshoots(per_impact: Any) -> dict[str, float | None]:
    """Section 5.3's question split in two: the force overshoot at the first contact
    (``force_overshoot_first_pct``, set by the initial stiffness estimate theta_hat(0) as much as
    by delays) and the largest at any later contact (``force_overshoot_later_pct``) [% of F_d]."""
    vals = [float(v) for v in per_impact] if isinstance(per_impact, list) else []
    return {
        "force_overshoot_first_pct": vals[0] if vals else None,
        "force_overshoot_later_pct": max(vals[1:]) if len(vals) > 1 else None,
    }


def run_point(spec: dict[str, Any]) -> dict[str, Any]:
    """Run one point; ``spec``: id, params, base (path or None), sets, rig (virtual rig config
    data or None), dir (the point's run directory), keep_logs. Returns its row: ``point_id``,
    ``param.<key>`` per axis, ``seed``, every metric of metrics.json, ``stop_reason``,
    the overshoots at first and later contacts (:func:`_contact_overshoots`), ``wall_s`` [s]."""
    from rig.results.report import run_and_report
    from rig.run.experiment import resolve_config

    t0 = time.monotonic()
    row: dict[str, Any] = {"point_id": spec["id"]}
    row.update({f"param.{k}": _scalar(v) for k, v in spec["params"].items()})
    run_dir = Path(spec["dir"])
    try:
        if run_dir.exists():
            shutil.rmtree(run_dir)  # a point that did not finish before (resume): run it again
        run_dir.mkdir(parents=True)
        sets = [*spec["sets"], *POINT_SETS]
        if spec.get("rig"):
            rig_toml = run_dir.parent / f"{spec['id']}.rig.toml"
            rig_toml.write_text(tomli_w.dumps(spec["rig"]))
            sets.append(f"virtual_rig.config={str(rig_toml)!r}")
        base = Path(spec["base"]) if spec.get("base") else None
        cfg = resolve_config(base, sets)
        row["seed"] = cfg.run.seed
        m = run_and_report(cfg, run_dir, status=False, figures=False, loop_process=False)
        for k, v in m.items():
            if k not in ("out_dir",):
                row[k] = _scalar(v, k)
        row.update(_contact_overshoots(m.get("force_overshoot_pct_per_impact")))
    except Exception as exc:  # a point that cannot run is a row, not a crash of the study
        row["stop_reason"] = "error"
        row["stop_message"] = f"{type(exc).__name__}: {exc}"
    finally:
        if not spec.get("keep_logs"):
            mcap = run_dir / "run.mcap"
            if mcap.exists():
                mcap.unlink()
    row["wall_s"] = time.monotonic() - t0
    return row
