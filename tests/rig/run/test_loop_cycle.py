"""The control cycle (rig.run.loop): Appendix D's order, dt from the hardware, accounting."""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
import pytest
from loop_fakes import RigFake

from rig.control.geometry import pose_for_task_point
from rig.control.model import NominalArm
from rig.run.experiment import load_experiment
from rig.run.loop_process import run_loop
from rig.run.pacing import DeadlineClock
from rig.run.record import columns_from_rows, record_layout
from rig.run.ring import RecordRing


def _cfg(*sets: str, rate: float = 500.0, duration: float = 0.6):
    return load_experiment(
        overrides=[f"rate_hz={rate}", f"duration_s={duration}", "mode=lockstep", *sets]
    )


def _run(cfg, be, spy=None):
    layout = record_layout(cfg)
    ring = RecordRing.create(layout.width, capacity=100_000)
    events: list = []
    try:
        if spy is not None:
            import rig.run.loop as loop_mod

            orig = loop_mod.ControlLoop.__init__

            def init(self, *a, **k):
                orig(self, *a, **k)
                spy(self)

            loop_mod.ControlLoop.__init__ = init
        try:
            stop = run_loop(cfg, ring, lambda *a, **k: events.append((a, k)), backend=be,
                            apply_rt=False, install_signals=False, layout=layout)  # fmt: skip
        finally:
            if spy is not None:
                loop_mod.ControlLoop.__init__ = orig
        rows = ring.take()
    finally:
        ring.close()
    return stop, columns_from_rows(layout, rows), events


class JitterFake(RigFake):
    """The rig's clock is what the controller must use: hw timestamps with jitter, and gaps."""

    def __init__(self, *a, **k):
        super().__init__(*a, **k)
        self.rng = np.random.default_rng(0)
        self.n = 0
        self.drop = set()

    def request_sample(self, step_s):
        # a real rig's period wobbles: advance 0.8 .. 1.2 periods
        super().request_sample(step_s * (0.8 + 0.4 * self.rng.random()))

    def read_sample(self, timeout_s):
        self.n += 1
        if self.n in self.drop:
            return None
        return super().read_sample(timeout_s)


def test_dt_comes_from_hardware_timestamps_and_t_from_the_first_sample():
    be = JitterFake()
    be.drop = {50, 51}  # two missed samples in a row
    seen: list[tuple[float, float]] = []

    def spy(loop):  # the first pass runs controller.step, the others controller.arm_cycle
        ctrl = loop.controller
        step, arm_cycle = ctrl.step, ctrl.arm_cycle

        def wrapped_step(t, dt, *a):
            seen.append((t, dt))
            return step(t, dt, *a)

        def wrapped_arm_cycle(arm, t, dt, *a):
            seen.append((t, dt))
            return arm_cycle(arm, t, dt, *a)

        ctrl.step, ctrl.arm_cycle = wrapped_step, wrapped_arm_cycle

    stop, c, _ = _run(_cfg(), be, spy)
    assert stop.kind == "end"
    valid = c["valid"] > 0
    hw = c["hw.hw_time_s"][valid]
    t = c["t"][valid]
    np.testing.assert_allclose(t, hw - hw[0], atol=1e-12)
    dts = np.array([d for _, d in seen])
    assert dts[0] == pytest.approx(1 / 500)  # Appendix D: the first pass uses the nominal dt
    np.testing.assert_allclose(dts[1:], np.diff(hw), atol=1e-12)  # then the rig's clock
    np.testing.assert_allclose(c["hw.dt"][valid][1:], np.diff(hw), atol=1e-12)
    assert np.std(dts[1:]) > 1e-4  # the jitter really reached the controller
    # the two missed ticks are in the log as such, and the next dt spans the gap
    missed = np.flatnonzero(c["valid"] < 0.5)
    assert len(missed) == 2 and np.isnan(c["measurement.F1"][missed]).all()
    assert c["timing.missed"][-1] == 2
    k = np.searchsorted(np.flatnonzero(valid), missed[-1])
    assert dts[k] > 1.5 / 500


def test_cycle_follows_appendix_d_order():
    """ref_sig at the sample's t; JointToTask of the measured q; u_to_tau of u; DA_convert."""
    be = RigFake()
    _stop, c, _ = _run(_cfg(duration=0.3), be)
    v = c["valid"] > 0
    t = c["t"][v]
    np.testing.assert_allclose(c["reference.x_r1"][v], -0.07 * np.cos(2 * np.pi * t / 4))
    np.testing.assert_allclose(c["reference.x_r2"][v], -0.21 + 0.07 * np.sin(2 * np.pi * t / 4))
    arm = NominalArm()
    from drivers.signals import SignalMap

    sm = SignalMap()
    i = int(v.sum()) // 2
    q = np.array([c["measurement.q1"][i], c["measurement.q2"][i]])
    qd = np.array([c["measurement.q1_dot"][i], c["measurement.q2_dot"][i]])
    x, _ = arm.joint_to_task(q, qd)
    np.testing.assert_allclose([c["state.x1"][i], c["state.x2"][i]], x)
    u = np.array([c["command.u1"][i], c["command.u2"][i]])
    tau = arm.inverse_dynamics(q, qd, u, (c["measurement.F1"][i], 0.0))
    np.testing.assert_allclose([c["command.tau1"][i], c["command.tau2"][i]], tau)
    da = sm.torque_to_da(tau)
    np.testing.assert_allclose([c["command.da1"][i], c["command.da2"][i]], da)
    np.testing.assert_allclose(be.writes[-1], [c["command.da1"][-1], c["command.da2"][-1]])
    # the controller's own u is what went into the law
    np.testing.assert_allclose(c["controller.u1"][v], c["command.u1"][v])
    assert c["controller.k_hat"][0] == pytest.approx(1e3)  # theta_hat(0) = 1e-3


def test_realtime_pacing_runs_the_same_control_path_as_lockstep():
    """Against a rig that advances exactly one period per request, deadline pacing changes
    nothing but the timing columns: the controller sees the same samples and dt."""
    cfg = _cfg(rate=250.0, duration=0.4)
    _, lock, _ = _run(cfg, RigFake())
    _, paced, _ = _run(_cfg("timing.pacing=realtime", rate=250.0, duration=0.4), RigFake())
    for k in lock:
        if not k.startswith("timing."):
            assert np.array_equal(lock[k], paced[k], equal_nan=True), k
    assert np.isnan(lock["timing.lateness_us"]).all()  # no deadlines in lockstep
    assert np.isfinite(paced["timing.lateness_us"]).all()


def test_status_seq_and_counters_are_logged():
    be = RigFake()
    _stop, c, events = _run(_cfg(duration=0.2), be)
    v = c["valid"] > 0
    assert np.all(np.diff(c["hw.seq"][v]) == 1) and c["timing.seq_gap"][-1] == 0
    assert np.all(c["hw.status"][v] == dataclasses.replace(be.rig.status()).flags)
    assert np.all(c["timing.compute_us"][v] > 0) and np.all(c["timing.rtt_us"][v] >= 0)
    kinds = [a[0] for a, _ in events]
    assert "start" in kinds and kinds[-1] == "stop"


def test_deadline_clock_skips_missed_ticks_never_bursts():
    clock = DeadlineClock(0.001, spin_us=0)
    clock.start(t0_ns=0)
    assert clock.advance(now_ns=500_000) == 0 and clock.tick == 1
    # a cycle that ended 3.5 periods late: the ticks 2, 3, 4 are skipped, next is tick 5
    assert clock.advance(now_ns=4_500_000) == 3
    assert clock.tick == 5 and clock.deadline_ns() == 5_000_000


def test_pose_for_task_point_inverts_joint_to_task():
    arm = NominalArm()
    for x in ([-0.07, -0.21], [0.0, -0.28], [-0.02, -0.15]):
        q = pose_for_task_point(np.array(x))
        assert q[1] > 0  # elbow branch of the experiment (Fig. 5.5f)
        np.testing.assert_allclose(arm.joint_to_task(q, np.zeros(2))[0], x, atol=1e-12)
    with pytest.raises(ValueError, match="reach"):
        pose_for_task_point(np.array([0.5, -0.21]))


class SlowToAnswerFake(RigFake):
    """A lockstep rig whose answers to the start-up requests are late: the first ``late`` reads
    time out (the answer is on its way; a CAN backend asks again for the same sample)."""

    def __init__(self, late: int) -> None:
        super().__init__()
        self.late = late
        self.requests = 0
        self._pending = False

    def request_sample(self, step_s: float) -> None:
        self.requests += 1
        self._pending = True
        super().request_sample(step_s)

    def read_sample(self, timeout_s: float):
        if self.late > 0:
            self.late -= 1
            time.sleep(min(timeout_s, 0.01))
            return None
        self._pending = False
        return super().read_sample(timeout_s)


def test_a_lockstep_rig_slow_at_start_up_gives_the_run_of_a_prompt_one():
    """At start-up (first sample, the flush after arming) a lockstep rig's late answer is waited
    for, not asked for again with a new request that would advance its plant twice."""
    cfg = _cfg(duration=0.2)
    prompt_be, slow_be = SlowToAnswerFake(0), SlowToAnswerFake(30)
    stop_p, prompt, _ = _run(cfg, prompt_be)
    stop_s, slow, _ = _run(cfg, slow_be)
    assert stop_p.kind == stop_s.kind == "end"
    assert slow_be.requests == prompt_be.requests
    for name in ("ad_volts.F1", "measurement.q1", "command.da1"):
        assert np.array_equal(prompt[name], slow[name]), name


def test_a_connected_rig_that_decides_another_timing_is_said():
    """--connect without a --mode: the rig decides the timing (a lockstep rig, the default
    run.mode = realtime); the log says which timing the run had, instead of running it
    silently (a mode named is required of the rig: the backend refuses it as it opens)."""
    rig = ("backend.connect=true", "backend.can_channel=239.1.2.3", "backend.can_port=40000")
    stop, _, events = _run(_cfg("mode=realtime", *rig), RigFake())
    assert stop.kind == "end"
    said = [a[1] for a, _ in events if a[0] == "info"]
    assert any("this run is lockstep, the timing of the rig it connected to" in m for m in said)
    stop, _, events = _run(_cfg(*rig), RigFake())  # the rig's own timing: nothing
    assert not [a for a, _ in events if "the timing of the rig" in a[1]]


@pytest.mark.parametrize("why", ["limit", "hw_fault"])
def test_the_sample_that_stops_the_run_is_recorded_and_the_stop_has_its_time(why):
    """A limit (F1 beyond force_max_N) or a rig fault flag stops the run on a sample that is
    read but never acted on: it is the log's last row (valid = 0, its AD volts, measurement and
    hw fields), and the stop event carries its time and cycle."""
    be = RigFake()
    if why == "limit":
        be.override_volts = {0: -6.0}  # -54 N on the gauge
        be.override_after_s = 0.2
    else:
        be.fault_after_s = 0.2
    stop, cols, events = _run(_cfg("force_max_N=40"), be)
    assert stop.kind == why, stop.message
    valid = cols["valid"]
    n = int(np.sum(valid > 0))
    assert valid[-1] == 0 and np.all(valid[:-1] > 0)
    t_stop = cols["t"][-1]
    assert t_stop == pytest.approx(cols["t"][-2] + 1 / 500, abs=1e-9)  # the next period's sample
    assert np.isfinite(cols["ad_volts.F1"][-1]) and np.isfinite(cols["hw.seq"][-1])
    assert np.isnan(cols["command.da1"][-1])  # nothing was sent for it
    if why == "limit":
        assert cols["measurement.F1"][-1] < -40.0  # the value the stop message names
    (stop_ev,) = [(a, k) for a, k in events if a[0] == "stop"]
    assert stop_ev[1]["t"] == pytest.approx(t_stop, abs=1e-12) and stop_ev[1]["cycle"] == n


def test_a_sample_rejected_as_implausible_keeps_its_values_in_the_log():
    """A garbled sample is not used (valid = 0, nothing sent) but what it said is recorded, at
    its own time. The controller's next dt spans it: the time of a rejected sample was taken
    as the controller's, so every integrator lost a period per rejection, and the rejected
    row and the next one had the same t."""

    class OneGarbledSample(RigFake):
        def read_sample(self, timeout_s: float):
            s = super().read_sample(timeout_s)
            if s is not None and abs(self.rig.time_s - 0.3) < 1e-9:
                volts = s.volts.copy()
                volts[1] += 1.0 / ((np.pi / 2) / 7.5)  # q1 pot: +1 rad in one period
                s = dataclasses.replace(s, volts=volts)
            return s

    stop, cols, _ = _run(_cfg(), OneGarbledSample())
    assert stop.kind == "end" and stop.data["rejected"] == 1
    (i,) = np.flatnonzero(cols["valid"] == 0)
    assert np.isnan(cols["command.da1"][i])
    q1 = cols["measurement.q1"]
    assert q1[i] - q1[i - 1] == pytest.approx(1.0, abs=0.01)
    hw, t, dt = cols["hw.hw_time_s"], cols["t"], cols["hw.dt"]
    assert t[i] == pytest.approx(hw[i] - hw[0], abs=1e-12)  # the rejected sample's own time
    assert np.all(np.diff(t) > 0), t[i - 2 : i + 3]
    assert dt[i + 1] == pytest.approx(2 * 0.002, abs=1e-12)  # 500 Hz: from the last one used
    assert dt[i - 1] == pytest.approx(0.002, abs=1e-12)


def test_samples_rejected_until_the_missed_limit_are_each_recorded_once():
    """Garbled samples from t = 0.3 s on: each is recorded once (valid = 0), and the one that
    reaches the missed limit is not recorded again as the sample that stopped the run."""

    class GarbledFrom(RigFake):
        def read_sample(self, timeout_s: float):
            s = super().read_sample(timeout_s)
            if s is not None and self.rig.time_s >= 0.3 - 1e-9:
                volts = s.volts.copy()
                volts[1] += (-1) ** round(self.rig.time_s * 500) / ((np.pi / 2) / 7.5)  # +-1 rad
                s = dataclasses.replace(s, volts=volts)
            return s

    stop, cols, _ = _run(_cfg("max_missed=20"), GarbledFrom())
    assert stop.kind == "missed", stop.message
    unused = cols["valid"] == 0
    assert int(unused.sum()) == 20
    seqs = cols["hw.seq"][unused]
    assert len(set(seqs.tolist())) == 20


def test_the_record_layout_is_known_without_the_compiled_controller():
    """``rig run``'s own process lays out the record (its log writer) without building a
    controller: it used to load the compiled kernels (~0.7 s of start-up) for the names of the
    controller's internals. The names are the controller's own, in its order."""
    import subprocess
    import sys

    code = (
        "import sys; from rig.run.experiment import ExperimentConfig; "
        "from rig.run.record import record_layout; record_layout(ExperimentConfig()); "
        "print('numba' in sys.modules)"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "False"
    from rig.control.controller import AdaptiveSlidingModeController

    cfg = load_experiment()
    names = AdaptiveSlidingModeController(cfg.controller).internal_names()
    layout = record_layout(cfg)
    assert [n for n in layout.names if n.startswith("controller.")] == [
        f"controller.{n}" for n in names if n != "t"
    ]


@pytest.mark.parametrize(
    ("broken", "said"),
    [
        (lambda s: (s.codes, s.volts), "a tuple, not an AdSample"),
        (lambda s: dataclasses.replace(s, volts=s.volts[:3]), "AdSample.volts has 3 values"),
        (lambda s: dataclasses.replace(s, status=0), "AdSample.status = 0: not a RigStatus"),
    ],
)
def test_a_backend_that_breaks_the_sample_contract_is_named_at_its_first_sample(broken, said):
    """An operator's backend returning something else than an AdSample of five channels was
    met as "not enough values to unpack" or an AttributeError mid-start; now the stop names
    the backend and what its sample gets wrong, with nothing commanded."""

    class Broken(RigFake):
        def read_sample(self, timeout_s):
            s = super().read_sample(timeout_s)
            return None if s is None else broken(s)

    be = Broken()
    stop, c, _ = _run(_cfg(), be)
    assert stop.kind == "exception"
    assert "BackendError: backend 'can': read_sample returned " in stop.message
    assert said in stop.message, stop.message
    assert be.writes == [] and be.zeroed >= 1 and len(c["t"]) == 0


def test_a_rig_not_reset_to_the_start_must_have_its_arm_there_or_is_refused():
    """A rig the run did not put at x_r(0) (--connect, an operator's backend) was driven from
    wherever its arm was: 0.29 m away, +-9.99 V on both motors at cycle 0 and |q1_dot| > 8
    rad/s within 16 ms. Now an arm more than safety.start_distance_max_m away is refused
    before any command but 0 V, saying how far (a rig that cannot be reset: no reset_plant)."""
    from virtual_hw.config import validate_rig_config

    off = validate_rig_config({"plant": {"q0": [0.90, 1.30]}})  # 29 mm from the circle's start
    be = RigFake(config=off)
    stop, _, _ = _run(_cfg("backend.name=loopback_daq"), be)  # an operator's backend
    assert stop.kind == "limit", stop.message
    assert stop.message.startswith("the arm starts 29 mm from the trajectory's start")
    assert "safety.start_distance_max_m = 0.01 m" in stop.message
    assert all(not np.any(v) for v in be.writes)  # nothing but 0 V went out
    wider = _cfg("backend.name=loopback_daq", "safety.start_distance_max_m=0.05")
    stop, _, _ = _run(wider, RigFake(config=off))
    assert stop.kind == "end", stop.message  # within a wider tolerance: run as found


def test_a_connected_virtual_rig_away_from_the_start_is_put_there():
    """A virtual rig (it answers reset_plant) the run connected to, its arm left elsewhere (a
    run before, the TUI's calibration): put at x_r(0), said, and the run goes on."""
    from virtual_hw.sim_backend import SimBackend

    be = SimBackend(config={"plant": {"q0": [0.90, 1.30]}}, seed=1)
    cfg = _cfg(
        "backend.connect=true",
        "backend.can_channel='239.1.1.1'",
        "backend.can_port=40000",
        duration=0.2,
    )  # fmt: skip  (reached in-process: the address is not used)
    stop, cols, events = _run(cfg, be)
    assert stop.kind == "end", stop.message
    said = [a[1] for a, _ in events if a[0] == "info" and "reset to q" in a[1]]
    assert said and said[0].endswith("(its arm was 29 mm away)"), said
    x1, x2 = cols["state.x1"][0], cols["state.x2"][0]
    assert math.dist((x1, x2), (-0.07, -0.21)) < 1e-3


def test_a_fault_flag_not_stopped_on_is_still_an_event():
    """safety.stop_on_hw_fault = false hid an amplifier fault completely: the run ended 'end',
    faults none. The run goes on (a bench test asked for it), and the flag is a fault event
    the first time it is seen, with what to check."""
    be = RigFake()
    be.fault_after_s = 0.3
    stop, _, events = _run(_cfg("safety.stop_on_hw_fault=false"), be)
    assert stop.kind == "end", stop.message
    faults = [a[1] for a, _ in events if a[0] == "fault"]
    assert len(faults) == 1, faults
    assert faults[0].startswith("rig reports amplifier_fault (the amplifiers: their supply")
    assert faults[0].endswith("not stopping (safety.stop_on_hw_fault = false)")
    stop, _, _ = _run(_cfg(), RigFake())  # the default: no fault, no event
    be = RigFake()
    be.fault_after_s = 0.3
    stop, _, _ = _run(_cfg(), be)
    assert stop.kind == "hw_fault" and "amplifier_fault (the amplifiers" in stop.message


def test_a_lossy_link_in_lockstep_is_a_fault_of_the_run():
    """drop_share = 0.5 on the rig: replies lost and asked for again, commands lost, a force
    peak of -8.6 N against -3.2 N, and the run said "faults: none". The backend's retransmits
    are a fault event the first time they are seen."""

    class Lossy(RigFake):
        def stats(self):
            return {"retransmits": 3 if self.rig.time_s > 0.2 else 0}

    stop, _, events = _run(_cfg(), Lossy())
    assert stop.kind == "end", stop.message
    faults = [(a[1], k) for a, k in events if a[0] == "fault"]
    assert len(faults) == 1 and faults[0][0].startswith("a sample request was sent again"), faults
    assert faults[0][1]["retransmits"] == 3
