"""``virtual-hw``: run the virtual rig as its own process (also ``python -m virtual_hw`` and
``rig virtual-hw``).

Examples::

    virtual-hw --transport can --can-interface udp_multicast --can-channel 239.74.163.7 \\
               --can-port 43117 --mode realtime --seed 1
    virtual-hw --transport zenoh --endpoint tcp/127.0.0.1:7447 --rig-id rig1 --mode lockstep
    virtual-hw --config badly_calibrated.toml --watchdog-ms 100

The loop then talks to it with ``load_backend("can", interface="udp_multicast",
channel="239.74.163.7", port=43117)`` or ``load_backend("can", interface="zenoh", channel="rig1",
connect="tcp/127.0.0.1:7447")``. Logs go to stderr. SIGTERM or SIGINT: outputs to 0 V, exit 0.
Exit status 2 on a bad configuration or a bus that cannot be opened.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import threading
from collections.abc import Callable
from typing import Any

__all__ = ["build_parser", "main", "open_bus"]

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


_STOP_SIGNALS = {signal.SIGTERM, signal.SIGINT}


class SignalWaiter:
    """SIGTERM / SIGINT taken by a dedicated thread (``signal.sigwait``), not by a Python handler.

    The signals are blocked in every thread (call this before the bus starts its threads, which
    inherit the mask) and a daemon thread waits for them. Why: a Python-level handler runs in the
    main thread, which spends its time in ``bus.recv(timeout)``; with the Zenoh bus that is
    ``queue.SimpleQueue.get(timeout)``, and in CPython 3.11 a signal handler run during that wait
    can leave it waiting forever (negative remaining timeout = "no timeout"), so the process would
    not exit. The first signal calls :attr:`target` (the server's stop); a second one ends the
    process at once (outputs are already 0 V in the emulated card by then or moments later).
    """

    def __init__(self) -> None:
        self.received = threading.Event()
        self.target: Callable[[], None] | None = None
        signal.pthread_sigmask(signal.SIG_BLOCK, _STOP_SIGNALS)
        threading.Thread(target=self._wait, name="virtual-hw-signals", daemon=True).start()

    def _wait(self) -> None:
        while True:
            signum = signal.sigwait(_STOP_SIGNALS)
            name = signal.Signals(signum).name
            if self.received.is_set():
                log.warning("second %s: exiting now", name)
                logging.shutdown()
                os._exit(0)
            log.info("signal %s received", name)
            self.received.set()
            if self.target is not None:
                self.target()


def realtime_setup(priority: int, cpus: list[int] | None = None) -> str:
    """Real-time settings of the serving process, applied after start-up; a report, never raises.

    Only after the imports and the bus are up: a process that is SCHED_FIFO from exec on spends
    its ~1 s of imports at real-time priority, which starves every task of that priority or
    below on its CPU (another rig serving a loop) and spends the CPU's real-time budget
    (``sched_rt_runtime_us``: the kernel then runs SCHED_OTHER tasks for up to 50 ms while every
    real-time task on that CPU waits -- longer than the watchdog). Every thread gets the
    priority (a carrier's receive threads deliver the frames). ``gc.freeze()`` moves the start-up
    objects out of the collector's reach, so a collection while serving is short.
    """
    import ctypes
    import ctypes.util
    import gc

    parts = []
    if cpus:
        try:
            os.sched_setaffinity(0, set(cpus))
            parts.append(f"cpus {sorted(os.sched_getaffinity(0))}")
        except (OSError, AttributeError) as exc:
            parts.append(f"cpus {cpus}: {exc}")
    # the heavy parts first (mlockall faults every page in, collect walks the heap: ~0.1 s),
    # the real-time priority last, so they do not run at it
    if priority > 0:
        try:
            libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
            rc = libc.mlockall(1 | 2)  # MCL_CURRENT | MCL_FUTURE
            parts.append(
                "memory locked" if rc == 0 else f"mlockall: {os.strerror(ctypes.get_errno())}"
            )
        except (OSError, AttributeError) as exc:
            parts.append(f"mlockall: {exc}")
    gc.collect()
    gc.freeze()
    parts.append(f"{gc.get_freeze_count()} start-up objects frozen out of the gc")
    if priority > 0:
        if not 1 <= priority <= 99 or not hasattr(os, "sched_setscheduler"):
            parts.append(f"SCHED_FIFO {priority}: not available")
        else:
            try:
                tids = [int(t) for t in os.listdir("/proc/self/task")]
            except OSError:
                tids = [0]
            done, why = 0, ""
            for tid in tids:
                try:
                    os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
                    done += 1
                except OSError as exc:
                    why = exc.strerror or str(exc)
            parts.append(
                f"SCHED_FIFO {priority} on {done}/{len(tids)} threads"
                + (f" (not permitted: {why})" if why else "")
            )
    return "; ".join(parts)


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


def open_bus(args: argparse.Namespace, rig_id: str):
    """The python-can bus the rig serves on (``interface="zenoh"`` for the Zenoh transport)."""
    import can

    if args.transport == "zenoh":
        kwargs: dict[str, Any] = {
            "interface": "zenoh",
            "channel": rig_id,
            "listen": args.endpoint,
            "node": f"{rig_id}-rig",
            "close_timeout": 0.8,
            "config_json5": ZENOH_TX_JSON5,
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
    from drivers.backends.can_backend import host_only  # like `can`: imported when serving

    return can.Bus(ignore_config=True, **host_only(cfg))


def main(argv: list[str] | None = None) -> int:
    """Console-script entry point; returns the exit status (0 on a clean stop)."""
    args = build_parser().parse_args(argv)
    signals = SignalWaiter()
    logging.basicConfig(
        level=getattr(logging, args.log_level),
        stream=sys.stderr,
        format="%(asctime)s virtual-hw %(levelname)s %(message)s",
    )
    from virtual_hw.config import ConfigError, load_rig_config

    overrides: dict[str, Any] = {}
    if args.watchdog_ms is not None:
        overrides["watchdog.timeout_ms"] = args.watchdog_ms
    if args.rig_id is not None:
        overrides["rig_id"] = args.rig_id
    try:
        config = load_rig_config(args.config, overrides)
    except ConfigError as err:
        log.error("configuration refused: %s", err)
        return 2

    from virtual_hw.rig import VirtualRig
    from virtual_hw.server import RigServer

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
    server = RigServer(rig, bus, mode=args.mode, where=where)
    cpus = [int(c) for c in args.cpus.split(",") if c.strip()] if args.cpus else None
    log.info("real-time settings: %s", realtime_setup(args.rt_priority, cpus))
    signals.target = server.stop
    if signals.received.is_set():  # a signal before the server existed
        server.stop()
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
