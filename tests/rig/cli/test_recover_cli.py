"""SIGKILL of a real ``rig run`` mid-run: the stock mcap reader reads every flushed row as the
file is, and ``rig recover`` gives it its summary, keeps the original and writes metrics.json.

``rig run`` is a subprocess (its loop a process of its own, the in-process sim rig in
lockstep); the ``processes`` fixture stops it with a timeout whatever happens (its children die
with it: PR_SET_PDEATHSIG).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader

pytestmark = pytest.mark.slow


def _stock_cycles(path: Path) -> tuple[list[dict], bool]:
    """The cycle messages by the stock reader (raises if it cannot), and whether the file has
    a summary."""
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary() is not None
        cycles = [json.loads(m.data) for _, _, m in reader.iter_messages(topics=["/rig/cycle"])]
    return cycles, summary


def test_sigkill_of_rig_run_then_rig_recover(processes, tmp_path):
    out = tmp_path / "run"
    cmd = [
        sys.executable,
        "-m",
        "rig.cli",
        "run",
        "--backend",
        "sim",
        "--mode",
        "lockstep",
        "--duration",
        "600",
        "--no-telemetry",
        "--quiet",
        "--no-figures",
        "--out",
        str(out),
    ]
    run = processes.start(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                          env=dict(os.environ, PYTHONUNBUFFERED="1"))  # fmt: skip
    mcap = out / "run.mcap"
    deadline = time.monotonic() + 60
    while not mcap.exists() or mcap.stat().st_size < 800_000:  # ~1600 rows flushed (~500 B each)
        assert run.poll() is None, "rig run ended before the kill"
        assert time.monotonic() < deadline, "not 800 kB of log in 60 s"
        time.sleep(0.2)
    run.send_signal(signal.SIGKILL)
    assert run.wait(10) == -signal.SIGKILL

    cycles, summary = _stock_cycles(mcap)  # every flushed chunk, no exception
    assert len(cycles) >= 1000 and not summary
    assert [c["cycle"] for c in cycles] == list(range(len(cycles)))  # none lost in between
    killed = mcap.read_bytes()
    assert (out / "run.mcap.reserve").exists()  # what the killed writer held

    r = subprocess.run([sys.executable, "-m", "rig.cli", "recover", str(out)],
                       capture_output=True, text=True, timeout=120)  # fmt: skip
    assert r.returncode == 0, r.stdout + r.stderr
    last_t = cycles[-1]["t"]
    assert f"recovered {mcap}: {len(cycles)} cycle rows" in r.stdout
    assert f"last t = {last_t:.3f} s" in r.stdout
    assert "it now has its summary and footer" in r.stdout
    assert f"original kept as {out / 'run.mcap.orig'}" in r.stdout
    assert "stop reason: none logged: the run was killed" in r.stdout
    assert (out / "run.mcap.orig").read_bytes() == killed
    assert not (out / "run.mcap.reserve").exists()

    recovered, summary = _stock_cycles(mcap)
    assert summary and recovered == cycles
    with open(mcap, "rb") as fh:
        stats = make_reader(fh).get_summary().statistics
    assert stats.channel_message_counts and sum(stats.channel_message_counts.values()) == (
        stats.message_count
    )
    m = json.loads((out / "metrics.json").read_text())
    assert m["stop_reason"] == "killed" and m["cycles"] == len(cycles)
    assert m["log_complete"] is False and m["recovered_from"] == "run.mcap.orig"
    assert m["duration_s"] == pytest.approx(last_t, abs=0.01)
