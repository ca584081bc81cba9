"""A scripted rig peer for the drivers tests: answers the wire protocol on a python-can bus.

Not a model of the arm (that is ``virtual_hw``): it echoes counters, returns deterministic codes,
holds DA commands and answers maintenance requests, and lets a test script misbehaviour through
``ScriptedRig.script``. Run as a process (for udp_multicast tests)::

    python tests/drivers_peer.py --interface udp_multicast --channel 239.74.163.9 --port 43999
"""

from __future__ import annotations

import argparse
import signal
import threading
from collections.abc import Callable

import can

from drivers import e2e
from drivers import protocol as p


def codes_for(counter: int, seq: int) -> tuple[int, int, int, int, int]:
    """Deterministic AD codes of a sample (channel i: 1000*i + seq mod 1000)."""
    return tuple((1000 * i + seq) % 4096 for i in range(5))  # type: ignore[return-value]


class ScriptedRig:
    """Answers SAMPLE_REQUEST with AD_SAMPLE + SAMPLE_META, holds DA_COMMAND, replies to
    MAINT_REQUEST. ``script(request) -> list[frame] | None`` replaces the normal reply."""

    def __init__(self, bus: can.BusABC, lockstep: bool = False, heartbeat: bool = True) -> None:
        self.bus = bus
        self.lockstep = lockstep
        self.heartbeat = heartbeat
        self.script: Callable[[p.SampleRequest, list[p.Frame]], list[p.Frame] | None] | None = None
        self.seq = 0
        self.time_us = 0
        self.da_codes = (p.CODE_MAX // 2 + 1, p.CODE_MAX // 2 + 1)
        self.da_flags: list[int] = []
        self.requests: list[p.SampleRequest] = []
        self.maint: list[p.MaintenanceRequest] = []
        self.rx_errors = 0
        self.other = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def reply(self, req: p.SampleRequest) -> list[p.Frame]:
        self.time_us = (self.time_us + max(req.step_us, 1)) % p.HW_TIME_MODULO
        status = p.StatusFlag.LOCKSTEP if self.lockstep else 0
        frames: list[p.Frame] = [
            p.AdSampleFrame(req.counter, codes_for(req.counter, self.seq)),
            p.SampleMeta(req.counter, int(status), self.time_us, self.rx_errors % 64),
        ]
        self.seq += 1
        return frames

    def handle(self, msg: can.Message) -> None:
        try:
            frame = p.decode(msg)
        except p.ProtocolError:
            self.rx_errors += 1
            return
        if isinstance(frame, p.SampleRequest):
            self.requests.append(frame)
            normal = self.reply(frame)
            out = self.script(frame, normal) if self.script else None
            for m in encode_sealed(normal if out is None else out, frame.session):
                self.bus.send(m)
        elif isinstance(frame, p.DaCommand):
            self.da_codes = frame.codes
            self.da_flags.append(frame.flags)
        elif isinstance(frame, p.MaintenanceRequest):
            self.maint.append(frame)
            if frame.op == p.MaintOp.READ_DA:
                value, status = p_code_volts(self.da_codes[frame.index % 2]), p.MaintStatus.OK
            elif frame.op == p.MaintOp.PRESS_GAUGE and abs(frame.value) > 1000:
                value, status = 0.0, p.MaintStatus.BAD_VALUE
            else:
                value, status = frame.value + frame.index, p.MaintStatus.OK
            rep = p.MaintenanceReply(frame.op, frame.index, int(status), value, frame.tag)
            self.bus.send(p.encode(rep))
        else:
            self.other += 1

    def run(self) -> None:
        hb = 0
        while not self._stop.is_set():
            msg = self.bus.recv(0.05)
            if msg is not None:
                self.handle(msg)
            elif self.heartbeat:
                hb = (hb + 1) & 0xF
                self.bus.send(p.encode(p.Heartbeat(hb, p.HeartbeatState.RUNNING, "rig")))

    def start(self) -> ScriptedRig:
        self._thread = threading.Thread(target=self.run, name="scripted-rig", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5)


def encode_sealed(frames: list[p.Frame | can.Message], session: int) -> list[can.Message]:
    """Encode ``frames`` (Messages pass as they are); a SampleMeta gets the E2E CRC of the pair
    with the AdSampleFrame of its counter in the list (as a rig sends it, the reply to a request
    of lease ``session``), in any order."""
    ads = {f.counter: p.encode_payload(f)[1] for f in frames if isinstance(f, p.AdSampleFrame)}
    out: list[can.Message] = []
    for f in frames:
        if isinstance(f, can.Message):
            out.append(f)
            continue
        m = p.encode(f)
        if isinstance(f, p.SampleMeta) and f.counter in ads and f.crc == 0:
            m.data = bytearray(e2e.seal_sample_meta(ads[f.counter], m.data, session))
        out.append(m)
    return out


def p_code_volts(code: int) -> float:
    from drivers.card import code_to_volts

    return code_to_volts(code)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--interface", default="udp_multicast")
    ap.add_argument("--channel", required=True)
    ap.add_argument("--port", type=int, default=None)
    ap.add_argument("--lockstep", action="store_true")
    args = ap.parse_args()
    kw = {"port": args.port} if args.port else {}
    bus = can.Bus(interface=args.interface, channel=args.channel, **kw)
    rig = ScriptedRig(bus, lockstep=args.lockstep)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    rig.start()
    print("ready", flush=True)
    stop.wait()
    rig.stop()
    bus.shutdown()


if __name__ == "__main__":
    main()
