"""Nominal model of the planar 2R arm, built with Pinocchio (Lanzon 1997, Chapter 2 and Appendix D).

The arm moves in the horizontal plane (no gravity term, as Appendix D's ``hh`` has none). Joint 1
rotates about the base z axis, joint 2 sits at the end of link 1; the tool point is at the end of
link 2. Angles in rad, lengths in m, masses in kg, inertias in kg m^2, torques in N m.

Task space is the *compliance frame* C of Appendix D (``JointToTask``): with ``xo`` the tool point
in the base frame O,

    x = CO + cRo(beta) xo,        cRo(beta) = [[cos beta, -sin beta], [sin beta, cos beta]],

beta = -pi/2 ("from C to O anticlockwise") and CO = (-0.532, -0.210) m ("from C to O wrt C"). The
wall is the line x1 = 0 of that frame. The transformation Jacobian is J = cRo Jo (Appendix D
``u_to_tau``), and the inverse-dynamics law is eq. (2.5)

    tau = H_hat(q) J^-1 (u - J_dot q_dot) + h_hat(q, q_dot) - J^T F,

with u the task-space acceleration command [m/s^2] and F the contact force in the compliance frame
[N]. The nominal model is Appendix D's lumped one by default: point masses m1, m2 at lc1 = l1,
lc2 = l2 and I1 = I2 = 0. :class:`ArmParameters` also describes a distributed-mass arm
(:meth:`ArmParameters.uniform_rods`), which is what the virtual rig's true arm is.

H is Pinocchio's CRBA, h = C(q, q_dot) q_dot is ``nonLinearEffects`` (gravity is zero), Jo and
J_dot q_dot come from the tool frame's Jacobian and classical acceleration at zero joint
acceleration. One Pinocchio ``Data`` object per :class:`NominalArm` is reused on every call, so a
call of :meth:`NominalArm.inverse_dynamics` costs tens of microseconds; an instance is therefore not
thread-safe (make one per thread).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pinocchio as pin

from rig.control.geometry import ArmParameters, ComplianceFrame
from rig.errors import SingularConfigurationError

__all__ = [
    "CLOSED_FORM_FIELDS",
    "ArmParameters",
    "ComplianceFrame",
    "NominalArm",
    "SingularConfigurationError",
    "task_state_closed_form",
    "torque_closed_form",
]


def _as2(name: str, value) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (2,):
        raise ValueError(f"{name} must have shape (2,), got {arr.shape}")
    return arr


class NominalArm:
    """The controller's nominal model: kinematics into the compliance frame and the law (2.5).

    Parameters
    ----------
    arm:
        Link parameters (default: Appendix D's lumped model).
    frame:
        Compliance frame placement (default: Appendix D's beta = -pi/2, CO = (-0.532, -0.210) m).
    singular_det:
        [m^2] a configuration with |det J| = l1 l2 |sin q2| below this is refused with
        :class:`SingularConfigurationError`. The default 1e-3 m^2 corresponds to |sin q2| < 0.012
        (q2 within 0.7 degrees of 0 or pi) for the thesis arm; the experiment's workspace keeps
        |det J| above about 0.05 m^2.
    """

    def __init__(
        self,
        arm: ArmParameters | None = None,
        frame: ComplianceFrame | None = None,
        singular_det: float = 1e-3,
    ) -> None:
        self.arm = arm if arm is not None else ArmParameters()
        self.frame = frame if frame is not None else ComplianceFrame()
        if not (math.isfinite(singular_det) and singular_det > 0):
            raise ValueError(f"singular_det = {singular_det!r} must be finite and > 0")
        self.singular_det = float(singular_det)
        self.model = self._build_model(self.arm)
        self.data = self.model.createData()
        self.tip_frame_id = self.model.getFrameId("tool")
        self._R = np.array(self.frame.rotation)
        self._co = np.array(self.frame.co)
        self._zero2 = np.zeros(2)
        self._lwa = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        a = self.arm
        # closed-form coefficients of the planar 2R dynamics (see :meth:`task_state`,
        # :meth:`torque`): H11 = c0 + 2 c1 cos q2, H12 = c2 + c1 cos q2, H22 = c2,
        # h = c1 sin q2 (-(2 q1_dot q2_dot + q2_dot^2), q1_dot^2)
        self._c0 = a.m1 * a.lc1**2 + a.I1 + a.m2 * (a.l1**2 + a.lc2**2) + a.I2
        self._c1 = a.m2 * a.l1 * a.lc2
        self._c2 = a.m2 * a.lc2**2 + a.I2
        (r00, r01), (r10, r11) = self._R.tolist()
        co1, co2 = float(self._co[0]), float(self._co[1])
        self._closed_form = (
            float(a.l1), float(a.l2), r00, r01, r10, r11, co1, co2,
            float(self._c0), float(self._c1), float(self._c2), self.singular_det,
        )  # fmt: skip

    # -- model ---------------------------------------------------------------------------------
    @staticmethod
    def _build_model(arm: ArmParameters) -> pin.Model:
        """Two revolute-z joints in the horizontal plane, no gravity, a ``tool`` tip frame."""
        model = pin.Model()
        model.name = "lanzon_2r_nominal"
        model.gravity = pin.Motion.Zero()
        eye = np.eye(3)
        j1 = model.addJoint(0, pin.JointModelRZ(), pin.SE3.Identity(), "joint1")
        model.appendBodyToJoint(
            j1,
            pin.Inertia(arm.m1, np.array([arm.lc1, 0.0, 0.0]), np.diag([0.0, arm.I1, arm.I1])),
            pin.SE3.Identity(),
        )
        j2 = model.addJoint(
            j1, pin.JointModelRZ(), pin.SE3(eye, np.array([arm.l1, 0, 0])), "joint2"
        )
        model.appendBodyToJoint(
            j2,
            pin.Inertia(arm.m2, np.array([arm.lc2, 0.0, 0.0]), np.diag([0.0, arm.I2, arm.I2])),
            pin.SE3.Identity(),
        )
        model.addFrame(
            pin.Frame("tool", j2, pin.SE3(eye, np.array([arm.l2, 0, 0])), pin.FrameType.OP_FRAME)
        )
        return model

    # -- kinematics ----------------------------------------------------------------------------
    def joint_to_task(self, q, q_dot) -> tuple[np.ndarray, np.ndarray]:
        """Appendix D ``JointToTask``: tool position x [m] and velocity x_dot [m/s] in frame C."""
        q = _as2("q", q)
        q_dot = _as2("q_dot", q_dot)
        model, data = self.model, self.data
        pin.forwardKinematics(model, data, q, q_dot)
        pin.updateFramePlacement(model, data, self.tip_frame_id)
        xo = data.oMf[self.tip_frame_id].translation[:2]
        xo_dot = pin.getFrameVelocity(model, data, self.tip_frame_id, self._lwa).linear[:2]
        R = self._R
        return self._co + R @ xo, R @ xo_dot

    def tool_position_base(self, q) -> np.ndarray:
        """Tool point xo [m] in the base frame O (Appendix D ``xo1, xo2``)."""
        q = _as2("q", q)
        pin.framesForwardKinematics(self.model, self.data, q)
        return self.data.oMf[self.tip_frame_id].translation[:2].copy()

    def _jo(self, q: np.ndarray) -> np.ndarray:
        """Base-frame Jacobian Jo (2, 2) of the tool point (Appendix D ``Jo``)."""
        jac = pin.computeFrameJacobian(self.model, self.data, q, self.tip_frame_id, self._lwa)
        return jac[:2, :]

    def jacobian(self, q) -> np.ndarray:
        """Transformation Jacobian J = cRo Jo (2, 2) [m/rad] (Appendix D ``u_to_tau``)."""
        return self._R @ self._jo(_as2("q", q))

    def jdot_qdot(self, q, q_dot) -> np.ndarray:
        """J_dot q_dot (2,) [m/s^2]: tool acceleration in frame C at zero joint acceleration."""
        q = _as2("q", q)
        q_dot = _as2("q_dot", q_dot)
        pin.forwardKinematics(self.model, self.data, q, q_dot, self._zero2)
        acc = pin.getFrameClassicalAcceleration(self.model, self.data, self.tip_frame_id, self._lwa)
        return self._R @ acc.linear[:2]

    def det_jacobian(self, q) -> float:
        """det J [m^2] (= l1 l2 sin q2, since det cRo = 1)."""
        J = self.jacobian(q)
        return float(J[0, 0] * J[1, 1] - J[0, 1] * J[1, 0])

    # -- the per-cycle path: closed form on floats ---------------------------------------------
    @property
    def closed_form(self) -> tuple[float, ...]:
        """The arm's numbers the closed forms use, in :data:`CLOSED_FORM_FIELDS` order (the
        compiled cycle, :func:`rig.control.kernel.arm_cycle`, takes them as an array)."""
        return self._closed_form

    def task_state(
        self, q1: float, q2: float, q1_dot: float, q2_dot: float
    ) -> tuple[float, float, float, float]:
        """(x1, x2, x1_dot, x2_dot) of Appendix D ``JointToTask`` in closed form [m, m/s]
        (:func:`task_state_closed_form`). The same numbers as :meth:`joint_to_task` (Pinocchio)
        to rounding (tests/rig/control/test_model_kinematics.py), on plain floats: this runs
        every cycle."""
        return task_state_closed_form(self._closed_form, q1, q2, q1_dot, q2_dot)

    def torque(
        self, q1: float, q2: float, q1_dot: float, q2_dot: float, u1: float, u2: float,
        F1: float, F2: float = 0.0,
    ) -> tuple[float, float]:  # fmt: skip
        """Eq. (2.5) in closed form, tau (2,) [N m] (:func:`torque_closed_form`). The same
        numbers as :meth:`inverse_dynamics` (Pinocchio's CRBA and RNEA) to rounding
        (tests/rig/control/test_model_dynamics.py), on plain floats: it runs every cycle.
        Raises :class:`SingularConfigurationError` if |det J| < ``singular_det``.
        """
        tau1, tau2, det = torque_closed_form(
            self._closed_form, q1, q2, q1_dot, q2_dot, u1, u2, F1, F2
        )
        if not abs(det) >= self.singular_det:  # also catches NaN
            self._refuse_singular(det, q1, q2)
        return tau1, tau2

    # -- dynamics ------------------------------------------------------------------------------
    def mass_matrix(self, q) -> np.ndarray:
        """Nominal joint-space inertia H_hat(q) (2, 2) [kg m^2] (Pinocchio CRBA)."""
        q = _as2("q", q)
        M = pin.crba(self.model, self.data, q)
        M = np.array(M)
        M[1, 0] = M[0, 1]
        return M

    def nonlinear_effects(self, q, q_dot) -> np.ndarray:
        """Nominal h_hat(q, q_dot) (2,) [N m]: Coriolis/centrifugal torques (no gravity; ``hh``)."""
        q = _as2("q", q)
        q_dot = _as2("q_dot", q_dot)
        return np.array(pin.nonLinearEffects(self.model, self.data, q, q_dot))

    def _check_singular(self, J: np.ndarray, q: np.ndarray) -> float:
        det = J[0, 0] * J[1, 1] - J[0, 1] * J[1, 0]
        if not abs(det) >= self.singular_det:  # also catches NaN
            self._refuse_singular(det, q[0], q[1])
        return det

    def _refuse_singular(self, det: float, q1: float, q2: float) -> None:
        raise SingularConfigurationError(
            f"near-singular arm configuration q = ({q1:.4f}, {q2:.4f}) rad: "
            f"|det J| = {abs(det):.3g} m^2 < {self.singular_det:g} m^2 (q2 near 0 or pi, "
            "arm stretched or folded); J^-1 in the inverse-dynamics law (2.5) is undefined"
        )

    def joint_acceleration(self, q, q_dot, u) -> np.ndarray:
        """Joint acceleration q_ddot = J^-1 (u - J_dot q_dot) (2,) [rad/s^2] implied by u."""
        q = _as2("q", q)
        q_dot = _as2("q_dot", q_dot)
        u = _as2("u", u)
        J = self.jacobian(q)
        det = self._check_singular(J, q)
        rhs = u - self.jdot_qdot(q, q_dot)
        return np.array(
            [
                (J[1, 1] * rhs[0] - J[0, 1] * rhs[1]) / det,
                (-J[1, 0] * rhs[0] + J[0, 0] * rhs[1]) / det,
            ]
        )

    def inverse_dynamics(self, q, q_dot, u, F) -> np.ndarray:
        """Eq. (2.5), Appendix D ``u_to_tau``: tau = H_hat J^-1 (u - J_dot q_dot) + h_hat - J^T F.

        q [rad], q_dot [rad/s] (2,); u [m/s^2] (2,) task-space acceleration command in frame C;
        F [N] contact force in frame C, (2,) — or (1,)/scalar meaning (F1, 0) as in the arm
        experiment ("F2 := 0"). Returns tau (2,) [N m]. Raises
        :class:`SingularConfigurationError` if |det J| < ``singular_det``.
        """
        q = _as2("q", q)
        q_dot = _as2("q_dot", q_dot)
        u = _as2("u", u)
        F = np.asarray(F, dtype=float).reshape(-1)
        if F.shape == (1,):
            F = np.array([F[0], 0.0])
        elif F.shape != (2,):
            raise ValueError(f"F must have shape (2,) or (1,), got {F.shape}")
        model, data, fid, lwa, R = self.model, self.data, self.tip_frame_id, self._lwa, self._R

        # Kinematics: one pass fills oMi, v and the drift acceleration (q_ddot = 0).
        pin.forwardKinematics(model, data, q, q_dot, self._zero2)
        pin.computeJointJacobians(model, data)
        J = R @ pin.getFrameJacobian(model, data, fid, lwa)[:2, :]
        det = self._check_singular(J, q)
        acc = pin.getFrameClassicalAcceleration(model, data, fid, lwa).linear
        rhs = u - R @ acc[:2]
        q_ddot = np.array(
            [
                (J[1, 1] * rhs[0] - J[0, 1] * rhs[1]) / det,
                (-J[1, 0] * rhs[0] + J[0, 0] * rhs[1]) / det,
            ]
        )
        # Dynamics: H_hat by CRBA (upper triangle), h_hat by the RNEA at zero acceleration.
        H = pin.crba(model, data, q)
        h = pin.nonLinearEffects(model, data, q, q_dot)
        H01 = H[0, 1]
        return np.array(
            [
                H[0, 0] * q_ddot[0] + H01 * q_ddot[1] + h[0] - (J[0, 0] * F[0] + J[1, 0] * F[1]),
                H01 * q_ddot[0] + H[1, 1] * q_ddot[1] + h[1] - (J[0, 1] * F[0] + J[1, 1] * F[1]),
            ]
        )


# -- the closed forms of the per-cycle path (one definition: NominalArm's methods and the compiled
# cycle, rig.control.kernel, call these) --------------------------------------------------------
#: what ``A`` holds, in order (:attr:`NominalArm.closed_form`): link lengths [m], cRo row-major,
#: CO [m], the dynamics coefficients c0, c1, c2 [kg m^2] (H11 = c0 + 2 c1 cos q2,
#: H12 = c2 + c1 cos q2, H22 = c2, h = c1 sin q2 (-(2 q1_dot q2_dot + q2_dot^2), q1_dot^2)) and
#: ``singular_det`` [m^2]
CLOSED_FORM_FIELDS = (
    "l1", "l2", "r00", "r01", "r10", "r11", "co1", "co2", "c0", "c1", "c2", "singular_det",
)  # fmt: skip
SINGULAR_DET_INDEX = CLOSED_FORM_FIELDS.index("singular_det")


def task_state_closed_form(
    A: Any, q1: float, q2: float, q1_dot: float, q2_dot: float
) -> tuple[float, float, float, float]:
    """(x1, x2, x1_dot, x2_dot) of Appendix D ``JointToTask`` [m, m/s] for the arm ``A``
    (:data:`CLOSED_FORM_FIELDS`): xo = (l1 c1 + l2 c12, l1 s1 + l2 s12), xo_dot = Jo q_dot,
    x = CO + cRo xo, x_dot = cRo xo_dot."""
    l1, l2 = A[0], A[1]
    q12 = q1 + q2
    c1, s1 = math.cos(q1), math.sin(q1)
    c12, s12 = math.cos(q12), math.sin(q12)
    xo1 = l1 * c1 + l2 * c12
    xo2 = l1 * s1 + l2 * s12
    w12 = q1_dot + q2_dot
    vo1 = -l1 * s1 * q1_dot - l2 * s12 * w12
    vo2 = l1 * c1 * q1_dot + l2 * c12 * w12
    r00, r01, r10, r11 = A[2], A[3], A[4], A[5]
    co1, co2 = A[6], A[7]
    return (
        co1 + r00 * xo1 + r01 * xo2,
        co2 + r10 * xo1 + r11 * xo2,
        r00 * vo1 + r01 * vo2,
        r10 * vo1 + r11 * vo2,
    )


def torque_closed_form(
    A: Any, q1: float, q2: float, q1_dot: float, q2_dot: float, u1: float, u2: float,
    F1: float, F2: float,
) -> tuple[float, float, float]:  # fmt: skip
    """(tau1, tau2, det J) of eq. (2.5), tau = H_hat J^-1 (u - J_dot q_dot) + h_hat - J^T F
    [N m, m^2], for the arm ``A`` (:data:`CLOSED_FORM_FIELDS`).

    The planar 2R arm (horizontal, no gravity: Appendix D ``hh``) with point masses or rods:
    H11 = m1 lc1^2 + I1 + m2 (l1^2 + lc2^2 + 2 l1 lc2 c2) + I2, H12 = m2 (lc2^2 + l1 lc2 c2) + I2,
    H22 = m2 lc2^2 + I2, h = m2 l1 lc2 s2 (-(2 q1_dot q2_dot + q2_dot^2), q1_dot^2), J = cRo Jo,
    J_dot q_dot = cRo (-(l1 c1 q1_dot^2 + l2 c12 w^2), -(l1 s1 q1_dot^2 + l2 s12 w^2)) with
    w = q1_dot + q2_dot. Where |det J| < ``singular_det`` (or det J is NaN) J^-1 is undefined:
    tau is NaN then, and the caller refuses the configuration."""
    l1, l2 = A[0], A[1]
    q12 = q1 + q2
    c1, s1 = math.cos(q1), math.sin(q1)
    c12, s12 = math.cos(q12), math.sin(q12)
    c2, s2 = math.cos(q2), math.sin(q2)
    # base-frame Jacobian Jo and the drift acceleration Jo_dot q_dot
    a11 = -l1 * s1 - l2 * s12
    a12 = -l2 * s12
    a21 = l1 * c1 + l2 * c12
    a22 = l2 * c12
    w12 = q1_dot + q2_dot
    d1 = -(l1 * c1 * q1_dot * q1_dot + l2 * c12 * w12 * w12)
    d2 = -(l1 * s1 * q1_dot * q1_dot + l2 * s12 * w12 * w12)
    r00, r01, r10, r11 = A[2], A[3], A[4], A[5]
    j11 = r00 * a11 + r01 * a21
    j12 = r00 * a12 + r01 * a22
    j21 = r10 * a11 + r11 * a21
    j22 = r10 * a12 + r11 * a22
    det = j11 * j22 - j12 * j21
    if not abs(det) >= A[SINGULAR_DET_INDEX]:
        return math.nan, math.nan, det
    e1 = u1 - (r00 * d1 + r01 * d2)
    e2 = u2 - (r10 * d1 + r11 * d2)
    qdd1 = (j22 * e1 - j12 * e2) / det
    qdd2 = (-j21 * e1 + j11 * e2) / det
    c0, k, c22 = A[8], A[9], A[10]
    H11 = c0 + 2.0 * k * c2
    H12 = c22 + k * c2
    hh = k * s2
    return (
        H11 * qdd1 + H12 * qdd2 - hh * (2.0 * q1_dot * q2_dot + q2_dot * q2_dot)
        - (j11 * F1 + j21 * F2),
        H12 * qdd1 + c22 * qdd2 + hh * q1_dot * q1_dot - (j12 * F1 + j22 * F2),
        det,
    )  # fmt: skip
