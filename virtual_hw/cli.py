"""``virtual-hw``: run the virtual rig as its own process (also ``python -m virtual_hw`` and
``rig virtual-hw``).

Examples::

    virtual-hw --transport can --can-interface udp_multicast --can-channel 239.74.163.7 \\
               --can-port 43117 --mode realtime --seed 1
    virtual-hw --transport zenoh --endpoint tcp/127.0.0.1:7447 --rig-id rig1 --mode lockstep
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
connect="tcp/127.0.0.1:7447")`` (with TLS: ``connect="tls/<rig host>:7447", node="loop1",
tls_root_ca=..., tls_cert=..., tls_key=...``, see README "Zenoh across machines"). Logs go to
stderr. SIGTERM or SIGINT: outputs to 0 V, exit 0. Exit status 2 on a bad option (a usage error),
a bad configuration or a bus that cannot be opened (a --zenoh-* option that cannot work
included).
"""

from __future__ import annotations

import logging
import os
import sys
from dataclasses import dataclass, fields
from typing import Annotated, Any, Literal

import typer

from drivers.host.cli import DEFAULT_SEED, typer_app, version_text
from drivers.host.signals import SignalThread

__all__ = ["Options", "app", "main", "open_bus", "parse_args", "serve", "zenoh_security"]

log = logging.getLogger("virtual_hw")

PROG = "virtual-hw"
Transport = Literal["can", "zenoh"]
Mode = Literal["realtime", "lockstep"]
LogLevel = Literal["DEBUG", "INFO", "WARNING", "ERROR"]


@dataclass(frozen=True)
class Options:
    """The ``virtual-hw`` options, parsed (field names are the options' without ``--``)."""

    transport: Transport = "can"
    can_interface: str = "udp_multicast"
    can_channel: str | None = None
    can_port: int | None = None
    can_bitrate: int | None = None
    can_config: str | None = None
    can_context: str | None = None
    can_option: tuple[str, ...] = ()
    endpoint: str = "tcp/127.0.0.1:7447"
    zenoh_connect: tuple[str, ...] = ()
    zenoh_config: str | None = None
    zenoh_tls_ca: str | None = None
    zenoh_tls_cert: str | None = None
    zenoh_tls_key: str | None = None
    zenoh_mtls: bool | None = None
    zenoh_auth_dictionary: str | None = None
    zenoh_allow_loop: str | None = None
    zenoh_allow_cn: tuple[str, ...] = ()
    zenoh_allow_user: tuple[str, ...] = ()
    mode: Mode = "realtime"
    seed: int = DEFAULT_SEED
    virtual_config: str | None = None
    watchdog_ms: float | None = None
    rig_id: str | None = None
    auth_key: str | None = None
    lease_timeout_s: float | None = None
    rt_priority: int = 0
    cpus: tuple[int, ...] | None = None
    log_level: LogLevel = "INFO"

    @classmethod
    def from_params(cls, params: dict[str, Any]) -> Options:
        """From the command's parameters (repeatable options as tuples, paths as text)."""
        kw: dict[str, Any] = {}
        for f in fields(cls):
            v = params.get(f.name)
            if f.name in ("can_option", "zenoh_connect", "zenoh_allow_cn", "zenoh_allow_user"):
                v = tuple(v or ())
            elif f.name == "cpus":
                v = None if v is None else tuple(v)
            elif v is not None and f.name in _PATHS:
                v = str(v)
            if v is None and f.name in _DEFAULTED:
                continue
            kw[f.name] = v
        return cls(**kw)


#: fields that are file names (given as text to the bus and the config loader)
_PATHS = frozenset(
    {"can_config", "zenoh_config", "zenoh_tls_ca", "zenoh_tls_cert", "zenoh_tls_key",
     "zenoh_auth_dictionary", "virtual_config", "auth_key"}
)  # fmt: skip
#: fields with a non-None default: absent from the parameters means the default
_DEFAULTED = frozenset(
    {"transport", "can_interface", "endpoint", "mode", "seed", "rt_priority", "log_level"}
)


# --------------------------------------------------------------------------------------------
# the command line
# --------------------------------------------------------------------------------------------


def _version(value: bool) -> None:
    if value:
        typer.echo(version_text(PROG))
        raise typer.Exit(0)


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
            help="python-can channel (udp_multicast: the multicast group, e.g. 239.74.163.7).",
        ),
    ] = None,
    can_port: Annotated[
        int | None,
        typer.Option(
            "--can-port", metavar="PORT", min=1, max=65535, help="udp_multicast UDP port."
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
            "(rig run --endpoint); loopback by default.",
        ),
    ] = "tcp/127.0.0.1:7447",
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
            "--seed", metavar="N", help="Seed of every random draw (noise, sensor errors)."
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
            help="Rig name: zenoh key chunk rig/<id>/..., logs (over the config's rig_id, rig1 "
            "by default).",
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
    version: Annotated[
        bool,
        typer.Option(
            "--version",
            is_eager=True,
            expose_value=False,
            callback=_version,
            help="Show the version and exit.",
        ),
    ] = False,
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
    try:
        app(args=argv, prog_name=PROG)
    except SystemExit as stop:
        code = stop.code
        return code if isinstance(code, int) else (0 if code is None else 1)
    return 0


# --------------------------------------------------------------------------------------------
# serving
# --------------------------------------------------------------------------------------------


def _exit_now(sig: Any) -> None:
    """A second stop signal: exit at once (the emulated card's outputs are at 0 V by then, or
    moments later, from the first)."""
    log.warning("second %s: exiting now", sig.name)
    logging.shutdown()
    os._exit(0)


def realtime_setup(priority: int, cpus: list[int] | None = None) -> str:
    """The serving process's real-time settings (:mod:`drivers.host.realtime`), applied once the
    imports are done and the bus is up; a one-line report, never raises.

    With ``priority`` > 0: memory locked, then SCHED_FIFO at ``priority`` for every thread (a
    carrier's receive threads deliver the frames the rig answers). Always: the start-up objects
    frozen out of the collector's reach, so a collection while serving is short (the collector
    itself stays on)."""
    from drivers.host import realtime

    report = realtime.apply(
        sched_fifo=priority > 0,
        priority=priority,
        cpus=cpus,
        mlockall=priority > 0,
        gc_freeze=True,
        gc_disable=False,
        all_threads=True,
    )
    return realtime.summary(report)


def _parse_option(text: str) -> tuple[str, Any]:
    if "=" not in text:
        raise ValueError(f"--can-option {text!r} must be KEY=VALUE")
    key, _, raw = text.partition("=")
    value: Any = raw
    for conv in (int, float):
        try:
            value = conv(raw)
            break
        except ValueError:
            continue
    if raw.lower() in ("true", "false"):
        value = raw.lower() == "true"
    return key.strip(), value


#: Zenoh tx queue settings of the rig's session: zenoh drops a CongestionControl.DROP message
#: (ZenohBus publishes that way) when its tx queue is not drained within wait_before_drop (default
#: 1 ms, 2 batches): on a loaded 2-core machine that lost ~1 sample reply in 200. A CAN bus delays
#: frames rather than dropping them; 20 ms and 8 batches give the same here.
ZENOH_TX_JSON5 = (
    "{transport: {link: {tx: {queue: {size: {real_time: 8}, "
    "congestion_control: {drop: {wait_before_drop: 20000}}}}}}}"
)
#: the same as zenoh config key paths (``ZenohBus(settings=...)``), applied over --zenoh-config
ZENOH_TX_SETTINGS: dict[str, Any] = {
    "transport/link/tx/queue/size/real_time": 8,
    "transport/link/tx/queue/congestion_control/drop/wait_before_drop": 20000,
}


def zenoh_security(args: Options) -> dict[str, Any]:
    """``ZenohBus`` keywords from the ``--zenoh-*`` security flags (only those given)."""
    names = {
        "zenoh_config": args.zenoh_config,
        "tls_root_ca": args.zenoh_tls_ca,
        "tls_cert": args.zenoh_tls_cert,
        "tls_key": args.zenoh_tls_key,
        "tls_mtls": args.zenoh_mtls,
        "auth_dictionary": args.zenoh_auth_dictionary,
        "acl_node": args.zenoh_allow_loop,
        "acl_cert_common_names": list(args.zenoh_allow_cn) or None,
        "acl_usernames": list(args.zenoh_allow_user) or None,
    }
    return {k: v for k, v in names.items() if v is not None}


def open_bus(args: Options, rig_id: str) -> Any:
    """The python-can bus the rig serves on (``interface="zenoh"`` for the Zenoh transport, with
    the ``--zenoh-*`` TLS, login and access-control settings; ``ValueError`` when they cannot
    work)."""
    import can

    if args.transport == "zenoh":
        kwargs: dict[str, Any] = {
            "interface": "zenoh",
            "channel": rig_id,
            "listen": args.endpoint,
            "node": f"{rig_id}-rig",
            "close_timeout": 0.8,
            "settings": ZENOH_TX_SETTINGS,
            **zenoh_security(args),
        }
        if args.zenoh_connect:
            kwargs["connect"] = list(args.zenoh_connect)
        return can.Bus(**kwargs)
    given: dict[str, Any] = {"interface": args.can_interface}
    if args.can_channel is not None:
        given["channel"] = args.can_channel
    if args.can_bitrate is not None:
        given["bitrate"] = args.can_bitrate
    if args.can_port is not None:
        given["port"] = args.can_port
    for opt in args.can_option:
        k, v = _parse_option(opt)
        given[k] = v
    cfg = can.util.load_config(path=args.can_config, config=given, context=args.can_context)
    # like `can`: imported when serving
    from drivers.backends.can_backend import group_only, host_only

    bus = can.Bus(ignore_config=True, **host_only(cfg))
    if cfg.get("interface") == "udp_multicast":
        group_only(bus)  # unicast datagrams to the port are not frames of the bus
    return bus


def serve(args: Options) -> int:
    """Serve the virtual rig on its bus until SIGTERM/SIGINT; returns the exit status (0 a clean
    stop; 2 a refused configuration, key file or a bus that cannot be opened)."""
    # before any thread exists (the bus starts its own): see drivers.host.signals
    signals = SignalThread(on_repeat=_exit_now, name="virtual-hw-signals").start()
    logging.basicConfig(
        level=getattr(logging, args.log_level),
        stream=sys.stderr,
        format="%(asctime)s virtual-hw %(levelname)s %(message)s",
    )
    from virtual_hw.config import load_rig_config
    from virtual_hw.errors import VirtualRigConfigError

    overrides: dict[str, Any] = {}
    if args.watchdog_ms is not None:
        overrides["watchdog.timeout_ms"] = args.watchdog_ms
    if args.rig_id is not None:
        overrides["rig_id"] = args.rig_id
    if args.lease_timeout_s is not None:
        overrides["lease.timeout_s"] = args.lease_timeout_s
    try:
        config = load_rig_config(args.virtual_config, overrides)
    except VirtualRigConfigError as err:
        log.error("configuration refused: %s", err)
        return 2
    log.info("configuration: %s", args.virtual_config or "the defaults (rig_default.toml)")

    from drivers.errors import AuthKeyError
    from drivers.secoc import FrameAuthenticator, load_key
    from virtual_hw.lease import Lease
    from virtual_hw.rig import VirtualRig
    from virtual_hw.server import RigServer

    try:
        auth = FrameAuthenticator(load_key(args.auth_key)) if args.auth_key else None
    except AuthKeyError as err:
        log.error("%s", err)
        return 2
    rig = VirtualRig(config, seed=args.seed)
    try:
        bus = open_bus(args, config.rig_id)
    except Exception as exc:  # any bus error: say it and exit 2
        log.error("cannot open the %s bus: %s", args.transport, exc)
        return 2
    if args.transport == "zenoh":
        where = f"zenoh {args.endpoint} (key rig/{config.rig_id}/can/*)"
    else:
        where = f"{args.can_interface} channel {args.can_channel} port {args.can_port}"
    lease = Lease(config.lease.timeout_s, auth)
    server = RigServer(rig, bus, mode=args.mode, where=where, lease=lease)
    log.info(
        "command authority: lease timeout %.2f s, message authentication %s",
        lease.timeout_s,
        "on (key file)" if auth else "off",
    )
    cpus = list(args.cpus) if args.cpus else None
    log.info("real-time settings: %s", realtime_setup(args.rt_priority, cpus))

    def stop(sig: Any) -> None:
        log.info("signal %s received", sig.name)
        server.stop()

    signals.set_target(stop)  # also for a signal that came before the server existed
    try:
        server.serve_forever()
    finally:
        try:
            bus.shutdown()
        except Exception:
            log.exception("bus shutdown failed")
    log.info("stopped cleanly")
    return 0


if __name__ == "__main__":
    sys.exit(main())
