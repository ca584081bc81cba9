"""``rig report``, ``rig recover``, ``rig export``: what is made of a recorded run's log (its
metrics and figures :mod:`rig.results.report`, the recovery of a killed run's log
:mod:`rig.results.recover`, the tables :mod:`rig.results.export`); registered with ``rig run``
by :func:`rig.cli.run.register`."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from drivers.host.cli import out_dir_option

# the results' modules (pyarrow, matplotlib, the MCAP reader) are imported by the commands


def report(
    run_dir: Annotated[
        Path,
        typer.Argument(metavar="RUN_DIR", help="Run directory (its run.mcap) or an MCAP log file."),
    ],
    no_figures: Annotated[bool, typer.Option("--no-figures", help="Metrics only.")] = False,
    thesis: Annotated[
        bool,
        typer.Option(
            "--thesis",
            help="Also compare with the thesis's Figs. 5.5/5.6 (rig/thesis/features.toml): "
            "print feature | thesis | run | difference, write thesis_compare.json and "
            "thesis_fig5_5/5_6.png (rig.results.thesis_compare).",
        ),
    ] = False,
    out: out_dir_option("Directory for metrics.json and figures (default: see above).") = None,
) -> None:
    """Re-make metrics.json and the figures of a run from its run.mcap (also a killed run).

    Reads exactly the log named: RUN/run.mcap for a run directory, else the file itself, whose
    report goes into NAME.report/ beside it. Exit status 0; 2 when the path is not a run log
    (none there, not an MCAP file) or the output cannot go where asked; 1 when writing fails.
    """
    from rig.errors import RunLogError
    from rig.results.metrics import summary_lines
    from rig.results.report import make_report

    try:
        m = make_report(run_dir, figures=not no_figures, out_dir=out)
    except RunLogError as err:
        typer.echo(f"rig report: {err}", err=True)
        raise typer.Exit(2) from None
    except OSError as exc:
        raise _report_unwritten(exc, "the report") from None
    typer.echo(f"read {m['run_log']}")
    typer.echo("\n".join(summary_lines(m)))
    metrics_json = Path(m["out_dir"]) / "metrics.json"
    if m.get("metrics_kept"):  # a run whose recording failed: its own metrics say more
        typer.echo(
            f"kept {metrics_json}: the run's own, of its {m.get('cycles')} cycles (the log holds "
            f"{m.get('rows_recorded')}: {m.get('recording_failed')})"
            + ("; wrote the figures of the log" if m.get("figures_drawn") else "")
        )
    else:
        drawn = " and figures" if m.get("figures_drawn") else ""
        undrawn = "" if no_figures or drawn else " (no figures: the log holds no cycle)"
        typer.echo(f"wrote {metrics_json}{drawn}{undrawn}")
    if thesis:
        from rig.results.thesis_compare import thesis_report

        try:
            r = thesis_report(m["run_log"], m["out_dir"], figures=not no_figures)
        except OSError as exc:
            raise _report_unwritten(exc, "the comparison") from None
        typer.echo(r["table"])


def _report_unwritten(exc: OSError, what: str) -> typer.Exit:
    """``rig report`` could not write (a full disk): one line naming the file, exit status 1."""
    typer.echo(f"rig report: cannot write {exc.filename or what}: {exc.strerror or exc}", err=True)
    return typer.Exit(1)


def recover(
    run_dir: Annotated[
        Path,
        typer.Argument(metavar="RUN_DIR", help="Run directory (its run.mcap) or an MCAP log file."),
    ],
) -> None:
    """Make a killed run's run.mcap complete again (summary and footer) and write metrics.json.

    Reads every record up to the first that does not read (a torn tail), writes them with the
    mcap library into a new run.mcap and keeps the original as run.mcap.orig; a run.mcap that
    is already complete is left as it is. Exit status 0, 2 without a run log (none there, not
    an MCAP file), 1 when the new file cannot be written (the original is then untouched).
    """
    from rig.errors import RunLogError
    from rig.results.recover import recover_run
    from rig.results.runfile import RUN_LOG
    from rig.run.run_dir import PREVIOUS_RUN_DIR

    try:
        r = recover_run(run_dir)
    except RunLogError as err:
        typer.echo(f"rig recover: {err}", err=True)
        raise typer.Exit(2) from None
    except OSError as exc:
        typer.echo(f"recover failed: {exc}; {run_dir} is untouched", err=True)
        raise typer.Exit(1) from None
    path = r.path.parent
    last = "-" if r.last_t is None else f"{r.last_t:.3f} s"
    if r.was_complete:
        typer.echo(f"{r.path} is complete (it has its summary): nothing to recover")
    else:
        torn = f", a torn tail of {r.bytes_dropped} bytes left out" if r.bytes_dropped else ""
        typer.echo(
            f"recovered {r.path}: {r.rows} cycle rows, {r.events} "
            f"event{'' if r.events == 1 else 's'}, last t = {last}"
            f"{torn}; it now has its summary and footer"
        )
        typer.echo(f"original kept as {r.original}")
    if r.stop_reason:
        typer.echo(f"stop reason: {r.stop_reason}: {r.stop_message}")
    else:
        typer.echo(f"stop reason: none logged: the run was killed (the log ends at t = {last})")
    if r.reserve_removed:
        typer.echo(f"removed {r.path}.reserve (space the killed writer held: zeros)")
    where = r.report_dir or path
    named = path if r.path.name == RUN_LOG else r.path  # what `rig report` reads the same log by
    if r.metrics:
        typer.echo(f"wrote {where / 'metrics.json'} (`rig report {named}` for the figures)")
    elif not r.rows:
        typer.echo(
            "no metrics.json: the log holds no cycle (the run was killed before its loop ran)"
        )
    else:
        typer.echo(f"{where / 'metrics.json'} left as it is")
    aside = path / PREVIOUS_RUN_DIR
    if aside.is_dir():
        typer.echo(
            f"{aside} holds the run an --overwrite set aside and did not finish with: move its "
            f"files back into {path} to keep it, or remove it"
        )


def export(
    run_dir: Annotated[
        Path,
        typer.Argument(metavar="RUN_DIR", help="Run directory (its run.mcap) or an MCAP log file."),
    ],
    fmt: Annotated[
        str,
        typer.Option(
            "--format",
            "-f",
            metavar="[csv|parquet|control-dat]",
            help="Output format (control-dat: the thesis's control.dat column order).",
        ),
    ] = "csv",
    out: Annotated[
        str | None,  # as typed: a trailing "/" says it is a directory (a Path drops it)
        typer.Option(
            "--out",
            "-o",
            metavar="PATH",
            help="Output file, or a directory (DIR/: one that exists; default: beside the log).",
        ),
    ] = None,
    overwrite: Annotated[
        bool,
        typer.Option(
            "--overwrite",
            help="Replace an output file that exists (never a run log, an MCAP file).",
        ),
    ] = False,
) -> None:
    """Export a run log as CSV, Parquet or the thesis's control.dat column order.

    Reads exactly the log named: RUN/run.mcap for a run directory, else the file itself.
    Exit status 0; 2 when the path is not a run log (none there, not an MCAP file) or the
    output cannot go where asked (no such directory; a file that exists, unless --overwrite;
    a run log, always); 1 when writing fails (disk full).
    """
    from rig.errors import RunLogError
    from rig.results.export import export_run, rows_written

    try:
        log, target, run_data = export_run(run_dir, fmt, out, overwrite=overwrite)
    except (RunLogError, ValueError) as err:
        typer.echo(f"rig export: {err}", err=True)
        raise typer.Exit(2) from None
    except OSError as exc:
        typer.echo(
            f"rig export: cannot write {out or 'the export'}: {exc.strerror or exc}", err=True
        )
        raise typer.Exit(1) from None
    n = rows_written(run_data.columns, fmt)
    left_out = len(run_data) - n  # control-dat: the ticks without a sample (valid = 0)
    typer.echo(
        f"wrote {target} ({n} rows from {log}"
        f"{f', {left_out} without a sample left out' if left_out else ''}"
        f"{'' if run_data.complete else ', log truncated'})"
    )
