"""rig.control.model kinematics: Appendix D JointToTask/u_to_tau closed forms, finite diffs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rig.control.model import ArmParameters, ComplianceFrame, NominalArm, SingularConfigurationError

L1, L2 = 0.30, 0.27
BETA = -math.pi / 2
CO = np.array([-0.532, -0.210])


def joint_to_task_appendix_d(q, q_dot):
    """Direct port of Appendix D ``JointToTask``."""
    q1, q2 = q
    qd1, qd2 = q_dot
    xo1 = L1 * math.cos(q1) + L2 * math.cos(q1 + q2)
    xo2 = L1 * math.sin(q1) + L2 * math.sin(q1 + q2)
    xo_dot1 = (-L1 * math.sin(q1) - L2 * math.sin(q1 + q2)) * qd1 + (-L2 * math.sin(q1 + q2)) * qd2
    xo_dot2 = (L1 * math.cos(q1) + L2 * math.cos(q1 + q2)) * qd1 + (L2 * math.cos(q1 + q2)) * qd2
    x1 = CO[0] + math.cos(BETA) * xo1 - math.sin(BETA) * xo2
    x2 = CO[1] + math.sin(BETA) * xo1 + math.cos(BETA) * xo2
    x_dot1 = math.cos(BETA) * xo_dot1 - math.sin(BETA) * xo_dot2
    x_dot2 = math.sin(BETA) * xo_dot1 + math.cos(BETA) * xo_dot2
    return np.array([x1, x2]), np.array([x_dot1, x_dot2])


def jacobians_appendix_d(q, q_dot):
    """J = R Jo and J_dot q_dot as in Appendix D ``u_to_tau``."""
    q1, q2 = q
    qd1, qd2 = q_dot
    s1, c1 = math.sin(q1), math.cos(q1)
    s12, c12 = math.sin(q1 + q2), math.cos(q1 + q2)
    Jo = np.array([[-L1 * s1 - L2 * s12, -L2 * s12], [L1 * c1 + L2 * c12, L2 * c12]])
    Jo_dot = np.array(
        [
            [-L1 * c1 * qd1 - L2 * c12 * (qd1 + qd2), -L2 * c12 * (qd1 + qd2)],
            [-L1 * s1 * qd1 - L2 * s12 * (qd1 + qd2), -L2 * s12 * (qd1 + qd2)],
        ]
    )
    R = np.array([[math.cos(BETA), -math.sin(BETA)], [math.sin(BETA), math.cos(BETA)]])
    return R @ Jo, R @ Jo_dot @ np.asarray(q_dot)


def _samples(n=25, seed=1):
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        q = rng.uniform(-math.pi, math.pi, 2)
        if abs(math.sin(q[1])) < 0.1:
            continue
        out.append((q, rng.uniform(-3, 3, 2)))
    return out


@pytest.fixture(scope="module")
def arm():
    return NominalArm()


def test_defaults_are_appendix_d():
    p = ArmParameters()
    assert (p.m1, p.m2, p.l1, p.l2, p.lc1, p.lc2, p.I1, p.I2) == (
        0.484,
        0.260,
        0.30,
        0.27,
        0.30,
        0.27,
        0.0,
        0.0,
    )
    f = ComplianceFrame()
    assert f.beta == pytest.approx(-math.pi / 2)
    assert f.co == (-0.532, -0.210)
    np.testing.assert_allclose(f.rotation, [[0, 1], [-1, 0]], atol=1e-15)


@pytest.mark.parametrize(("q", "q_dot"), _samples())
def test_joint_to_task_matches_appendix_d(arm, q, q_dot):
    x, x_dot = arm.joint_to_task(q, q_dot)
    x_ref, x_dot_ref = joint_to_task_appendix_d(q, q_dot)
    np.testing.assert_allclose(x, x_ref, atol=1e-14)
    np.testing.assert_allclose(x_dot, x_dot_ref, atol=1e-13)


def test_known_configuration(arm):
    # Arm stretched along the base x axis: xo = (0.57, 0) -> x = CO + R xo = (-0.532, -0.78).
    x, _ = arm.joint_to_task([0.0, 0.0], [0.0, 0.0])
    np.testing.assert_allclose(x, [-0.532, -0.210 - 0.57], atol=1e-15)
    # Along the base y axis: xo = (0, 0.57) -> x = (-0.532 + 0.57, -0.210): beyond the wall.
    x, _ = arm.joint_to_task([math.pi / 2, 0.0], [0.0, 0.0])
    np.testing.assert_allclose(x, [0.038, -0.210], atol=1e-15)


@pytest.mark.parametrize(("q", "q_dot"), _samples())
def test_jacobian_matches_closed_form_and_finite_differences(arm, q, q_dot):
    J = arm.jacobian(q)
    J_ref, _ = jacobians_appendix_d(q, q_dot)
    np.testing.assert_allclose(J, J_ref, atol=1e-14)
    h = 1e-6
    J_fd = np.empty((2, 2))
    for j in range(2):
        dq = np.zeros(2)
        dq[j] = h
        xp, _ = arm.joint_to_task(q + dq, np.zeros(2))
        xm, _ = arm.joint_to_task(q - dq, np.zeros(2))
        J_fd[:, j] = (xp - xm) / (2 * h)
    np.testing.assert_allclose(J, J_fd, atol=1e-9)
    # x_dot = J q_dot
    _, x_dot = arm.joint_to_task(q, q_dot)
    np.testing.assert_allclose(x_dot, J @ q_dot, atol=1e-13)
    assert arm.det_jacobian(q) == pytest.approx(L1 * L2 * math.sin(q[1]), abs=1e-14)


@pytest.mark.parametrize(("q", "q_dot"), _samples())
def test_jdot_qdot_matches_closed_form_and_finite_differences(arm, q, q_dot):
    jdqd = arm.jdot_qdot(q, q_dot)
    _, ref = jacobians_appendix_d(q, q_dot)
    np.testing.assert_allclose(jdqd, ref, atol=1e-13)
    # d/dt (J(q(t))) q_dot along q(t) = q + t q_dot
    h = 1e-6
    fd = (arm.jacobian(q + h * q_dot) - arm.jacobian(q - h * q_dot)) / (2 * h) @ q_dot
    np.testing.assert_allclose(jdqd, fd, atol=1e-7)


@pytest.mark.parametrize("q2", [0.0, 1e-4, -3e-3, math.pi, math.pi - 2e-3, -math.pi + 1e-6])
def test_singular_configuration_raises(arm, q2):
    with pytest.raises(SingularConfigurationError, match=r"det J"):
        arm.inverse_dynamics([0.4, q2], [0.1, 0.2], [0.0, 0.0], [0.0, 0.0])
    with pytest.raises(SingularConfigurationError):
        arm.joint_acceleration([0.4, q2], [0.1, 0.2], [0.0, 0.0])


def test_singular_threshold_is_configurable():
    arm = NominalArm(singular_det=0.02)  # |sin q2| < 0.247
    with pytest.raises(SingularConfigurationError, match=r"0\.02"):
        arm.inverse_dynamics([0.0, 0.2], [0, 0], [0, 0], [0, 0])
    tau = NominalArm().inverse_dynamics([0.0, 0.2], [0, 0], [0, 0], [0, 0])
    assert np.all(np.isfinite(tau))


def test_nan_configuration_is_refused(arm):
    with pytest.raises(SingularConfigurationError):
        arm.inverse_dynamics([0.1, float("nan")], [0, 0], [0, 0], [0, 0])


def test_bad_shapes_and_parameters_are_refused(arm):
    with pytest.raises(ValueError, match="shape"):
        arm.jacobian([0.1, 0.2, 0.3])
    with pytest.raises(ValueError, match="m1"):
        ArmParameters(m1=0.0)
    with pytest.raises(ValueError, match="lc2"):
        ArmParameters(lc2=-0.1)
    with pytest.raises(ValueError, match="singular_det"):
        NominalArm(singular_det=0.0)


def test_other_compliance_frame():
    frame = ComplianceFrame(beta=0.3, co=(0.1, -0.2))
    arm = NominalArm(frame=frame)
    q, qd = np.array([0.3, 1.1]), np.array([0.4, -0.7])
    xo = arm.tool_position_base(q)
    R = np.array([[math.cos(0.3), -math.sin(0.3)], [math.sin(0.3), math.cos(0.3)]])
    x, x_dot = arm.joint_to_task(q, qd)
    np.testing.assert_allclose(x, np.array([0.1, -0.2]) + R @ xo, atol=1e-14)
    np.testing.assert_allclose(x_dot, arm.jacobian(q) @ qd, atol=1e-14)
