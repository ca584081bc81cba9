"""Calibration procedures against the in-process virtual rig (sim backend, lockstep).

Each procedure is run with the scripted operator (bench actions through
``IoBackend.maintenance``) on a rig whose true sensor gains and offsets are set off nominal
(``OFF_NOMINAL``, as virtual_hw/rig_off_nominal.toml; the default rig's sensors are nominal),
and the result is compared with the rig's true scaling (``VirtualRig.sensors.true_scaling``).
The parameters are cut down (few presses, few contacts) so the tests stay fast; the full default
procedures are exercised by tests/calibration/test_calibration_acceptance.py.
"""

from __future__ import annotations

import dataclasses
import io
import threading
import time

import numpy as np
import pytest

from calibration.errors import CalibrationAbortedError
from calibration.procedures import (
    Context,
    GaugeProcedure,
    MotorProcedure,
    PotentiometerProcedure,
    Sampler,
    TachoProcedure,
    ZeroProcedure,
    calibrate,
    default_procedures,
    run_procedure,
)
from calibration.prompts import ConsoleOperator, QueueOperator, ScriptedOperator
from virtual_hw.sim_backend import SimBackend

OFF_NOMINAL = {
    "sensors.F1.gain_error": 0.08,
    "sensors.F1.offset_error": 0.1,
    "sensors.q1.gain_error": -0.04,
    "sensors.q1.offset_error": 0.03,
    "sensors.q2.gain_error": 0.03,
    "sensors.q2.offset_error": -0.02,
    "sensors.q1_dot.gain_error": 0.05,
    "sensors.q1_dot.offset_error": 0.02,
    "sensors.q2_dot.gain_error": -0.05,
    "sensors.q2_dot.offset_error": -0.015,
    "motors.gain_error": (0.05, -0.04),
}


def make_backend(seed: int = 3, **overrides) -> SimBackend:
    from virtual_hw.config import load_rig_config

    cfg = load_rig_config(None, {**OFF_NOMINAL, **overrides})
    b = SimBackend(cfg, seed=seed)
    b.open()
    return b


@pytest.fixture
def rig():
    b = make_backend()
    try:
        yield b
    finally:
        b.close()


def true_ratio(backend: SimBackend, motor: int) -> float:
    m = backend.rig.config.motors
    return m.v_tau_ratio[motor - 1] / (1 + m.gain_error[motor - 1])


def run(backend, proc, ctx=None, operator=None):
    ctx = ctx if ctx is not None else Context()
    sampler = Sampler(backend)
    sampler.start()
    op = operator if operator is not None else ScriptedOperator(backend)
    return run_procedure(proc, sampler, op, ctx), ctx


@pytest.mark.parametrize("joint", [1, 2])
def test_potentiometer_recovers_true_gain_and_offset(rig, joint):
    res, _ = run(rig, PotentiometerProcedure(joint=joint, samples=200))
    g, o = rig.rig.sensors.true_scaling()[f"q{joint}"]
    assert res.ok, res.verdict.reasons
    assert res.gain == pytest.approx(g, rel=1e-3)
    assert abs(res.offset - o) < 0.002
    assert len(res.points) == 6 and res.fit.max_residual < 0.005
    assert rig.rig.true_state()["da_volts"].tolist() == [0.0, 0.0]


@pytest.mark.parametrize("method", ["rate", "pot"])
def test_tacho_recovers_true_gain_and_offset(rig, method):
    ctx = Context()
    if method == "pot":
        ctx.accept(run(rig, PotentiometerProcedure(joint=1, samples=100), ctx)[0])  # pot first
    run(rig, ZeroProcedure(samples=500), ctx)
    res, _ = run(rig, TachoProcedure(joint=1, method=method), ctx)
    g, o = rig.rig.sensors.true_scaling()["q1_dot"]
    assert res.ok, res.verdict.reasons
    assert res.gain == pytest.approx(g, rel=3e-3)
    assert abs(res.offset - o) < 0.01
    assert res.points[0].step.tag == "zero"  # the AD offset point


def test_gauge_without_unrepeatability_is_fast_and_exact():
    b = make_backend(**{"wall.unrepeatability": 0.0})
    try:
        ctx = Context()
        run(b, ZeroProcedure(samples=500), ctx)
        proc = GaugeProcedure(repeats=2, repeat_count=3)
        res, _ = run(b, proc, ctx)
        g, o = b.rig.sensors.true_scaling()["F1"]
        assert res.ok, res.verdict.reasons
        assert res.gain == pytest.approx(g, rel=2e-3)
        assert abs(res.offset - o) < 0.05
        assert res.repeat is not None and res.repeat.max_dev_frac < 0.02
    finally:
        b.close()


def test_unrepeatable_gauge_with_too_few_presses_is_rejected_naming_the_reason(rig):
    res, _ = run(rig, GaugeProcedure(repeats=1, repeat_count=4))
    assert not res.ok
    assert any("gain uncertainty" in r and "F1" in r for r in res.verdict.reasons)
    # the spread of the presses is what the thesis calls unrepeatability (+-10 %)
    assert 0.01 < res.repeat.max_dev_frac < 0.12


@pytest.mark.parametrize("motor", [1, 2])
def test_motor_ratio_from_the_static_torque_balance(motor):
    b = make_backend(**{"wall.unrepeatability": 0.0})
    try:
        ctx = Context()
        truth = b.rig.sensors.true_scaling()
        for s in ("F1", "q1", "q2", "q1_dot", "q2_dot"):  # a perfectly calibrated rig
            ctx.gains[s], ctx.offsets[s] = truth[s]
        res, _ = run(b, MotorProcedure(motor=motor, contacts=2), ctx)
        assert res.ok, res.verdict.reasons
        assert res.gain == pytest.approx(true_ratio(b, motor), rel=0.01)
        assert all(p.info_dict()["F1_max"] < -2.0 for p in res.points)  # it pressed the wall
        assert b.rig.true_state()["da_volts"].tolist() == [0.0, 0.0]
    finally:
        b.close()


@pytest.mark.parametrize("motor", [1, 2])
def test_motor_ratio_on_the_default_soft_wall_counts_the_joint_inertia(motor):
    """On the default 1e3 N/m wall the joint turns ~0.1 rad over a ramp and swings at each turn
    of it: without the inertia term joint 1 read its ratio 2.3 % low (20x its stated 1-sigma
    with a repeatable gauge); the fitted H_ii brings both within 1 %."""
    from virtual_hw.config import load_rig_config

    b = SimBackend(load_rig_config(None, {"wall.unrepeatability": 0.0}), seed=1)
    b.open()
    try:
        ctx = Context()
        truth = b.rig.sensors.true_scaling()
        for s in ("F1", "q1", "q2", "q1_dot", "q2_dot"):
            ctx.gains[s], ctx.offsets[s] = truth[s]
        res, _ = run(b, MotorProcedure(motor=motor, contacts=6), ctx)
        assert res.ok, res.verdict.reasons
        assert res.gain == pytest.approx(true_ratio(b, motor), rel=0.01)
        assert any(f"joint {motor} inertia" in n for n in res.notes)
    finally:
        b.close()


class BowedPot:
    """A backend whose joint-1 potentiometer track is non-linear (worn)."""

    def __init__(self, inner):
        self.inner = inner
        self.timing = inner.timing

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def read_sample(self, timeout_s):
        s = self.inner.read_sample(timeout_s)
        if s is None:
            return s
        v = np.array(s.volts, dtype=float)
        v[1] += 0.03 * v[1] ** 2
        return dataclasses.replace(s, volts=v)


def test_nonlinear_potentiometer_is_rejected(rig):
    res, _ = run(BowedPot(rig), PotentiometerProcedure(joint=1, samples=50))
    assert not res.ok
    assert any("non-linearity" in r for r in res.verdict.reasons)


def test_console_operator_takes_the_typed_angle(rig):
    proc = PotentiometerProcedure(joint=2, angles=(0.5, 1.0, 1.5), samples=50)
    # Enter for the first angle, a typed value for the second (which is then wrong by 0.1 rad),
    # Enter for the third; then reject ("r") and quit on the redo.
    answers = io.StringIO("\n1.1\n\n\n")
    out = io.StringIO()
    res, _ = run(rig, proc, operator=ConsoleOperator(answers, out))
    assert [p.y for p in res.points] == [0.5, 1.1, 1.5]
    assert "Hold joint 2 at 1.0000 rad" in out.getvalue()
    with pytest.raises(CalibrationAbortedError):
        run(rig, proc, operator=ConsoleOperator(io.StringIO("q\n"), io.StringIO()))


def test_calibrate_runs_procedures_in_order_and_updates_the_context(rig):
    procs = default_procedures(["q1", "q2", "q1_dot"], overrides={"zero": {"samples": 200}})
    assert [p.signal for p in procs] == ["zero", "q1", "q2", "q1_dot"]
    sampler = Sampler(rig)
    sampler.start()
    rep = calibrate(procs, sampler, ScriptedOperator(rig))
    assert rep.ok and [r.signal for r in rep.results] == ["q1", "q2", "q1_dot"]
    assert rep.ctx.calibrated == {"q1", "q2", "q1_dot"}
    assert rep.zero is not None and rep.zero.n == 200


def test_queue_operator_bridges_a_worker_thread_and_a_ui(rig):
    """The TUI's operator: prompts go to a callback, answers come back from another thread,
    and the rig is kept fed meanwhile."""
    events = []
    op = QueueOperator(lambda kind, payload: events.append(kind) or ui_answer(kind, payload))

    def ui_answer(kind, payload):
        if kind == "prepare":
            threading.Timer(0.01, op.answer).start()  # the person presses "capture" later
        elif kind == "review":
            threading.Timer(0.01, op.answer, args=("accept",)).start()

    op.assist = rig  # "do it for me": bench actions on the virtual rig
    sampler = Sampler(rig)
    sampler.start()
    proc = PotentiometerProcedure(joint=1, angles=(0.8, 1.2, 1.6), samples=20)
    rep = calibrate([proc], sampler, op)
    assert rep.ok
    assert events.count("prepare") == 3 and "review" in events
    assert sampler.cycles > 3 * 20  # it idled while waiting
    assert not rig.rig.status().watchdog_tripped


def test_a_procedure_cut_short_leaves_no_bench_action_on_the_rig(rig):
    """An E-STOP (the TUI cancels its operator) while a joint is clamped and the arm presses
    the wall: the clamp stayed, the rig stayed in bench mode, and every later run was refused
    (hw_fault). Now the operator lets go of what it did: bench mode ends, DA at 0 V."""
    op = QueueOperator(lambda kind, payload: None)  # a person who never answers
    op.assist = rig
    sampler = Sampler(rig)
    sampler.start()
    proc = PotentiometerProcedure(joint=2, angles=(0.8, 1.2, 1.6), samples=20)
    threading.Timer(0.3, op.cancel).start()  # the E-STOP, while it waits at the clamp
    with pytest.raises(CalibrationAbortedError):
        run_procedure(proc, sampler, op, Context())
    assert "hold_joint" in op.actions[0] and op.actions[-1] == "release()"
    assert not rig.rig.bench_mode
    assert rig.rig.commanded_volts == (0.0, 0.0)
    scripted = ScriptedOperator(rig)  # the same for the scripted operator (rig calibrate)
    scripted.prepare(proc.steps(Context())[0], sampler)
    assert rig.rig.bench_mode
    scripted.let_go()
    assert not rig.rig.bench_mode and scripted.actions[-1] == "release()"


def test_waiting_on_a_person_is_paced_to_the_wall_clock_in_lockstep(rig):
    """A person works in wall time: while a lockstep rig waits on one, the sampler exchanges
    one sample per period of wall time (the rig advances as a real one would), instead of
    spinning the CPU and racing the rig's clock ahead."""
    assert rig.timing == "lockstep"
    sampler = Sampler(rig, period_s=5e-3)
    sampler.start()
    t_rig0, n0 = sampler.last.hw_time_s, sampler.cycles
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < 0.1:
        sampler.idle()
    elapsed = time.perf_counter() - t0
    idles = sampler.cycles - n0
    assert 1 <= idles <= elapsed / 5e-3 + 2
    assert sampler.last.hw_time_s - t_rig0 <= elapsed + 2 * 5e-3


class LateCommands(BowedPot):
    """A backend whose rig reports a tripped watchdog on some samples (commands came late)."""

    def __init__(self, inner, trip_at):
        super().__init__(inner)
        self.trip_at = set(trip_at)
        self.n = 0

    def read_sample(self, timeout_s):
        s = self.inner.read_sample(timeout_s)
        self.n += 1
        if s is not None and self.n in self.trip_at:
            s = dataclasses.replace(s, status=dataclasses.replace(s.status, watchdog_tripped=True))
        return s


def test_a_watchdog_trip_loses_one_motor_contact_not_the_calibration():
    b = make_backend(**{"wall.unrepeatability": 0.0})
    try:
        ctx = Context()
        truth = b.rig.sensors.true_scaling()
        for s in ("F1", "q1", "q2", "q1_dot", "q2_dot"):
            ctx.gains[s], ctx.offsets[s] = truth[s]
        proc = MotorProcedure(motor=2, contacts=6)
        late = LateCommands(b, trip_at={400})  # inside the first contact's drive
        res, _ = run(late, proc, ctx)
        lost = [p for p in res.points if "contact_lost" in p.info_dict()]
        assert len(lost) == 1 and lost[0].info_dict()["watchdog"] == 1.0
        assert res.ok, res.verdict.reasons
        assert res.gain == pytest.approx(true_ratio(b, 2), rel=0.01)
        # a trip while the outputs are at 0 V is re-armed and does not disturb a pot
        sampler = Sampler(LateCommands(b, trip_at={5, 9}))
        sampler.start()
        res2 = run_procedure(
            PotentiometerProcedure(joint=1, samples=20), sampler, ScriptedOperator(b), Context()
        )
        assert res2.ok and sampler.watchdog_rearms == 2
    finally:
        b.close()
