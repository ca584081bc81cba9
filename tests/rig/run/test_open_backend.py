"""Opening the link to a rig that is slow to start (rig.connection.backends.open_backend): the
attempts share one lease session, so a late answer to an earlier attempt's probe is this loop's."""

from __future__ import annotations

import itertools
import threading
import time

import can

from drivers import e2e
from drivers import protocol as p
from drivers.backends.session import LoopSession
from rig.connection.backends import open_backend
from rig.run.experiment import load_experiment
from virtual_hw.rig import VirtualRig
from virtual_hw.server import RigServer

_ids = itertools.count()


def test_a_rig_that_starts_late_answers_the_same_session_and_draws_one_probe_sample():
    channel = f"open-late-{next(_ids)}"
    rig_bus = can.Bus(interface="virtual", channel=channel)  # joined: frames queue for the rig
    server = RigServer(VirtualRig(seed=1), rig_bus, mode="lockstep")
    cfg = load_experiment(
        overrides=[
            "mode=lockstep",
            f'backend.options={{interface="virtual", channel="{channel}", '
            "open_timeout_s=0.3, heartbeat_s=0}",
            "backend.startup_timeout_s=10",
        ]
    )
    # the rig's process serves only after the first attempt's timing probe has timed out
    t = threading.Timer(0.5, server.serve_forever)
    t.start()
    be = None
    try:
        be = open_backend(cfg)
        assert server.lease.holder == be.session  # no other session's lease to wait out
        assert server.lease.grants == 1
        assert server.counts["samples"] == 1  # the probe was drawn once, answered again
        assert server.counts["retransmitted"] >= 1
        be.request_sample(0.001)
        s = be.read_sample(2.0)
        assert s is not None and s.hw_time_s == 0.001
    finally:
        if be is not None:
            be.close()
        t.cancel()
        server.stop()
        t.join(5.0)
        rig_bus.shutdown()


def test_a_pair_sealed_for_another_session_is_not_taken():
    """The E2E CRC covers the session of the request: a rig's answer to another session (a
    stale lease, another loop on the bus) with the same counter is dropped as failed."""
    me, other = LoopSession(session=0x1111), LoopSession(session=0x2222)
    req = me.request(0.001)
    other.request(0.001)  # the same counter
    ad = p.encode_payload(p.AdSampleFrame(req.counter, (1, 2, 3, 4, 5)))[1]
    meta = p.encode_payload(p.SampleMeta(req.counter, 0, 1000))[1]
    for_other = e2e.seal_sample_meta(ad, meta, other.session)
    me.feed(p.decode_payload(p.AD_SAMPLE_ID, ad), data=ad)
    assert me.feed(p.decode_payload(p.SAMPLE_META_ID, for_other), data=for_other) is None
    assert me.counts["e2e_failed"] == 1 and me.pending == req.counter
    mine = e2e.seal_sample_meta(ad, meta, me.session)
    me.feed(p.decode_payload(p.AD_SAMPLE_ID, ad), data=ad)
    s = me.feed(p.decode_payload(p.SAMPLE_META_ID, mine), data=mine)
    assert s is not None and s.codes == (1, 2, 3, 4, 5)
    assert time.perf_counter_ns() >= s.rx_time_ns


def test_a_stop_during_start_up_ends_the_wait_for_the_rig_and_says_why():
    """SIGTERM while the loop waits for its rig (a ``rig run`` killed during start-up: the
    children get their parent-death signal) used to wait the probe out and then blame the rig
    ("no sample... Is message authentication set up alike?"). The wait ends at its next look,
    and the stop says it was a signal during start-up; nothing was commanded."""
    from rig.run.loop_process import run_loop

    class AskedToStop:  # the loop process's SignalWaiter, as a SIGTERM 0.3 s in would make it
        def attach(self, supervisor):
            threading.Timer(0.3, supervisor.request_stop, ("signal", "SIGTERM")).start()

    cfg = load_experiment(
        overrides=[
            f'backend.options={{interface="virtual", channel="no-rig-{next(_ids)}", '
            "heartbeat_s=0}",  # nothing answers on this channel
            "backend.startup_timeout_s=60",
        ]
    )
    events = []
    t0 = time.monotonic()
    stop = run_loop(
        cfg,
        None,
        lambda kind, message, **data: events.append((kind, message)),
        apply_rt=False,
        signal_waiter=AskedToStop(),
        say=lambda line: None,
    )
    assert time.monotonic() - t0 < 30.0  # not the probe's 5 s times the start-up timeout's 60
    assert stop.kind == "signal"
    assert stop.message == "stopped during start-up: SIGTERM received"
    assert ("stop", stop.message) in events


def test_a_backend_running_another_timing_than_the_run_names_is_refused_before_a_cycle():
    """An operator's backend runs on its own clock: ``--mode lockstep`` with it ran in real
    time while the run's config.toml said lockstep. Opening it now refuses the mismatch and
    says which mode to ask for; the same mode is taken, and a lockstep rig paced on the loop's
    deadlines (timing.pacing = 'realtime') is either."""
    import pytest

    from drivers.errors import TimingMismatchError

    def opened(*overrides: str):
        be = open_backend(load_experiment(overrides=list(overrides)))
        be.close()
        return be

    with pytest.raises(TimingMismatchError, match=r"runs realtime .* use --mode realtime"):
        opened("backend.name=loopback_daq", "mode=lockstep")
    assert opened("backend.name=loopback_daq", "mode=realtime").timing == "realtime"
    assert opened("backend.name=sim", "mode=lockstep").timing == "lockstep"
    paced = opened("backend.name=sim", "mode=realtime", "timing.pacing=realtime")
    assert paced.timing == "lockstep"


def test_a_start_that_failed_before_any_backend_opened_says_nothing_was_commanded(tmp_path):
    """A backend whose constructor fails: the stop line said "(DA outputs not confirmed; rig
    watchdog)", as if a command might be out; nothing was ever sent, and it says so."""
    import subprocess
    import sys

    r = subprocess.run(
        [sys.executable, "-m", "rig.cli", "run", "--backend", "sim", "--mode", "lockstep",
         "--set", 'backend.options={seed="x"}', "--duration", "0.3", "--no-figures",
         "--no-telemetry", "--out", str(tmp_path / "run")],
        capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL,
    )  # fmt: skip
    assert r.returncode == 1, r.stderr
    assert "start-up failed: ValueError" in r.stderr
    assert "(no backend open: no DA command was sent)" in r.stderr
    assert "rig watchdog" not in r.stderr
