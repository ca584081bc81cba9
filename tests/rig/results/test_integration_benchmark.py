"""Smoke run of benchmarks/roundtrip.py (a handful of cycles; it measures, nothing is asserted
about speed)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[3] / "benchmarks" / "roundtrip.py"


@pytest.mark.slow
def test_roundtrip_benchmark_smoke(tmp_path):
    out = tmp_path / "bench.json"
    r = subprocess.run(
        [
            sys.executable,
            str(SCRIPT),
            "-n",
            "20",
            "--warmup",
            "5",
            "--mode",
            "lockstep",
            "--json",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    res = json.loads(out.read_text())
    for transport in ("udp_multicast", "zenoh"):
        assert res[transport]["pingpong"]["n"] == 20
        rig = res[transport]["rig_lockstep"]
        assert rig["n"] == 20 and rig["p99_us"] >= rig["p50_us"] > 0
        assert rig["ratio_p50"] > 0
    assert "p50 us" in r.stdout
