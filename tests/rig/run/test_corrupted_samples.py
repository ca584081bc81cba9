"""Samples corrupted on the link (their E2E CRC fails) are said in the run's faults: they were
dropped without a word, and a lockstep run that asked for each again read "faults: none"."""

from __future__ import annotations

from rig.results.report import run_and_report
from rig.run.experiment import load_experiment


def test_corrupted_samples_are_a_fault_of_the_run(tmp_path):
    rig_toml = tmp_path / "corrupting.toml"
    rig_toml.write_text("[faults]\ncorrupt_share = 0.05\n")
    cfg = load_experiment(overrides=[
        "backend.name=sim", "mode=lockstep", "rate_hz=1000", "duration_s=0.5",
        f"virtual_rig.config={str(rig_toml)!r}", "telemetry.enabled=false",
    ])  # fmt: skip
    m = run_and_report(cfg, tmp_path / "run", status=False, figures=False, loop_process=False)
    assert m["stop_reason"] == "end"
    assert any("fail their E2E check (corrupted on the link)" in f for f in m["faults"]), m
