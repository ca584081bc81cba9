"""``rig sweep``: the points of a study run in parallel on Dask (``dask.distributed``).

By default on a ``LocalCluster`` sized to the machine (one single-threaded worker process per
CPU, on loopback); ``scheduler="tcp://HOST:PORT"`` sends the same study to a running Dask cluster
(``dask scheduler``, ``dask worker tcp://HOST:PORT``) with no change. Dask schedules, retries and
moves the work; this module only submits the points and writes down what comes back.

The study directory::

    study.toml        the study as given (``--resume`` reads it back), and study.json (quick, ids)
    rows/<id>.json    one row per finished point, written atomically as it arrives
    points.parquet    every row (rebuilt from rows/ whenever the study stops)
    points/<id>/      each point's run directory (metrics.json, config.toml; run.mcap if kept)
    figures/          see :mod:`rig.studies.figures`

A killed study resumes with ``resume=True``: the points whose row exists are not run again, so
every point is in points.parquet exactly once and the finished rows are untouched. Ctrl-C
cancels what is queued, keeps what is done, and rebuilds points.parquet.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from rig.errors import ConfigError
from rig.studies.point import run_point
from rig.studies.study import Study, load_study, rig_data

__all__ = ["read_rows", "run_sweep", "write_points_parquet"]


def _specs(study: Study, out: Path, keep_logs: bool) -> list[dict[str, Any]]:
    specs = []
    for p in study.points:
        rig = rig_data(study.experiment(p), p.rig_overrides) if p.rig_overrides else None
        specs.append({
            "id": p.id, "params": p.params, "base": str(study.base) if study.base else None,
            "sets": [*study.sets, *p.experiment_sets], "rig": rig,
            "dir": str(out / "points" / p.id), "keep_logs": keep_logs,
        })  # fmt: skip
    return specs


def _write_row(out: Path, row: dict[str, Any]) -> None:
    rows = out / "rows"
    rows.mkdir(exist_ok=True)
    tmp = rows / f".{row['point_id']}.json.tmp"
    tmp.write_text(json.dumps(row, default=str))
    os.replace(tmp, rows / f"{row['point_id']}.json")


def read_rows(out: Path) -> list[dict[str, Any]]:
    """Every finished point's row, in a stable order (by point id)."""
    return [json.loads(f.read_text()) for f in sorted((out / "rows").glob("*.json"))]


def write_points_parquet(out: Path, rows: list[dict[str, Any]]) -> Path:
    """``points.parquet`` from the rows (columns: the union of their keys)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    keys: list[str] = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    cols = {}
    for k in keys:
        vals = [r.get(k) for r in rows]
        kinds = {type(v) for v in vals if v is not None}
        if kinds and kinds <= {bool}:
            cols[k] = pa.array(vals, pa.bool_())
        elif kinds and kinds <= {int}:
            cols[k] = pa.array(vals, pa.int64())
        elif kinds and kinds <= {int, float}:
            cols[k] = pa.array([None if v is None else float(v) for v in vals], pa.float64())
        else:
            cols[k] = pa.array([None if v is None else str(v) for v in vals], pa.string())
    path = out / "points.parquet"
    tmp = out / ".points.parquet.tmp"
    pq.write_table(pa.table(cols), tmp)
    os.replace(tmp, path)
    return path


def _client(scheduler: str | None, workers: int | None) -> tuple[Any, Any]:
    from dask.distributed import Client, LocalCluster

    if scheduler:
        return Client(scheduler, timeout="30s"), None
    n = workers or os.cpu_count() or 1
    cluster = LocalCluster(
        n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
        dashboard_address=None, silence_logs=40,
    )  # fmt: skip
    return Client(cluster), cluster


def run_sweep(
    study_path: Path | str | None,
    out: Path,
    *,
    quick: bool = False,
    resume: bool = False,
    scheduler: str | None = None,
    workers: int | None = None,
    keep_logs: bool = False,
    figures: bool = True,
    on_progress: Callable[[int, int, int, int], None] | None = None,
) -> dict[str, Any]:
    """Run (or resume) a study into ``out``; returns {"rows", "done", "failed", "ran", "out"}.

    ``on_progress(done, failed, left, total)`` is called as points finish."""
    out = Path(out)
    if resume:
        meta_path = out / "study.json"
        if not meta_path.is_file():
            raise ConfigError(f"{out} is not a study directory (no study.json)")
        meta = json.loads(meta_path.read_text())
        base = Path(meta["base"]) if meta.get("base") else None
        study = load_study(out / "study.toml", quick=meta["quick"], base=base)
        keep_logs = keep_logs or meta.get("keep_logs", False)
    else:
        if study_path is None:
            raise ConfigError("a study file is needed (or --resume DIR)")
        study = load_study(study_path, quick=quick)  # refused here, before anything runs
        if out.exists() and any(out.iterdir()):
            raise ConfigError(f"{out} exists and is not empty (use --resume {out} to go on)")
        out.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(study.path, out / "study.toml")
        (out / "study.json").write_text(json.dumps({
            "name": study.name, "quick": quick, "keep_logs": keep_logs,
            "base": str(study.base.resolve()) if study.base else None,
            "points": [p.id for p in study.points],
        }, indent=1))  # fmt: skip
    done_ids = {r["point_id"] for r in read_rows(out)} if (out / "rows").is_dir() else set()
    specs = [s for s in _specs(study, out, keep_logs) if s["id"] not in done_ids]
    total = len(study.points)
    done = len(done_ids)
    failed = sum(1 for r in read_rows(out) if r.get("stop_reason") == "error") if done else 0
    ran = 0
    if on_progress:
        on_progress(done, failed, total - done, total)
    if specs:
        from dask.distributed import as_completed

        client, cluster = _client(scheduler, workers)
        futures = []
        try:
            futures = [client.submit(run_point, s, key=f"point-{s['id']}-{time.time_ns()}",
                                     pure=False) for s in specs]  # fmt: skip
            for fut in as_completed(futures):
                try:
                    row = fut.result()
                except Exception as exc:  # the worker itself died: still a row
                    sid = next(s for s in specs if fut.key.startswith(f"point-{s['id']}-"))
                    row = {"point_id": sid["id"], "stop_reason": "error",
                           "stop_message": f"worker: {type(exc).__name__}: {exc}",
                           **{f"param.{k}": v for k, v in sid["params"].items()}}  # fmt: skip
                _write_row(out, row)
                ran += 1
                done += 1
                failed += row.get("stop_reason") == "error"
                if on_progress:
                    on_progress(done, failed, total - done, total)
        finally:
            for f in futures:
                f.cancel()
            client.close()
            if cluster is not None:
                cluster.close()
            rows = read_rows(out)
            if rows:
                write_points_parquet(out, rows)
    rows = read_rows(out)
    if rows:
        write_points_parquet(out, rows)
    if figures and rows:
        from rig.studies.figures import study_figures

        study_figures(study, rows, out / "figures")
    return {"rows": rows, "done": done, "failed": failed, "ran": ran, "out": str(out)}
