"""``rig calibrate``: calibrate the rig's signals and write the driver layer's calibration file.

Against a virtual rig (started here as its own process, like ``rig run`` does, or in-process with
``--backend sim``) a scripted operator performs the bench actions; on a real rig (``--connect``)
a person answers the prompts on the console (``--operator console``). A calibration that fails its
tolerance is not written: the reasons are printed and the exit status is 1.

An ``--out`` file that exists already is refused (exit 2) unless ``--overwrite`` is given, as
``rig run`` refuses an ``--out`` directory that holds a run; so is an ``--out`` whose directory
does not exist (it is not created), or that is a directory. These are checked before the rig is
opened.

The line that reports the file gives two hashes: its sha256 (what ``sha256sum FILE`` prints; runs
record it as ``calibration_file_sha256``) and its content hash (the sha256 of the canonical JSON of
its values, which formatting and comments do not change; runs record it as ``calibration_hash``).

Exit status: 0 written; 1 a tolerance failed (nothing written) or writing failed (disk full);
2 bad options (``--out`` included); 3 the rig could not be reached or a measurement failed;
4 aborted by the operator or by SIGINT, SIGTERM or SIGHUP (outputs at 0 V, nothing written).
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path
from typing import Annotated, Any

import typer

from drivers.host.paths import why_unwritable
from rig.config import RATE_RANGE_HZ
from rig.connection import options as reach

SIGNAL_HELP = "q1 q2 q1_dot q2_dot F1 tau1 tau2"


def _parse_sets(items: list[str]) -> dict[str, dict[str, Any]]:
    """``SIGNAL.param=value`` (e.g. ``F1.repeats=10``, ``tau1.contacts=20``) -> overrides, each
    checked against its procedure's parameters (``ValueError``: the key and what it must be)."""
    from calibration.procedures.registry import check_option
    from rig.config import parse_value

    out: dict[str, dict[str, Any]] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        sig, dot, param = key.strip().partition(".")
        if not sep or not dot or not param:
            raise typer.BadParameter(f"--set {item!r} must be SIGNAL.param=value (F1.repeats=10)")
        value = check_option(sig, param.strip(), parse_value(raw.strip()), raw.strip())
        out.setdefault(sig, {})[param.strip()] = value
    return out


def _split_signals(values: list[str] | None) -> list[str] | None:
    if not values:
        return None
    out: list[str] = []
    for v in values:
        out += [s for s in v.replace(",", " ").split() if s]
    return out or None


SignalsOpt = Annotated[
    list[str] | None,
    typer.Option(
        "--signals",
        "-s",
        metavar="SIGNAL,...",
        help=f"Signals to calibrate (comma list or repeat): {SIGNAL_HELP}.",
    ),
]
OutOpt = Annotated[
    Path,
    typer.Option(
        "--out",
        "-o",
        metavar="FILE",
        help="Calibration file to write (TOML); its directory must exist.",
    ),
]
OverwriteOpt = Annotated[
    bool,
    typer.Option(
        "--overwrite",
        help="Replace an existing --out file (and its FILE.report.json); without it an existing "
        "file is refused before anything runs.",
    ),
]
BaseOpt = Annotated[
    Path | None,
    typer.Option(
        "--base",
        metavar="FILE",
        help="Start from this calibration file (signals not calibrated are kept).",
    ),
]
ModeOpt = Annotated[
    str,
    typer.Option(
        "--mode",
        metavar="[lockstep|realtime]",
        help="Timing of a virtual rig started here: lockstep (fast) or realtime.",
    ),
]
RigIdOpt = Annotated[
    str | None,
    typer.Option(
        "--rig-id",
        metavar="ID",
        help="Rig id written into the file (and zenoh key); default: the rig_id of "
        "--virtual-config, else virtual.",
    ),
]
OperatorOpt = Annotated[
    str | None,
    typer.Option(
        "--operator",
        metavar="[scripted|console]",
        help="scripted (bench actions on a virtual rig) or console (a person answers prompts). "
        "Default: scripted unless --connect.",
    ),
]
OperatorNameOpt = Annotated[
    str | None,
    typer.Option("--operator-name", metavar="NAME", help="Name recorded in the file."),
]
TachoMethodOpt = Annotated[
    str | None,
    typer.Option(
        "--tacho-method",
        metavar="[rate|pot]",
        help="rate (known spin rates) or pot (rate from the differentiated, calibrated pot; "
        "what a person can do by hand). Default: rate for scripted, pot for console.",
    ),
]
SetOpt = Annotated[
    list[str] | None,
    typer.Option(
        "--set",
        metavar="SIGNAL.KEY=VALUE",
        help="Procedure parameter (repeatable), e.g. F1.repeats=20, tau1.contacts=10, "
        "q1.angles=[0.5,1.0,1.5].",
    ),
]
RateOpt = Annotated[
    float,
    typer.Option("--rate", metavar="HZ", help="Sample rate of the measurements [Hz], 1..100000."),
]
RtPriorityOpt = Annotated[
    int,
    typer.Option(
        "--rt-priority",
        metavar="N",
        help="SCHED_FIFO priority (1..99) of the sampling thread and of a virtual rig started "
        "here, in real time, when permitted (0 = off).",
    ),
]
QuietOpt = Annotated[
    bool, typer.Option("--quiet", "-q", help="Only the summary (no progress bar either).")
]


def calibrate_cmd(
    signals: SignalsOpt = None,
    out: OutOpt = Path("calibration.toml"),
    overwrite: OverwriteOpt = False,
    base: BaseOpt = None,
    backend: reach.BackendOpt = "can",
    connect: reach.ConnectOpt = False,
    transport: reach.TransportOpt = "can",
    can_interface: reach.CanInterfaceOpt = "udp_multicast",
    can_channel: reach.CanChannelOpt = None,
    can_port: reach.CanPortOpt = None,
    endpoint: reach.EndpointOpt = None,
    mode: ModeOpt = "lockstep",
    seed: reach.SeedOpt = None,
    virtual_config: reach.VirtualConfigOpt = None,
    auth_key_file: reach.AuthKeyOpt = None,
    rig_id: RigIdOpt = None,
    operator: OperatorOpt = None,
    operator_name: OperatorNameOpt = None,
    tacho_method: TachoMethodOpt = None,
    set_: SetOpt = None,
    rate: RateOpt = 1000.0,
    rt_priority: RtPriorityOpt = 30,
    quiet: QuietOpt = False,
) -> None:
    """Calibrate potentiometers, tachos, strain gauge and motor channels; write the file.

    Runs the procedures (AD channel offsets, q1 q2, q1_dot q2_dot, F1, tau1 tau2), fits each by
    least squares, checks its tolerance, and writes the calibration file of the driver layer
    (with a report of every point as FILE.report.json). `rig run --calibration FILE` uses it.
    A progress bar with its ETA goes to stderr (plain lines when stderr is not a terminal).
    """
    from calibration.procedures import Context
    from calibration.session import RigConnection
    from drivers.host.cli import stderr_console

    console = stderr_console(highlight=False, soft_wrap=True)
    say = console.print
    if backend == "sim" and connect:
        say("[red]config error:[/] --connect is for a rig that is already running (--backend "
            "can or a rig's own backend); --backend sim is the in-process rig")  # fmt: skip
        raise typer.Exit(2)
    from rich.markup import escape

    from drivers.backends import BackendError, backend_class

    try:
        backend_class(backend)  # not installed, declared twice, does not load: said now
    except BackendError as exc:
        say(f"[red]config error:[/] --backend: {escape(str(exc))}")
        raise typer.Exit(2) from None
    if auth_key_file is not None:
        from drivers.errors import AuthKeyError
        from drivers.secoc import load_key

        try:
            load_key(auth_key_file)
        except AuthKeyError as exc:
            say(f"[red]config error:[/] --auth-key: {escape(str(exc))}")
            raise typer.Exit(2) from None
    if backend not in ("can", "sim") and not connect:
        connect = True  # a third-party backend is a real rig
    op_kind = operator or ("console" if connect else "scripted")
    if op_kind not in ("scripted", "console"):
        say(f"[red]config error:[/] --operator {op_kind!r} must be scripted or console")
        raise typer.Exit(2)
    if mode not in ("lockstep", "realtime"):
        say(f"[red]config error:[/] --mode {mode!r} must be lockstep or realtime")
        raise typer.Exit(2)
    lo, hi = RATE_RANGE_HZ
    if not (math.isfinite(rate) and lo <= rate <= hi):
        say(f"[red]config error:[/] --rate {rate:g} must be a number in {lo:g}..{hi:g} Hz")
        raise typer.Exit(2)
    if not 0 <= rt_priority <= 99:
        say(
            f"[red]config error:[/] --rt-priority {rt_priority} must be 0 (off) or in 1..99 "
            "(SCHED_FIFO)"
        )
        raise typer.Exit(2)
    problem = out_file_problem(Path(out), overwrite=overwrite)
    if problem:
        say(f"[red]config error:[/] --out: {problem}")
        raise typer.Exit(2)
    if tacho_method not in (None, "rate", "pot"):  # refused whatever signals are selected
        say(
            f"[red]config error:[/] --tacho-method {escape(repr(tacho_method))} must be rate or pot"
        )
        raise typer.Exit(2)
    tacho = tacho_method or ("rate" if op_kind == "scripted" else "pot")
    procs = _procedures(say, signals, set_, tacho)
    base_cal = _load_base(say, base)
    if virtual_config is not None and not connect:
        _check_virtual_config(say, virtual_config)
    if rig_id is None:  # a virtual rig started here: the one its TOML names
        from rig.connection.virtual_rig import DEFAULT_RIG_ID, started_rig_id

        rig_id = DEFAULT_RIG_ID if connect else started_rig_id(virtual_config)
    if base_cal is not None and base_cal.rig_id != rig_id:
        say(
            f"[red]config error:[/] --base {escape(str(base))} is of rig "
            f"{escape(repr(base_cal.rig_id))}, this calibration is of rig {escape(repr(rig_id))} "
            "(--rig-id, default virtual): its other signals would go into another rig's file "
            f"(give this rig's own file, or --rig-id {escape(base_cal.rig_id)} if this is that "
            "rig)"
        )
        raise typer.Exit(2)
    _check_reach(say, locals())
    conn = RigConnection.from_options(
        {k: v for k, v in locals().items() if k != "seed" or v is not None},
        rig_id=rig_id,
        rig_priority=min(rt_priority + 10, 99) if rt_priority > 0 else 0,
    )
    ctx = Context.from_calibration(base_cal) if base_cal is not None else Context()
    _plan(say, procs, ctx)
    report = _run(
        console, conn, procs, ctx, op_kind, rate=rate, rt_priority=rt_priority, quiet=quiet
    )
    operator_name = operator_name or ("scripted operator" if op_kind == "scripted" else _user())
    _write(say, report, Path(out), rig_id=conn.rig_id, operator=operator_name, base=base_cal)


def out_file_problem(out: Path, *, overwrite: bool = False) -> str | None:
    """Why the calibration file cannot be written to ``out`` (None if it can):
    :func:`drivers.host.paths.why_unwritable`, or it exists and ``overwrite`` is false."""
    why = why_unwritable(out)
    if why is None and out.exists() and not overwrite:
        return (
            f"{out} exists already; nothing is overwritten: choose another file, or give "
            "--overwrite"
        )
    return why


def file_sha256(path: Path) -> str:
    """The sha256 of the file's bytes, hex (what ``sha256sum FILE`` prints)."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _procedures(say, signals: list[str] | None, set_: list[str] | None, tacho: str) -> list:
    """The procedures the options ask for; a bad option exits 2."""
    from calibration.procedures import default_procedures
    from calibration.procedures.registry import unused_overrides

    try:
        overrides = _parse_sets(list(set_ or []))
        procs = default_procedures(_split_signals(signals), tacho_method=tacho, overrides=overrides)
    except (ValueError, TypeError, typer.BadParameter) as exc:
        say(f"[red]config error:[/] {exc}")
        raise typer.Exit(2) from None
    unused = unused_overrides(procs, overrides)
    if unused:  # a kept list of settings with fewer --signals: said, not silently dropped
        runs = ", ".join(p.signal for p in procs)
        say(
            f"[yellow]not used:[/] --set {', '.join(unused)}: this calibration runs {runs} "
            "(--signals chooses)"
        )
    return procs


def _plan(say, procs: list, ctx) -> None:
    """Plan every procedure's steps before the rig is opened: one that cannot work with the
    options given (e.g. a clamp angle at which the tip cannot reach the wall) exits 2."""
    from calibration.errors import ProcedureError

    for p in procs:
        try:
            p.steps(ctx)
        except (ProcedureError, ValueError) as exc:
            say(f"[red]config error:[/] {p.signal}: {exc}")
            raise typer.Exit(2) from None


def _check_reach(say, opts: dict) -> None:
    """How the rig is reached, refused as ``rig run`` refuses it: a rig to connect to needs
    its address (nothing is discovered), and a seed or a virtual rig TOML is for a virtual rig
    started here (with --connect or an operator's backend it would not apply)."""
    from types import SimpleNamespace

    from rich.markup import escape

    from rig.connection.backends import check_settings_fit
    from rig.connection.virtual_rig import refuse_virtual_rig_options
    from rig.errors import ConfigError

    try:
        if opts["connect"] or opts["backend"] not in ("can", "sim"):
            refuse_virtual_rig_options(opts, set(), opts["backend"])
        keys = ("connect", "transport", "can_interface", "can_channel", "can_port", "endpoint")
        check_settings_fit(
            SimpleNamespace(name=opts["backend"], options={}, **{k: opts[k] for k in keys})
        )
    except (ConfigError, ValueError) as exc:
        say(f"[red]config error:[/] {escape(str(exc))}")
        raise typer.Exit(2) from None


def _check_virtual_config(say, virtual_config: str | Path) -> None:
    """The virtual rig's TOML before anything starts, as ``rig run`` checks it: a file that
    cannot work exits 2 with its error, not as a rig that never answers."""
    from rich.markup import escape

    from rig.connection.virtual_rig import virtual_config_error

    err = virtual_config_error(virtual_config)
    if err is not None:
        say(f"[red]config error:[/] {escape(f'--virtual-config {str(virtual_config)!r}: {err}')}")
        raise typer.Exit(2)


def _load_base(say, base: Path | None):
    """The ``--base`` calibration file (None without one); one that does not load exits 2."""
    from drivers.calibration_file import CalibrationError as FileError
    from drivers.calibration_file import load_calibration

    if base is None:
        return None
    try:
        return load_calibration(base)
    except FileError as exc:
        say(f"[red]config error:[/] {exc}")
        raise typer.Exit(2) from None


def step_work_s(step, period_s: float) -> float:
    """The rig time a step takes [s] (its settling plus its samples): the unit of work of the
    progress bar, so its ETA follows the slow steps (presses, motor ramps)."""
    return step.settle_s + max(1, step.samples) * period_s


def _run(console, conn, procs, ctx, op_kind: str, *, rate: float, rt_priority: int, quiet: bool):
    """Open the rig, run the procedures with the operator and a progress bar, return the report;
    an abort (the operator, SIGINT/SIGTERM) exits 4, a measurement or rig failure 3."""
    from calibration.errors import CalibrationAbortedError, ProcedureError
    from calibration.procedures import Sampler, calibrate
    from calibration.prompts import ConsoleOperator, ScriptedOperator
    from calibration.session import RigLink, StopSignals, realtime_thread
    from drivers.host.cli import ProgressBar

    period = 1.0 / rate
    # the work of every step planned now (a procedure's steps do not depend on the values the
    # ones before it calibrate, only their scaling does); a redo adds its steps again
    total = sum(step_work_s(st, period) for p in procs for st in p.steps(ctx))
    # a person answering prompts on this console gets no bar over the prompts
    bar = ProgressBar(
        "calibrate", total, console=console, enabled=not quiet and op_kind != "console"
    )
    say = bar.print
    log = None if quiet else (lambda s: say(s))
    stop = StopSignals()

    def on_step(proc, k: int, steps: list) -> None:
        bar.update(
            advance=step_work_s(steps[k], period),
            description=f"calibrate {proc.signal}",  # a stage: a plain line when it changes
            detail=f"step {k + 1}/{len(steps)}",
        )
        if bar.completed > bar.total:
            bar.update(total=bar.completed)

    try:
        with stop, bar, RigLink(conn) as link:
            say(f"rig: {link.conn.describe()}; operator: {op_kind}")
            be = link.backend
            if be.timing == "realtime" and rt_priority > 0:
                say(f"real-time sampling: {realtime_thread(rt_priority)}")
            sampler = Sampler(be, period_s=1.0 / rate)
            sampler.stop_event = stop.event
            sampler.start()
            op = ScriptedOperator(be, log=None) if op_kind == "scripted" else ConsoleOperator()
            if op_kind == "scripted":
                op.notify = log or (lambda s: None)  # type: ignore[method-assign]

            def on_result(r) -> None:
                colour = "green" if r.ok else "red"
                say(f"[{colour}]{r.summary()}[/]")
                if not quiet:
                    for n in r.notes:
                        say(f"    {n}")

            return calibrate(procs, sampler, op, ctx, on_result=on_result, on_step=on_step)
    except CalibrationAbortedError as exc:
        by = f" ({stop.name})" if stop.name else ""
        say(f"[yellow]aborted{by}:[/] {exc}; nothing written")
        raise typer.Exit(4) from None
    except (ProcedureError, Exception) as exc:
        say(f"[red]calibration failed:[/] {type(exc).__name__}: {exc}; nothing written")
        raise typer.Exit(3) from None


def _write(say, report, out: Path, *, rig_id: str, operator: str, base) -> None:
    """Write the calibration file and its report; a failed tolerance writes nothing, exits 1
    (as does a write that fails)."""
    from calibration.session import build_calibration, report_dict
    from drivers.calibration_file import save_calibration

    if not report.ok:
        say(f"[red]calibration NOT written to {out}: tolerance not met[/]")
        for reason in report.failures:
            say(f"  - {reason}")
        raise typer.Exit(1)
    cal = build_calibration(report, rig_id=rig_id, operator=operator, base=base)
    rep_path = out.with_name(out.name + ".report.json")
    try:
        save_calibration(cal, out)
        digest = file_sha256(out)
        rep = report_dict(report, cal)
        rep["file_sha256"] = f"sha256:{digest}"
        rep_path.write_text(json.dumps(rep, indent=2) + "\n")
    except OSError as exc:
        say(f"[red]cannot write {exc.filename or out}: {exc.strerror or exc}[/]")
        raise typer.Exit(1) from None
    say(
        f"[green]wrote {out}[/] (sha256sum {digest}; content hash, canonical JSON, as runs "
        f"record it: {cal.content_hash}); report {rep_path}"
    )
    typer.echo(str(out))


def _user() -> str:
    import getpass

    try:
        return getpass.getuser()
    except Exception:
        return "operator"


def register(app: typer.Typer) -> None:
    app.command("calibrate")(calibrate_cmd)
