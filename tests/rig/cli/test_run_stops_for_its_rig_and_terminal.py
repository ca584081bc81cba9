"""``rig run`` stops its loop safely for what it sees happen around it (an operator's trial):

- SIGHUP (the terminal closed, an ssh session lost) killed ``rig run`` at once: exit 129, no
  safe stop confirmed, no report, ``run.mcap`` without its summary. It is a stop like SIGTERM,
  and the stop names it (it read "SIGTERM received", the signal rig run passed on);
- the virtual rig it started exiting mid-run (killed) left the loop to its missed-sample
  limit (with lax limits: far past ``--duration``), and the stop read as a lost link or the
  machine's rate. ``rig run`` sees the exit and stops the loop at once, naming it.

Both in lockstep (the rate does not matter); every process is stopped by the test.
"""

from __future__ import annotations

import json
import os
import signal
import time

import pytest
from loop_fakes import RigRun

pytestmark = pytest.mark.slow


def _paced_sim_run(processes, out, duration_s: float, *more: str) -> RigRun:
    """``rig run`` on the in-process rig, paced in real time, once its loop has started."""
    run = processes.add(
        RigRun(["--backend", "sim", "--mode", "lockstep", "--set", "timing.pacing=realtime",
                "--duration", str(duration_s), "--no-telemetry", "--no-figures",
                "--out", str(out), *more])
    )  # fmt: skip
    run.wait_for("loop started", timeout=60)
    time.sleep(0.5)
    return run


@pytest.mark.realtime
@pytest.mark.parametrize("where", ["loop-process", "in-process"])
def test_sighup_to_rig_run_is_a_safe_stop_with_its_report(processes, tmp_path, where):
    out = tmp_path / "run"
    run = _paced_sim_run(processes, out, 30, *(["--in-process"] if where == "in-process" else []))
    os.kill(run.proc.pid, signal.SIGHUP)
    assert run.wait(60) == 1, run.text()  # a stop's exit status, not 129 (killed by SIGHUP)
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["stop_reason"] == "signal" and metrics["outputs_zeroed"] is True
    assert "SIGHUP received" in metrics["stop_message"], metrics["stop_message"]
    assert not (out / "run.mcap.reserve").exists()  # the log was closed with its summary


def test_the_virtual_rig_exiting_mid_run_stops_the_loop_at_once_naming_it(processes, tmp_path):
    out = tmp_path / "run"
    run = processes.add(
        RigRun(["--mode", "lockstep", "--duration", "600", "--set", "safety.max_missed=100000",
                "--set", "safety.dead_rig_s=1000", "--no-telemetry", "--no-figures",
                "--out", str(out)])
    )  # fmt: skip
    run.wait_for("loop started", timeout=60)
    rig_pid = json.loads((out / "pids.json").read_text())["virtual_hw"]
    os.kill(rig_pid, signal.SIGKILL)
    t0 = time.monotonic()
    run.wait(60)
    assert time.monotonic() - t0 < 20.0, run.text()  # not the lax limits' 1000 s
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["stop_reason"] == "missed", metrics.get("stop_message")
    said = metrics["stop_message"]
    assert "the virtual rig process exited (code -9) during the run" in said, said
    assert "this machine did not keep" not in run.text()


@pytest.mark.realtime
def test_a_stopped_loop_is_said_and_its_stall_named_as_its_own(processes, tmp_path):
    """The loop process stopped (SIGSTOP) for 18 s: the status line stood still without a word,
    and once it ran again the stop read "no sample from the rig for 21.0 s: link or rig lost".
    rig run says within seconds that no cycle comes; the loop, late by more than
    safety.dead_rig_s at its next deadline, stops naming its own stall."""
    out = tmp_path / "run"
    run = _paced_sim_run(processes, out, 60)
    loop = json.loads((out / "pids.json").read_text())["loop"]
    os.kill(loop, signal.SIGSTOP)
    try:
        run.wait_for("no cycle from the loop process for 2 s", timeout=20)
    finally:
        os.kill(loop, signal.SIGCONT)
    run.wait(60)
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["stop_reason"] == "missed", metrics.get("stop_message")
    assert metrics["stop_message"].startswith("this loop did not run for "), metrics
