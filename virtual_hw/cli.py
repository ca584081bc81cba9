"""``virtual-hw``: run the virtual rig as its own process (also ``python -m virtual_hw`` and
``rig virtual-hw``).

Examples::

    virtual-hw --transport can --can-interface udp_multicast --can-channel 239.74.163.7 \\
               --can-port 43117 --mode realtime --seed 1
    virtual-hw --transport zenoh --endpoint tcp/127.0.0.1:7448 --rig-id rig1 --mode lockstep
    virtual-hw --virtual-config badly_calibrated.toml --watchdog-ms 100
    virtual-hw --transport zenoh --endpoint tls/0.0.0.0:7447 --rig-id rig1 \\
               --zenoh-tls-ca ca.pem --zenoh-tls-cert rig.pem --zenoh-tls-key rig.key \\
               --zenoh-allow-loop loop1 --zenoh-allow-cn loop1.lab

The options a rig and ``rig run``/``rig calibrate``/``rig tui`` share have the same names, meanings
and defaults in both (:mod:`drivers.host.cli`): ``--transport``, ``--can-interface``,
``--can-channel``, ``--can-port``, ``--endpoint`` (the rig's Zenoh endpoint: it listens there, the
loop connects there), ``--mode``, ``--seed`` (default :data:`~drivers.host.cli.DEFAULT_SEED`, as
``[run] seed``) and ``--virtual-config`` (the virtual rig's TOML). ``--config`` and ``--connect``
of ``rig`` (the experiment TOML; use a running rig) mean nothing to a rig: the spellings this
command had for them before (``--config`` for the rig TOML, ``--connect ENDPOINT`` for extra
Zenoh endpoints, now ``--zenoh-connect``) are refused with a pointer to the new name.

The loop then talks to it with ``load_backend("can", interface="udp_multicast",
channel="239.74.163.7", port=43117)`` or ``load_backend("can", interface="zenoh", channel="rig1",
connect="tcp/127.0.0.1:7448")`` (with TLS: ``connect="tls/<rig host>:7447", node="loop1",
tls_root_ca=..., tls_cert=..., tls_key=...``, see README "Zenoh across machines"). Logs go to
stderr. SIGTERM or SIGINT: outputs to 0 V, exit 0. Exit status 2 on a bad option (a usage error),
a bad configuration or a bus that cannot be opened (a --zenoh-* option that cannot work
included).
"""

from __future__ import annotations

import logging
from typing import Annotated, Any

import typer

from drivers.host.cli import DEFAULT_SEED, typer_app, version_option
from virtual_hw.options import LogLevel, Mode, Options, Transport
from virtual_hw.process import serve

__all__ = ["app", "main", "parse_args"]

log = logging.getLogger("virtual_hw")

PROG = "virtual-hw"
#: ``virtual-hw --version``
Version = version_option(PROG)
# --------------------------------------------------------------------------------------------
# the command line
# --------------------------------------------------------------------------------------------


def _renamed(new: str, why: str):
    """A callback refusing an option this command used to spell differently (hidden)."""

    def refuse(value: Any) -> None:
        if value:
            raise typer.BadParameter(f"renamed: use {new} ({why})")

    return refuse


def _cpu_list(text: str | None) -> list[int] | None:
    if text is None:
        return None
    try:
        cpus = [int(c) for c in text.split(",") if c.strip()]
    except ValueError:
        raise typer.BadParameter(f"{text!r} is not a list of CPU numbers, e.g. 1 or 0,1") from None
    if not cpus or min(cpus) < 0:
        raise typer.BadParameter(f"{text!r} is not a list of CPU numbers, e.g. 1 or 0,1")
    return cpus


def _seed(value: int) -> int:
    if value < 0:
        raise typer.BadParameter(f"{value} is not a seed: an integer >= 0")
    return value


def _key_value(values: list[str] | None) -> list[str] | None:
    for text in values or ():
        if "=" not in text or not text.partition("=")[0].strip():
            raise typer.BadParameter(f"{text!r} must be KEY=VALUE")
    return values


app = typer_app(
    PROG,
    help="The emulated rig of Lanzon (1997) Chapter 5 as its own process.",
)


@app.command(PROG)
def virtual_hw(
    transport: Annotated[
        Transport,
        typer.Option(
            "--transport",
            metavar="[can|zenoh]",
            help="Carrier: a python-can bus (--can-*) or Zenoh (--endpoint).",
        ),
    ] = "can",
    can_interface: Annotated[
        str,
        typer.Option(
            "--can-interface",
            metavar="NAME",
            help="python-can interface (udp_multicast, socketcan, pcan, kvaser, ...).",
        ),
    ] = "udp_multicast",
    can_channel: Annotated[
        str | None,
        typer.Option(
            "--can-channel",
            metavar="CHANNEL",
            help="python-can channel (udp_multicast: the multicast group, e.g. 239.74.163.7; "
            "default 239.74.163.2).",
        ),
    ] = None,
    can_port: Annotated[
        int | None,
        typer.Option(
            "--can-port",
            metavar="PORT",
            min=1,
            max=65535,
            help="udp_multicast UDP port (default 43113).",
        ),
    ] = None,
    can_bitrate: Annotated[
        int | None,
        typer.Option("--can-bitrate", metavar="BIT/S", min=1, help="CAN bitrate [bit/s]."),
    ] = None,
    can_config: Annotated[
        str | None,
        typer.Option(
            "--can-config", metavar="FILE", help="python-can configuration file (can.ini style)."
        ),
    ] = None,
    can_context: Annotated[
        str | None,
        typer.Option(
            "--can-context", metavar="SECTION", help="Section of the python-can config file."
        ),
    ] = None,
    can_option: Annotated[
        list[str] | None,
        typer.Option(
            "--can-option",
            metavar="KEY=VALUE",
            callback=_key_value,
            help="Extra keyword for can.Bus (repeatable), e.g. lan=true.",
        ),
    ] = None,
    endpoint: Annotated[
        str,
        typer.Option(
            "--endpoint",
            metavar="ENDPOINT",
            help="Zenoh endpoint of the rig: it listens here and the loop connects here "
            "(rig run --endpoint); default tcp/127.0.0.1:7448 (loopback; 7447 is the "
            "telemetry's of rig run).",
        ),
    ] = "tcp/127.0.0.1:7448",
    zenoh_connect: Annotated[
        list[str] | None,
        typer.Option(
            "--zenoh-connect",
            metavar="ENDPOINT",
            help="Zenoh endpoint the rig connects to as well, e.g. a router (repeatable).",
        ),
    ] = None,
    zenoh_config: Annotated[
        str | None,
        typer.Option(
            "--zenoh-config",
            metavar="FILE",
            help="Zenoh JSON5 configuration applied first (any zenoh key: transport/link/tls, "
            "transport/auth, access_control, ...); the rig's own settings and the --zenoh-* "
            "flags win. See README 'Zenoh across machines'.",
        ),
    ] = None,
    zenoh_tls_ca: Annotated[
        str | None,
        typer.Option("--zenoh-tls-ca", metavar="FILE", help="PEM CA certificate (tls/ endpoint)."),
    ] = None,
    zenoh_tls_cert: Annotated[
        str | None,
        typer.Option("--zenoh-tls-cert", metavar="FILE", help="The rig's PEM certificate."),
    ] = None,
    zenoh_tls_key: Annotated[
        str | None,
        typer.Option("--zenoh-tls-key", metavar="FILE", help="The rig's PEM private key."),
    ] = None,
    zenoh_mtls: Annotated[
        bool | None,
        typer.Option(
            "--zenoh-mtls/--no-zenoh-mtls",
            help="Mutual TLS: peers must show a certificate of the CA (default: on with a "
            "certificate).",
        ),
    ] = None,
    zenoh_auth_dictionary: Annotated[
        str | None,
        typer.Option(
            "--zenoh-auth-dictionary",
            metavar="FILE",
            help="User/password logins the rig accepts, one user:password per line.",
        ),
    ] = None,
    zenoh_allow_loop: Annotated[
        str | None,
        typer.Option(
            "--zenoh-allow-loop",
            metavar="NODE",
            help="Access control: only the loop node NODE may put frames on rig/<id>/can/NODE "
            "and nobody else may talk to the rig; NODE is identified by --zenoh-allow-cn or "
            "--zenoh-allow-user.",
        ),
    ] = None,
    zenoh_allow_cn: Annotated[
        list[str] | None,
        typer.Option(
            "--zenoh-allow-cn",
            metavar="CN",
            help="Certificate common name of the allowed loop (repeatable; needs mTLS).",
        ),
    ] = None,
    zenoh_allow_user: Annotated[
        list[str] | None,
        typer.Option(
            "--zenoh-allow-user",
            metavar="USER",
            help="Login of the allowed loop (repeatable; needs --zenoh-auth-dictionary).",
        ),
    ] = None,
    mode: Annotated[
        Mode,
        typer.Option(
            "--mode",
            metavar="[realtime|lockstep]",
            help="realtime: the rig's own monotonic clock; lockstep: advance exactly one period "
            "per sample request (bit-identical for a seed).",
        ),
    ] = "realtime",
    seed: Annotated[
        int,
        typer.Option(
            "--seed",
            metavar="N",
            callback=_seed,
            help="Seed of every random draw (noise, sensor errors); an integer >= 0.",
        ),
    ] = DEFAULT_SEED,
    virtual_config: Annotated[
        str | None,
        typer.Option(
            "--virtual-config",
            metavar="FILE",
            help="The virtual rig's TOML: [plant] [motors] [wall] [sensors.*] [faults] "
            "[watchdog] [lease] (virtual_hw/rig_default.toml lists every key; the same option "
            "as rig run --virtual-config).",
        ),
    ] = None,
    watchdog_ms: Annotated[
        float | None,
        typer.Option(
            "--watchdog-ms",
            metavar="MS",
            help="Watchdog timeout [ms] (over the config's watchdog.timeout_ms, 50 by default).",
        ),
    ] = None,
    rig_id: Annotated[
        str | None,
        typer.Option(
            "--rig-id",
            metavar="ID",
            help="Rig name: zenoh key chunk rig/<id>/..., logs (over the config's rig_id; virtual "
            "by default, as rig run's run.rig_id).",
        ),
    ] = None,
    auth_key: Annotated[
        str | None,
        typer.Option(
            "--auth-key",
            metavar="FILE",
            help="Message authentication key file (hex, mode 600), the same as the loop's: "
            "command frames must carry its MAC (drivers.secoc). Without it: lease session ids "
            "only.",
        ),
    ] = None,
    lease_timeout_s: Annotated[
        float | None,
        typer.Option(
            "--lease-timeout-s",
            metavar="S",
            help="The lease holder loses the rig after this much silence [s], and the outputs "
            "go to 0 V (over the config's lease.timeout_s, 0.5 by default).",
        ),
    ] = None,
    rt_priority: Annotated[
        int,
        typer.Option(
            "--rt-priority",
            metavar="N",
            min=0,
            max=99,
            help="Once started and on the bus: SCHED_FIFO priority N (1..99) for every thread, "
            "memory locked, start-up objects frozen out of the garbage collector (0: scheduling "
            "unchanged).",
        ),
    ] = 0,
    cpus: Annotated[
        str | None,
        typer.Option(
            "--cpus",
            metavar="LIST",
            callback=_cpu_list,
            help="CPU affinity once started, e.g. 1 or 0,1 (default: leave it).",
        ),
    ] = None,
    log_level: Annotated[
        LogLevel,
        typer.Option("--log-level", metavar="[DEBUG|INFO|WARNING|ERROR]", help="stderr log level."),
    ] = "INFO",
    old_config: Annotated[
        str | None,
        typer.Option(
            "--config",
            hidden=True,
            expose_value=False,
            callback=_renamed(
                "--virtual-config FILE",
                "the virtual rig's TOML has that name in rig run, rig calibrate and rig tui too",
            ),
        ),
    ] = None,
    old_connect: Annotated[
        list[str] | None,
        typer.Option(
            "--connect",
            hidden=True,
            expose_value=False,
            callback=_renamed(
                "--zenoh-connect ENDPOINT",
                "in rig, --connect means 'use a rig that is already running'",
            ),
        ),
    ] = None,
    version: Version = False,
) -> None:
    """The emulated rig of Lanzon (1997) Chapter 5 (2-link arm, motors, perspex wall with strain
    gauges, potentiometers, tachos, DT2801 card, watchdog) as a separate process speaking the rig
    protocol (drivers/rig.dbc) over CAN or Zenoh.

    Options shared with rig run, rig calibrate and rig tui have the same names, meanings and
    defaults there. SIGTERM or SIGINT: outputs to 0 V, exit 0. Exit status 2: a bad option, a
    configuration refused or a bus that cannot be opened.
    """
    params = dict(locals())
    raise typer.Exit(serve(Options.from_params(params)))


def parse_args(argv: list[str]) -> Options:
    """The :class:`Options` of a ``virtual-hw`` command line, without serving (a bad option
    raises the usage error the command would print)."""
    command = typer.main.get_command(app)
    with command.make_context(PROG, list(argv)) as ctx:
        return Options.from_params(ctx.params)


def main(argv: list[str] | None = None) -> int:
    """Console-script entry point; returns the exit status (0 on a clean stop, 2 on a usage
    error, a refused configuration or a bus that cannot be opened)."""
    from drivers.host.cli import survive_closed_pipes
    from drivers.host.processes import skip_exit_collection

    survive_closed_pipes()
    try:
        app(args=argv, prog_name=PROG)
    except SystemExit as stop:
        code = stop.code
        return code if isinstance(code, int) else (0 if code is None else 1)
    finally:
        skip_exit_collection()
    return 0
