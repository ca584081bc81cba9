#!/usr/bin/env python3
"""What one datagram costs the sender on python-can's ``udp_multicast``, by number of receivers.

The kernel delivers a multicast datagram to every socket of the group on this host inside the
sender's ``sendto`` (its own socket included: multicast loopback), so the cost of a frame grows
with the bus's nodes. A rig run has two (the loop and the virtual rig) and sends four frames a
cycle (SAMPLE_REQUEST, AD_SAMPLE, SAMPLE_META, DA_COMMAND), each received twice. This measures
``bus.send`` of one 8-byte frame with 0, 1 and 2 other receiver processes (each blocked in
``recv`` as a rig or a loop is), a frame every millisecond, and prints p50 / p90 / p99 [us]. It
measures; it asserts nothing about speed (docs/design.md §8). Usage::

    .venv/bin/python benchmarks/udp_multicast_send.py            # 3000 frames per case
    .venv/bin/python benchmarks/udp_multicast_send.py -n 300 --receivers 0,1
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

import can
import numpy as np

from drivers.backends.can_backend import open_bus
from drivers.backends.carrier import free_udp_multicast_config
from drivers.host.processes import stop_process

ROOT = Path(__file__).resolve().parents[1]

_RECEIVER = """
import sys
from drivers.backends.can_backend import open_bus
bus = open_bus(interface="udp_multicast", channel=sys.argv[1], port=int(sys.argv[2]))
print("ready", flush=True)
try:
    while True:
        bus.recv(1.0)
finally:
    bus.shutdown()
"""


def send_costs(receivers: int, n: int, period_s: float = 1e-3) -> np.ndarray:
    """``bus.send`` times [us] of ``n`` frames with ``receivers`` other processes on the group."""
    cfg = free_udp_multicast_config()
    peers = [
        subprocess.Popen(
            [sys.executable, "-c", _RECEIVER, cfg["channel"], str(cfg["port"])],
            stdout=subprocess.PIPE,
            text=True,
            cwd=ROOT,
        )
        for _ in range(receivers)
    ]
    bus = None
    try:
        for peer in peers:
            if peer.stdout is None or peer.stdout.readline().strip() != "ready":
                raise RuntimeError("a receiver process did not start")
        bus = open_bus(interface="udp_multicast", channel=cfg["channel"], port=cfg["port"])
        msg = can.Message(arbitration_id=0x110, data=bytes(8), is_extended_id=False)
        out = np.empty(n)
        for i in range(n):
            t0 = time.perf_counter_ns()
            bus.send(msg)
            out[i] = (time.perf_counter_ns() - t0) * 1e-3
            while bus.recv(0.0) is not None:  # this socket's own copy
                pass
            time.sleep(period_s)
        return out
    finally:
        if bus is not None:
            bus.shutdown()
        for peer in peers:
            stop_process(peer, timeout_s=2.0)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("-n", type=int, default=3000, help="frames per case (default 3000)")
    ap.add_argument(
        "--receivers", default="0,1,2", help="numbers of other receiver processes (default 0,1,2)"
    )
    args = ap.parse_args(argv)
    print("udp_multicast bus.send of one 8-byte frame, a frame every 1 ms [us]")
    print(f"{'receivers':>9} {'p50':>8} {'p90':>8} {'p99':>8}")
    for r in (int(x) for x in args.receivers.split(",")):
        p50, p90, p99 = np.percentile(send_costs(r, args.n), [50, 90, 99])
        print(f"{r:>9} {p50:8.1f} {p90:8.1f} {p99:8.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
