"""``rig bench``'s measurements: loop timing per rate and transport through the ``rig run`` path,
against baselines measured in the same run (a bare sleep loop, the carrier's ping-pong). It
measures; nothing here asserts a speed."""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from drivers.host.ports import free_tcp_endpoint, free_tcp_port
from drivers.host.processes import ManagedProcess
from rig.connection.virtual_rig import plan_cpus
from rig.results.report import run_and_report
from rig.run.experiment import ExperimentConfig, resolve_config

#: what ``rig bench --transports`` measures: the in-process rig, and the two carriers
BENCH_TRANSPORTS = ("sim", "udp_multicast", "zenoh")
#: the shortest point [s]: its ping-pong and bare loop need cycles to measure
BENCH_MIN_DURATION_S = 0.1

_BARE_LOOP = """
import json, sys, time
import numpy as np
from drivers.host import realtime as rt
from rig.run.pacing import DeadlineClock
rate, dur, spin, lat = float(sys.argv[1]), float(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4])
report = rt.apply(cpu_latency_us=None if lat < 0 else lat)
clock = DeadlineClock(1.0 / rate, spin)
n = int(rate * dur)
lat = np.empty(n)
skipped = 0
clock.start()
for i in range(n):
    d = clock.deadline_ns()
    w = clock.wait()
    lat[i] = (w - d) * 1e-3
    skipped += clock.advance(time.perf_counter_ns())
print(json.dumps({"p50": float(np.percentile(lat, 50)), "p99": float(np.percentile(lat, 99)),
                  "ticks": n + skipped, "skipped": skipped, "rt": report}))
"""


_ECHO_PEER = """
import json, sys
import can
c = json.loads(sys.argv[1])
if c["transport"] == "zenoh":
    bus = can.Bus(interface="zenoh", channel="bench", listen=c["endpoint"], node="echo",
                  close_timeout=1.0)
else:
    bus = can.Bus(interface="udp_multicast", channel=c["channel"], port=c["port"])
print("ready", flush=True)
try:
    while True:
        m = bus.recv(1.0)
        if m is None:
            continue
        if m.arbitration_id == 0x100:
            bus.send(can.Message(arbitration_id=0x110, data=m.data, is_extended_id=False))
        elif m.arbitration_id == 0x7FF:
            break
finally:
    bus.shutdown()
"""


def _bare_sleep_loop(
    rate: float, duration_s: float, spin_us: float, cpu_latency_us: int = -1
) -> dict[str, Any]:
    """The DeadlineClock alone (same rt settings, own process): the pacing baseline."""
    args = (str(rate), str(duration_s), str(spin_us), str(cpu_latency_us))
    out = subprocess.run(
        [sys.executable, "-c", _BARE_LOOP, *args],
        capture_output=True,
        text=True,
        timeout=duration_s + 60,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def _pingpong(transport: str, n: int = 2000, cpu_latency_us: int = -1) -> dict[str, Any]:
    """The carrier's bare ping-pong with an echo process (8-byte frame out, one back) [us],
    with the CPU wake-up limit the loop holds (``timing.cpu_latency_us``, -1: none) held
    meanwhile: the baseline of a run's round trip on the same machine state."""
    from drivers.host import realtime as rt

    held = rt.hold_cpu_latency(cpu_latency_us) if cpu_latency_us >= 0 else "off"
    try:
        return {**_pingpong_held(transport, n), "cpu_latency": held}
    finally:
        rt.release_cpu_latency()


def _pingpong_held(transport: str, n: int) -> dict[str, Any]:
    import numpy as np

    if transport == "sim":
        from virtual_hw.rig import VirtualRig

        rig = VirtualRig(seed=1)
        rig.apply_da((0.0, 0.0), arm=True)
        ts = []
        for _ in range(n):
            t0 = time.perf_counter_ns()
            rig.advance(1e-3)
            rig.sample()
            ts.append(time.perf_counter_ns() - t0)
        a = np.array(ts) * 1e-3
        return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)),
                "what": "VirtualRig.advance(1 ms) + sample(), in-process"}  # fmt: skip
    import can

    if transport == "zenoh":
        c = {"transport": "zenoh", "endpoint": free_tcp_endpoint()}
    else:
        from drivers.backends.carrier import free_udp_multicast_config

        free = free_udp_multicast_config()
        c = {"transport": "udp_multicast", "channel": free["channel"], "port": free["port"]}
    peer = ManagedProcess(
        "echo", [sys.executable, "-c", _ECHO_PEER, json.dumps(c)], None, stdout=subprocess.PIPE
    )
    bus = None
    try:
        assert peer.proc.stdout is not None
        peer.proc.stdout.readline()  # "ready"
        if transport == "zenoh":
            bus = can.Bus(interface="zenoh", channel="bench", connect=c["endpoint"],
                          close_timeout=1.0)  # fmt: skip
            bus.wait_for_peer(10.0)
        else:
            bus = can.Bus(interface="udp_multicast", channel=c["channel"], port=c["port"])
        msg = can.Message(arbitration_id=0x100, data=bytes(5), is_extended_id=False)
        ts = []
        for i in range(n + 100):
            t0 = time.perf_counter_ns()
            bus.send(msg)
            while True:
                r = bus.recv(1.0)
                if r is None or r.arbitration_id == 0x110:
                    break
            if i >= 100 and r is not None:
                ts.append(time.perf_counter_ns() - t0)
        with contextlib.suppress(Exception):
            bus.send(can.Message(arbitration_id=0x7FF, data=b"", is_extended_id=False))
    finally:
        if bus is not None:
            bus.shutdown()
        peer.stop(5.0)
    a = np.array(ts) * 1e-3
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)),
            "what": f"{transport} echo process, 5-byte frame"}  # fmt: skip


def protocol_costs(n: int = 5000) -> dict[str, float]:
    """In-process cost per control cycle [us] of the protocol work on both ends (the loop's
    SAMPLE_REQUEST + DA_COMMAND, the rig's AD_SAMPLE + SAMPLE_META, each encoded, decoded and
    checked: lease, sequence, E2E CRC-8), without and with message authentication (the
    truncated HMAC-SHA256 of ``drivers.secoc``), and the CRC-8 alone (seal + check)."""
    import os

    from drivers import e2e
    from drivers import protocol as p
    from drivers.backends.session import LoopSession
    from drivers.secoc import FrameAuthenticator
    from virtual_hw.lease import Lease

    ad = p.encode_payload(p.AdSampleFrame(0, (100, 2000, 2048, 1500, 2050)))[1]

    def cycles(auth: FrameAuthenticator | None) -> float:
        loop = LoopSession(session=0x2A2A, auth=auth)
        lease = Lease(60.0, auth)
        t0 = time.perf_counter()
        for i in range(n):
            req = loop.encode(loop.request(0.001))
            fr = p.decode(req)
            lease.admit_request(fr, req.data)
            meta = p.encode_payload(p.SampleMeta(fr.counter, 0, i * 1000 % p.HW_TIME_MODULO))[1]
            meta = e2e.seal_sample_meta(ad, meta, loop.session)
            a_frame = p.decode_payload(p.AD_SAMPLE_ID, ad)
            a_frame = p.AdSampleFrame(fr.counter, a_frame.codes)
            ad_i = p.encode_payload(a_frame)[1]
            meta = e2e.seal_sample_meta(ad_i, meta, loop.session)
            loop.feed(a_frame, data=ad_i)
            loop.feed(p.decode_payload(p.SAMPLE_META_ID, meta), data=meta)
            cmd = loop.encode(loop.da_command((0.5, -0.5)))
            lease.admit_command(p.decode(cmd), cmd.data)
        return (time.perf_counter() - t0) / n * 1e6

    plain = cycles(None)
    secoc = cycles(FrameAuthenticator(os.urandom(16)))
    meta0 = p.encode_payload(p.SampleMeta(3, 0, 12345))[1]
    t0 = time.perf_counter()
    for _ in range(n):
        sealed = e2e.seal_sample_meta(ad, meta0, 0x2A2A)
        e2e.sample_crc(ad, sealed, 0x2A2A)
    crc = (time.perf_counter() - t0) / n * 1e6
    return {"cycle_plain_us": plain, "cycle_secoc_us": secoc, "secoc_us": secoc - plain,
            "e2e_crc_us": crc}  # fmt: skip


def _bench_point(
    transport: str,
    rate: float,
    duration_s: float,
    out_dir: Path,
    logger: str = "process",
    auth_key: Path | None = None,
    live_view: bool = False,
) -> dict[str, Any]:
    """One loop-timing point: the real ``rig run`` path (loop process, logger, virtual rig
    process in real time), holding a point in free space; with ``auth_key``, message
    authentication on (loop and rig); with ``live_view``, the Foxglove live view on
    (:mod:`rig.run.live_view`) and a client subscribed to every channel for the whole run."""
    sets = [
        "telemetry.enabled=false",
        "trajectory.kind=hold",
        "x1=-0.07",
        "x2=-0.21",
        "max_missed=1000000",
        f"timing.logger={logger}",
    ]
    if auth_key is not None:
        sets.append(f"backend.auth_key_file={str(auth_key)!r}")
    opts: dict[str, Any] = {"rate": rate, "duration": duration_s, "mode": "realtime"}
    if transport == "sim":
        opts["backend"] = "sim"
        sets.append("timing.pacing=realtime")
    elif transport == "zenoh":
        opts["transport"] = "zenoh"
    cfg = resolve_config(None, sets, **opts)
    name = f"{transport}-{rate:g}Hz-{logger}" + ("-secoc" if auth_key else "")
    received: dict[str, Any] = {}
    if live_view:
        port = free_tcp_port()
        sets += ["foxglove.enabled=true", f"foxglove.port={port}"]
        cfg = resolve_config(None, sets, **opts)
        name += "-foxglove"
        done = threading.Event()
        rt_cpus = plan_cpus(cfg).timing.cpus  # the loop's CPU (this pid's plan, as rig run's)
        client = threading.Thread(
            target=_live_client,
            args=(f"ws://127.0.0.1:{port}", done, received, rt_cpus),
            daemon=True,
        )
        client.start()
    try:
        m = run_and_report(cfg, out_dir / name, status=False, figures=False)
    finally:
        if live_view:
            done.set()
            client.join(10)
    if m.get("stop_reason") == "signal":  # Ctrl-C stopped this point's run: the bench ends
        raise KeyboardInterrupt(f"{name}: {m.get('stop_message') or 'signal'}")
    from rig.run.runlog_reader import read_run

    cols = read_run(out_dir / name).columns
    import numpy as np

    valid = cols["valid"] > 0
    rtt = cols["timing.rtt_us"][valid]
    cyc = cols["timing.cycle_us"][valid]
    ticks = m.get("cycles", 0) + (m.get("missed_samples") or 0) + (m.get("deadline_misses") or 0)
    return {
        "transport": transport,
        "logger": logger + ("+mac" if auth_key else "") + ("+fox" if live_view else ""),
        "rate_hz": rate,
        "achieved_hz": m.get("cycles", 0) / duration_s if duration_s else None,
        "lateness_p50_us": m.get("lateness_p50_us"),
        "lateness_p99_us": m.get("lateness_p99_us"),
        "miss_rate": ((m.get("missed_samples") or 0) + (m.get("deadline_misses") or 0))
        / max(1, ticks),
        "deadline_misses": m.get("deadline_misses"),
        "missed_samples": m.get("missed_samples"),
        "compute_p99_us": m.get("compute_p99_us"),
        "cycle_p99_us": float(np.percentile(cyc, 99)) if cyc.size else None,
        "rtt_p50_us": float(np.percentile(rtt, 50)) if rtt.size else None,
        "rtt_p99_us": float(np.percentile(rtt, 99)) if rtt.size else None,
        "stop_reason": m.get("stop_reason"),
        **({"live_messages": sum(received.get("counts", {}).values())} if live_view else {}),
        **({"live_error": received["error"]} if "error" in received else {}),
    }


def _live_client(url: str, done: threading.Event, out: dict[str, Any], rt_cpus: list[int]) -> None:
    """A Foxglove client of the live view for a bench point (a thread, moved off the loop's
    CPUs ``rt_cpus`` as rig run moves itself, so it loads the machine as a viewer beside the
    rig would): connects (retrying until the run has started its server), subscribes to every
    channel, receives until the server closes or ``done``; ``out["counts"]`` the messages per
    topic, ``out["error"]`` what went wrong."""
    from rig.connection.virtual_rig import keep_off_cpus
    from rig.run.live_view import LiveViewClient

    if rt_cpus:
        keep_off_cpus(rt_cpus)  # this thread only (Linux affinity is per thread)

    try:
        client = LiveViewClient(url, timeout_s=60.0)
    except Exception as exc:
        out["error"] = f"{type(exc).__name__}: {exc}"
        return
    try:
        client.wait_for_channels({"/rig/cycle"}, timeout_s=30.0)
        client.subscribe()
        while not done.is_set():
            try:
                client.receive(0.5)
            except TimeoutError:
                continue
    except Exception as exc:  # the server closed at the end of the run
        if not done.is_set() and "counts" not in out and not client.counts:
            out["error"] = f"{type(exc).__name__}: {exc}"
    finally:
        out["counts"] = dict(client.counts)
        client.close()


def _failed(p: dict[str, Any]) -> bool:
    return (
        p["stop_reason"] != "end"
        or p["miss_rate"] > 0.05
        or (p["achieved_hz"] or 0) < 0.95 * p["rate_hz"]
    )


def _rate_list(rates: list[float], max_rate: float) -> list[float]:
    """The rates a transport is measured at: the given ones, then doubling up to ``max_rate``."""
    out = sorted(set(rates))
    r = out[-1]
    while r * 2 <= max_rate:
        r *= 2
        out.append(r)
    return out


def _plan(
    rates: list[float],
    transports: list[str],
    max_rate: float,
    thread_logger_at: tuple[float, ...],
    secoc_at: tuple[float, ...],
    live_view_at: tuple[float, ...] = (),
) -> dict[str, int]:
    """How many measurements ``run_bench`` makes at most, per transport (its ping-pong, the bare
    sleep loops it is the first to need, its loop points and their variants: logger thread,
    authentication, live view) and ``""`` (the protocol costs): the progress bar's total."""
    plan: dict[str, int] = {"": 1}
    bare: set[float] = set()
    for tr in transports:
        rl = _rate_list(rates, max_rate)
        n = 1 + len(rl) + len(set(rl) - bare)
        bare |= set(rl)
        n += sum(1 for r in rl if tr == "udp_multicast" and r in thread_logger_at)
        n += sum(1 for r in rl if tr != "sim" and r in secoc_at)
        n += sum(1 for r in rl if r in live_view_at)
        plan[tr] = n
    return plan


def run_bench(
    rates: list[float],
    transports: list[str],
    *,
    duration_s: float = 3.0,
    max_rate: float = 16000.0,
    console: Any = None,
    thread_logger_at: tuple[float, ...] = (1000.0,),
    secoc_at: tuple[float, ...] = (1000.0,),
    out_dir: Path | None = None,
    live_view_at: tuple[float, ...] = (1000.0,),
    progress: Callable[[int, int, str], None] | None = None,
) -> dict[str, Any]:
    """Loop timing per transport and rate (doubling past the list until it fails), with the
    bare sleep loop and each transport's bare ping-pong measured in the same run; at
    ``secoc_at`` also with message authentication on; at ``live_view_at`` also with the
    Foxglove live view serving a subscribed client; and the protocol's own cost per cycle.

    ``progress(done, total, description)`` is called before each measurement (``description``
    says what runs now) and once at the end; ``total`` counts the measurements planned (every
    doubled rate up to ``max_rate``) and shrinks when a transport stops doubling early."""
    say = (lambda s: console.print(s, highlight=False)) if console is not None else (lambda s: None)
    plan = _plan(rates, transports, max_rate, thread_logger_at, secoc_at, live_view_at)
    done, total = 0, sum(plan.values())

    def step(what: str) -> None:
        nonlocal done, total
        total = max(total, done + 1)  # a bare loop first needed by a later transport
        if progress is not None:
            progress(done, total, what)
        done += 1

    work = Path(out_dir) if out_dir else Path(tempfile.mkdtemp(prefix="rig-bench-"))
    timing = ExperimentConfig().timing
    spin, latency = timing.spin_us, timing.cpu_latency_us
    points: list[dict[str, Any]] = []
    bare: dict[float, dict[str, Any]] = {}
    ping: dict[str, dict[str, Any]] = {}
    say("protocol cost per cycle (encode, decode, lease, E2E CRC; with and without MAC) ...")
    step("protocol cost per cycle")
    costs = protocol_costs()
    key = work / "bench.key"
    key.write_text(os.urandom(16).hex() + "\n")
    key.chmod(0o600)
    try:
        for tr in transports:
            say(f"[bold]{tr}[/]: bare ping-pong ...")
            step(f"{tr}: bare ping-pong")
            ping[tr] = _pingpong(tr, cpu_latency_us=latency)
            left = plan[tr] - 1  # this transport's measurements still to come
            for rate in _rate_list(rates, max_rate):
                if rate not in bare:
                    say(f"bare sleep loop at {rate:g} Hz ...")
                    step(f"bare sleep loop at {rate:g} Hz")
                    left -= 1
                    bare[rate] = _bare_sleep_loop(rate, duration_s, spin, latency)
                say(f"{tr} loop at {rate:g} Hz ...")
                step(f"{tr} loop at {rate:g} Hz")
                left -= 1
                try:
                    pt = _bench_point(tr, rate, duration_s, work)
                except Exception as exc:  # a point that cannot run at all is a failed point
                    pt = {"transport": tr, "logger": "process", "rate_hz": rate, "achieved_hz": 0.0,
                          "lateness_p50_us": None, "lateness_p99_us": None, "miss_rate": 1.0,
                          "deadline_misses": None, "missed_samples": None, "compute_p99_us": None,
                          "cycle_p99_us": None, "rtt_p50_us": None, "rtt_p99_us": None,
                          "stop_reason": f"error: {type(exc).__name__}: {exc}"}  # fmt: skip
                points.append(pt)
                if tr == "udp_multicast" and rate in thread_logger_at:
                    say(f"{tr} loop at {rate:g} Hz, logger thread in the loop process ...")
                    step(f"{tr} loop at {rate:g} Hz, logger thread")
                    left -= 1
                    points.append(_bench_point(tr, rate, duration_s, work, logger="thread"))
                if tr != "sim" and rate in secoc_at:
                    say(f"{tr} loop at {rate:g} Hz, message authentication on ...")
                    step(f"{tr} loop at {rate:g} Hz, authentication on")
                    left -= 1
                    points.append(_bench_point(tr, rate, duration_s, work, auth_key=key))
                if rate in live_view_at:
                    say(f"{tr} loop at {rate:g} Hz, Foxglove live view on, a client subscribed ...")
                    step(f"{tr} loop at {rate:g} Hz, Foxglove live view")
                    left -= 1
                    points.append(_bench_point(tr, rate, duration_s, work, live_view=True))
                if rate > max(rates) and _failed(pt):
                    total -= left  # the doubling stops here: what was planned past it is not run
                    break
    finally:  # the points are read: a temporary work dir goes (after Ctrl-C too)
        if out_dir is None:
            import shutil

            shutil.rmtree(work, ignore_errors=True)
    for p in points:
        b = bare[p["rate_hz"]]
        pp = ping[p["transport"]]
        p["bare_lateness_p50_us"] = b["p50"]
        p["bare_lateness_p99_us"] = b["p99"]
        # the loop's wake-up lateness beyond the bare loop's [us] (not a ratio: the bare loop's
        # p99 is often a fraction of a microsecond, which makes any ratio to it meaningless)
        lat99 = p["lateness_p99_us"]
        p["lateness_p99_over_bare_us"] = None if lat99 is None else lat99 - b["p99"]
        p["pingpong_p50_us"] = pp["p50"]
        p["ratio_rtt_p50"] = (p["rtt_p50_us"] or 0) / pp["p50"] if pp["p50"] else None
        p["failed"] = _failed(p)
    if progress is not None:
        progress(total, total, "done")
    table = format_bench(points, bare, ping, costs)
    return {"points": points, "bare_sleep": bare, "pingpong": ping, "protocol": costs,
            "table": table, "work_dir": str(out_dir) if out_dir else None}  # fmt: skip


def format_bench(
    points: list[dict[str, Any]], bare: dict, ping: dict, costs: dict | None = None
) -> str:
    def f(v: Any, fmt: str = ".0f") -> str:
        return "-" if v is None else format(v, fmt)

    head = (
        f"{'transport':<14}{'logger':<16}{'rate':>7}{'achieved':>10}{'lat p50':>9}{'lat p99':>9}"
        f"{'miss %':>8}{'comp p99':>9}{'rtt p50':>9}{'rtt p99':>9}"
        f"{'lat99-bare':>11}{'rtt50/ping':>11}  result"
    )
    lines = ["loop timing (us; realtime pacing; rig run's process model)", head, "-" * len(head)]
    for p in points:
        lines.append(
            f"{p['transport']:<14}{p['logger']:<16}{p['rate_hz']:>7.0f}"
            f"{f(p['achieved_hz'], '.1f'):>10}"
            f"{f(p['lateness_p50_us'], '.1f'):>9}{f(p['lateness_p99_us'], '.1f'):>9}"
            f"{100 * p['miss_rate']:>8.2f}{f(p['compute_p99_us']):>9}{f(p['rtt_p50_us']):>9}"
            f"{f(p['rtt_p99_us']):>9}{f(p['lateness_p99_over_bare_us'], '.1f'):>11}"
            f"{f(p['ratio_rtt_p50'], '.2f'):>11}  {'FAIL' if p['failed'] else 'ok'}"
            f"{'' if p['stop_reason'] == 'end' else ' (' + str(p['stop_reason']) + ')'}"
        )
    lines.append("")
    lines.append("baselines measured in the same run:")
    for rate, b in sorted(bare.items()):
        lines.append(
            f"  bare sleep loop {rate:>7.0f} Hz: lateness p50 {b['p50']:.1f} us, "
            f"p99 {b['p99']:.1f} us, skipped {b['skipped']}/{b['ticks']}"
        )
    for tr, pp in ping.items():
        lines.append(
            f"  ping-pong {tr:<14}: p50 {pp['p50']:.0f} us, p99 {pp['p99']:.0f} us ({pp['what']})"
        )
    if costs:
        lines.append(
            f"  protocol per cycle, both ends in-process: {costs['cycle_plain_us']:.1f} us; "
            f"with message authentication {costs['cycle_secoc_us']:.1f} us "
            f"(+{costs['secoc_us']:.1f} us); E2E CRC-8 seal + check {costs['e2e_crc_us']:.1f} us"
        )
    fox = [p for p in points if p["logger"].endswith("+fox")]
    if fox:
        lines.append("")
        lines.append("Foxglove live view (rig run --foxglove, a client on every channel):")
    plain = {(q["transport"], q["rate_hz"]): q for q in points if q["logger"] == "process"}
    for p in fox:
        b = plain.get((p["transport"], p["rate_hz"]))
        if b is None:
            continue
        lines.append(
            f"  {p['transport']} {p['rate_hz']:g} Hz: compute p99 {f(b['compute_p99_us'])} -> "
            f"{f(p['compute_p99_us'])} us, lateness p99 {f(b['lateness_p99_us'])} -> "
            f"{f(p['lateness_p99_us'])} us, misses {100 * b['miss_rate']:.2f} -> "
            f"{100 * p['miss_rate']:.2f} %; {p.get('live_messages', 0)} messages received"
            + (f" ({p['live_error']})" if p.get("live_error") else "")
        )
    return "\n".join(lines)
