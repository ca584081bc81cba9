"""``rig report RUN``: metrics and figures of a run, re-made from its ``run.mcap`` (or from the
MCAP file named: exactly that file is read, :mod:`rig.results.runfile`).

Works on a finished run and on a killed one (the log is read up to its last flushed chunk;
a run without a stop event is reported with ``stop_reason = "killed (log ends at t = ...)"``).
The run's own resolved configuration (logged in ``/rig/config``) gives F_d, mu, the rate and
the mode; without it the thesis defaults are used.
"""

from __future__ import annotations

import json
import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from drivers.host.paths import replace_file
from rig.errors import RunLogError
from rig.results.metrics import compute_metrics, summary_lines
from rig.run.experiment import ExperimentConfig
from rig.run.record import RecordColumns
from rig.run.supervise import RunOutcome, execute_run


def config_from_toml(text: str | None) -> ExperimentConfig:
    """The run's configuration from its logged TOML (defaults if missing or unreadable)."""
    if not text:
        return ExperimentConfig()
    try:
        return ExperimentConfig.model_validate(tomllib.loads(text))
    except Exception:
        return ExperimentConfig()


def run_metrics(
    cols: Mapping[str, np.ndarray],
    config: ExperimentConfig,
    events: Sequence[Mapping[str, Any]] = (),
    *,
    timing: str | None = None,
    extra: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """:func:`rig.results.metrics.compute_metrics` plus the stop reason and the faults."""
    mode = timing or config.run.mode
    m = compute_metrics(
        cols,
        F_d=config.controller.F_d,
        mu=config.controller.mu,
        rate_hz=config.run.rate_hz,
        mode=mode,
        n_axes=config.controller.n_axes,
    )
    m.update(projection_bound(config, m.get("k_hat_final")))
    stops = [e for e in events if e.get("kind") == "stop"]
    faults = []
    for e in events:
        if e.get("kind") == "fault":
            faults.append(str(e.get("message")))
    if stops:
        s = stops[-1]
        data = s.get("data") or {}
        m["stop_reason"] = data.get("reason", "?")
        m["stop_message"] = s.get("message")
        m["outputs_zeroed"] = data.get("outputs_zeroed")
        wall = data.get("wall_s")
        if isinstance(wall, int | float) and wall > 0:
            m["loop_wall_s"] = float(wall)
            m["realtime_factor"] = (m.get("duration_s") or 0.0) / float(wall)
        if data.get("reason") not in (None, "end"):
            faults.append(f"stop: {data.get('reason')}: {s.get('message')}")
    else:
        t = cols.get("t")
        last = float(np.nanmax(t)) if t is not None and np.isfinite(t).any() else 0.0
        m["stop_reason"] = "killed"
        m["stop_message"] = f"the log ends at t = {last:.3f} s without a stop event"
        faults.append(m["stop_message"])
    # one entry per distinct message, with its count ("missed sample (12 times)"): a missed
    # sample is said at the first of each run of them, missed_samples counts them all
    counts: dict[str, int] = {}
    for f in faults:
        counts[f] = counts.get(f, 0) + 1
    m["faults"] = [f if n == 1 else f"{f} ({n} times)" for f, n in counts.items()]
    m["backend"] = config.backend.name
    m["transport"] = config.backend.transport if config.backend.name == "can" else None
    # what the rig said of its inputs (SAMPLE_META, counted from the loop's first sample)
    for col, key in (("hw.rx_errors", "rig_rx_errors"), ("hw.refused", "rig_refused_frames")):
        v = cols.get(col)
        v = v[np.isfinite(v)] if v is not None else None
        m[key] = int(v.max()) if v is not None and v.size else None
    if extra:
        m.update(extra)
    return m


def write_metrics(metrics: Mapping[str, Any], out_dir: Path) -> Path:
    """Write ``out_dir/metrics.json``; returns its path."""
    text = json.dumps(metrics, indent=2, sort_keys=True, default=str) + "\n"
    return replace_file(Path(out_dir) / "metrics.json", lambda tmp: tmp.write_text(text))


def projection_bound(config: ExperimentConfig, k_hat_final: Any) -> dict[str, Any]:
    """``k_hat_at_bound``: the bound of the theta_hat projection (``controller.k_min`` or
    ``k_max``, [N/m]) that the final k_hat sits on (within 0.5 %), else None. At k_min a softer
    wall reads as k_min (theta_hat(0) = 1/k_min by default, so k_hat never goes below its
    start): the number is a bound, not an identified stiffness."""
    c = config.controller
    if not (c.projection and isinstance(k_hat_final, int | float)):
        return {"k_hat_at_bound": None}
    for name, bound in (("k_min", c.k_min), ("k_max", c.k_max)):
        if abs(k_hat_final - bound) <= 0.005 * bound:
            return {"k_hat_at_bound": name, f"controller_{name}": bound}
    return {"k_hat_at_bound": None}


def report_run(outcome: RunOutcome, *, figures: bool = True) -> dict[str, Any]:
    """The metrics of a finished run (written to ``metrics.json``) and its figures.

    The metrics are those of every cycle the loop ran. A run whose recording failed gets
    ``recording_failed`` (the reason), ``rows_recorded`` and ``recorded_until_s`` (what
    ``run.mcap`` holds, [s]) and ``log_complete = false``, and its figures are not drawn (the
    disk is full; ``rig report`` draws them later). A run that ended on its own with every
    cycle and the summary in its log all the same (the write that failed was retried in the
    reserve's space) gets ``recording_warning`` instead: not a failed run. If ``metrics.json``
    cannot be written, ``metrics_json_error`` says why (the metrics are still returned);
    figures that cannot be written (a disk that fills after the log closed) leave
    ``figures_error``, not a failed run. ``started`` is false for a run whose loop never
    started (no "start" event: ``rig run`` then removes its directory)."""
    config, out_dir = outcome.config, outcome.out_dir
    cols = RecordColumns(outcome.layout, outcome.table)
    failed = outcome.recording_failure
    stopped_by_it = any(
        e.get("kind") == "stop" and (e.get("data") or {}).get("reason") == "recording_failed"
        for e in outcome.events
    )
    warning = None
    if (
        failed is not None
        and not stopped_by_it
        and outcome.log_complete
        and outcome.rows_recorded == len(outcome.table)
    ):  # the disk filled at the end: the reserve's space took the rest, nothing was lost
        warning = (
            f"{failed} at the end of the run: the log was completed in the space kept in "
            f"reserve (all {len(outcome.table)} cycles and its summary)"
        )
        failed = None
    extra: dict[str, Any] = {
        "calibration_hash": outcome.calibration_hash,
        "log_complete": failed is None,
        "out_dir": str(out_dir),
        # the loop said "start" once it had its first sample and armed the rig: a run without
        # it failed to start (no backend, no rig answering) and ran no cycle
        "started": any(e.get("kind") == "start" for e in outcome.events),
    }
    if warning is not None:
        extra["recording_warning"] = warning
    if failed is not None:
        extra.update(
            recording_failed=failed,
            rows_recorded=outcome.rows_recorded,
            recorded_until_s=outcome.recorded_until_t,
        )
    metrics = run_metrics(cols, config, outcome.events, timing=outcome.timing, extra=extra)
    if failed is not None and metrics.get("stop_reason") != "recording_failed":
        # the loop had stopped on its own before the log failed: the failure is still a fault
        metrics["faults"] = [*metrics.get("faults", []), failed]
    try:
        write_metrics(metrics, out_dir)
    except OSError as exc:
        metrics["metrics_json_error"] = f"{exc.strerror or exc}"  # (never a torn file)
    if failed is not None:
        return metrics
    if figures and len(outcome.table):
        from rig.results.figures import make_figures  # matplotlib: only when drawing

        try:
            make_figures(cols, out_dir, F_d=config.controller.F_d, title=out_dir.name)
        except OSError as exc:  # the disk filled after the log: the run and its log stand
            metrics["figures_error"] = f"{exc.strerror or exc}"
    return metrics


def run_and_report(
    config: ExperimentConfig, out_dir: Path, *, figures: bool = True, **supervise: Any
) -> dict[str, Any]:
    """:func:`rig.run.supervise.execute_run` then :func:`report_run`; returns the metrics."""
    return report_run(execute_run(config, Path(out_dir), **supervise), figures=figures)


def report_dir(log: Path) -> Path:
    """Where the report of the run log ``log`` goes by default: its run directory for a
    ``run.mcap``; for another log ``NAME.mcap``, the directory ``NAME.report`` beside it (so the
    report of ``mix/realtime_run.mcap`` never overwrites the ``metrics.json`` of the run in
    ``mix/``)."""
    from rig.results.runfile import RUN_LOG

    return log.parent if log.name == RUN_LOG else log.parent / f"{log.stem}.report"


def _report_of(metrics_json: Path) -> str | None:
    """What the ``metrics.json`` at that path was made of: the run log its report read, "a
    simulation" or "something else" (no ``run_log`` in it), None when there is none."""
    try:
        text = metrics_json.read_text()
    except FileNotFoundError:
        return None
    except OSError:
        return "an unreadable file"
    try:
        made = json.loads(text)
    except ValueError:
        return "something else (not JSON)"
    if isinstance(made, dict) and made.get("run_log"):
        return str(Path(made["run_log"]).resolve())
    if (metrics_json.parent / "config.toml").exists():
        return "a simulation (its config.toml beside it)"
    return "something else (no run_log in it)"


def make_report(
    run_dir: Path | str,
    *,
    figures: bool = True,
    extra: Mapping[str, Any] | None = None,
    out_dir: Path | str | None = None,
) -> dict[str, Any]:
    """Read the run log ``run_dir`` names (a run directory's ``run.mcap``, or the MCAP file
    itself: :func:`rig.results.runfile.read_run_log`), write ``metrics.json`` (with ``extra`` on
    top) and the figures into ``out_dir`` (default :func:`report_dir`); returns the metrics
    (``run_log``: the file read; ``out_dir``: where they went; ``figures_drawn``, not in the
    file: whether there were cycles to draw). A path that is not a run log, an ``out_dir``
    that cannot be made, or one that holds another run's ``run.mcap`` (its metrics and figures
    would be written over) is :class:`rig.errors.RunLogError`.

    In the directory of a run whose recording failed (a full disk), that run's own
    ``metrics.json`` is kept and returned (``metrics_kept``): it is of every cycle the loop ran,
    the log only of those written before the failure; the figures are drawn from the log."""
    from rig.results.figures import make_figures
    from rig.results.runfile import RUN_LOG, output_dir, read_run_log

    log, run = read_run_log(run_dir)
    if out_dir is not None:
        other = Path(out_dir) / RUN_LOG
        if other.exists() and other.resolve() != log.resolve():
            raise RunLogError(
                f"--out {out_dir} holds another recorded run ({other}): its metrics.json and "
                "figures are not written over; choose another directory"
            )
        made_of = None
        if Path(out_dir).resolve() != log.parent.resolve():  # (its own directory: re-made)
            made_of = _report_of(Path(out_dir) / "metrics.json")
        if made_of is not None and made_of != str(log.resolve()):
            raise RunLogError(
                f"--out {out_dir} holds the metrics.json of {made_of}: it and its figures are "
                "not written over; choose another directory"
            )
    out = output_dir(report_dir(log) if out_dir is None else out_dir)
    config = config_from_toml(run.config_toml)
    timing = (run.info or {}).get("timing")
    for e in run.events:  # the timing the backend actually chose (``--connect``: the rig's)
        if e.get("kind") == "start" and (e.get("data") or {}).get("timing"):
            timing = e["data"]["timing"]
    m = run_metrics(
        run.columns,
        config,
        run.events,
        timing=timing,
        extra={
            "calibration_hash": run.calibration_hash,
            "log_complete": run.complete,
            "started": any(e.get("kind") == "start" for e in run.events),
            "run_log": str(log),
            "out_dir": str(out),
            **(extra or {}),
        },
    )
    kept = _own_metrics_of_a_failed_recording(log, out)
    if kept is None:
        write_metrics(m, out)
    else:  # the run's metrics cover every cycle its loop ran, this log only what was written
        m = {**kept, "run_log": str(log), "out_dir": str(out), "metrics_kept": True}
    drawn = bool(figures and len(run))  # a log without a cycle has nothing to draw
    if drawn:
        title = log.parent.name if log.name == RUN_LOG else log.stem
        make_figures(run.columns, out, F_d=config.controller.F_d, title=title)
    return {**m, "figures_drawn": drawn}


def _own_metrics_of_a_failed_recording(log: Path, out: Path) -> dict[str, Any] | None:
    """The ``metrics.json`` a run whose recording failed wrote into its own directory, if the
    report goes there: it is kept (:func:`make_report`), being of every cycle the loop ran
    (``recording_failed``, ``rows_recorded``, ``recorded_until_s`` say what ``run.mcap`` holds),
    where the log holds only the cycles written before the failure."""
    from rig.results.runfile import RUN_LOG

    if log.name != RUN_LOG or Path(out).resolve() != log.parent.resolve():
        return None
    try:
        m = json.loads((Path(out) / "metrics.json").read_text())
    except (OSError, ValueError):
        return None
    return m if isinstance(m, dict) and m.get("recording_failed") else None


__all__ = [
    "config_from_toml",
    "make_report",
    "report_dir",
    "run_metrics",
    "summary_lines",
    "write_metrics",
]
