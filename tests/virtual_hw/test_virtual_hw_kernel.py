"""The plant kernel (virtual_hw.kernel): closed form against Pinocchio, compiled against its own
source run interpreted (``kernel.interpreted``), and physical invariants of both."""

from __future__ import annotations

import math
import types
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from compile_notice import stderr_cold_then_warm
from numba.core.dispatcher import Dispatcher

from virtual_hw import kernel as vk
from virtual_hw.config import validate_rig_config
from virtual_hw.friction import KarnoppFriction
from virtual_hw.plant import FREE, HELD, SPUN, ArmPlant, default_urdf_path, inverse_kinematics
from virtual_hw.rig import VirtualRig
from virtual_hw.wall import WallContact

Q_START = inverse_kinematics((-0.07, -0.21))
NEAR_WALL = inverse_kinematics((-0.001, -0.21))

# a planar chain with every parameter the closed form has: offsets off the link axes, joint
# placements rotated about z, a base offset, inertial frames rotated about z
SKEWED_URDF = """<?xml version="1.0"?>
<robot name="skewed">
  <link name="base"/>
  <link name="link1">
    <inertial>
      <origin xyz="0.12 0.02 0.01" rpy="0 0 0.4"/>
      <mass value="0.7"/>
      <inertia ixx="1e-4" ixy="2e-5" ixz="0" iyy="4e-3" iyz="0" izz="4.2e-3"/>
    </inertial>
  </link>
  <link name="link2">
    <inertial>
      <origin xyz="0.10 -0.03 0.02" rpy="0 0 -0.2"/>
      <mass value="0.3"/>
      <inertia ixx="1e-4" ixy="-1e-5" ixz="0" iyy="1.6e-3" iyz="0" izz="1.9e-3"/>
    </inertial>
  </link>
  <link name="ee"/>
  <joint name="joint1" type="revolute">
    <parent link="base"/><child link="link1"/>
    <origin xyz="0.01 -0.02 0.1" rpy="0 0 0.2"/><axis xyz="0 0 1"/>
    <limit lower="-12.6" upper="12.6" effort="20" velocity="100"/>
  </joint>
  <joint name="joint2" type="revolute">
    <parent link="link1"/><child link="link2"/>
    <origin xyz="0.30 0.05 0" rpy="0 0 0.3"/><axis xyz="0 0 1"/>
    <limit lower="-12.6" upper="12.6" effort="5" velocity="100"/>
  </joint>
  <joint name="ee_fixed" type="fixed">
    <parent link="link2"/><child link="ee"/>
    <origin xyz="0.27 0.01 0" rpy="0 0 0.1"/>
  </joint>
</robot>
"""


@pytest.fixture(scope="module")
def skewed_urdf(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("urdf") / "skewed.urdf"
    path.write_text(SKEWED_URDF)
    return path


# -- dynamics against Pinocchio ----------------------------------------------------------------
@pytest.mark.parametrize("which", ["shipped", "skewed"])
def test_closed_form_dynamics_match_pinocchio(which, skewed_urdf):
    urdf = default_urdf_path() if which == "shipped" else skewed_urdf
    model = pin.buildModelFromUrdf(str(urdf))
    model.gravity.setZero()
    data = model.createData()
    p = vk.arm_parameters(model, model.getFrameId("ee"))
    assert p is not None
    rng = np.random.default_rng(1)
    for _ in range(200):
        q = rng.uniform(-4.0, 4.0, 2)
        v = rng.uniform(-10.0, 10.0, 2)
        tau = rng.uniform(-1.0, 1.0, 2)
        M = pin.crba(model, data, q)
        hq = vk.mass_matrix(q[1], p)
        assert hq == pytest.approx([M[0, 0], M[0, 1], M[1, 1]], rel=1e-9, abs=1e-12)
        b = pin.nonLinearEffects(model, data, q, v)
        assert vk.nonlinear_effects(q[1], v[0], v[1], p) == pytest.approx(b, rel=1e-9, abs=1e-9)
        a = pin.aba(model, data, q, v, tau)
        qdd = vk.forward_dynamics(q[1], v[0], v[1], tau[0], tau[1], p)
        assert qdd == pytest.approx(a, rel=1e-9, abs=1e-9)


@pytest.mark.parametrize("which", ["shipped", "skewed"])
def test_closed_form_tool_kinematics_match_pinocchio(which, skewed_urdf):
    urdf = default_urdf_path() if which == "shipped" else skewed_urdf
    model = pin.buildModelFromUrdf(str(urdf))
    data = model.createData()
    fid = model.getFrameId("ee")
    p = vk.arm_parameters(model, fid)
    rng = np.random.default_rng(0)
    for q in rng.uniform(-4, 4, size=(50, 2)):
        J = pin.computeFrameJacobian(model, data, q, fid, pin.LOCAL_WORLD_ALIGNED)
        xo = data.oMf[fid].translation
        px, py, j11, j12, j21, j22 = vk.tool_kinematics(q[0], q[1], p)
        assert [px, py] == pytest.approx(xo[:2].tolist(), abs=1e-12)
        assert [j11, j12, j21, j22] == pytest.approx(J[:2].ravel().tolist(), abs=1e-12)


def _pinocchio_steps(plant: ArmPlant, n: int, t0: float, t1: float) -> None:
    """n steps of ``plant`` with Pinocchio's H, h and tool Jacobian (the path of a non-planar
    chain) instead of the closed form."""
    m, g = plant.mode, plant.target
    plant._pinocchio_steps(n, plant._x, plant.kernel_parameters(), t0, t1, *m, *g)


def test_non_planar_chain_steps_with_pinocchio_dynamics(tmp_path):
    tilted = SKEWED_URDF.replace(
        '<axis xyz="0 0 1"/>\n    <limit lower="-12.6" upper="12.6" effort="5"',
        '<axis xyz="0 1 0"/>\n    <limit lower="-12.6" upper="12.6" effort="5"',
    )
    assert tilted != SKEWED_URDF
    path = tmp_path / "tilted.urdf"
    path.write_text(tilted)
    p = ArmPlant(urdf=path)
    assert not p.use_kernel
    p.use_kernel = True  # no closed form: stays on the Pinocchio path
    assert not p.use_kernel
    p.step(0.2, 0.0, 10)
    assert p.v[0] > 0.0


def test_pinocchio_driven_steps_match_the_closed_form_on_the_planar_arm():
    """The same step algorithm fed by Pinocchio (CRBA, nonLinearEffects, frame Jacobian) and by
    the closed form: a press on the wall with friction and a held joint, then free motion."""
    a = ArmPlant(wall=WallContact(stiffness=1e4, damping=10.0), q0=NEAR_WALL)
    b = ArmPlant(wall=WallContact(stiffness=1e4, damping=10.0), q0=NEAR_WALL)
    for p in (a, b):
        p.hold(0, NEAR_WALL[0])
    forces = []
    for k in range(200):
        if k == 100:
            for p in (a, b):
                p.release()
        t = (0.0, -0.3) if k < 100 else (0.08, 0.1)
        a.step(*t, n=10)
        _pinocchio_steps(b, 10, *t)
        assert a.q == pytest.approx(b.q, rel=0, abs=1e-9)
        assert a.v == pytest.approx(b.v, rel=0, abs=1e-9)
        assert a.force == pytest.approx(b.force, rel=1e-9, abs=1e-9)
        assert a.stuck == b.stuck
        assert a.reaction == pytest.approx(b.reaction, rel=1e-9, abs=1e-9)
        forces.append(b.force)
    assert min(forces) < -1.0 and forces[-1] == 0.0  # pressed, then left


# -- compiled against the same source interpreted ----------------------------------------------
def test_interpreted_twins_run_no_compiled_code():
    kernels = [n for n, o in vars(vk).items() if isinstance(o, Dispatcher)]
    assert {"advance", "plant_steps", "rig_steps", "dynamics"} <= set(kernels)
    for name in kernels:
        twin = getattr(vk.interpreted, name)
        assert type(twin) is types.FunctionType
        assert twin.__code__ is getattr(vk, name).py_func.__code__  # the same source
        for callee in kernels:  # and what it calls is interpreted as well
            assert twin.__globals__[callee] is getattr(vk.interpreted, callee)


def _pair(**kw) -> tuple[ArmPlant, ArmPlant]:
    a = ArmPlant(kernel=True, **kw)
    b = ArmPlant(kernel=False, **kw)
    assert a.use_kernel and not b.use_kernel
    return a, b


def _same(a: ArmPlant, b: ArmPlant) -> None:
    """The whole plant state (q, v, F1, stuck flags, reactions), bit for bit: numba compiles the
    IEEE operations of the source as written (no fastmath)."""
    assert a._x.tolist() == b._x.tolist()


def _run(a: ArmPlant, b: ArmPlant, tau, steps: int = 2000, chunk: int = 10) -> list[float]:
    forces = []
    for k in range(steps // chunk):
        t = tau(k * chunk * a.h)
        a.step(*t, n=chunk)
        for _ in range(chunk):
            b._step(*t)  # one step per call, as VirtualRig's Python path
        _same(a, b)
        forces.append(b.force)
    return forces


def test_free_swing_compiled_matches_interpreted():
    a, b = _pair(wall=WallContact(enabled=False), q0=Q_START)
    for p in (a, b):
        p.v[:] = (1.5, -2.0)
    _run(a, b, lambda t: (0.15 * np.cos(20 * t), -0.03))
    assert abs(b.q[0] - Q_START[0]) > 0.1


@pytest.mark.parametrize("k", [1e4, 1e8])
def test_pressing_on_the_wall_compiled_matches_interpreted(k):
    a, b = _pair(wall=WallContact(stiffness=k, damping=10.0), q0=NEAR_WALL)
    forces = _run(a, b, lambda t: (0.0, -0.2 if t < 0.12 else 0.1))
    assert min(forces) < -1.0  # it pressed
    assert forces[-1] == 0.0  # and left


def test_stiction_compiled_matches_interpreted():
    a, b = _pair(wall=WallContact(enabled=False), q0=Q_START)
    _run(a, b, lambda t: (0.055, 0.018) if t < 0.1 else (0.055 + 0.5 * (t - 0.1), 0.018))
    assert b.v[0] != 0.0  # broke away on the ramp


def test_stuck_at_rest_compiled_matches_interpreted():
    a, b = _pair(wall=WallContact(enabled=False), q0=Q_START)
    _run(a, b, lambda t: (0.05, 0.015), steps=500)
    assert b.stuck == [True, True]
    assert b.reaction[0] == pytest.approx(-0.05, abs=1e-9)


def test_held_and_spun_joints_compiled_matches_interpreted():
    a, b = _pair(wall=WallContact(stiffness=1e4, damping=10.0), q0=NEAR_WALL)
    for p in (a, b):
        p.hold(0, NEAR_WALL[0])
    forces = _run(a, b, lambda t: (0.0, -0.3), steps=1000)
    assert min(forces) < -1.0 and b.reaction[0] != 0.0
    for p in (a, b):
        p.release()
        p.spin(1, -2.0)
    _run(a, b, lambda t: (0.1, 0.0), steps=1000)
    assert b.mode == [FREE, SPUN] and b.v[1] == -2.0
    for p in (a, b):
        p.reset((0.2, 1.0))
        p.release()
        p.spin(0, 0.5)
        p.hold(1, 1.1)
    _run(a, b, lambda t: (0.0, 0.05), steps=500)
    assert b.mode == [SPUN, HELD] and b.q[1] == 1.1


def test_skewed_chain_compiled_matches_interpreted(skewed_urdf):
    a, b = _pair(urdf=skewed_urdf, friction=KarnoppFriction(), q0=(0.1, 0.8))
    for p in (a, b):
        p.v[:] = (-1.0, 3.0)
    _run(a, b, lambda t: (0.05, -0.02))


# -- invariants, of both ----------------------------------------------------------------------
@pytest.mark.parametrize("kernel", [True, False])
def test_work_energy_balance_of_a_free_swing(kernel):
    """No friction, no wall, constant torques: KE(T) - KE(0) = tau . (q(T) - q(0)) (the work;
    exact for the Euler positions, q+ = q + h v+), KE from Pinocchio's CRBA. Semi-implicit
    Euler's energy error is O(h): < 1e-3 of the kinetic energy here (half that at h / 2)."""
    p = ArmPlant(
        friction=KarnoppFriction.none(),
        wall=WallContact(enabled=False),
        q0=(0.3, 1.0),
        kernel=kernel,
    )
    p.v[:] = (2.0, -3.0)
    tau = np.array([0.1, -0.04])
    q0, e0 = p.q.copy(), p.kinetic_energy()
    for _ in range(10):
        p.step(*tau, n=200)
        work = float(tau @ (p.q - q0))
        assert p.kinetic_energy() - e0 == pytest.approx(work, abs=2e-3 * e0)
    assert abs(work) > 0.5 * e0  # the torques did work


@pytest.mark.parametrize("kernel", [True, False])
def test_held_joint_stays_put_and_spun_joint_keeps_its_rate(kernel):
    """Pressing on a stiff wall through the elbow with the shoulder held, then spinning the
    elbow: exact constraint values every step, the wall only ever pushes (F1 <= 0)."""
    p = ArmPlant(wall=WallContact(stiffness=1e6, damping=10.0), q0=NEAR_WALL, kernel=kernel)
    p.hold(0, NEAR_WALL[0])
    forces = []
    for _ in range(100):
        p.step(0.0, -0.3, 10)
        assert p.q[0] == NEAR_WALL[0] and p.v[0] == 0.0
        assert not p.stuck[0] and p.reaction[0] != 0.0  # the hand takes the reaction
        forces.append(p.force)
    p.spin(1, 1.5)  # away from the wall
    q1 = float(p.q[1])
    for k in range(1, 101):
        p.step(0.0, -0.3, 10)
        assert p.q[0] == NEAR_WALL[0] and p.v == pytest.approx([0.0, 1.5], abs=0)
        assert p.q[1] == pytest.approx(q1 + 1.5 * 10 * k * p.h, rel=0, abs=1e-12)
        forces.append(p.force)
    forces = np.array(forces)
    assert np.all(forces <= 0.0)
    assert forces.min() < -1.0 and forces[-1] == 0.0
    assert math.isfinite(p.reaction[1])  # the drive's torque


# -- the rig: amplifiers, gauge, watchdog ------------------------------------------------------
def _rig_pair(data: dict, seed: int = 0) -> tuple[VirtualRig, VirtualRig]:
    a = VirtualRig(validate_rig_config(data), seed=seed)
    b = VirtualRig(validate_rig_config(data), seed=seed)
    b.plant.use_kernel = False  # VirtualRig's Python path: Amplifiers, plant._step, GaugePlate
    assert a.plant.use_kernel
    return a, b


def _same_rig(a: VirtualRig, b: VirtualRig) -> None:
    assert a.step_count == b.step_count
    _same(a.plant, b.plant)
    assert a.amps.torque == pytest.approx(b.amps.torque, rel=0, abs=1e-12)
    assert a.gauge.y == pytest.approx(b.gauge.y, rel=1e-9, abs=1e-9)
    assert a.gauge.y_dot == pytest.approx(b.gauge.y_dot, rel=1e-9, abs=1e-6)
    assert a.gauge.factor == b.gauge.factor
    assert a.gauge.contacts == b.gauge.contacts
    assert a.watchdog.state == b.watchdog.state
    assert a.watchdog.tripped_at_step == b.watchdog.tripped_at_step


@pytest.mark.parametrize("lag_s", [0.0, 0.002])
def test_rig_taps_on_the_wall_match_the_python_path_with_the_same_gauge_factors(lag_s):
    """Repeated contacts (and a bench press) draw the same seeded factors, per contact, with
    the compiled rig_steps as on VirtualRig's Python path (Amplifiers.step, the interpreted plant
    step, GaugePlate.step); amplifier lag, plant and plate agree."""
    data = {
        "plant": {"q0": list(NEAR_WALL)},
        "motors": {"lag_s": lag_s},
        "wall": {"unrepeatability": 0.1, "recontact_s": 0.005},
    }
    a, b = _rig_pair(data, seed=4)
    inside = np.array(inverse_kinematics((0.003, -0.21)))
    outside = np.array(inverse_kinematics((-0.004, -0.21)))
    factors = []
    for k in range(400):
        # a joint PD on a target alternately 3 mm inside and 4 mm outside the wall, 15 ms each;
        # volts from the Python-path rig, the same to both (tau1 = -2 V1, tau2 = -V2 / 2)
        qd = inside if (k // 15) % 2 == 0 else outside
        tau = 20.0 * (qd - b.plant.q) - 0.5 * b.plant.v
        volts = (float(np.clip(-tau[0] / 2, -9.9, 9.9)), float(np.clip(-2 * tau[1], -9.9, 9.9)))
        if k == 230:
            for r in (a, b):
                r.bench("press_gauge", 0, -2.0)
        if k == 260:
            for r in (a, b):
                r.bench("release")
        for r in (a, b):
            r.apply_da(volts)
            r.advance(1e-3)
        _same_rig(a, b)
        factors.append(a.gauge.factor)
    assert b.gauge.contacts >= 6
    assert len(set(factors)) >= 6
    assert all(0.9 <= f <= 1.1 for f in factors)


@pytest.mark.parametrize("compiled", [True, False])
def test_gauge_new_contacts_at_the_quiet_time_boundary_match_gauge_plate(compiled):
    """Gaps of need - 1, need, need + 1 zero-force steps: rig_steps (compiled, or its source
    interpreted) stops after the step that starts a new contact (also inside a chunk) and the
    factor is drawn as by GaugePlate.step."""
    from virtual_hw.wall import GaugePlate

    def gauge() -> GaugePlate:
        return GaugePlate(100.0, 0.1, 1e-4, 0.1, 0.005, np.random.default_rng(9))

    ga, gb = gauge(), gauge()
    need = ga._quiet_steps_needed
    assert need == 50
    rig_steps = vk.rig_steps if compiled else vk.interpreted.rig_steps
    plant = ArmPlant(wall=WallContact(enabled=False))  # no wall: the load is all the gauge sees
    x, p, amps = plant._x, plant.kernel_parameters(), np.zeros(vk.N_A)
    amps[vk.A_ALPHA] = 1.0
    segments = [(-1.0, 30), (0.0, need - 1), (-1.0, 5), (0.0, need), (-1.5, 5), (0.0, need + 1)]
    segments += [(-0.5, 7), (0.0, 3 * need), (-2.0, 1), (0.0, need), (3.0, 40), (0.0, 10)]
    for load, n in segments:
        done = 0
        while done < n:  # as VirtualRig._integrate
            done += rig_steps(n - done, x, p, amps, ga._g, load, FREE, FREE, 0.0, 0.0)
            if ga._g[vk.G_NEW]:
                ga._g[vk.G_NEW] = 0.0
                ga.new_contact()
        for _ in range(n):
            gb.step(load)
        assert ga.contacts == gb.contacts
        assert ga.factor == gb.factor
        assert ga.reading == pytest.approx(gb.reading, rel=1e-12, abs=1e-12)
        assert ga._quiet_steps == gb._quiet_steps
    assert gb.contacts == 5  # a gap of need - 1 steps is the same contact, need or more a new one


def test_rig_watchdog_trip_inside_an_advance_matches_the_python_path():
    a, b = _rig_pair({"motors": {"lag_s": 0.001}})
    for r in (a, b):
        r.apply_da((-0.2, -0.1))
        r.advance(0.0123)
        r.apply_da((-0.2, -0.1))
        r.advance(0.2)  # the 50 ms watchdog trips in here: outputs 0 V from that step on
    _same_rig(a, b)
    assert a.watchdog.tripped_at_step is not None
    assert a.amps.target == (0.0, 0.0)


def test_rig_uses_the_kernel_by_default():
    rig = VirtualRig(seed=0)
    assert rig.plant.use_kernel


# -- compilation notice ------------------------------------------------------------------------
def test_one_compile_notice_on_a_cold_cache_none_when_warm(tmp_path):
    cold, warm = stderr_cold_then_warm(
        "from virtual_hw.plant import ArmPlant; ArmPlant().step(0.1, 0.0, 10)", tmp_path
    )
    assert cold.count("compiling the plant kernel") == 1
    assert "compiling" not in warm
