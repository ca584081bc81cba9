"""The true arm of the virtual rig: dynamics, Karnopp friction, wall contact (virtual_hw.plant)."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest
from scipy.integrate import solve_ivp

from virtual_hw.friction import KarnoppFriction
from virtual_hw.plant import ArmPlant, inverse_kinematics
from virtual_hw.wall import ComplianceFrame, WallContact, plate_zoh

Q_START = inverse_kinematics((-0.07, -0.21))


def frictionless(**kw) -> ArmPlant:
    return ArmPlant(friction=KarnoppFriction.none(), **kw)


def test_urdf_is_distributed_mass_arm():
    p = frictionless(wall=WallContact(enabled=False))
    inertias = p.model.inertias
    assert inertias[1].mass == pytest.approx(0.484)
    assert inertias[2].mass == pytest.approx(0.260)
    assert inertias[1].lever[0] == pytest.approx(0.15)  # com at l/2
    assert inertias[2].lever[0] == pytest.approx(0.135)
    # H11 of uniform rods: m1 l1^2/3 + m2 (l1^2 + l2^2/3 + l1 l2 cos q2) + ... at q2 = 0
    M = pin.crba(p.model, p.data, np.array([0.0, 0.0]))
    m1, m2, l1, l2 = 0.484, 0.260, 0.30, 0.27
    assert M[1, 1] == pytest.approx(m2 * l2**2 / 3)
    assert M[0, 0] == pytest.approx(m1 * l1**2 / 3 + m2 * (l1**2 + l2**2 / 3 + l1 * l2))


def test_start_pose_and_compliance_frame():
    p = frictionless(q0=Q_START)
    x, xd = p.tool()
    assert x == pytest.approx([-0.07, -0.21], abs=1e-12)
    assert xd == pytest.approx([0.0, 0.0])
    # Appendix D JointToTask with beta = -pi/2: x1 = -0.532 + xo2, x2 = -0.210 - xo1
    q1, q2 = Q_START
    xo = (
        0.3 * math.cos(q1) + 0.27 * math.cos(q1 + q2),
        0.3 * math.sin(q1) + 0.27 * math.sin(q1 + q2),
    )
    assert x[0] == pytest.approx(-0.532 + xo[1])
    assert x[1] == pytest.approx(-0.210 - xo[0])
    assert ComplianceFrame().to_task(ComplianceFrame().to_base(x)) == pytest.approx(x)


def test_kinetic_energy_conserved_without_friction_or_torque():
    p = frictionless(wall=WallContact(enabled=False), q0=(0.3, 1.0))
    p.v[:] = (2.0, -3.0)
    e0 = p.kinetic_energy()
    energies = []
    for _ in range(10):
        p.step(0.0, 0.0, 1000)
        energies.append(p.kinetic_energy())
    assert max(abs(e - e0) for e in energies) / e0 < 5e-3


def test_angular_momentum_about_base_conserved_with_only_elbow_torque():
    """tau2 is internal: d/dt (H v)_1 = tau1 = 0 (the Lagrangian does not depend on q1)."""
    p = frictionless(wall=WallContact(enabled=False), q0=(0.3, 1.0))
    p.v[:] = (1.0, 0.5)
    p0 = p.momentum()[0]
    for _ in range(5):
        p.step(0.0, 0.05, 1000)
        assert p.momentum()[0] == pytest.approx(p0, rel=1e-3, abs=1e-6)
    assert abs(p.v[1] - 0.5) > 0.1  # the elbow torque did something


def test_matches_independent_aba_integration():
    p = frictionless(wall=WallContact(enabled=False), q0=Q_START)
    tau = np.array([0.15, -0.03])
    T = 0.4
    p.step(*tau, n=round(T / p.h))

    model = pin.buildModelFromUrdf(_urdf())
    model.gravity.setZero()
    data = model.createData()

    def f(_t, y):
        return np.concatenate([y[2:], pin.aba(model, data, y[:2], y[2:], tau)])

    sol = solve_ivp(f, (0, T), np.array([*Q_START, 0.0, 0.0]), rtol=1e-10, atol=1e-12)
    q_ref, v_ref = sol.y[:2, -1], sol.y[2:, -1]
    assert p.q == pytest.approx(q_ref, abs=1e-3)  # first order in h: ~2.5e-4 rad here
    assert p.v == pytest.approx(v_ref, abs=2e-3)
    assert np.linalg.norm(q_ref - np.array(Q_START)) > 0.1


def _urdf() -> str:
    from virtual_hw.plant import default_urdf_path

    return str(default_urdf_path())


# -- friction ----------------------------------------------------------------------------------
FR = KarnoppFriction(viscous=(0.01, 0.004), coulomb=(0.04, 0.015), stiction=(0.06, 0.02))


def test_torque_below_stiction_does_not_move():
    p = ArmPlant(friction=FR, wall=WallContact(enabled=False), q0=Q_START)
    q0 = p.q.copy()
    p.step(0.055, 0.018, 5000)
    assert p.q.tolist() == q0.tolist()
    assert p.v.tolist() == [0.0, 0.0]
    assert p.stuck == [True, True]


def test_torque_above_stiction_breaks_away():
    p = ArmPlant(friction=FR, wall=WallContact(enabled=False), q0=Q_START)
    p.hold(1, Q_START[1])
    p.step(0.065, 0.0, 2000)
    assert p.v[0] > 0.05
    assert not p.stuck[0]


def test_coulomb_viscous_stop_time_and_no_chatter():
    """Joint 2 held, joint 1 coasting: I w' = -c w - Fc, stops at t = I/c ln(1 + c w0/Fc), stays."""
    p = ArmPlant(friction=FR, wall=WallContact(enabled=False), q0=Q_START)
    p.hold(1, Q_START[1])
    inertia = float(pin.crba(p.model, p.data, p.q)[0, 0])
    w0 = 2.0
    p.v[0] = w0
    c, fc = FR.viscous[0], FR.coulomb[0]
    t_stop = inertia / c * math.log(1 + c * w0 / fc)
    vs = []
    n = round(1.5 * t_stop / p.h)
    for _ in range(n):
        p.step(0.0, 0.0)
        vs.append(p.v[0])
    vs = np.array(vs)
    stopped = np.nonzero(vs == 0.0)[0]
    assert stopped.size
    assert stopped[0] * p.h == pytest.approx(t_stop, rel=0.01)
    assert np.all(vs[stopped[0] :] == 0.0)  # stuck for good: no chatter, no creep
    assert np.all(vs >= 0.0)  # friction never reverses the motion


def test_stick_slip_under_slowly_rising_torque():
    """A ramp of torque: stuck until the stiction level, then slips; no sign chatter at 10 kHz."""
    p = ArmPlant(friction=FR, wall=WallContact(enabled=False), q0=Q_START)
    p.hold(1, Q_START[1])
    breakaway = None
    for k in range(4000):
        tau = 0.1 * k / 4000
        p.step(tau, 0.0)
        if breakaway is None and p.v[0] != 0.0:
            breakaway = tau
    assert breakaway == pytest.approx(FR.stiction[0], abs=1e-4)


# -- wall --------------------------------------------------------------------------------------
def _press(k: float, push_n: float, seconds: float, friction=None):
    """Joint 1 held; joint 2 pushes the tool into the wall with ~push_n N."""
    p = ArmPlant(
        friction=friction if friction is not None else KarnoppFriction.none(),
        wall=WallContact(stiffness=k, damping=10.0),
        q0=inverse_kinematics((-0.002, -0.21)),
    )
    p.hold(0, p.q[0])
    J = pin.computeFrameJacobian(p.model, p.data, p.q, p._fid, pin.LOCAL_WORLD_ALIGNED)[:2]
    tau2 = float((p.frame.rotation @ J)[0, 1] * push_n)
    forces = []
    for _ in range(round(seconds / p.h)):
        p.step(0.0, tau2)
        forces.append(p.force)
    J = pin.computeFrameJacobian(p.model, p.data, p.q, p._fid, pin.LOCAL_WORLD_ALIGNED)[:2]
    expected = -tau2 / float((p.frame.rotation @ J)[0, 1])
    return p, np.array(forces), expected


@pytest.mark.parametrize("k", [1e3, 1e4, 1e6, 1e8])
def test_wall_force_sign_size_and_stability(k):
    p, forces, expected = _press(k, 5.0, 2.0)
    x, _ = p.tool()
    assert np.all(np.isfinite(forces))
    assert np.all(forces <= 0.0)  # unilateral: never pulls
    assert forces[-1] == pytest.approx(expected, rel=1e-3)  # static balance J^T F = -tau
    assert expected < -4.0  # pushing -> F1 negative (F_d = -3 N convention)
    assert x[0] > 0.0  # penetrating
    assert forces[-1] == pytest.approx(-k * x[0], rel=1e-3)  # F = -k x1 at rest
    tail = forces[-round(0.5 / p.h) :]
    assert tail.std() < 1e-3 * abs(expected)  # settled, no numerical oscillation


def test_wall_contact_unilateral_when_leaving():
    p, _, _ = _press(1e4, 5.0, 0.5)
    # pull the tool away hard: the force must drop to zero, never positive
    fs = []
    for _ in range(2000):
        p.step(0.0, 0.5)
        fs.append(p.force)
    fs = np.array(fs)
    assert np.all(fs <= 0.0)
    assert fs[-1] == 0.0
    x, _ = p.tool()
    assert x[0] < 0.0


def test_explicit_contact_law():
    w = WallContact(stiffness=1e4, damping=10.0)
    assert w.force(-1e-3, -1.0) == 0.0
    assert w.force(1e-3, 0.0) == pytest.approx(-10.0)
    assert w.force(1e-4, -1.0) == 0.0  # leaving fast: damping would pull; clamped
    assert WallContact(enabled=False).force(1e-3, 0.0) == 0.0


def test_friction_parameter_validation():
    with pytest.raises(ValueError, match="stiction"):
        KarnoppFriction(coulomb=(0.1, 0.1), stiction=(0.05, 0.2))
    with pytest.raises(ValueError, match="viscous"):
        KarnoppFriction(viscous=(-1.0, 0.0))


@pytest.mark.parametrize("zeta", [0.01, 0.38, 0.999999, 1.0, 1.000001, 2.0])
@pytest.mark.parametrize("frequency_hz", [1.0, 20.0, 1e3, 1e4])
@pytest.mark.parametrize("step_s", [1e-5, 1e-4, 2e-4])
def test_plate_zoh_is_the_matrix_exponential(frequency_hz, zeta, step_s):
    """The closed-form ZOH of the gauge plate equals scipy's expm of the augmented system
    [[A h, B h], [0, 0]] (under-, critically and over-damped, small and large w h)."""
    from scipy.linalg import expm

    w = 2 * math.pi * frequency_hz
    aug = np.zeros((3, 3))
    aug[:2, :2] = np.array([[0.0, 1.0], [-w * w, -2.0 * zeta * w]]) * step_s
    aug[:2, 2] = np.array([0.0, w * w]) * step_s
    e = expm(aug)
    want = [*e[:2, :2].ravel(), *e[:2, 2]]
    assert plate_zoh(frequency_hz, zeta, step_s) == pytest.approx(want, rel=1e-10, abs=1e-300)
