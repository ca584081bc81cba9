"""The real-time path's scheduling plan and the virtual rig's event timing (no wall-clock speed).

* ``rig run`` plans the CPUs (``virtual_rig.share_cpu``) and starts the rig with its real-time
  settings as options (``--rt-priority``, ``--cpus``), applied by the rig after start-up;
* the realtime RigServer applies a frame at its arrival time (the bus timestamp), skips a
  SAMPLE_REQUEST that a newer one waiting in its backlog supersedes, and slips its clock over
  its own pauses.

Times here are set explicitly (timestamps half a second in the past, a 0.1 s pause), with
margins far larger than any scheduling jitter.
"""

from __future__ import annotations

import itertools
import os
import time

import can
import pytest

from drivers import protocol as p
from rig.connection.virtual_rig import (
    keep_off_cpus,
    off_the_loops_cpus,
    plan_cpus,
    virtual_hw_command,
)
from rig.run.experiment import ExperimentConfig, resolve_config
from virtual_hw.rig import VirtualRig
from virtual_hw.server import RigServer

_ids = itertools.count()


def _config(*sets: str) -> ExperimentConfig:
    return resolve_config(None, list(sets))


def _cpus() -> list[int]:
    try:
        return sorted(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return []


@pytest.mark.skipif(len(_cpus()) < 2, reason="needs two CPUs")
@pytest.mark.parametrize("rate", ["250", "1000"])
def test_loop_and_virtual_rig_share_one_cpu_the_rig_not_above_the_loop(rate):
    cfg = plan_cpus(_config(f"rate_hz={rate}"))
    assert len(cfg.timing.cpus) == 1 and cfg.timing.cpus == cfg.virtual_rig.cpus
    assert cfg.timing.cpus[0] in _cpus()
    cmd = virtual_hw_command(cfg)
    assert cmd[cmd.index("--cpus") + 1] == str(cfg.timing.cpus[0])
    assert cmd[cmd.index("--rt-priority") + 1] == str(cfg.rig_priority())
    # at the loop's priority (SCHED_FIFO does not preempt an equal one): on their CPU the rig
    # never preempts the loop's computation
    assert cfg.rig_priority() == cfg.timing.priority


def test_the_rig_priority_is_the_loops_on_a_shared_cpu_unless_set_and_never_above_it():
    shared = _config("timing.priority=60", "timing.cpus=[0]", "virtual_rig.cpus=[0]")
    assert shared.rig_priority() == 60
    assert _config("timing.priority=60").rig_priority() == 50  # CPUs not shared: below
    assert _config("virtual_rig.priority=45").rig_priority() == 45
    with pytest.raises(ValueError, match=r"virtual_rig.priority = 55 is above timing.priority"):
        _config("virtual_rig.priority=55")


@pytest.mark.skipif(len(_cpus()) < 2, reason="needs two CPUs")
@pytest.mark.realtime
def test_the_logger_process_moves_off_the_real_time_cpu():
    before = os.sched_getaffinity(0)
    try:
        rt = [min(before)]
        rest = keep_off_cpus(rt)
        assert rest == sorted(before - set(rt))
        assert os.sched_getaffinity(0) == set(rest)
        assert keep_off_cpus(rest) is None  # nothing would be left: left alone
    finally:
        os.sched_setaffinity(0, before)


@pytest.mark.parametrize(
    "sets",
    [
        ["virtual_rig.share_cpu=never"],
        ["timing.cpus=[0]"],  # the operator's choice
        ["run.mode=lockstep"],
        ["backend.connect=true", "backend.can_channel=239.1.2.3", "backend.can_port=40000"],
    ],
)
def test_no_shared_cpu_where_it_does_not_fit(sets):
    cfg = _config(*sets)
    assert plan_cpus(cfg) is cfg


def test_always_shares_the_given_cpu():
    cfg = plan_cpus(_config("virtual_rig.share_cpu=always", "timing.cpus=[0]"))
    assert cfg.timing.cpus == [0] and cfg.virtual_rig.cpus == [0]


@pytest.mark.skipif(len(_cpus()) < 2, reason="needs two CPUs")
@pytest.mark.parametrize(
    "sets", [["virtual_rig.share_cpu=split"], ["backend.transport=zenoh"]], ids=["split", "zenoh"]
)
def test_split_gives_the_loop_a_cpu_of_its_own(sets):
    """Asked for, or by default over Zenoh, whose delivery threads queue behind the two main
    threads on one shared CPU."""
    cfg = plan_cpus(_config(*sets))
    (loop_cpu,) = cfg.timing.cpus
    assert cfg.virtual_rig.cpus == [c for c in _cpus() if c != loop_cpu]
    assert cfg.rig_priority() < cfg.timing.priority  # on CPUs of its own: below the loop
    # and rig run's own threads (log writer, telemetry) leave the loop's CPU to it
    assert off_the_loops_cpus(cfg, planned=True)
    assert not off_the_loops_cpus(_config(*sets), planned=False)


def test_no_real_time_options_for_a_lockstep_rig():
    cmd = virtual_hw_command(_config("run.mode=lockstep"))
    assert "--rt-priority" not in cmd and "--cpus" not in cmd


@pytest.fixture
def realtime():
    channel = f"rt-path-{next(_ids)}"
    rig_bus = can.Bus(interface="virtual", channel=channel)
    loop_bus = can.Bus(interface="virtual", channel=channel)
    server = RigServer(VirtualRig(seed=1), rig_bus, mode="realtime")
    server._t0 = time.monotonic() - 0.9  # the rig has been serving for 0.9 s (< max_catch_up_s)
    try:
        yield server, loop_bus
    finally:
        rig_bus.shutdown()
        loop_bus.shutdown()


#: the lease session id of the loop these tests play
SESSION = 0x0C0C


def _replies(bus: can.BusABC) -> list:
    out = []
    while (m := bus.recv(0.05)) is not None:
        out.append(p.decode(m))
    return out


def _request(counter: int, age_s: float = 0.0, flags: int = 0) -> can.Message:
    msg = p.encode(p.SampleRequest(counter, 0, flags, SESSION))
    msg.timestamp = time.time() - age_s
    return msg


@pytest.mark.realtime
def test_a_request_is_sampled_at_its_arrival_time(realtime):
    server, loop = realtime
    server.handle(_request(0, age_s=0.5, flags=p.RequestFlag.RESYNC))
    meta = [f for f in _replies(loop) if type(f) is p.SampleMeta]
    assert len(meta) == 1
    # arrived 0.5 s ago, rig time then ~0.4 s: sampled there, not at "now" (~0.9 s)
    assert 0.2e6 < meta[0].hw_time_us < 0.65e6
    assert server.rig.time_s < 0.65


@pytest.mark.realtime
def test_an_implausible_timestamp_means_now(realtime):
    server, loop = realtime
    msg = _request(0, flags=p.RequestFlag.RESYNC)
    msg.timestamp = 12.0  # another clock (a device's own): not within the last second
    server.handle(msg)
    meta = [f for f in _replies(loop) if type(f) is p.SampleMeta]
    assert meta and meta[0].hw_time_us > 0.8e6


def test_a_request_superseded_in_the_backlog_is_not_answered(realtime):
    server, loop = realtime
    older, newer = _request(0, 0.2, p.RequestFlag.RESYNC), _request(1, 0.1)
    server._backlog.append(newer)
    server.handle(older)
    assert server.counts["superseded"] == 1
    assert _replies(loop) == []
    server.handle(server._backlog.popleft())
    got = _replies(loop)
    assert [type(f) for f in got] == [p.AdSampleFrame, p.SampleMeta]
    assert got[0].counter == 1
    assert server.rig.rx_errors == 0  # skipping the older one is not a counter jump


def test_a_lockstep_request_is_never_skipped():
    channel = f"rt-path-{next(_ids)}"
    rig_bus = can.Bus(interface="virtual", channel=channel)
    loop = can.Bus(interface="virtual", channel=channel)
    try:
        server = RigServer(VirtualRig(seed=1), rig_bus, mode="lockstep")
        server._backlog.append(p.encode(p.SampleRequest(1, 1000, 0, SESSION)))
        server.handle(p.encode(p.SampleRequest(0, 1000, p.RequestFlag.RESYNC, SESSION)))
        assert len(_replies(loop)) == 2 and server.counts["superseded"] == 0
    finally:
        rig_bus.shutdown()
        loop.shutdown()


@pytest.mark.realtime
def test_a_pause_of_the_rig_process_pauses_the_emulated_clock(realtime):
    server, _ = realtime
    before = server.now_s()
    after = server._pause(0.1)
    assert after < before - 0.05  # the 0.1 s the process was away are not rig time
    assert server.counts["pauses"] == 1 and server.counts["paused_ms"] == 100


@pytest.mark.realtime
def test_a_pause_never_sets_the_clock_behind_the_plant(realtime):
    """The stall is seen one turn late: a request that arrived inside it was handled first, at
    its arrival time, and advanced the plant into the stall. The slip keeps the clock at the
    plant (else every request for as long again gets the same hardware time: missed samples,
    seen at 1 kHz as 10-20 in a row at the start of a run)."""
    server, _ = realtime
    inside = server.now_s() - 0.005  # the request arrived 95 ms into a 100 ms stall
    server.rig.advance_to(inside)
    plant = server.rig.time_s
    after = server._pause(0.1)
    assert after >= plant and server.now_s() >= plant
    # slipped by the ~5 ms of the stall after the request (plus the time this test took
    # between the two clock readings, on a slow or preempted host), not by the whole 100 ms
    assert server.counts["pauses"] == 1 and 4 <= server.counts["paused_ms"] < 100


def test_a_fifo_rig_gives_the_cpu_up_once_a_sample_pair_is_out(realtime, monkeypatch):
    """At the loop's priority the rig is not preempted by the loop's wake-up: it sends both
    frames of the pair, then yields, so the loop takes the pair at once."""
    server, loop_bus = realtime
    events: list[str] = []
    send = server.bus.send

    def sending(msg: can.Message, timeout: float | None = None) -> None:
        events.append(hex(msg.arbitration_id))
        send(msg, timeout)

    monkeypatch.setattr(server.bus, "send", sending)
    monkeypatch.setattr(os, "sched_yield", lambda: events.append("yield"))
    server.yield_after_reply = True
    server.handle(_request(0, flags=int(p.RequestFlag.RESYNC)))
    assert events == [hex(p.AD_SAMPLE_ID), hex(p.SAMPLE_META_ID), "yield"]
    assert [type(f) for f in _replies(loop_bus)] == [p.AdSampleFrame, p.SampleMeta]
    events.clear()
    server.yield_after_reply = False  # SCHED_OTHER (no --rt-priority): no yield
    server.handle(_request(1))
    assert events == [hex(p.AD_SAMPLE_ID), hex(p.SAMPLE_META_ID)]
