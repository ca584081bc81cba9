"""The stop on the rig's sensor-fault flag says which channel."""

from __future__ import annotations

from loop_fakes import sim_run_with_faults


def test_a_sensor_fault_stop_names_the_channel_at_a_rail(tmp_path):
    """The rig's status has one sensor-fault bit; the stop said only "rig reports
    sensor_fault". A disconnected sensor reads a rail: the stop names that channel."""
    faults = "start_s = 0.2\ndisconnected_channel = 3"
    m = sim_run_with_faults(tmp_path, faults, rate_hz=250, duration_s=1)
    assert m["stop_reason"] == "hw_fault", m
    stop = [f for f in m["faults"] if "sensor_fault" in f]
    assert stop and "at a rail: ch3 q2 code " in stop[0], m["faults"]
