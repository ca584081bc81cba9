"""The stop on the rig's sensor-fault flag says which channel."""

from __future__ import annotations

from rig.results.report import run_and_report
from rig.run.experiment import load_experiment


def test_a_sensor_fault_stop_names_the_channel_at_a_rail(tmp_path):
    """The rig's status has one sensor-fault bit; the stop said only "rig reports
    sensor_fault". A disconnected sensor reads a rail: the stop names that channel."""
    rig_toml = tmp_path / "disconnected.toml"
    rig_toml.write_text("[faults]\nstart_s = 0.2\ndisconnected_channel = 3\n")
    cfg = load_experiment(overrides=[
        "backend.name=sim", "mode=lockstep", "rate_hz=250", "duration_s=1",
        f"virtual_rig.config={str(rig_toml)!r}", "telemetry.enabled=false",
    ])  # fmt: skip
    m = run_and_report(cfg, tmp_path / "run", status=False, figures=False, loop_process=False)
    assert m["stop_reason"] == "hw_fault", m
    stop = [f for f in m["faults"] if "sensor_fault" in f]
    assert stop and "at a rail: ch3 q2 code " in stop[0], m["faults"]
