"""A foreign sender on a rig's own channel, for the attack tests (run as a process)::

    python tests/intruder.py --interface udp_multicast --channel 239.74.163.9 --port 43999 \
        --modes copy-da,maint,unicast,garbage --duration 3

Modes:

- ``copy-da``: for every AD_SAMPLE it sees, a DA_COMMAND with the sample's counter and
  ``--volts`` on both channels (as the measured injector did), under its own session id, or with
  ``--copy-session`` under the session it saw in the loop's frames;
- ``maint``: every state-changing MAINT op in turn (hold, spin, press, release, rearm,
  set_fault of each kind, clear_faults, reset_plant), every ``--maint-period-s``;
- ``unicast`` (udp_multicast): the same DA_COMMAND and a reset_plant as plain datagrams to
  127.0.0.1:<port>;
- ``garbage``: random bytes to the group (udp_multicast) or on the rig's Zenoh key.

It counts what it sent and prints one JSON line on exit (SIGTERM or ``--duration``).
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import socket
import threading
import time

import can

from drivers import protocol as p
from drivers.card import volts_to_code

STATE_CHANGING = [
    (p.MaintOp.HOLD_JOINT, 1, 1.0),
    (p.MaintOp.SPIN_JOINT, 0, 3.0),
    (p.MaintOp.PRESS_GAUGE, 0, -30.0),
    (p.MaintOp.RELEASE, 0, 0.0),
    (p.MaintOp.REARM_WATCHDOG, 0, 0.0),
    *[(p.MaintOp.SET_FAULT, int(k), 0.5 if k in (1, 3) else 1.0) for k in p.FaultKind],
    (p.MaintOp.CLEAR_FAULTS, 0, 0.0),
    (p.MaintOp.RESET_PLANT, 1, 1.0),
]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--interface", default="udp_multicast")
    ap.add_argument("--channel", required=True)
    ap.add_argument("--port", type=int, default=None)
    ap.add_argument("--connect", default=None, help="zenoh endpoint")
    ap.add_argument("--modes", default="copy-da,maint,unicast,garbage")
    ap.add_argument("--volts", type=float, default=5.0)
    ap.add_argument("--copy-session", action="store_true")
    ap.add_argument("--session", type=lambda s: int(s, 0), default=0xBEEF)
    ap.add_argument("--maint-period-s", type=float, default=0.02)
    ap.add_argument("--duration", type=float, default=60.0)
    args = ap.parse_args()
    modes = set(args.modes.split(","))
    if args.interface == "zenoh":
        bus = can.Bus(interface="zenoh", channel=args.channel, connect=args.connect,
                      node=f"intruder{os.getpid()}", close_timeout=0.8)  # fmt: skip
    else:
        bus = can.Bus(interface="udp_multicast", channel=args.channel, port=args.port, hop_limit=0)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    uni = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    uni.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)  # stays on this host
    rng = random.Random(os.getpid())
    sent = {"da": 0, "maint": 0, "unicast": 0, "garbage": 0, "samples_seen": 0}
    seen_session = 0
    code = volts_to_code(args.volts)
    next_maint = next_flood = time.monotonic()
    k = 0
    deadline = time.monotonic() + args.duration
    print("ready", flush=True)

    def session() -> int:
        return seen_session if (args.copy_session and seen_session) else args.session

    def pack(frame: p.Frame) -> bytes:
        from can.interfaces.udp_multicast.utils import pack_message

        return pack_message(p.encode(frame))

    try:
        while not stop.is_set() and time.monotonic() < deadline:
            try:
                m = bus.recv(0.002)
            except (can.CanError, ValueError):
                m = None  # its own garbage looped back
            if m is not None:
                try:
                    f = p.decode(m)
                except p.ProtocolError:
                    f = None
                if type(f) in (p.SampleRequest, p.DaCommand) and f.session != args.session:
                    seen_session = f.session
                if type(f) is p.AdSampleFrame:
                    sent["samples_seen"] += 1
                    if "copy-da" in modes:
                        bus.send(p.encode(p.DaCommand(f.counter, (code, code), 0, session())))
                        sent["da"] += 1
            now = time.monotonic()
            if "maint" in modes and now >= next_maint:
                op, index, value = STATE_CHANGING[k % len(STATE_CHANGING)]
                k += 1
                tag = k % 15 + 1
                bus.send(p.encode(p.MaintenanceRequest(op, index, value, tag, session())))
                sent["maint"] += 1
                next_maint = now + args.maint_period_s
            if now >= next_flood:
                next_flood = now + 0.005
                if "unicast" in modes and args.interface == "udp_multicast":
                    for frame in (
                        p.DaCommand(0, (code, code), 0, session()),
                        p.MaintenanceRequest(p.MaintOp.RESET_PLANT, 1, 1.0, 1, session()),
                    ):
                        uni.sendto(pack(frame), ("127.0.0.1", args.port))
                        sent["unicast"] += 1
                if "garbage" in modes:
                    junk = bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 40)))
                    if args.interface == "udp_multicast":
                        uni.sendto(junk, (args.channel, args.port))
                    else:
                        bus._pub.put(junk)  # straight onto the rig's key, not a frame
                    sent["garbage"] += 1
    finally:
        print(json.dumps(sent), flush=True)
        uni.close()
        bus.shutdown()


if __name__ == "__main__":
    main()
