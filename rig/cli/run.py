"""``rig run`` and ``rig bench``: the commands (``rig report``, ``recover`` and ``export``:
:mod:`rig.cli.results`); the run itself and its processes are :mod:`rig.run.supervise`, its
metrics and figures :mod:`rig.results.report`."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.markup import escape

from drivers.host.cli import out_dir_option
from rig.connection import options as reach
from rig.errors import RunDirectoryError

# The run, its results and the bench (Pinocchio, pyarrow, the MCAP writer, ...) are imported by
# the commands that use them: `rig --help` and each shell-completion request import this module.

# --------------------------------------------------------------------------------------------
# commands
# --------------------------------------------------------------------------------------------


def _loop_started(out_dir: Path) -> bool:
    """Whether the run in ``out_dir`` got as far as its loop's "start" event (its log says so)."""
    from rig.run.runlog_reader import read_run

    try:
        return any(e.get("kind") == "start" for e in read_run(out_dir / "run.mcap").events)
    except Exception:  # no log, or none that reads: it did not start
        return False


def _discard_failed_start(console: Any, out_dir: Path, before: dict[str, int]) -> None:
    """A run that failed to start leaves no run directory: what it wrote is removed
    (:func:`rig.run.run_dir.discard_failed_start`), after the virtual rig's last words (its
    log goes too) are shown."""

    from drivers.host.processes import log_tail
    from rig.run.run_dir import discard_failed_start, restore_previous_run

    for ln in log_tail(out_dir / "virtual_hw.log"):
        console.print(f"[dim]virtual rig: {escape(ln)}[/]", highlight=False, soft_wrap=True)
    back = restore_previous_run(out_dir)  # --overwrite's old run, over the failed start's files
    removed = discard_failed_start(out_dir, before)
    if back:
        console.print(
            escape(f"the run --overwrite was to replace is kept in {out_dir} ({', '.join(back)})"),
            highlight=False,
        )
    if "." in removed:
        console.print(
            f"nothing kept: {escape(str(out_dir))} removed (the run did not start)", highlight=False
        )
    elif removed:
        console.print(
            escape(f"removed what the run wrote into {out_dir}: {', '.join(removed)}"),
            highlight=False,
        )


def startable_config(console: Any, config: Path | None, sets: list[str] | None, **cli: Any) -> Any:
    """The experiment the options resolve to (:func:`rig.run.experiment.resolve_config`), once
    it is one a run can start with (:func:`rig.run.preflight.check_startable`); else one line,
    ``config error: ...``, and exit status 2 (``rig run``, and ``rig tui`` before it opens)."""
    from rig.config import ConfigError
    from rig.connection.virtual_rig import virtual_rig_toml_hint
    from rig.run.experiment import resolve_config
    from rig.run.preflight import check_startable

    try:
        cfg = resolve_config(config, sets, **cli)
        check_startable(cfg)  # no such backend, a calibration file that does not load
    except ConfigError as err:
        why = virtual_rig_toml_hint(config, str(err))
        console.print(f"[red]config error:[/] {escape(why)}", highlight=False, soft_wrap=True)
        raise typer.Exit(2) from None
    return cfg


def run(
    config: Annotated[
        Path | None,
        typer.Option(
            "--config",
            "-c",
            metavar="FILE",
            help="Experiment TOML over the defaults (rig/scenarios/thesis_experiment.toml).",
        ),
    ] = None,
    set_: Annotated[
        list[str] | None,
        typer.Option(
            "--set",
            metavar="KEY=VALUE",
            help="Override one key of the experiment (repeatable), e.g. lambda=20, "
            "run.rate_hz=1000.",
        ),
    ] = None,
    backend: reach.BackendOpt = None,
    connect: reach.ConnectOpt = False,
    transport: reach.TransportOpt = None,
    can_interface: reach.CanInterfaceOpt = None,
    can_channel: reach.CanChannelOpt = None,
    can_port: reach.CanPortOpt = None,
    endpoint: reach.EndpointOpt = None,
    rate: Annotated[
        float | None, typer.Option("--rate", metavar="HZ", help="Loop rate [Hz] (default 250).")
    ] = None,
    mode: reach.ModeOpt = None,
    duration: Annotated[
        float | None, typer.Option("--duration", metavar="S", help="Run length [s] (default 25).")
    ] = None,
    seed: reach.SeedOpt = None,
    calibration: reach.CalibrationOpt = None,
    virtual_config: reach.VirtualConfigOpt = None,
    auth_key_file: reach.AuthKeyOpt = None,
    out: out_dir_option("Run directory (default: a new runs/<timestamp>[-N]).") = None,
    overwrite: Annotated[
        bool,
        typer.Option(
            "--overwrite",
            help="Replace the run an --out already holds (its log, metrics, figures; other "
            "files are kept).",
        ),
    ] = False,
    telemetry_endpoint: Annotated[
        str | None,
        typer.Option(
            "--telemetry-endpoint",
            metavar="ENDPOINT",
            help="Zenoh endpoint of the telemetry publisher (default tcp/127.0.0.1:7447).",
        ),
    ] = None,
    telemetry: Annotated[
        bool | None,
        typer.Option("--telemetry/--no-telemetry", help="Publish telemetry (default: on)."),
    ] = None,
    foxglove: Annotated[
        bool,
        typer.Option(
            "--foxglove",
            help="Serve the run live to Foxglove (WebSocket, ws://127.0.0.1:8765; foxglove.*).",
        ),
    ] = False,
    foxglove_port: Annotated[
        int | None,
        typer.Option(
            "--foxglove-port", metavar="PORT", help="Port of the live view (default 8765; 0: any)."
        ),
    ] = None,
    in_process: Annotated[
        bool,
        typer.Option(
            "--in-process",
            help="Run the loop in this process, the log writer in a thread (timing.logger).",
        ),
    ] = False,
    no_figures: Annotated[bool, typer.Option("--no-figures", help="Skip the PNG figures.")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No live status line.")] = False,
) -> None:
    """Run the thesis experiment (Appendix D, circle + wall, F_d = -3 N) and print the metrics.

    By default: 25 s at 250 Hz in real time against a virtual rig that this command starts as
    its own process over CAN (python-can udp_multicast) and stops afterwards.

    Exit status: 0 the run ended normally; 1 a safety stop (signal, fault, limit, lost link)
    or a run that failed to start; 2 refused (bad configuration, --out not empty); 3 the
    recording failed (disk full, a write error): the run was stopped through the loop's safe
    stop (DA 0 V) and run.mcap holds the run up to the last write that succeeded.
    """
    from drivers.host.cli import stderr_console
    from rig.run import run_dir as rd

    console = stderr_console()
    cfg = startable_config(
        console,
        config,
        set_,
        rate=rate,
        duration=duration,
        mode=mode,
        seed=seed,
        backend=backend,
        connect=connect,
        transport=transport,
        can_interface=can_interface,
        can_channel=can_channel,
        can_port=can_port,
        endpoint=endpoint,
        calibration=calibration,
        telemetry_endpoint=telemetry_endpoint,
        telemetry=telemetry,
        virtual_config=virtual_config,
        auth_key_file=auth_key_file,
        foxglove=foxglove,
        foxglove_port=foxglove_port,
    )
    before = {} if out is None else rd.dir_listing(out)
    try:
        if out is None:
            out_dir = rd.default_out_dir()
            rd.hold_run_dir(out_dir)
        else:
            out_dir = rd.claim_out_dir(out, overwrite=overwrite)  # held by it
    except RunDirectoryError as err:
        console.print(f"[red]run refused:[/] {escape(str(err))}", highlight=False)
        raise typer.Exit(2) from None
    try:
        _run_and_say(console, cfg, out_dir, before, quiet=quiet, in_process=in_process,
                     no_figures=no_figures)  # fmt: skip
    finally:
        rd.release_run_dir(out_dir)


def _run_and_say(
    console: Any,
    cfg: Any,
    out_dir: Path,
    before: dict[str, int],
    *,
    quiet: bool,
    in_process: bool,
    no_figures: bool,
) -> None:
    """``rig run`` once its directory is held: the run, its summary and its exit status."""
    from rig.results.metrics import summary_lines
    from rig.results.report import run_and_report
    from rig.run.run_dir import drop_previous_run

    try:
        metrics = run_and_report(
            cfg,
            out_dir,
            console=console,
            status=not quiet,
            loop_process=False if in_process else None,
            figures=not no_figures,
        )
    except Exception as exc:  # set-up failures (calibration, ring, ...): say it, non-zero exit
        console.print(
            f"[red]run failed:[/] {escape(f'{type(exc).__name__}: {exc}')}", highlight=False
        )
        if not _loop_started(out_dir):
            _discard_failed_start(console, out_dir, before)
        else:
            drop_previous_run(out_dir)
        raise typer.Exit(1) from None
    if not metrics.get("started", True):  # the loop never ran a cycle: nothing worth keeping
        console.print(  # why: the stop line above (the loop's safe stop says it once)
            f"[red]run failed to start[/] ({escape(str(metrics.get('stop_reason')))}, above): "
            "the loop ran no cycle",
            highlight=False,
            soft_wrap=True,
        )
        _discard_failed_start(console, out_dir, before)
        raise typer.Exit(1)
    drop_previous_run(out_dir)
    lines = summary_lines(metrics)
    verdict = [ln for ln in lines if ln.startswith("real time NOT held")]
    typer.echo("\n".join(ln for ln in lines if ln not in verdict))
    typer.echo(f"run directory: {out_dir}")
    if metrics.get("metrics_json_error"):
        console.print(
            f"[red]metrics.json not written:[/] {escape(str(metrics['metrics_json_error']))}"
        )
    if metrics.get("figures_error"):
        console.print(
            f"[yellow]figures not drawn:[/] {escape(str(metrics['figures_error']))} "
            "(rig report RUN)"
        )
    if metrics.get("recording_warning"):
        console.print(
            f"[yellow]{escape(str(metrics['recording_warning']))}[/]",
            highlight=False,
            soft_wrap=True,
        )
    failed = metrics.get("recording_failed")
    if failed:  # the last word: what is on disk
        until = metrics.get("recorded_until_s")
        console.print(
            f"[red]{escape(str(failed))}[/]: "
            + escape(
                f"{out_dir / 'run.mcap'} holds {metrics.get('rows_recorded')} "
                f"of {metrics.get('cycles')} cycles"
                + ("" if until is None else f", up to t = {until:.3f} s")
                + f" (readable as it is; `rig recover {out_dir}` adds its summary if it has none; "
                "figures: `rig report` once there is space)"
            ),
            highlight=False,
            soft_wrap=True,
        )
        raise typer.Exit(3)
    for ln in verdict:  # the last word: what failed was the machine's timing, not the physics
        console.print(f"[red]{escape(ln)}[/]", highlight=False, soft_wrap=True)
    raise typer.Exit(0 if metrics.get("stop_reason") == "end" else 1)


# --------------------------------------------------------------------------------------------
# rig bench
# --------------------------------------------------------------------------------------------


def bench(
    rates: Annotated[
        str,
        typer.Option(
            "--rates",
            metavar="HZ,HZ,...",
            help="Loop rates [Hz], comma-separated; then x2 until a point fails.",
        ),
    ] = "250,500,1000",
    transports: Annotated[
        str,
        typer.Option(
            "--transports",
            metavar="NAME,...",
            help="Transports, comma-separated: sim, udp_multicast, zenoh.",
        ),
    ] = "sim,udp_multicast,zenoh",
    duration: Annotated[
        float, typer.Option("--duration", metavar="S", help="Length of each point [s].")
    ] = 3.0,
    max_rate: Annotated[
        float, typer.Option("--max-rate", metavar="HZ", help="Stop doubling here [Hz].")
    ] = 16000,
    out: Annotated[
        Path | None,
        typer.Option("--out", "-o", metavar="FILE", help="Write the results as JSON."),
    ] = None,
) -> None:
    """Measure loop timing per rate and transport against same-run baselines (never asserts).

    Each point is a real ``rig run`` (loop process, logger, a virtual rig process in real time;
    ``sim``: the in-process rig, paced on deadlines) holding a point in free space. Baselines:
    the bare deadline/sleep loop with the same real-time settings, and each transport's bare
    ping-pong with an echo process. Rates past the given ones double until a point fails
    (not 'end', > 5 % missed ticks, or < 95 % of the rate). A progress bar (measurements done of
    those planned, with its ETA) goes to stderr. Ctrl-C stops the bench (a point's run stops
    safely, DA 0 V): nothing is reported, exit 130.
    """
    import math

    from drivers.host.cli import ProgressBar, stderr_console
    from drivers.host.paths import why_unwritable
    from rig.results.bench import BENCH_MIN_DURATION_S, BENCH_TRANSPORTS, run_bench

    try:
        rate_list = [float(r) for r in rates.split(",") if r.strip()]
    except ValueError:
        raise typer.BadParameter(
            f"{rates!r} is not a list of rates [Hz], e.g. 250,1000", param_hint="'--rates'"
        ) from None
    if not rate_list:
        raise typer.BadParameter("give at least one rate", param_hint="'--rates'")
    if not all(math.isfinite(r) and r > 0 for r in rate_list):
        raise typer.BadParameter(f"{rates!r}: every rate must be > 0 Hz", param_hint="'--rates'")
    names = [t.strip() for t in transports.split(",") if t.strip()]
    unknown = [t for t in names if t not in BENCH_TRANSPORTS]
    if unknown or not names:
        raise typer.BadParameter(
            f"{', '.join(unknown) or repr(transports)}: not one of {', '.join(BENCH_TRANSPORTS)}",
            param_hint="'--transports'",
        )
    if not (math.isfinite(duration) and duration >= BENCH_MIN_DURATION_S):
        raise typer.BadParameter(
            f"{duration:g} s: a point needs at least {BENCH_MIN_DURATION_S:g} s",
            param_hint="'--duration'",
        )
    if not (math.isfinite(max_rate) and max_rate > 0):
        raise typer.BadParameter(f"{max_rate:g}: must be > 0 Hz", param_hint="'--max-rate'")
    if out is not None and (why := why_unwritable(out)) is not None:
        raise typer.BadParameter(why, param_hint="'--out'")
    console = stderr_console()
    try:
        with ProgressBar("bench", console=console, count=True) as bar:

            def progress(done: int, total: int, what: str) -> None:
                bar.update(done, total=total, description=f"bench: {what}")

            result = run_bench(
                rate_list,
                names,
                duration_s=duration,
                max_rate=max_rate,
                console=bar.console,
                progress=progress,
            )
    except KeyboardInterrupt:  # a point's run stopped on the signal (DA 0 V), or between points
        console.print("interrupted: the bench stopped; no results written", highlight=False)
        raise typer.Exit(130) from None
    typer.echo(result["table"])
    if out is not None:
        out.write_text(json.dumps(result, indent=2, default=str) + "\n")


def register(app: typer.Typer) -> None:
    """Add ``run``, ``report``, ``recover``, ``export`` (:mod:`rig.cli.results`) and ``bench``
    to the ``rig`` application."""
    from rig.cli import results

    app.command("run")(run)
    app.command("report")(results.report)
    app.command("recover")(results.recover)
    app.command("export")(results.export)
    app.command("bench")(bench)
