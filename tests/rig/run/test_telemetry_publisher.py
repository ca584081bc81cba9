"""Telemetry over Zenoh: decimated state, JSON per the contract, off the loop."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from drivers.host.ports import free_tcp_endpoint
from rig.run import telemetry as tm
from rig.run.experiment import ExperimentConfig
from rig.run.record import record_layout

CONTRACT = {"t", "x_r", "x", "F1", "F_d", "tau", "u", "k_hat", "rate_hz", "misses", "faults",
            "state"}  # fmt: skip


def _rows(layout, n: int, t0: float = 0.0) -> np.ndarray:
    rows = np.zeros((n, layout.width))
    ix = layout.index
    rows[:, ix["cycle"]] = np.arange(n) + t0 * 1000
    rows[:, ix["t"]] = t0 + np.arange(n) * 1e-3
    rows[:, ix["valid"]] = 1
    rows[:, ix["measurement.F1"]] = -3.0
    rows[:, ix["controller.k_hat"]] = 1e4
    rows[:, ix["state.x1"]] = -0.01
    return rows


def _collect(endpoint: str, mode: str = "connect"):
    got: list[dict] = []
    lock = threading.Lock()

    def cb(msg: dict) -> None:
        with lock:
            got.append(msg)

    close = tm.subscribe(endpoint, cb, mode=mode)
    return got, close


def test_decimation_to_publish_rate(monkeypatch):
    layout = record_layout(ExperimentConfig())
    pub = tm.TelemetryPublisher(layout, publish_hz=50.0)
    sent: list[dict] = []
    pub._pub = object()  # pretend a session; capture instead of putting
    monkeypatch.setattr(pub, "_send", lambda msg: sent.append(msg))
    clock = [100.0]
    monkeypatch.setattr(tm.time, "monotonic", lambda: clock[0])
    for k in range(1000):  # 1000 batches of 1 record, 1 ms apart (a 1 kHz loop) = 1 s
        pub.offer(_rows(layout, 1, t0=k * 1e-3))
        clock[0] += 1e-3
    assert 49 <= len(sent) <= 51  # 50 Hz, whatever the loop rate
    assert all(m["state"] == "running" for m in sent)
    assert set(sent[-1]) >= CONTRACT
    assert sent[-1]["rate_hz"] == pytest.approx(1000.0, rel=0.02)  # cycles per wall second
    assert sent[-1]["F1"] == -3.0 and sent[-1]["k_hat"] == 1e4 and sent[-1]["x"][0] == -0.01


@pytest.mark.slow
def test_publisher_and_subscriber_over_zenoh():
    layout = record_layout(ExperimentConfig())
    endpoint = free_tcp_endpoint()
    pub = tm.TelemetryPublisher(layout, rig_id="bench1", endpoint=endpoint, publish_hz=100.0)
    assert pub.start()
    got, close = _collect(endpoint)
    try:
        deadline = time.monotonic() + 20
        k = 0
        while time.monotonic() < deadline and len([m for m in got if m["state"] == "running"]) < 5:
            pub.offer(_rows(layout, 10, t0=k * 0.01))
            k += 1
            time.sleep(0.02)
        pub.finish("end")
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and not any(m["state"] == "stopped" for m in got):
            time.sleep(0.05)
    finally:
        close()
        pub.close()
    running = [m for m in got if m["state"] == "running"]
    assert len(running) >= 5
    assert set(running[-1]) >= CONTRACT and running[-1]["rig_id"] == "bench1"
    stopped = [m for m in got if m["state"] == "stopped"]
    assert stopped and stopped[-1]["reason"] == "end"


def test_unusable_endpoint_switches_telemetry_off():
    layout = record_layout(ExperimentConfig())
    warnings: list[str] = []
    pub = tm.TelemetryPublisher(layout, endpoint="tcp/256.1.1.1:1", warn=warnings.append)
    assert not pub.start()
    assert warnings and "telemetry off" in warnings[0]
    pub.offer(_rows(layout, 3))  # harmless when off
    pub.finish("end")
    pub.close()


@pytest.mark.slow
def test_a_run_publishes_telemetry_to_a_remote_listener(tmp_path):
    from rig.results.report import run_and_report
    from rig.run.experiment import resolve_config

    endpoint = free_tcp_endpoint()
    got, close = _collect(endpoint, mode="listen")  # a UI on "another machine", listening
    try:
        cfg = resolve_config(
            None,
            ["telemetry.telemetry_mode=connect", "publish_hz=50"],
            backend="sim",
            mode="lockstep",
            rate=500,
            duration=2.0,
            telemetry_endpoint=endpoint,
        )
        m = run_and_report(cfg, tmp_path / "run", figures=False)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and not any(x["state"] == "stopped" for x in got):
            time.sleep(0.05)
    finally:
        close()
    assert m["stop_reason"] == "end"
    running = [x for x in got if x["state"] == "running"]
    assert running, got
    cycles = [x["cycle"] for x in running]
    assert cycles == sorted(cycles) and cycles[-1] > 0
    assert running[-1]["F_d"] == -3.0 and len(running[-1]["x_r"]) == 2
    assert [x for x in got if x["state"] == "stopped"][-1]["reason"] == "end"
