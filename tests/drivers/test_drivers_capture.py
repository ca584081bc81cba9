"""Record an exchange over udp_multicast with python-can's own logger; decode it with cantools."""

from __future__ import annotations

import collections
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from drivers import protocol as p
from drivers.backends.can_backend import CanBackend
from drivers.backends.carrier import free_udp_multicast_config

#: the capture counts frames exactly: the timing probe resends every 0.1 s, so a late peer adds one
pytestmark = pytest.mark.realtime

PEER = Path(__file__).resolve().parents[1] / "drivers_peer.py"


def _wait_line(proc: subprocess.Popen, needle: str, timeout: float = 30.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if needle in line:
            return
        if not line and proc.poll() is not None:
            break
    pytest.fail(f"{proc.args[:4]} did not print {needle!r}")


def test_capture_decodes_with_cantools(tmp_path, processes):
    cfg = free_udp_multicast_config()
    capture = tmp_path / "capture.asc"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    stop = {"timeout_s": 10.0, "kill_timeout_s": 5.0}
    # can.logger flushes and closes the file on Ctrl-C
    logger = processes.start(
        [sys.executable, "-m", "can.logger", "-i", "udp_multicast", "-c", cfg["channel"],
         "--bus-kwargs", f"port={cfg['port']}", "-f", str(capture)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
        stop_signal=signal.SIGINT, **stop,
    )  # fmt: skip
    peer = None
    try:
        _wait_line(logger, "Connected to")
        peer = processes.start(
            [sys.executable, str(PEER), "--channel", cfg["channel"], "--port", str(cfg["port"])],
            stdout=subprocess.PIPE, text=True, env=env, **stop,
        )  # fmt: skip
        _wait_line(peer, "ready")
        with CanBackend(**cfg, heartbeat_s=0.0) as backend:  # timing "auto": probes the rig
            backend.heartbeat_s = 0.001
            for k in range(20):
                backend.request_sample(0.004)
                s = backend.read_sample(2.0)
                assert s is not None and s.seq == k + 1
                backend.write_da([0.5, -0.5])
            assert backend.maintenance("read_da")["ok"]
            stats = backend.stats()
        # udp_multicast loops our own frames back to every bus of the group: the capture (a
        # plain python-can bus) records them, the backend's socket filter drops them
        assert stats["echoes"] == 0 and stats["rx_errors"] == 0
        time.sleep(0.5)
    finally:  # before the capture is read
        if peer is not None:
            processes.stop(peer)
        processes.stop(logger)
    db = p.load_dbc()
    names: collections.Counter[str] = collections.Counter()
    with can.ASCReader(str(capture)) as reader:
        for msg in reader:
            assert not msg.is_extended_id
            m = db.get_message_by_frame_id(msg.arbitration_id)  # every frame is in the DBC
            db.decode_message(msg.arbitration_id, bytes(msg.data))  # ... and decodes
            p.decode(msg)  # ... and the hand codec agrees it is well formed
            names[m.name] += 1
    said = logger.stdout.read() if logger.stdout else ""
    why = f"frames captured: {dict(names)}; can.logger said:\n{said[-2000:]}"
    assert names["SAMPLE_REQUEST"] == names["AD_SAMPLE"] == names["SAMPLE_META"] == 21, why
    assert names["DA_COMMAND"] == 21  # 20 commands + the zero command of close()
    assert names["MAINT_REQUEST"] == names["MAINT_REPLY"] == 2
    assert names["LOOP_HEARTBEAT"] >= 1 and names["RIG_HEARTBEAT"] >= 1
