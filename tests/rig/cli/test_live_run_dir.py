"""A run directory that a live ``rig run`` records into is left alone (an operator's trial):

- ``rig recover`` on it renamed the live log to ``run.mcap.orig`` (the run kept writing there)
  and wrote a "killed" ``run.mcap`` and ``metrics.json`` beside it; ``rig report`` called the
  live run killed and wrote its ``metrics.json`` into the directory;
- ``rig run --overwrite`` into it set the live run's files aside and deleted them: the live
  run's log was lost, its ``metrics.json`` and figures then mixed with the new run's files.

``rig run`` holds an exclusive lock on its directory while it runs (dropped by the kernel
however it ends); the others refuse, in one line, while it is held, and work once it is not.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from loop_fakes import RigRun

pytestmark = pytest.mark.slow

RIG = str(Path(sys.executable).parent / "rig")


def _rig(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([RIG, *args], capture_output=True, text=True, timeout=120)


@pytest.mark.realtime
def test_a_live_runs_directory_is_not_recovered_reported_exported_or_overwritten(
    processes, tmp_path
):
    out = tmp_path / "run"
    run = processes.add(
        RigRun(["--backend", "sim", "--mode", "lockstep", "--set", "timing.pacing=realtime",
                "--duration", "60", "--no-telemetry", "--no-figures", "--out", str(out)])
    )  # fmt: skip
    run.wait_for("loop started", timeout=60)
    pid = json.loads((out / "pids.json").read_text())["rig_run"]
    before = sorted(p.name for p in out.iterdir())

    elsewhere = str(tmp_path / "report")
    for cmd in (["recover", str(out)], ["report", str(out), "--no-figures"], ["export", str(out)],
                ["report", str(out / "run.mcap"), "-o", elsewhere]):  # fmt: skip
        r = _rig(*cmd)
        assert r.returncode == 2, (cmd, r.stdout, r.stderr)
        said = r.stderr.strip()
        assert f"is being recorded now by rig run (pid {pid})" in said, said
        assert len(said.splitlines()) == 1 and "Traceback" not in said, said
    r = _rig("run", "--backend", "sim", "--mode", "lockstep", "--duration", "0.5", "--quiet",
             "--no-figures", "--no-telemetry", "--out", str(out), "--overwrite")  # fmt: skip
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert f"rig run (pid {pid}) is recording into it now" in r.stderr, r.stderr
    assert sorted(p.name for p in out.iterdir()) == before  # nothing moved, nothing added
    assert run.proc.poll() is None  # the live run goes on

    run.proc.send_signal(signal.SIGTERM)
    assert run.wait(60) == 1, run.text()
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["stop_reason"] == "signal" and metrics["cycles"] > 0
    # once it has ended, the directory is the others' again
    r = _rig("recover", str(out))
    assert r.returncode == 0 and "is complete" in r.stdout, (r.stdout, r.stderr)
    r = _rig("run", "--backend", "sim", "--mode", "lockstep", "--duration", "0.5", "--quiet",
             "--no-figures", "--no-telemetry", "--out", str(out), "--overwrite")  # fmt: skip
    assert r.returncode == 0, (r.stdout, r.stderr)
