"""The fault matrix: every fault a lab meets, on a real ``rig run``; in each case the outputs end
at 0 V on the rig's side, the stop reason is recorded, and the run's MCAP reads with the stock
``mcap`` reader (or after ``rig recover``).

Process faults (SIGKILL / SIGSTOP of the loop process, the rig, ``rig run``) use a rig started
beside the run (``--connect``), so that what the rig does afterwards can be read with a monitor
(``read_da``, which needs no lease). Rig faults (drop, delay, corrupt, stuck, disconnect,
amplifier, noise) begin one second into the run (``[faults] start_s``). Disk full: a 300 kB
tmpfs in a private mount namespace. Every row is printed at the end (``pytest -s``) and, with
``FAULT_MATRIX_OUT=<file>``, written there as JSON lines.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from loop_fakes import (
    RigRun,
    VirtualHw,
    inside_namespace,
    kill_pid,
    read_json,
    rig_run_in_namespace,
    small_disk,
    stock_messages,
)

pytestmark = pytest.mark.slow

ROWS: list[dict] = []
COMMON = ["--set", "telemetry.enabled=false"]


@pytest.fixture(scope="module", autouse=True)
def matrix_table():
    yield
    lines = [f"{'fault':<26}{'stop reason':<18}{'rig at 0 V':<48}{'MCAP':<15}detected"]
    for r in ROWS:
        lines.append(
            f"{r['fault']:<26}{r['stop']:<18}{r['zero']:<48}{r['mcap']:<15}{r.get('detected', '')}"
        )
    print("\n" + "\n".join(lines))
    out = os.environ.get("FAULT_MATRIX_OUT")
    if out:
        with open(out, "a") as fh:
            for r in ROWS:
                fh.write(json.dumps(r) + "\n")


def _mcap(out: Path) -> str:
    """'stock' if the stock reader reads run.mcap as it is, 'after recover' if it does once
    ``rig recover`` rewrote it; fails otherwise."""
    path = out / "run.mcap"
    try:
        assert stock_messages(path)
        return "stock"
    except Exception:
        r = subprocess.run(
            [sys.executable, "-m", "rig.cli", "recover", str(out)],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert r.returncode == 0, r.stdout + r.stderr
        assert stock_messages(path)
        return "after recover"


def _stop_reason(out: Path) -> str:
    m = read_json(out / "metrics.json") if (out / "metrics.json").exists() else {}
    if m.get("stop_reason"):
        return m["stop_reason"]
    from rig.run.runlog_reader import read_run

    ev = read_run(out).stop_event()
    assert ev is not None, "no stop reason recorded"
    return (ev.get("data") or {}).get("reason", "?")


def _zero_within(vh: VirtualHw, t0: float, limit_s: float = 10.0) -> float:
    """Poll the rig's DA outputs (a monitor: read_da) until both read 0 V; seconds since t0."""
    mon = vh.client()
    try:
        while True:
            if mon.maintenance("read_da")["volts"] == [0.0, 0.0]:
                return time.monotonic() - t0
            assert time.monotonic() - t0 < limit_s, "the rig's outputs did not go to 0 V"
            time.sleep(0.01)
    finally:
        mon.close()


def _pid(rr: RigRun, pattern: str) -> int:
    for ln in rr.lines:
        m = re.search(pattern, ln)
        if m:
            return int(m.group(1))
    raise AssertionError(f"no {pattern!r} in:\n{rr.text()}")


def _lease_silence(log: Path) -> float | None:
    m = re.findall(r"lease of session \w+ lost: no frame from it for ([0-9.]+) s", log.read_text())
    return float(m[-1]) if m else None


def _moving_run(out: Path, mode: str, extra: list[str], duration: float = 30.0) -> list[str]:
    return [
        "--mode", mode, "--duration", str(duration), "--out", str(out), *COMMON,
        "--set", "trajectory.kind=expression",
        "--set", "x1=-0.10 - 0.02*cos(2*pi*t/2)",
        "--set", "x2=-0.21 + 0.02*sin(2*pi*t/2)",
        *extra,
    ]  # fmt: skip


# ---- the loop process --------------------------------------------------------------------------
@pytest.mark.parametrize(("sig", "mode"), [
    (signal.SIGKILL, "realtime"), (signal.SIGKILL, "lockstep"),
    (signal.SIGSTOP, "realtime"), (signal.SIGSTOP, "lockstep"),
])  # fmt: skip
def test_loop_process_killed_or_stopped(tmp_path, processes, sig, mode):
    for attempt in range(2):
        vh = processes.add(VirtualHw(tmp_path / f"virtual_hw{attempt}.log", mode=mode))
        vh.wait_ready()
        out = tmp_path / f"run{attempt}"
        rr = processes.add(RigRun(["--connect", *vh.run_args, *_moving_run(out, mode, [])]))
        rr.wait_for("loop started", timeout=90)
        time.sleep(1.0)
        loop_pid = _pid(rr, r"loop process (\d+) ready")
        t0 = time.monotonic()
        try:
            os.kill(loop_pid, sig)
            break
        except ProcessLookupError:
            # the run had already stopped safely on its own (a real-time run on a machine that
            # did not keep time): the fault was not injected; once more, then it is a failure
            assert attempt == 0, rr.text()
            rr.wait(timeout=60)
            processes.stop(vh)
    took = _zero_within(vh, t0)
    if sig == signal.SIGSTOP:
        time.sleep(1.0)
        os.kill(loop_pid, signal.SIGCONT)
    rr.wait(timeout=120)
    stop = _stop_reason(out)
    assert stop in ({"loop_died"} if sig == signal.SIGKILL else {"hw_fault", "missed"}), stop
    silence = _lease_silence(vh.log)
    if mode == "lockstep":
        # no watchdog time passes in lockstep without requests: the lease ends it, in wall time
        assert silence is not None and silence <= 0.5 + 0.3, vh.log.read_text()[-2000:]
        how = f"lease lost after {silence:.3f} s"
    else:
        assert "TRIPPED" in vh.log.read_text()
        how = "watchdog (50 ms of rig time)"
    ROWS.append({"fault": f"{signal.Signals(sig).name} loop ({mode})", "stop": stop,
                 "zero": f"{how}; seen {took:.2f} s", "mcap": _mcap(out)})  # fmt: skip


# ---- the rig -----------------------------------------------------------------------------------
@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_rig_killed_is_detected(tmp_path, processes, mode):
    out = tmp_path / "run"
    rr = processes.add(RigRun(_moving_run(out, mode, [])))
    rr.wait_for("loop started", timeout=90)
    time.sleep(1.0)
    rig_pid = _pid(rr, r"virtual rig started \(pid (\d+)\)")
    t0 = time.monotonic()
    kill_pid(rig_pid)
    while not any("stopped (" in ln for ln in rr.lines):
        assert time.monotonic() - t0 < 30, rr.text()
        time.sleep(0.01)
    detected = time.monotonic() - t0
    rr.wait(timeout=60)
    stop = _stop_reason(out)
    assert stop == "missed", stop
    if mode == "lockstep":
        assert detected < 2.0 + 0.5, detected  # dead_rig_s = 1.5 s, a read of 1 s at most
    ROWS.append({"fault": f"SIGKILL rig ({mode})", "stop": stop, "zero": "rig process gone",
                 "mcap": _mcap(out), "detected": f"{detected:.2f} s"})  # fmt: skip


def test_rig_stopped_then_continued(tmp_path, processes):
    vh = processes.add(VirtualHw(tmp_path / "virtual_hw.log", mode="realtime"))
    vh.wait_ready()
    out = tmp_path / "run"
    rr = processes.add(RigRun(["--connect", *vh.run_args, *_moving_run(out, "realtime", [])]))
    rr.wait_for("loop started", timeout=90)
    time.sleep(1.0)
    os.kill(vh.proc.pid, signal.SIGSTOP)
    t0 = time.monotonic()
    try:
        rr.wait(timeout=60)  # the loop stops on its own: its samples stopped
    finally:
        os.kill(vh.proc.pid, signal.SIGCONT)
    detected = time.monotonic() - t0
    took = _zero_within(vh, time.monotonic())
    stop = _stop_reason(out)
    assert stop == "missed", stop
    ROWS.append({"fault": "SIGSTOP rig (realtime)", "stop": stop,
                 "zero": f"on SIGCONT (ZERO, watchdog); seen {took:.2f} s", "mcap": _mcap(out),
                 "detected": f"{detected:.2f} s"})  # fmt: skip


# ---- rig run itself ----------------------------------------------------------------------------
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGSTOP])
def test_rig_run_killed_or_stopped(tmp_path, processes, sig):
    vh = processes.add(VirtualHw(tmp_path / "virtual_hw.log", mode="realtime"))
    vh.wait_ready()
    out = tmp_path / "run"
    rr = processes.add(RigRun(["--connect", *vh.run_args, *_moving_run(out, "realtime", [])]))
    rr.wait_for("loop started", timeout=90)
    time.sleep(1.5)
    t0 = time.monotonic()
    os.kill(rr.proc.pid, sig)
    if sig == signal.SIGSTOP:
        time.sleep(1.0)
        os.kill(rr.proc.pid, signal.SIGCONT)
        rr.signal(signal.SIGINT)  # the operator's Ctrl-C afterwards
        rr.wait(timeout=60)
        took = _zero_within(vh, t0)
        zero = f"loop's safe stop; seen {took:.2f} s"
    else:
        rr.wait(timeout=30)
        took = _zero_within(vh, t0)
        zero = f"loop dies with it, watchdog; seen {took:.2f} s"
    mcap = _mcap(out)
    if sig == signal.SIGKILL and not (out / "metrics.json").exists():
        # nothing could write metrics: rig recover does, and records the kill
        r = subprocess.run([sys.executable, "-m", "rig.cli", "recover", str(out)],
                           capture_output=True, text=True, timeout=120)  # fmt: skip
        assert r.returncode == 0, r.stdout + r.stderr
    stop = _stop_reason(out)
    ROWS.append({"fault": f"{signal.Signals(sig).name} rig run", "stop": stop, "zero": zero,
                 "mcap": mcap})  # fmt: skip


# ---- rig faults, from one second into the run ---------------------------------------------------
FAULTS = {
    "drop 1 %": "drop_share = 0.01",
    "drop 10 %": "drop_share = 0.10",
    "delay 30 ms": "delay_ms = 30.0",
    "corrupt 5 %": "corrupt_share = 0.05",
    "stuck q1 pot": "stuck_channel = 1",
    "disconnect q2 pot": "disconnected_channel = 3",
    "amplifier": "amplifier_fault = true",
    "noise burst": "noise_burst = true\nnoise_burst_rms_v = 1.0",
}


@pytest.mark.parametrize("fault", list(FAULTS))
def test_rig_fault(tmp_path, processes, fault):
    cfg = tmp_path / "faults.toml"
    cfg.write_text(f"[faults]\nstart_s = 1.0\n{FAULTS[fault]}\n")
    out = tmp_path / "run"
    vlog = out / "virtual_hw.log"
    rr = processes.add(
        RigRun(_moving_run(out, "realtime", ["--virtual-config", str(cfg)], duration=3.0))
    )
    rr.wait(timeout=120)
    stop = _stop_reason(out)
    m = read_json(out / "metrics.json")
    assert m["outputs_zeroed"] is not False, m
    counts = json.loads(vlog.read_text().split("final counts", 1)[1].splitlines()[0])
    assert counts.get("zero_commands", 0) >= 1  # the loop's 0 V command reached the rig
    assert "outputs 0 V" in vlog.read_text()
    if fault in ("stuck q1 pot", "disconnect q2 pot", "amplifier"):
        assert stop == "hw_fault", (stop, m.get("stop_message"))  # the rig flags it at once
    ROWS.append({"fault": fault, "stop": stop, "zero": "loop's stop / end (ZERO received)",
                 "mcap": _mcap(out), "detected": m.get("stop_message", "")[:60]})  # fmt: skip


# ---- disk full ---------------------------------------------------------------------------------
def test_disk_full(tmp_path, processes):
    holder = small_disk(processes, tmp_path / "disk", "300k")
    for attempt in range(2):
        vh = processes.add(VirtualHw(tmp_path / f"virtual_hw{attempt}.log", mode="realtime"))
        vh.wait_ready()
        out = tmp_path / "disk" / f"run{attempt}"
        args = ["--connect", *vh.run_args, *_moving_run(out, "realtime", [], duration=120.0)]
        run = rig_run_in_namespace(processes, holder, args)
        text, _ = run.communicate(timeout=120)
        if run.returncode == 1 and "real time NOT held" in text and "recording failed" not in text:
            # it stopped safely on its own before the disk filled (a real-time run on a machine
            # that did not keep time): the fault was not reached; once more, on a fresh disk
            assert attempt == 0, text
            processes.stop(vh)
            shutil.rmtree(inside_namespace(holder, out))
            continue
        break
    assert run.returncode == 3, text
    assert "recording failed" in text
    left = inside_namespace(holder, out)
    took = _zero_within(vh, time.monotonic())
    ROWS.append({"fault": "disk full (300 kB)", "stop": _stop_reason(left),
                 "zero": f"loop's safe stop; seen {took:.2f} s", "mcap": _mcap(left)})  # fmt: skip
