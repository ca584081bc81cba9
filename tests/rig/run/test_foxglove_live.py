"""`rig run --foxglove`: a WebSocket client speaking the Foxglove WebSocket protocol (ws-protocol
v1: serverInfo, advertise -> subscribe -> binary messageData) receives the run's cycles live,
while the loop's timing stays within the spread of the same run without the live view.

The client here is written against the protocol with the ``websockets`` package (not
``rig.run.live_view.LiveViewClient``), so the test checks the server the SDK runs, not our own
client. The run: the sim backend paced on deadlines (real-time loop process, no rig process),
2 s at 250 Hz; the same run without --foxglove is the baseline. Timing is compared loosely
(these machines are shared and noisy): the live view's cost lives in ``rig bench``.
"""

from __future__ import annotations

import json
import re
import time
from pathlib import Path

import pytest
from loop_fakes import RigRun, read_json

from rig.results.foxglove_rules import parse_json_schema
from rig.run.live_view import LiveView, LiveViewClient

ARGS = [
    "--backend", "sim", "--set", "timing.pacing=realtime", "--rate", "250", "--duration", "2",
    "--no-telemetry", "--quiet", "--no-figures",
]  # fmt: skip


def _run(processes, out: Path, *extra: str) -> RigRun:
    return processes.add(RigRun([*ARGS, "--out", str(out), *extra]))


@pytest.mark.slow
@pytest.mark.realtime
def test_live_view_serves_cycles_over_the_foxglove_protocol(tmp_path: Path, processes):
    from websockets.sync.client import connect

    base = _run(processes, tmp_path / "base")
    assert base.wait(90) == 0, base.text()
    live = _run(processes, tmp_path / "live", "--foxglove", "--foxglove-port", "0")
    live.wait_for("live view for Foxglove: ws://127.0.0.1:", timeout=60)
    url = re.search(r"ws://127\.0\.0\.1:\d+", live.text()).group(0)
    cycles: list[dict] = []
    log_times: list[int] = []
    with connect(
        url, subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"], open_timeout=10
    ) as ws:
        assert ws.subprotocol in ("foxglove.sdk.v1", "foxglove.websocket.v1")
        info = json.loads(ws.recv(10))
        assert info["op"] == "serverInfo", info
        channels: dict[str, dict] = {}
        deadline = time.monotonic() + 20
        while "/rig/cycle" not in channels:
            msg = ws.recv(max(0.1, deadline - time.monotonic()))
            if isinstance(msg, str) and json.loads(msg)["op"] == "advertise":
                channels.update({c["topic"]: c for c in json.loads(msg)["channels"]})
        ch = channels["/rig/cycle"]
        assert ch["encoding"] == "json" and ch["schemaName"] == "rig.Cycle"
        assert ch["schemaEncoding"] == "jsonschema"
        parse_json_schema(json.loads(ch["schema"]), ch["schemaName"])  # Foxglove's rules hold
        ws.send(
            json.dumps({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": ch["id"]}]})
        )
        while len(cycles) < 300:
            frame = ws.recv(20)
            if isinstance(frame, bytes) and frame[0] == 0x01:  # messageData
                assert int.from_bytes(frame[1:5], "little") == 7
                log_times.append(int.from_bytes(frame[5:13], "little"))
                cycles.append(json.loads(frame[13:]))
    assert live.wait(90) == 0, live.text()
    # cycles in order, consecutive, with their log times, straight from the running loop
    ks = [c["cycle"] for c in cycles]
    assert len(ks) == 300 and ks == list(range(ks[0], ks[0] + 300)), ks[:5]
    assert log_times == sorted(log_times)
    assert all(isinstance(c["timing"]["missed"], int) for c in cycles)
    # the loop's timing within the usual spread of the run without the live view (loosely)
    m0 = read_json(tmp_path / "base" / "metrics.json")
    m1 = read_json(tmp_path / "live" / "metrics.json")
    assert m0["stop_reason"] == m1["stop_reason"] == "end"
    # the median: the loop's own work per cycle (a p99 on a shared 2-core machine is the other
    # processes' preemptions: measured 569 us without, 4330 us with, under a load average of 8)
    assert m1["compute_p50_us"] <= 2 * m0["compute_p50_us"] + 300, (m0, m1)
    ticks0 = m0["cycles"] + m0["deadline_misses"]
    ticks1 = m1["cycles"] + m1["deadline_misses"]
    assert m1["deadline_misses"] / ticks1 <= m0["deadline_misses"] / ticks0 + 0.2, (m0, m1)
    assert "live view off" not in live.text()


SCHEMA = {"title": "t.Msg", "type": "object", "properties": {"v": {"type": "integer"}}}
CHANNELS = [("/rig/cycle", SCHEMA), ("/rig/config", {**SCHEMA, "title": "rig.Config"})]


def test_live_view_forwards_the_writers_bytes_and_resends_the_config():
    """In process: what the writer tees reaches a subscribed client byte for byte with its log
    time; the configuration, sent before anyone subscribed, is sent again to a subscriber."""
    view = LiveView(host="127.0.0.1", port=0)
    assert view.start(CHANNELS), "the live view did not start"
    client = None
    try:
        view.tee("/rig/config", 5, b'{"v": 0}')  # before any client
        client = LiveViewClient(view.url, timeout_s=10)
        client.wait_for_channels({"/rig/cycle", "/rig/config"})
        client.subscribe()
        got: list[tuple[str, int, bytes]] = []
        deadline = time.monotonic() + 10
        k = 0
        while len([g for g in got if g[0] == "/rig/cycle"]) < 5 and time.monotonic() < deadline:
            k += 1
            view.tee("/rig/cycle", 1000 + k, b'{"v": %d}' % k)
            try:
                msg = client.receive(0.2)
            except TimeoutError:
                continue
            if msg is not None:
                got.append(msg)
        cycles = [g for g in got if g[0] == "/rig/cycle"]
        assert len(cycles) >= 5
        for _, log_time, data in cycles:
            assert data == b'{"v": %d}' % (log_time - 1000)
        assert ("/rig/config", 5, b'{"v": 0}') in got
        assert view.forwarded >= k
    finally:
        if client is not None:
            client.close()
        view.close()
    assert not view.running


def test_a_taken_port_is_said_and_the_run_goes_on():
    first = LiveView(port=0)
    assert first.start(CHANNELS)
    said: list[str] = []
    try:
        second = LiveView(port=first.port, warn=said.append)
        assert not second.start(CHANNELS)
        assert not second.running and second.url is None
        assert said and said[0].startswith("live view off:"), said
        second.tee("/rig/cycle", 1, b"{}")  # a view that did not start takes messages quietly
    finally:
        first.close()
