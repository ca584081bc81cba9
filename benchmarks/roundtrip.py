#!/usr/bin/env python3
"""Round-trip benchmark: sample request -> AD sample -> DA command against ``virtual-hw``.

For each transport (python-can ``udp_multicast``, Zenoh through ``drivers.zenoh_bus``) this
measures, in the same run:

1. **baseline**: the carrier's bare ping-pong with a tiny echo peer process (one 8-byte frame
   out, one back, no protocol, no plant);
2. **rig**: the control loop's per-cycle exchange against a ``virtual-hw`` process through
   ``drivers`` (``load_backend("can", ...)``): ``request_sample`` -> ``read_sample`` (AD_SAMPLE +
   SAMPLE_META) -> ``write_da`` (DA_COMMAND), back to back, in realtime and lockstep mode;

and prints p50 / p99 [us] and the ratio to the baseline of the same transport. It measures; it
asserts nothing about speed (docs/design.md §8). Usage::

    .venv/bin/python benchmarks/roundtrip.py                      # 3000 cycles per case
    .venv/bin/python benchmarks/roundtrip.py -n 200 --transport zenoh --json out.json
"""

from __future__ import annotations

import argparse
import contextlib
import json
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from drivers.host.ports import free_tcp_endpoint
from drivers.host.processes import stop_process

#: zenoh tx queue of both ends (virtual-hw uses the same, virtual_hw.process.ZENOH_TX_JSON5)
ZENOH_TX = (
    "{transport: {link: {tx: {queue: {size: {real_time: 8}, "
    "congestion_control: {drop: {wait_before_drop: 20000}}}}}}}"
)
ECHO_REQUEST_ID = 0x100  # the ids of SAMPLE_REQUEST / AD_SAMPLE, so frame sizes match
ECHO_REPLY_ID = 0x110


# -- carriers --------------------------------------------------------------------------------------


def carrier(transport: str, name: str) -> dict:
    """Bus keywords for the loop side, and the address the peer/rig must use."""
    if transport == "udp_multicast":
        from drivers.backends.carrier import free_udp_multicast_config

        cfg = free_udp_multicast_config()
        return {"transport": transport, "bus": cfg, "channel": cfg["channel"], "port": cfg["port"]}
    ep = free_tcp_endpoint()
    return {
        "transport": transport,
        "bus": {"interface": "zenoh", "channel": name, "connect": ep, "config_json5": ZENOH_TX},
        "endpoint": ep,
        "rig_id": name,
    }


def peer_bus(c: dict):
    """The peer side of carrier ``c`` (listens for Zenoh)."""
    import can

    if c["transport"] == "zenoh":
        return can.Bus(
            interface="zenoh",
            channel=c["rig_id"],
            listen=c["endpoint"],
            node="echo",
            close_timeout=1.0,
            config_json5=ZENOH_TX,
        )
    return can.Bus(interface="udp_multicast", channel=c["channel"], port=c["port"])


# -- the echo peer (a separate process) ------------------------------------------------------------
def echo_main(cfg_json: str) -> int:
    import can

    c = json.loads(cfg_json)
    bus = peer_bus(c)
    print("ready", flush=True)
    try:
        while True:
            msg = bus.recv(1.0)
            if msg is None:
                if sys.stdin.closed:
                    break
                continue
            if msg.arbitration_id == ECHO_REQUEST_ID:
                bus.send(
                    can.Message(arbitration_id=ECHO_REPLY_ID, data=msg.data, is_extended_id=False)
                )
            elif msg.arbitration_id == 0x7FF:  # stop
                break
    finally:
        bus.shutdown()
    return 0


@contextlib.contextmanager
def process(cmd: list[str], ready: str, timeout: float = 60.0) -> Iterator[subprocess.Popen]:
    """Start ``cmd``; wait for a line containing ``ready`` on stdout or stderr; always stop it."""
    proc = subprocess.Popen(
        cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    seen = threading.Event()
    lines: list[str] = []

    def reader() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.append(line)
            if ready in line:
                seen.set()

    threading.Thread(target=reader, daemon=True).start()
    try:
        deadline = time.monotonic() + timeout
        while not seen.wait(0.1):
            if proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"{cmd[:4]} did not start:\n{''.join(lines)}")
        yield proc
    finally:
        stop_process(proc)


# -- measurements ----------------------------------------------------------------------------------
def measure_pingpong(c: dict, n: int, warmup: int) -> np.ndarray:
    import can

    cmd = [sys.executable, str(Path(__file__).resolve()), "--echo-peer", json.dumps(c)]
    with process(cmd, "ready"):
        kw = dict(c["bus"])
        bus = can.Bus(**kw, close_timeout=1.0) if c["transport"] == "zenoh" else can.Bus(**kw)
        try:
            if c["transport"] == "zenoh" and not bus.wait_for_peer(10.0):
                raise RuntimeError("echo peer not seen on zenoh")
            msg = can.Message(arbitration_id=ECHO_REQUEST_ID, data=bytes(5), is_extended_id=False)
            out = []
            for i in range(n + warmup):
                t0 = time.perf_counter_ns()
                bus.send(msg)
                while True:
                    r = bus.recv(1.0)
                    if r is None:
                        raise RuntimeError("echo peer did not answer within 1 s")
                    if r.arbitration_id == ECHO_REPLY_ID:
                        break
                if i >= warmup:
                    out.append(time.perf_counter_ns() - t0)
            with contextlib.suppress(Exception):
                bus.send(can.Message(arbitration_id=0x7FF, data=b"", is_extended_id=False))
        finally:
            bus.shutdown()
    return np.array(out) * 1e-3


def rig_args(c: dict) -> list[str]:
    if c["transport"] == "zenoh":
        return ["--transport", "zenoh", "--endpoint", c["endpoint"], "--rig-id", c["rig_id"]]
    return [
        "--transport",
        "can",
        "--can-interface",
        "udp_multicast",
        "--can-channel",
        c["channel"],
        "--can-port",
        str(c["port"]),
    ]


def measure_rig(
    c: dict, mode: str, n: int, warmup: int, period: float = 1e-3
) -> tuple[np.ndarray, int]:
    """Per-cycle times [us] and the number of missed samples (a miss is retried, not timed)."""
    from drivers.backends import load_backend
    from drivers.signals import SignalMap

    cmd = [sys.executable, "-m", "virtual_hw", *rig_args(c), "--mode", mode, "--log-level", "INFO"]
    # a watchdog that does not trip while the benchmark runs flat out
    cmd += ["--watchdog-ms", "1000"]
    with process(cmd, "serving on"):
        be = load_backend("can", **c["bus"], open_timeout_s=10.0)
        be.open()
        try:
            sm = SignalMap()
            volts = sm.torque_to_da([0.0, 0.0])
            out: list[int] = []
            misses = i = 0
            while len(out) < n:
                t0 = time.perf_counter_ns()
                be.request_sample(period)
                s = be.read_sample(0.1)
                if s is None:
                    misses += 1
                    if misses > max(10, n // 10):
                        raise RuntimeError(f"the rig keeps missing samples ({be.stats()})")
                    continue
                be.write_da(volts)
                i += 1
                if i > warmup:
                    out.append(time.perf_counter_ns() - t0)
        finally:
            be.close()
    return np.array(out) * 1e-3, misses


def stats(x: np.ndarray) -> dict:
    return {
        "n": int(x.size),
        "p50_us": float(np.percentile(x, 50)),
        "p99_us": float(np.percentile(x, 99)),
        "mean_us": float(x.mean()),
        "max_us": float(x.max()),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("-n", "--iterations", type=int, default=3000, help="measured cycles per case")
    ap.add_argument("--warmup", type=int, default=200, help="cycles discarded first")
    ap.add_argument(
        "--transport",
        action="append",
        choices=("udp_multicast", "zenoh"),
        help="transport(s) to measure (default both)",
    )
    ap.add_argument(
        "--mode",
        action="append",
        choices=("realtime", "lockstep"),
        help="virtual-hw mode(s) (default both)",
    )
    ap.add_argument("--json", default=None, help="also write the results to this JSON file")
    ap.add_argument("--echo-peer", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.echo_peer is not None:
        return echo_main(args.echo_peer)

    transports = args.transport or ["udp_multicast", "zenoh"]
    modes = args.mode or ["realtime", "lockstep"]
    results: dict = {}
    for tr in transports:
        base = stats(measure_pingpong(carrier(tr, "bench-echo"), args.iterations, args.warmup))
        results[tr] = {"pingpong": base}
        for mode in modes:
            times, misses = measure_rig(
                carrier(tr, f"bench-{mode}"), mode, args.iterations, args.warmup
            )
            rig = stats(times)
            rig["misses"] = misses
            rig["ratio_p50"] = rig["p50_us"] / base["p50_us"]
            rig["ratio_p99"] = rig["p99_us"] / base["p99_us"]
            results[tr][f"rig_{mode}"] = rig

    print(f"round trip, {args.iterations} cycles per case ({args.warmup} warm-up discarded)")
    print(
        f"{'transport':<14} {'case':<14} {'p50 us':>9} {'p99 us':>9} {'x p50':>7} {'x p99':>7}"
        "  (x = ratio to the same transport's bare ping-pong)"
    )
    for tr, cases in results.items():
        for case, r in cases.items():
            if "ratio_p50" in r:
                ratio = f"{r['ratio_p50']:7.2f} {r['ratio_p99']:7.2f}  misses {r['misses']}"
            else:
                ratio = f"{'1':>7} {'1':>7}"
            print(f"{tr:<14} {case:<14} {r['p50_us']:9.1f} {r['p99_us']:9.1f} {ratio}")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
