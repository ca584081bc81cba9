"""The ``virtual-hw`` process: its bus (CAN through python-can, or Zenoh), real-time settings,
signals, and :func:`serve`, which runs the virtual rig's server until SIGTERM/SIGINT (outputs to
0 V, exit 0). The command line that starts it: :mod:`virtual_hw.cli`."""

from __future__ import annotations

import contextlib
import logging
import os
import sys
from typing import Any

from drivers.host.signals import SignalThread
from virtual_hw.options import Options

__all__ = [
    "ZENOH_TX_JSON5",
    "ZENOH_TX_SETTINGS",
    "open_bus",
    "realtime_setup",
    "serve",
    "zenoh_security",
]

log = logging.getLogger("virtual_hw")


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
    """``ZenohBus`` keywords from the ``--zenoh-*`` security flags (only those given);
    ``ValueError`` naming the flags for an access control that cannot work: a loop's
    certificate name or login without the loop's node (--zenoh-allow-loop), a login the
    --zenoh-auth-dictionary does not hold."""
    if (args.zenoh_allow_cn or args.zenoh_allow_user) and not args.zenoh_allow_loop:
        raise ValueError(
            "--zenoh-allow-cn / --zenoh-allow-user name the allowed loop's certificate or "
            "login: give --zenoh-allow-loop NODE too (the loop's node, rig run's "
            "backend.options node)"
        )
    if args.zenoh_allow_user and args.zenoh_auth_dictionary:
        with contextlib.suppress(OSError, UnicodeDecodeError):
            with open(args.zenoh_auth_dictionary, encoding="utf-8") as fh:
                users = {ln.split(":", 1)[0].strip() for ln in fh if ":" in ln}
            missing = [u for u in args.zenoh_allow_user if u not in users]
            if missing:
                raise ValueError(
                    f"--zenoh-allow-user {missing[0]}: no such login in "
                    f"--zenoh-auth-dictionary {args.zenoh_auth_dictionary} (its users: "
                    f"{', '.join(sorted(users)) or 'none'})"
                )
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
    from drivers import protocol as p
    from drivers.backends.carrier import (
        bus_description,
        check_carrier,
        group_only,
        host_only,
        udp_multicast_defaults,
    )

    cfg = udp_multicast_defaults(cfg)  # where it serves, said as it starts
    check_carrier(str(cfg.get("interface")), cfg.get("channel"))  # ValueError: said, exit 2

    bus = can.Bus(ignore_config=True, **host_only(cfg))
    if cfg.get("interface") == "udp_multicast":
        # unicast datagrams to the port are not frames of the bus; its own frames, looped back,
        # never reach it, its RIG_HEARTBEAT apart (10 a second): another rig's tells it that
        # two rigs answer on this bus
        group_only(bus, p.RIG_TO_LOOP_IDS - {p.RIG_HEARTBEAT_ID})
    bus.channel_info = bus_description(cfg)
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
    else:  # the bus as opened (a python-can config file, the udp_multicast defaults)
        where = str(bus.channel_info)
    lease = Lease(config.lease.timeout_s, auth)
    server = RigServer(
        rig, bus, mode=args.mode, where=where, lease=lease, yield_after_reply=args.rt_priority > 0
    )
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
        if args.rt_priority > 0:
            # the outputs are at 0 V: the teardown (bus, logging, interpreter) is no real-time
            # work, and at SCHED_FIFO it would hold the CPU the loop shares for tens of ms
            from drivers.host import realtime

            realtime.set_other(all_threads=True)
        try:
            bus.shutdown()
        except Exception:
            log.exception("bus shutdown failed")
    log.info("stopped cleanly")
    return 0
