"""``virtual-hw``: run the virtual rig as its own process (also ``python -m virtual_hw`` and
``rig virtual-hw``).

Examples::

    virtual-hw --transport can --can-interface udp_multicast --can-channel 239.74.163.7 \\
               --can-port 43117 --mode realtime --seed 1
    virtual-hw --transport zenoh --endpoint tcp/127.0.0.1:7447 --rig-id rig1 --mode lockstep
    virtual-hw --config badly_calibrated.toml --watchdog-ms 100
    virtual-hw --transport zenoh --endpoint tls/0.0.0.0:7447 --rig-id rig1 \\
               --zenoh-tls-ca ca.pem --zenoh-tls-cert rig.pem --zenoh-tls-key rig.key \\
               --zenoh-allow-loop loop1 --zenoh-allow-cn loop1.lab

The loop then talks to it with ``load_backend("can", interface="udp_multicast",
channel="239.74.163.7", port=43117)`` or ``load_backend("can", interface="zenoh", channel="rig1",
connect="tcp/127.0.0.1:7447")`` (with TLS: ``connect="tls/<rig host>:7447", node="loop1",
tls_root_ca=..., tls_cert=..., tls_key=...``, see README "Zenoh across machines"). Logs go to
stderr. SIGTERM or SIGINT: outputs to 0 V, exit 0. Exit status 2 on a bad configuration or a bus
that cannot be opened (a --zenoh-* option that cannot work included).
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from typing import Any

from drivers.host.signals import SignalThread

__all__ = ["build_parser", "main", "open_bus", "zenoh_security"]

log = logging.getLogger("virtual_hw")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="virtual-hw",
        description=(
            "The emulated rig of Lanzon (1997) Chapter 5 (2-link arm, motors, perspex wall with "
            "strain gauges, potentiometers, tachos, DT2801 card, watchdog) as a separate process "
            "speaking the rig protocol (drivers/rig.dbc) over CAN or Zenoh."
        ),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    ap.add_argument(
        "--transport",
        choices=("can", "zenoh"),
        default="can",
        help="carrier: a python-can bus (--can-*) or Zenoh (--endpoint)",
    )
    ap.add_argument(
        "--can-interface",
        default="udp_multicast",
        help="python-can interface name (udp_multicast, socketcan, pcan, kvaser, ...)",
    )
    ap.add_argument(
        "--can-channel",
        default=None,
        help="python-can channel (udp_multicast: the multicast group, e.g. 239.74.163.7)",
    )
    ap.add_argument(
        "--can-port", type=int, default=None, help="udp_multicast UDP port (python-can 'port')"
    )
    ap.add_argument("--can-bitrate", type=int, default=None, help="CAN bitrate [bit/s]")
    ap.add_argument(
        "--can-config", default=None, help="python-can configuration file (can.ini style)"
    )
    ap.add_argument("--can-context", default=None, help="section of the python-can config file")
    ap.add_argument(
        "--can-option",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="extra keyword for can.Bus (repeatable)",
    )
    ap.add_argument(
        "--endpoint",
        default="tcp/127.0.0.1:7447",
        help="zenoh endpoint this rig listens on (loopback by default)",
    )
    ap.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="zenoh endpoint to connect to as well (repeatable; default none)",
    )
    zs = ap.add_argument_group(
        "zenoh security",
        "TLS/mTLS, logins and access control for a rig reached from other machines "
        "(--endpoint tls/<addr>:<port>); see README 'Zenoh across machines'",
    )
    zs.add_argument(
        "--zenoh-config",
        default=None,
        metavar="FILE",
        help="zenoh JSON5 configuration applied first (any zenoh key: transport/link/tls, "
        "transport/auth, access_control, ...); the rig's own settings and these flags win",
    )
    zs.add_argument("--zenoh-tls-ca", default=None, metavar="FILE", help="PEM CA certificate")
    zs.add_argument(
        "--zenoh-tls-cert", default=None, metavar="FILE", help="the rig's PEM certificate"
    )
    zs.add_argument(
        "--zenoh-tls-key", default=None, metavar="FILE", help="the rig's PEM private key"
    )
    zs.add_argument(
        "--zenoh-mtls",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="mutual TLS: peers must show a certificate of the CA (default: on with a cert)",
    )
    zs.add_argument(
        "--zenoh-auth-dictionary",
        default=None,
        metavar="FILE",
        help="user/password logins the rig accepts, one user:password per line",
    )
    zs.add_argument(
        "--zenoh-allow-loop",
        default=None,
        metavar="NODE",
        help="access control: only the loop node NODE may put frames on rig/<id>/can/NODE, and "
        "nobody else may talk to the rig; NODE is identified by --zenoh-allow-cn/-user",
    )
    zs.add_argument(
        "--zenoh-allow-cn",
        action="append",
        default=[],
        metavar="CN",
        help="certificate common name of the allowed loop (repeatable; needs mTLS)",
    )
    zs.add_argument(
        "--zenoh-allow-user",
        action="append",
        default=[],
        metavar="USER",
        help="login of the allowed loop (repeatable; needs --zenoh-auth-dictionary)",
    )
    ap.add_argument(
        "--mode",
        choices=("realtime", "lockstep"),
        default="realtime",
        help="realtime: own monotonic clock; lockstep: advance exactly step_us per request",
    )
    ap.add_argument("--seed", type=int, default=0, help="seed of every random draw")
    ap.add_argument(
        "--config",
        default=None,
        metavar="FILE",
        help="TOML with [plant] [motors] [wall] [sensors.*] [faults] [watchdog] sections",
    )
    ap.add_argument(
        "--watchdog-ms",
        type=float,
        default=None,
        help="watchdog timeout [ms] (overrides the config; default 50)",
    )
    ap.add_argument(
        "--rig-id",
        default=None,
        help="rig name (zenoh key chunk rig/<id>/..., logs); overrides the config (default rig1)",
    )
    ap.add_argument(
        "--auth-key",
        default=None,
        metavar="FILE",
        help="message authentication key file (hex, mode 600), the same as the loop's: command "
        "frames must carry its MAC (drivers.secoc); default: lease session ids only",
    )
    ap.add_argument(
        "--lease-timeout-s",
        type=float,
        default=None,
        help="the lease holder loses the rig after this much silence [s] (overrides the "
        "config's lease.timeout_s; default 0.5); the outputs then go to 0 V",
    )
    ap.add_argument(
        "--rt-priority",
        type=int,
        default=0,
        metavar="N",
        help="once started and on the bus: SCHED_FIFO priority N (1..99) for every thread, memory "
        "locked, start-up objects frozen out of the garbage collector (0 = scheduling unchanged)",
    )
    ap.add_argument(
        "--cpus",
        default=None,
        metavar="LIST",
        help="CPU affinity once started, e.g. 1 or 0,1 (default: leave)",
    )
    ap.add_argument(
        "--log-level",
        default="INFO",
        choices=("DEBUG", "INFO", "WARNING", "ERROR"),
        help="stderr log level",
    )
    return ap


def _exit_now(sig) -> None:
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


def zenoh_security(args: argparse.Namespace) -> dict[str, Any]:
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


def open_bus(args: argparse.Namespace, rig_id: str):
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
        if args.connect:
            kwargs["connect"] = list(args.connect)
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


def main(argv: list[str] | None = None) -> int:
    """Console-script entry point; returns the exit status (0 on a clean stop)."""
    args = build_parser().parse_args(argv)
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
        config = load_rig_config(args.config, overrides)
    except VirtualRigConfigError as err:
        log.error("configuration refused: %s", err)
        return 2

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
    cpus = [int(c) for c in args.cpus.split(",") if c.strip()] if args.cpus else None
    log.info("real-time settings: %s", realtime_setup(args.rt_priority, cpus))

    def stop(sig) -> None:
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
