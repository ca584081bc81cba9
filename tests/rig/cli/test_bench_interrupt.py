"""Ctrl-C during ``rig bench`` stops the bench: the point's run stops safely on the signal, no
later point runs, nothing is reported, exit 130."""

from __future__ import annotations

import os
import signal
import sys
import time
from pathlib import Path

import pytest
from loop_fakes import ctrl_c, interruptible

RIG = str(Path(sys.executable).parent / "rig")


@pytest.mark.slow
def test_ctrl_c_in_a_point_stops_the_bench(tmp_path):
    """It used to end that point as "FAIL (signal)" and go on to the next rate, exit 0."""
    out = tmp_path / "bench.json"
    argv = [RIG, "bench", "--rates", "250,500", "--transports", "sim", "--duration", "8",
            "--max-rate", "500", "-o", str(out)]  # fmt: skip
    proc, seen = interruptible(argv, lambda line: "sim loop at 250 Hz" in line, cwd=tmp_path)
    try:
        time.sleep(2.0)  # into the 8 s point's run
        rest_out, err = ctrl_c(proc, seen, 60)
        assert proc.returncode == 130, err
        assert "interrupted: the bench stopped; no results written" in err
        assert "500 Hz" not in err, err  # no later point ran
        assert "Traceback" not in err, err
        assert rest_out == "" and not out.exists()
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(10)
