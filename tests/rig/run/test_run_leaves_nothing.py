"""A run leaves nothing outside its run directory, however it ends: the loop process's spec
file and the record ring's file in /dev/shm are unlinked as soon as both sides have them."""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path

import pytest
from loop_fakes import RigRun


def _mapped_ring(pid: int) -> str | None:
    for line in Path(f"/proc/{pid}/maps").read_text().splitlines():
        if "rig-ring-" in line:
            return line.split(None, 5)[-1]
    return None


@pytest.mark.slow
@pytest.mark.realtime
def test_sigkill_of_rig_run_leaves_no_ring_or_spec_file(processes, tmp_path):
    out = tmp_path / "run"
    run = processes.add(
        # paced in real time: still running (30 s) when its files are looked at and it is killed
        RigRun(["--backend", "sim", "--mode", "lockstep", "--set", "timing.pacing=realtime",
                "--duration", "30", "--no-telemetry", "--no-figures", "--quiet", "--out", str(out)])
    )  # fmt: skip
    run.wait_for("loop started", timeout=60)
    pids = json.loads((out / "pids.json").read_text())
    loop = pids["loop"]
    spec = Path(Path(f"/proc/{loop}/cmdline").read_bytes().split(b"\0")[2].decode())
    deadline = time.monotonic() + 10
    while (ring := _mapped_ring(loop)) is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert ring is not None and ring.endswith("(deleted)"), ring  # mapped, no file
    assert not spec.exists()
    os.kill(pids["rig_run"], signal.SIGKILL)
    run.proc.wait(10)
    assert not Path(ring.removesuffix(" (deleted)")).exists() and not spec.exists()


def test_a_run_whose_log_cannot_open_leaves_no_ring_file(tmp_path, monkeypatch):
    """The log's set-up ran before the try whose finally closes it: a run.mcap that cannot be
    opened (here a directory of that name) left the record ring's file in /dev/shm (and, had
    they started, the live view's server and the telemetry publisher) in the process. Now
    what was set up is closed, and the error is the run's."""
    import rig.run.ring as ring_mod
    from rig.run.experiment import load_experiment
    from rig.run.supervise import RunSupervisor

    shm = tmp_path / "shm"
    shm.mkdir()
    monkeypatch.setattr(ring_mod, "_ring_dir", lambda: str(shm))
    out = tmp_path / "run"
    (out / "run.mcap").mkdir(parents=True)
    cfg = load_experiment(overrides=["backend.name=sim", "mode=lockstep", "duration_s=0.1"])
    with pytest.raises(OSError):
        RunSupervisor(cfg, out, status=False, loop_process=True).run()
    assert list(shm.iterdir()) == []
