"""``rig tui``: start the terminal UI (screens Connect, Calibrate, Run, Runs)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer

from rig.connection import options as reach


def tui_cmd(
    backend: reach.BackendOpt = "can",
    connect: reach.ConnectOpt = False,
    transport: reach.TransportOpt = "can",
    can_interface: reach.CanInterfaceOpt = "udp_multicast",
    can_channel: reach.CanChannelOpt = None,
    can_port: reach.CanPortOpt = None,
    endpoint: reach.EndpointOpt = None,
    mode: reach.ModeOpt = "realtime",
    seed: reach.SeedOpt = None,
    virtual_config: reach.VirtualConfigOpt = None,
    auth_key_file: reach.AuthKeyOpt = None,
    calibration: reach.CalibrationOpt = None,
    cal_out: Annotated[
        Path, typer.Option("--cal-out", metavar="FILE", help="Where Calibrate > Save writes.")
    ] = Path("calibration.toml"),
    runs_dir: Annotated[
        Path, typer.Option("--runs-dir", metavar="DIR", help="Where run directories go.")
    ] = Path("runs"),
    telemetry_endpoint: Annotated[
        str | None,
        typer.Option(
            "--telemetry-endpoint",
            metavar="ENDPOINT",
            help="Zenoh endpoint this UI listens on for run telemetry (default: a free "
            "loopback port; runs started here connect to it).",
        ),
    ] = None,
    auto_connect: Annotated[
        bool, typer.Option("--auto-connect", help="Connect at start-up.")
    ] = False,
    quick: Annotated[
        bool, typer.Option("--quick", help="Fewer gauge presses and motor contacts (demos).")
    ] = False,
    rate: Annotated[
        float, typer.Option("--rate", metavar="HZ", help="Default run rate [Hz].")
    ] = 250.0,
    duration: Annotated[
        float, typer.Option("--duration", metavar="S", help="Default run length [s].")
    ] = 25.0,
    foxglove: Annotated[
        bool,
        typer.Option(
            "--foxglove", help="Runs started here serve a Foxglove live view (rig run --foxglove)."
        ),
    ] = False,
) -> None:
    """Terminal UI: connect to a rig, calibrate it, run the experiment and watch it live.

    Keys: 1-4 switch screens (Connect, Calibrate, Run, Runs); E-STOP: ctrl+e always, e or
    escape when no text field has focus (in a field escape leaves it); ? every key; q quit.
    """
    _refuse_bad_options(locals())
    if not (sys.stdin.isatty() and sys.stdout.isatty()):  # keys come from stdin, the screen
        typer.echo("rig tui needs a terminal (its stdin and stdout are not one)", err=True)
        raise typer.Exit(2)
    from calibration.session import RigConnection
    from rig.tui.app import RigTui

    # a seed not given is RigConnection's default (given with --connect, refused above)
    conn = RigConnection.from_options({k: v for k, v in locals().items() if v is not None})
    app = RigTui(
        conn,
        calibration=calibration,
        cal_out=cal_out,
        runs_dir=runs_dir,
        telemetry_endpoint=telemetry_endpoint,
        auto_connect=auto_connect,
        quick=quick,
        run_rate=rate,
        run_duration=duration,
        run_mode=mode,  # the Run screen's timing starts as the rig's
        log_dir=runs_dir,
        foxglove=foxglove,
    )
    import atexit
    import signal

    def _bye(signum, frame) -> None:  # tmux kill-session (SIGHUP), SIGTERM: clean exit
        app.exit()

    for sig in (signal.SIGHUP, signal.SIGTERM):
        signal.signal(sig, _bye)
    atexit.register(app.shutdown)  # the virtual rig and a run never outlive the UI
    try:
        app.run()
    finally:
        for sig in (signal.SIGHUP, signal.SIGTERM):  # a second one while shutting down: its
            signal.signal(sig, signal.SIG_DFL)  # default effect (the rig's children zero)
        app.shutdown()


def _refuse_bad_options(opts: dict) -> None:
    """The options a run started here would be refused for, refused now as ``rig run`` refuses
    them (:func:`rig.cli.run.startable_config`): the rate, the run length, the backend, the
    carrier's settings, a calibration file that does not load, a virtual rig's config file; and
    where Calibrate > Save (``--cal-out``) and the runs (``--runs-dir``) could not write."""
    from drivers.host.cli import stderr_console
    from rig.cli.run import startable_config

    keys = ("rate", "duration", "mode", "seed", "backend", "connect", "transport",
            "can_interface", "can_channel", "can_port", "endpoint", "calibration",
            "telemetry_endpoint", "virtual_config", "auth_key_file")  # fmt: skip
    startable_config(stderr_console(), None, None, **{k: opts[k] for k in keys})
    from drivers.host.paths import why_no_directory, why_unwritable

    cal_out, runs_dir = Path(opts["cal_out"]), Path(opts["runs_dir"])
    for option, why in (
        ("--cal-out", why_unwritable(cal_out) if cal_out.parent.is_dir() else None),
        ("--cal-out", why_no_directory(cal_out.parent)),
        ("--runs-dir", why_no_directory(runs_dir)),
    ):
        if why:  # found now, not after a calibration or at the first run's start
            typer.echo(f"config error: {option}: {why}", err=True)
            raise typer.Exit(2)


def register(app: typer.Typer) -> None:
    app.command("tui")(tui_cmd)
