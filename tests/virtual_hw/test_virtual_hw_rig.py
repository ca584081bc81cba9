"""VirtualRig in-process: amplifiers, gauge, sensors, card, watchdog, faults, bench, determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers import e2e
from drivers import protocol as p
from drivers.backends.base import RigStatus
from drivers.card import code_to_volts, volts_to_code_nearest
from drivers.protocol import FaultKind, MaintOp, MaintStatus, ReadTrueIndex
from virtual_hw.config import validate_rig_config
from virtual_hw.rig import VirtualRig
from virtual_hw.sensors import NOMINAL


def exact_config(**sections):
    """No sensor errors, no noise, no unrepeatability, unless overridden."""
    ch = {"gain_error": 0.0, "offset_error": 0.0, "noise_rms_v": 0.0}
    data = {
        "sensors": {s: dict(ch) for s in ("F1", "q1", "q1_dot", "q2", "q2_dot")},
        "wall": {"unrepeatability": 0.0},
    }
    for key, value in sections.items():
        if key == "sensors":
            for s, v in value.items():
                data["sensors"].setdefault(s, {})
                if isinstance(v, dict):
                    data["sensors"][s].update(v)
                else:
                    data["sensors"][s] = v
        else:
            data.setdefault(key, {}).update(value)
    return validate_rig_config(data)


def test_sample_reads_nominal_scaling_when_exact():
    rig = VirtualRig(exact_config(), seed=0)
    codes, t, status = rig.sample()
    assert t == 0.0
    assert codes.dtype.kind == "i" and codes.shape == (5,)
    q = rig.plant.q
    for ch, (name, value) in enumerate(zip(NOMINAL, [0.0, q[0], 0.0, q[1], 0.0], strict=True)):
        g, o = NOMINAL[name]
        assert codes[ch] == volts_to_code_nearest((value - o) / g)  # the ADC: nearest code
        # reading back with the nominal scaling is within half an LSB of the truth (unbiased)
        assert abs(g * code_to_volts(int(codes[ch])) + o - value) <= g * 0.5 * 20 / 4096 + 1e-12
    assert not status.any_fault and not status.bench_mode


def test_default_rig_sensors_are_the_nominal_constants():
    """The thesis's constants are the default rig's calibration (virtual_hw/config.py)."""
    for seed in (0, 1, 7):
        for name, (g, o) in VirtualRig(seed=seed).sensors.true_scaling().items():
            assert (g, o) == pytest.approx(NOMINAL[name], rel=0, abs=1e-15), name


def test_true_sensor_errors_are_seeded_and_bounded():
    spreads = validate_rig_config(
        {"sensors": {"gain_error_spread": 0.02, "offset_error_spread_v": 0.01}}
    )
    a = VirtualRig(spreads, seed=5).sensors.true_scaling()
    b = VirtualRig(spreads, seed=5).sensors.true_scaling()
    c = VirtualRig(spreads, seed=6).sensors.true_scaling()
    assert a == b and a != c
    for name, (g, o) in a.items():
        g_nom, o_nom = NOMINAL[name]
        assert abs(g / g_nom - 1) <= 0.02 + 1e-12
        assert abs(o - o_nom) <= 0.01 * g_nom + 1e-12


def test_configured_gauge_gain_error_and_press():
    rig = VirtualRig(exact_config(sensors={"F1": {"gain_error": 0.08}}), seed=0)
    rig.bench("press_gauge", 0, -9.0)  # a 9 N push, F1 sign convention
    rig.advance(0.2)  # let the plate settle
    codes, _, status = rig.sample()
    assert status.bench_mode
    volts = code_to_volts(int(codes[0]))
    assert volts == pytest.approx(-9.0 / (9.0 * 1.08), abs=20 / 4096)
    assert rig.bench("read_true", ReadTrueIndex.F1) == pytest.approx(-9.0)
    rig.bench("release")
    rig.advance(0.2)
    assert not rig.status().bench_mode
    assert rig.true_state()["F_gauge"] == pytest.approx(0.0, abs=1e-3)


def test_gauge_unrepeatability_per_press_within_10_percent():
    rig = VirtualRig(exact_config(wall={"unrepeatability": 0.10}), seed=3)
    readings = []
    for _ in range(20):
        rig.bench("press_gauge", 0, -3.0)
        rig.advance(0.1)
        readings.append(rig.true_state()["F_gauge"])
        rig.bench("release")
        rig.advance(0.2)
    r = np.array(readings)
    assert np.all(np.abs(r / -3.0 - 1) <= 0.10 + 1e-3)
    assert r.std() > 0.03  # they do vary


def test_gauge_sees_force_through_plate_dynamics():
    rig = VirtualRig(exact_config(), seed=0)
    rig.bench("press_gauge", 0, -5.0)
    rig.advance(0.001)
    early = rig.true_state()["F_gauge"]
    assert -5.0 < early < 0.0  # lagging behind the step
    peak = 0.0
    for _ in range(100):
        rig.advance(0.0002)
        peak = min(peak, rig.true_state()["F_gauge"])
    assert peak < -5.0  # lightly damped plate overshoots (zeta 0.1)
    rig.advance(0.5)
    assert rig.true_state()["F_gauge"] == pytest.approx(-5.0, abs=1e-3)  # unit DC gain


def test_amplifier_sign_inversion_and_saturation():
    rig = VirtualRig(exact_config(), seed=0)
    rig.bench("hold_joint", 0, rig.plant.q[0])
    rig.bench("hold_joint", 1, rig.plant.q[1])
    # the loop sends V = -9.99 sat(tau ratio / 9.99): tau1 = 0.5 -> -0.25 V, tau2 = 0.1 -> -0.2 V
    assert rig.apply_da([-0.25, -0.2])
    rig.advance(0.001)
    tau = rig.true_state()["tau_applied"]
    assert tau[0] == pytest.approx(0.5, abs=2 * 20 / 4096)
    assert tau[1] == pytest.approx(0.1, abs=0.5 * 20 / 4096)
    sat = VirtualRig(exact_config(motors={"torque_limit": [3.0, 1.0]}), seed=0)
    sat.apply_da([-9.99, 9.99])
    sat.advance(0.001)
    assert sat.true_state()["tau_applied"] == pytest.approx([3.0, -1.0])


def test_amplifier_lag_and_fault():
    rig = VirtualRig(exact_config(motors={"lag_s": 0.002}), seed=0)
    rig.apply_da([-1.0, 0.0])
    rig.advance(0.002)
    assert rig.true_state()["tau_applied"][0] == pytest.approx(2.0 * (1 - math.exp(-1)), rel=0.01)
    rig.inject_fault("amplifier", 1)
    assert rig.status().amplifier_fault
    rig.advance(0.05)
    assert abs(rig.true_state()["tau_applied"][0]) < 1e-6
    rig.clear_faults()
    assert not rig.status().amplifier_fault


def test_commanded_torque_moves_arm_the_right_way():
    rig = VirtualRig(exact_config(plant={"coulomb": [0, 0], "stiction": [0, 0]}), seed=0)
    q0 = rig.plant.q.copy()
    for _ in range(200):
        rig.apply_da([-0.1, 0.0])  # tau1 = +0.2 N m
        rig.advance(0.001)
    assert rig.plant.q[0] > q0[0] + 0.05


def test_watchdog_trips_after_timeout_and_latches():
    rig = VirtualRig(exact_config(watchdog={"timeout_ms": 50}), seed=0)
    rig.advance(0.2)
    assert not rig.status().watchdog_tripped  # never commanded: nothing to time out
    assert rig.apply_da([-1.0, 1.0])
    rig.advance(0.050)
    assert not rig.status().watchdog_tripped
    assert rig.bench("read_da", 0) == pytest.approx(-1.0, abs=0.005)
    rig.advance(0.0002)
    assert rig.status().watchdog_tripped
    assert rig.bench("read_da", 0) == 0.0 and rig.bench("read_da", 1) == 0.0
    rig.advance(0.01)
    assert rig.true_state()["tau_applied"].tolist() == [0.0, 0.0]
    assert not rig.apply_da([-1.0, 1.0])  # refused until re-armed
    assert rig.bench("read_da", 0) == 0.0
    assert rig.apply_da([-1.0, 1.0], arm=True)  # the ARM flag re-arms
    assert not rig.status().watchdog_tripped
    rig.advance(0.1)
    assert rig.status().watchdog_tripped
    rig.bench("rearm_watchdog")
    assert not rig.status().watchdog_tripped
    assert rig.bench("read_da", 0) == 0.0  # outputs stay 0 V until the next command
    assert rig.apply_da([0.5, 0.0])


def test_zero_flag_forces_zero_volts():
    rig = VirtualRig(exact_config(), seed=0)
    rig.apply_da([-3.0, 2.0], zero=True)
    assert rig.bench("read_da", 0) == 0.0 and rig.bench("read_da", 1) == 0.0


def test_sensor_faults_stuck_disconnect_burst():
    rig = VirtualRig(exact_config(), seed=0)
    rig.apply_da([-0.1, 0.0])
    rig.advance(0.01)
    before, _, _ = rig.sample()
    rig.inject_fault("stuck", 1)
    rig.inject_fault(FaultKind.DISCONNECT, 3)
    for _ in range(50):
        rig.apply_da([-0.1, 0.0])
        rig.advance(0.002)
    codes, _, st = rig.sample()
    assert st.sensor_fault and st.fault_injected
    assert codes[1] == before[1]
    assert codes[3] == 4095  # +10 V rail
    rig.clear_faults()
    codes, _, st = rig.sample()
    assert codes[1] != before[1] and codes[3] != 4095 and not st.sensor_fault
    rig.inject_fault("noise_burst", 0.5)
    spread = np.std([rig.sample()[0][0] for _ in range(200)])
    assert spread > 50  # 0.5 V rms ~ 100 codes
    rig.advance(0.6)  # longer than noise_burst_s
    assert not rig.status().sensor_fault


def test_maintenance_dispatch_never_raises():
    rig = VirtualRig(seed=0)
    assert rig.maintenance(MaintOp.HOLD_JOINT, 7, 1.0)[0] == MaintStatus.BAD_INDEX
    assert rig.maintenance(MaintOp.SET_FAULT, 99, 1.0)[0] == MaintStatus.BAD_INDEX
    assert rig.maintenance(MaintOp.SET_FAULT, FaultKind.DROP, 2.0)[0] == MaintStatus.BAD_VALUE
    assert rig.maintenance(MaintOp.SET_FAULT, FaultKind.STUCK, 1.5)[0] == MaintStatus.BAD_VALUE
    assert rig.maintenance(MaintOp.SPIN_JOINT, 0, float("nan"))[0] == MaintStatus.BAD_VALUE
    assert rig.maintenance(200, 0, 0.0)[0] == MaintStatus.UNKNOWN_OP
    assert rig.maintenance(MaintOp.READ_TRUE, 42, 0.0)[0] == MaintStatus.BAD_INDEX
    status, t = rig.maintenance(MaintOp.PING, 0, 0.0)
    assert status == MaintStatus.OK and t == 0.0
    assert rig.maintenance(MaintOp.RESET_PLANT, 1, 0.5) == (MaintStatus.OK, 0.5)
    assert rig.plant.q[1] == 0.5


def test_bench_hold_and_spin():
    rig = VirtualRig(exact_config(), seed=0)
    rig.bench("hold_joint", 0, 1.2)
    rig.bench("spin_joint", 1, 2.0)
    q2 = rig.plant.q[1]
    for _ in range(100):
        rig.apply_da([-1.0, -1.0])  # torques do not move a held joint or change a spun rate
        rig.advance(0.001)
    assert rig.plant.q[0] == 1.2
    assert rig.plant.v[1] == 2.0
    assert rig.plant.q[1] == pytest.approx(q2 + 0.2, abs=1e-9)
    codes, _, st = rig.sample()
    g, _ = NOMINAL["q1_dot"]
    assert st.bench_mode
    assert g * code_to_volts(int(codes[4])) == pytest.approx(2.0, abs=g * 20 / 4096)
    rig.bench("release")
    assert not rig.status().bench_mode


def test_lockstep_determinism_bit_identical():
    def run(seed):
        rig = VirtualRig(seed=seed)
        rig.inject_fault("noise_burst", 0.05)
        out = []
        for k in range(300):
            rig.advance(0.001)
            codes, t, _ = rig.sample()
            out.append((codes.tolist(), t))
            rig.apply_da([-0.3 * math.sin(k / 50), 0.2])
        return out, rig.true_state()["q"].tolist()

    a, b, c = run(11), run(11), run(12)
    assert a == b
    assert a != c


def test_advance_accumulates_fractional_steps():
    rig = VirtualRig(seed=0)
    for _ in range(1000):
        rig.advance(0.00004)  # 0.4 step each
    assert rig.step_count == 400
    assert rig.time_s == pytest.approx(0.04)


def test_configured_faults_can_begin_mid_run():

    cfg = validate_rig_config(
        {"faults": {"start_s": 0.1, "amplifier_fault": True, "noise_burst": True}}
    )
    rig = VirtualRig(cfg, seed=1)
    rig.advance(0.05)
    _, _, st = rig.sample()
    assert not st.amplifier_fault and not st.fault_injected
    rig.advance(0.06)
    _, _, st = rig.sample()
    assert st.amplifier_fault and st.fault_injected
    assert rig.faults.burst_active(rig.step_count)


def test_command_delay_applies_the_da_after_the_sample_in_rig_time():
    rig = VirtualRig(validate_rig_config({"motors": {"command_delay_s": 0.0025}}), seed=1)
    rig.advance(0.01)
    rig.sample()
    assert rig.apply_da((2.0, -1.0))
    rig.advance(0.002)  # 2 ms after the sample: the old outputs still hold
    assert rig.da_out == (0.0, 0.0)
    rig.advance(0.001)  # 3 ms: the command took effect at 2.5 ms
    assert rig.da_out == pytest.approx((2.0, -1.0), abs=5e-3)
    rig.sample()
    rig.apply_da((0.0, 0.0), zero=True)  # a zero command is never delayed
    assert rig.da_out == (0.0, 0.0)


def test_sample_reply_is_the_encoded_sample_with_its_status():
    """The reply payloads decode to the codes a sample() of the same state gives, the status of
    rig.status() (watchdog, sensor fault, amplifier, bench, fault injected) and the rig clock,
    sealed for the session; and RigStatus's flags round-trip every status byte."""
    for flags in range(64):
        assert RigStatus.from_flags(flags).flags == flags
    states = [
        lambda r: None,
        lambda r: r.bench(MaintOp.SET_FAULT, FaultKind.STUCK, 2),
        lambda r: r.bench(MaintOp.SET_FAULT, FaultKind.AMPLIFIER, 1),
        lambda r: r.bench(MaintOp.PRESS_GAUGE, 0, -3.0),
        lambda r: r.advance(1.0),  # the watchdog trips (no DA command for 1 s)
    ]
    for i, put in enumerate(states):
        a, b = VirtualRig(config=exact_config(), seed=4), VirtualRig(config=exact_config(), seed=4)
        for r in (a, b):
            r.apply_da((0.5, -0.5), arm=True)
            r.advance(0.0123)
            put(r)
        ad, meta = a.sample_reply(i + 3, 0x4321)
        codes, t, status = b.sample()
        frame = p.decode_payload(p.AD_SAMPLE_ID, ad)
        m = p.decode_payload(p.SAMPLE_META_ID, meta)
        assert frame.counter == m.counter == i + 3
        assert list(frame.codes) == codes.tolist()
        assert m.status == status.flags == a.status().flags
        assert m.hw_time_us == round(t * 1e6)
        assert m.crc == e2e.sample_crc(ad, meta, 0x4321)
    assert {VirtualRig(config=exact_config(), seed=4).status().flags} == {0}


def test_the_true_force_after_a_bench_move_is_that_of_the_new_pose():
    """hold_joint places a joint at once; read_true's F1 was the last plant step's contact
    force until the next step, so a reading right after moving the arm off the wall could
    still be the force inside it (a race in a real-time rig, seen in CI). It is the wall's
    force at the pose placed, in and out of contact, before any step."""
    from virtual_hw.plant import inverse_kinematics

    rig = VirtualRig(seed=0)
    stiffness = rig.config.wall.stiffness
    q_in, q_out = inverse_kinematics((1e-3, -0.21)), inverse_kinematics((-1e-3, -0.21))
    for i in (0, 1):
        rig.maintenance(MaintOp.HOLD_JOINT, i, q_in[i])
    _, f_in = rig.maintenance(MaintOp.READ_TRUE, ReadTrueIndex.F1, 0.0)
    assert f_in == pytest.approx(-stiffness * 1e-3, rel=1e-3)  # before any step
    rig.advance(0.01)
    for i in (0, 1):
        rig.maintenance(MaintOp.HOLD_JOINT, i, q_out[i])
    assert rig.maintenance(MaintOp.READ_TRUE, ReadTrueIndex.F1, 0.0)[1] == 0.0
