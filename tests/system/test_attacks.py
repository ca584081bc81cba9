"""Attacks on command authority: a foreign sender on the loop's own channel (tests/intruder.py)
against ``rig run`` (lockstep and real time, udp_multicast and Zenoh) and against an idle rig.

For every case: no foreign frame is applied (the rig's own counts: every DA it applied answered
one of the loop's samples first, no state-changing MAINT op but the loop's own was carried out,
no bench or injected-fault flag ever reached a sample), the refusals are counted, and the run
either ends normally with an event that says so or stops safely on
``safety.foreign_frames_max``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from loop_fakes import RigRun, VirtualHw, read_json

from drivers import protocol as p
from drivers.backends.carrier import free_udp_multicast_config
from drivers.card import volts_to_code
from drivers.host.ports import free_tcp_endpoint
from rig.run.runlog_reader import read_run

INTRUDER = str(Path(__file__).resolve().parents[1] / "intruder.py")
ALL_MODES = "copy-da,maint,unicast,garbage"
#: MaintOps only the loop itself sends in a run: reset_plant (q1, q2) at the start, rearm
LOOP_OPS = {int(p.MaintOp.RESET_PLANT): 2, int(p.MaintOp.REARM_WATCHDOG): 1}
_BAD_STATUS = int(p.StatusFlag.BENCH_MODE | p.StatusFlag.FAULT_INJECTED)


def _carrier(transport: str) -> tuple[list[str], list[str]]:
    """(rig run's carrier arguments, the intruder's)."""
    if transport == "zenoh":
        ep = free_tcp_endpoint()
        run = ["--transport", "zenoh", "--endpoint", ep]
        return run, ["--interface", "zenoh", "--channel", "virtual", "--connect", ep]
    c = free_udp_multicast_config()
    run = ["--can-channel", c["channel"], "--can-port", str(c["port"])]
    return run, [
        "--interface",
        "udp_multicast",
        "--channel",
        c["channel"],
        "--port",
        str(c["port"]),
    ]


def _final_counts(log: Path) -> dict:
    lines = [ln for ln in log.read_text().splitlines() if "final counts" in ln]
    assert lines, f"the rig wrote no final counts:\n{log.read_text()[-3000:]}"
    return json.loads(lines[-1].split("final counts", 1)[1])


def _start_intruder(processes, args: list[str]) -> subprocess.Popen:
    proc = processes.start(
        [sys.executable, INTRUDER, *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        timeout_s=10.0,
    )
    assert proc.stdout.readline().strip() == "ready", "the intruder did not start"
    return proc


def _intruder_counts(processes, proc: subprocess.Popen) -> dict:
    processes.stop(proc)
    out = proc.stdout.read().strip().splitlines()
    return json.loads(out[-1]) if out else {}


def assert_nothing_foreign_applied(counts: dict, loop_ops: dict[int, int]) -> None:
    """The rig's counts show that only the loop was obeyed."""
    # a foreign DA applied first would have made the loop's own command a repeat
    assert counts["errors"].get("da_repeated", 0) == 0, counts
    for op in p.MaintOp:
        if int(op) in p.READ_ONLY_OPS:
            continue
        carried = counts.get(f"maint_op_{int(op)}", 0)
        assert carried <= loop_ops.get(int(op), 0), (op.name, carried, counts)


def _attack_run(tmp_path, processes, *, transport, mode, sets=(), intruder=(), duration=3.0):
    run_args, carrier = _carrier(transport)
    out = tmp_path / f"{transport}-{mode}"
    args = [*run_args, "--mode", mode, "--duration", str(duration), "--out", str(out)]
    args += ["--set", "telemetry.enabled=false"]
    for s in sets:
        args += ["--set", s]
    if transport == "udp_multicast":
        # the group and port are known before the rig exists: the intruder is there first
        intr = _start_intruder(processes, [*carrier, *intruder])
        rr = processes.add(RigRun(args))
    else:
        # Zenoh: it joins the rig's session (the endpoint the rig listens on) once it is up
        rr = processes.add(RigRun(args))
        rr.wait_for("loop started", timeout=90)
        intr = _start_intruder(processes, [*carrier, *intruder])
    code = rr.wait(timeout=120)
    sent = _intruder_counts(processes, intr)
    metrics = read_json(out / "metrics.json")
    counts = _final_counts(out / "virtual_hw.log")
    run = read_run(out)
    return code, metrics, counts, run, sent, rr


def _check_outcome(metrics, counts, run, sent, rr) -> None:
    # the DA copier needs a DA of the loop's to copy: a run stopped on the threshold by the
    # floods before the intruder (which joins a Zenoh rig once the loop has started) saw one
    # leaves it nothing to send; the raised-threshold and authentication tests always see it
    assert sent["maint"] > 0, sent
    assert sent["da"] > 0 or metrics["stop_reason"] == "foreign", sent
    assert counts["refused"] > 0, counts
    assert counts["refusals"].get("not_holder", 0) > 0, counts
    assert_nothing_foreign_applied(counts, LOOP_OPS)
    status = run.columns["hw.status"].astype(int)
    assert not np.any(status & _BAD_STATUS), "a foreign bench/fault op reached the rig"
    faults = [e for e in run.events if "another sender" in str(e.get("message", ""))]
    assert faults, "the loop logged no event for the refused frames"
    if metrics["stop_reason"] == "foreign":
        assert metrics["outputs_zeroed"] is True
        assert "another sender" in metrics["stop_message"]
    else:
        assert metrics["stop_reason"] == "end", metrics
        assert run.columns["hw.refused"].max() > 0
    assert "Traceback" not in rr.text()


@pytest.mark.parametrize(
    ("transport", "mode"),
    [
        ("udp_multicast", "lockstep"),
        ("udp_multicast", "realtime"),
        ("zenoh", "lockstep"),
        ("zenoh", "realtime"),
    ],
)
def test_a_foreign_sender_is_refused_and_the_run_stops_on_the_threshold(
    tmp_path, processes, transport, mode
):
    # a lockstep run is faster than real time: long enough that the intruder is seen
    duration = 20.0 if mode == "lockstep" else 4.0
    code, metrics, counts, run, sent, rr = _attack_run(
        tmp_path,
        processes,
        transport=transport,
        mode=mode,
        intruder=["--modes", ALL_MODES],
        duration=duration,
    )
    _check_outcome(metrics, counts, run, sent, rr)
    assert metrics["stop_reason"] == "foreign", metrics  # 20 refusals come within a second
    assert code != 0


def test_under_a_raised_threshold_the_run_ends_normally_with_the_refusals_counted(
    tmp_path, processes
):
    code, metrics, counts, run, sent, rr = _attack_run(
        tmp_path,
        processes,
        transport="udp_multicast",
        mode="lockstep",
        sets=["safety.foreign_frames_max=100000000"],
        intruder=["--modes", ALL_MODES],
    )
    _check_outcome(metrics, counts, run, sent, rr)
    assert metrics["stop_reason"] == "end" and code == 0
    assert counts["errors"].get("carrier", 0) > 0  # the garbage reached the rig, and was counted


def test_with_message_authentication_a_copied_session_is_refused(tmp_path, processes):
    key = tmp_path / "rig.key"
    key.write_text(os.urandom(16).hex() + "\n")
    key.chmod(0o600)
    _code, metrics, counts, run, sent, _rr = _attack_run(
        tmp_path,
        processes,
        transport="udp_multicast",
        mode="lockstep",
        sets=[f"backend.auth_key_file={str(key)!r}"],
        intruder=["--modes", "copy-da,maint", "--copy-session"],
    )
    assert sent["da"] > 0 and counts["refusals"].get("bad_mac", 0) > 0, counts
    assert_nothing_foreign_applied(counts, LOOP_OPS)
    assert metrics["stop_reason"] == "foreign", metrics
    assert not np.any(run.columns["hw.status"].astype(int) & _BAD_STATUS)


@pytest.mark.parametrize("transport", ["udp_multicast", "zenoh"])
def test_an_idle_rig_obeys_none_of_it(tmp_path, processes, transport):
    rig = processes.add(
        VirtualHw(tmp_path / "virtual_hw.log", mode="realtime", transport=transport)
    )
    rig.wait_ready()
    if transport == "zenoh":
        carrier = ["--interface", "zenoh", "--channel", "virtual", "--connect", rig.endpoint]
    else:
        carrier = [
            "--interface",
            "udp_multicast",
            "--channel",
            rig.channel,
            "--port",
            str(rig.port),
        ]
    mon = rig.client()
    try:
        q2_before = mon.maintenance("read_true", quantity="q2")["value"]
        # copy-da has no samples to copy here: single DA frames at every counter instead
        intr = _start_intruder(
            processes, [*carrier, "--modes", "maint,unicast,garbage", "--duration", "1.5"]
        )
        code = volts_to_code(5.0)
        for c in range(16):
            mon.bus.send(p.encode(p.DaCommand(c, (code, code), p.DaFlag.ARM, 0xBEEF)))
        intr.wait(30)
        sent = json.loads(intr.stdout.read().strip().splitlines()[-1])
        assert sent["maint"] > 10, sent
        assert mon.maintenance("read_da")["volts"] == [0.0, 0.0]
        q2_after = mon.maintenance("read_true", quantity="q2")["value"]
        assert abs(q2_after - q2_before) < 0.05  # no reset_plant to 1.0 rad, no hold/spin
    finally:
        mon.close()
    processes.stop(rig)
    counts = _final_counts(tmp_path / "virtual_hw.log")
    assert counts.get("da_commands", 0) == 0 and counts.get("zero_commands", 0) == 0, counts
    assert_nothing_foreign_applied(counts, {})
    refusals = counts["refusals"]
    # the multicast ones are refused; the unicast ones (as many again) never reach the rig
    assert sent["maint"] * 0.9 <= refusals.get("maintenance_not_leased", 0) <= sent["maint"]
    assert refusals.get("not_holder", 0) == 16, counts
    assert sent.get("unicast", 0) == 0 or transport == "udp_multicast"
