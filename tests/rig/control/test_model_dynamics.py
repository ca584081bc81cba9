"""rig.control.model inverse dynamics (2.5) vs Pinocchio RNEA and a port of Appendix D u_to_tau."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from rig.control.model import ArmParameters, NominalArm

BETA = -math.pi / 2


def u_to_tau_appendix_d(q1, q2, q_dot1, q_dot2, F1, F2, u1, u2, p: ArmParameters):
    """Line-by-line port of Appendix D ``u_to_tau`` (with the arm parameters of ``p``)."""
    m1, m2, l1, l2, lc1, lc2, I1, I2 = p.m1, p.m2, p.l1, p.l2, p.lc1, p.lc2, p.I1, p.I2
    sin, cos = math.sin, math.cos
    Jo = [
        [-l1 * sin(q1) - l2 * sin(q1 + q2), -l2 * sin(q1 + q2)],
        [l1 * cos(q1) + l2 * cos(q1 + q2), l2 * cos(q1 + q2)],
    ]
    Jo_dot = [
        [-l1 * cos(q1) * q_dot1 - l2 * cos(q1 + q2) * (q_dot1 + q_dot2),
         -l2 * cos(q1 + q2) * (q_dot1 + q_dot2)],
        [-l1 * sin(q1) * q_dot1 - l2 * sin(q1 + q2) * (q_dot1 + q_dot2),
         -l2 * sin(q1 + q2) * (q_dot1 + q_dot2)],
    ]  # fmt: skip
    R = [[cos(BETA), -sin(BETA)], [sin(BETA), cos(BETA)]]
    J = [[R[i][0] * Jo[0][j] + R[i][1] * Jo[1][j] for j in range(2)] for i in range(2)]
    J_dot = [[R[i][0] * Jo_dot[0][j] + R[i][1] * Jo_dot[1][j] for j in range(2)] for i in range(2)]
    Jq_dot = [J_dot[i][0] * q_dot1 + J_dot[i][1] * q_dot2 for i in range(2)]
    det = J[0][0] * J[1][1] - J[0][1] * J[1][0]
    Jinv = [[J[1][1] / det, -J[0][1] / det], [-J[1][0] / det, J[0][0] / det]]
    hh = [
        -(m2 * l1 * lc2 * sin(q2)) * q_dot2**2 - 2 * (m2 * l1 * lc2 * sin(q2)) * q_dot1 * q_dot2,
        (m2 * l1 * lc2 * sin(q2)) * q_dot1**2,
    ]
    H11 = m1 * lc1**2 + I1 + m2 * (l1 * l1 + lc2 * lc2 + 2 * l1 * lc2 * cos(q2)) + I2
    H12 = m2 * l1 * lc2 * cos(q2) + m2 * lc2 * lc2 + I2
    H22 = m2 * lc2 * lc2 + I2
    H = [[H11, H12], [H12, H22]]
    HJinv = [[H[i][0] * Jinv[0][j] + H[i][1] * Jinv[1][j] for j in range(2)] for i in range(2)]
    tau1 = (
        (HJinv[0][0] * (u1 - Jq_dot[0]) + HJinv[0][1] * (u2 - Jq_dot[1]))
        + hh[0]
        - (J[0][0] * F1 + J[1][0] * F2)
    )
    tau2 = (
        (HJinv[1][0] * (u1 - Jq_dot[0]) + HJinv[1][1] * (u2 - Jq_dot[1]))
        + hh[1]
        - (J[0][1] * F1 + J[1][1] * F2)
    )
    return np.array([tau1, tau2])


def _cases(n=30, seed=7):
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        q = rng.uniform(-math.pi, math.pi, 2)
        if abs(math.sin(q[1])) < 0.1:
            continue
        out.append((q, rng.uniform(-3, 3, 2), rng.uniform(-20, 20, 2), rng.uniform(-10, 10, 2)))
    return out


PARAMS = [ArmParameters(), ArmParameters.uniform_rods()]


@pytest.fixture(scope="module", params=PARAMS, ids=["lumped", "uniform_rods"])
def arm(request):
    return NominalArm(request.param)


@pytest.mark.parametrize(("q", "qd", "u", "F"), _cases())
def test_inverse_dynamics_matches_rnea_with_implied_acceleration(arm, q, qd, u, F):
    tau = arm.inverse_dynamics(q, qd, u, F)
    # Independent route: implied joint acceleration, then RNEA on a fresh Data of the same model.
    J = arm.jacobian(q)
    q_ddot = np.linalg.solve(J, u - arm.jdot_qdot(q, qd))
    data = arm.model.createData()
    tau_ref = pin.rnea(arm.model, data, q, qd, q_ddot) - J.T @ F
    np.testing.assert_allclose(tau, tau_ref, rtol=1e-10, atol=1e-10)
    # The commanded task acceleration is what the model then produces: J q_ddot + Jdot qdot = u.
    np.testing.assert_allclose(J @ q_ddot + arm.jdot_qdot(q, qd), u, atol=1e-10)


@pytest.mark.parametrize(("q", "qd", "u", "F"), _cases())
def test_inverse_dynamics_matches_appendix_d_u_to_tau(arm, q, qd, u, F):
    tau = arm.inverse_dynamics(q, qd, u, F)
    tau_ref = u_to_tau_appendix_d(*q, *qd, *F, *u, arm.arm)
    np.testing.assert_allclose(tau, tau_ref, rtol=1e-10, atol=1e-10)


def test_mass_matrix_and_nonlinear_effects_closed_form(arm):
    p = arm.arm
    q, qd = np.array([0.2, 0.9]), np.array([1.3, -0.6])
    H = arm.mass_matrix(q)
    c2, s2 = math.cos(q[1]), math.sin(q[1])
    H11 = p.m1 * p.lc1**2 + p.I1 + p.m2 * (p.l1**2 + p.lc2**2 + 2 * p.l1 * p.lc2 * c2) + p.I2
    H12 = p.m2 * p.l1 * p.lc2 * c2 + p.m2 * p.lc2**2 + p.I2
    H22 = p.m2 * p.lc2**2 + p.I2
    np.testing.assert_allclose(H, [[H11, H12], [H12, H22]], atol=1e-14)
    hk = p.m2 * p.l1 * p.lc2 * s2
    h = [-hk * qd[1] ** 2 - 2 * hk * qd[0] * qd[1], hk * qd[0] ** 2]
    np.testing.assert_allclose(arm.nonlinear_effects(q, qd), h, atol=1e-14)


def test_scalar_force_means_axis1_only():
    arm = NominalArm()
    q, qd, u = np.array([0.3, 0.8]), np.array([0.1, 0.2]), np.array([0.5, -0.5])
    np.testing.assert_allclose(
        arm.inverse_dynamics(q, qd, u, -3.0), arm.inverse_dynamics(q, qd, u, [-3.0, 0.0])
    )


def test_repeated_calls_are_independent():
    """The cached Pinocchio Data must not leak state between calls."""
    arm = NominalArm()
    a = (np.array([0.3, 0.8]), np.array([0.1, 0.2]), np.array([0.5, -0.5]), np.array([-3.0, 0]))
    b = (np.array([-1.0, 2.0]), np.array([2.0, -1.0]), np.array([3.0, 1.0]), np.array([1.0, 2]))
    first = arm.inverse_dynamics(*a)
    arm.inverse_dynamics(*b)
    arm.joint_to_task(b[0], b[1])
    arm.jdot_qdot(b[0], b[1])
    np.testing.assert_array_equal(arm.inverse_dynamics(*a), first)


@pytest.mark.parametrize("params", [ArmParameters(), ArmParameters.uniform_rods()])
def test_closed_form_per_cycle_path_matches_pinocchio(params):
    """The loop's float path (task_state, torque) is Pinocchio's model to rounding."""
    arm = NominalArm(params)
    rng = np.random.default_rng(7)
    for _ in range(300):
        q = rng.uniform([0.0, 0.3], [3.0, 2.8])
        qd = rng.uniform(-3.0, 3.0, 2)
        u = rng.uniform(-5.0, 5.0, 2)
        F = rng.uniform(-10.0, 10.0, 2)
        x, xd = arm.joint_to_task(q, qd)
        np.testing.assert_allclose(arm.task_state(*q, *qd), [*x, *xd], rtol=0, atol=1e-14)
        tau = arm.inverse_dynamics(q, qd, u, F)
        np.testing.assert_allclose(arm.torque(*q, *qd, *u, *F), tau, rtol=1e-12, atol=1e-13)


def test_closed_form_torque_refuses_a_singular_configuration():
    from rig.control.model import SingularConfigurationError

    with pytest.raises(SingularConfigurationError, match="singular"):
        NominalArm().torque(1.0, 1e-4, 0.0, 0.0, 0.0, 0.0, 0.0)
