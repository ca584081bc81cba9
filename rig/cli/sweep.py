"""``rig sweep``: parameter and robustness studies on the virtual rig, on Dask
(:mod:`rig.studies`)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from drivers.host.cli import out_dir_option


def sweep(
    study: Annotated[
        Path | None,
        typer.Argument(metavar="STUDY", help="Study TOML (rig/studies/*.toml); not with --resume."),
    ] = None,
    quick: Annotated[
        bool, typer.Option("--quick", help="The study's [quick] grid (a short check).")
    ] = False,
    out: out_dir_option("Study directory (default: studies/<name>-<time>).") = None,
    resume: Annotated[
        Path | None,
        typer.Option(
            "--resume",
            metavar="DIR",
            help="Go on with the study in DIR: finished points are kept.",
        ),
    ] = None,
    scheduler: Annotated[
        str | None,
        typer.Option(
            "--scheduler",
            metavar="ADDRESS",
            help="A running Dask scheduler, tcp://HOST:PORT (default: a local cluster); it must "
            "answer within 10 s.",
        ),
    ] = None,
    workers: Annotated[
        int | None,
        typer.Option(
            "--workers",
            metavar="N",
            min=1,
            help="Local cluster workers, >= 1 (default: one per CPU).",
        ),
    ] = None,
    keep_logs: Annotated[
        bool, typer.Option("--keep-logs", help="Keep each point's run.mcap.")
    ] = False,
) -> None:
    """Run a study: every point of its grid is a lockstep run of the experiment against the
    virtual rig, in parallel on Dask; writes points.parquet, each point's run directory and the
    figures (a map per metric; wall stiffness x rate: where the force loop holds).

    A progress bar (points done of the grid, failed, left, ETA) goes to stderr, plain lines when
    stderr is not a terminal. Exit status 0; 2 a study refused before anything is written (a
    bad study, DIR not empty, a malformed --scheduler or one where no scheduler answers); 130
    interrupted (what is done is kept: --resume DIR goes on).
    """
    import contextlib
    import time

    from rich.markup import escape

    from drivers.host.cli import ProgressBar, stderr_console
    from rig.errors import ConfigError
    from rig.studies.study import load_study
    from rig.studies.sweep import run_sweep

    console = stderr_console()
    out_dir: Path | None = None
    try:
        if resume is None:
            if study is None:
                raise ConfigError("give a study file, or --resume DIR")
            s = load_study(study, quick=quick)  # refused here, before any point runs
            out_dir = out or Path("studies") / f"{s.name}-{time.strftime('%Y%m%d-%H%M%S')}"
        else:
            given = [n for n, v in (("STUDY", study), ("--quick", quick), ("--out", out)) if v]
            if given:  # the study goes on as it was started (its study.toml and study.json)
                raise ConfigError(
                    f"{given[0]} is not taken with --resume: {resume} goes on with the study it "
                    "was started with (its study.toml, grid and directory)"
                )
            out_dir = resume
        with contextlib.ExitStack() as stack:
            bars: list[ProgressBar] = []

            def on_progress(done: int, failed: int, left: int, total: int) -> None:
                if not bars:  # the study has started (its directory is written)
                    console.print(f"study directory: {out_dir}", highlight=False)
                    bar = ProgressBar("points", console=console, count=True, done_before=done)
                    bars.append(stack.enter_context(bar))
                bars[0].update(done, total=total, detail=f"{failed} failed, {left} left")

            result = run_sweep(
                study, out_dir, quick=quick, resume=resume is not None, scheduler=scheduler,
                workers=workers, keep_logs=keep_logs, on_progress=on_progress,
                on_notice=lambda text: console.print(text, highlight=False, markup=False),
            )  # fmt: skip
    except ConfigError as exc:
        console.print(f"[red]study refused:[/] {escape(str(exc))}", highlight=False, markup=True)
        raise typer.Exit(2) from None
    except KeyboardInterrupt:
        if out_dir is not None and (out_dir / "study.json").is_file():
            console.print(f"interrupted: what is done is kept; go on with --resume {out_dir}")
        else:
            console.print("interrupted before the study started: nothing was written")
        raise typer.Exit(130) from None
    rows = result["rows"]
    console.print(
        f"{len(rows)} points ({result['ran']} run now, {result['failed']} failed): "
        f"{out_dir / 'points.parquet'}, figures in {out_dir / 'figures'}",
        highlight=False,
    )
    table = Path(out_dir) / "figures" / "stability.txt"
    if table.is_file():
        typer.echo("force held within tolerance (wall stiffness x rate):")
        typer.echo(table.read_text().rstrip())


def register(app: typer.Typer) -> None:
    """Add ``sweep`` to the ``rig`` application."""
    app.command("sweep")(sweep)
