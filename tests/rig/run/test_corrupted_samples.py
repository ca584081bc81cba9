"""Samples corrupted on the link (their E2E CRC fails) are said in the run's faults: they were
dropped without a word, and a lockstep run that asked for each again read "faults: none"."""

from __future__ import annotations

from loop_fakes import sim_run_with_faults


def test_corrupted_samples_are_a_fault_of_the_run(tmp_path):
    m = sim_run_with_faults(tmp_path, "corrupt_share = 0.05", rate_hz=1000, duration_s=0.5)
    assert m["stop_reason"] == "end"
    assert any("fail their E2E check (corrupted on the link)" in f for f in m["faults"]), m
