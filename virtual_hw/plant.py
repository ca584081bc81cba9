"""The true arm: Pinocchio model of the distributed-mass planar 2R arm, fine fixed-step integration.

Equations of motion (horizontal plane, no gravity, thesis eq. (2.1) with the true H and h):

    H(q) q_ddot + h(q, q_dot) = tau_motor + tau_friction + Jx^T F,

with H from Pinocchio's CRBA, h = C(q, q_dot) q_dot from ``nonLinearEffects`` (gravity set to
zero), F = (F1, 0) the wall's force on the tool in the compliance frame and Jx = R(beta) Jo the
tool Jacobian in that frame (``virtual_hw.wall``). Joint friction is Karnopp stick-slip
(``virtual_hw.friction``). Units: rad, rad/s, N m, N, m, s.

Integration: semi-implicit (symplectic) Euler at the fixed step h (default 1e-4 s, 10 kHz),

    v+ = v + h q_ddot(q, v, F+),     q+ = q + h v+,

with the contact force taken implicitly at the end of the step: linearising the tool's x1 motion
through the arm's mobility g = Jx1 W Jx1^T (W = H^-1 restricted to the joints that are free to
move), a = x1_dot+ solves a = a0 + h g F+, F+ = -k (x1 + h a) - d a, i.e.

    a = (a0 - h g k x1) / (1 + h g (h k + d)),

which is backward Euler for the contact spring: unconditionally stable (no sub-stepping needed for
k = 1e8 N/m, where the explicit contact mode at ~3 kHz would need a 100 kHz step), and exact to
O(h k g) for the default 1e4 N/m wall. F+ is clamped to <= 0 (the wall never pulls) and is zero
when x1 + h a <= 0.

Joints can be constrained by the stick phase of friction (q_dot_i = 0 with a reaction torque within
stiction) or by a bench action (an operator's hand holding the joint at an angle, or a drive
spinning it at a known rate): constrained joints have q_ddot_i = 0 and the free ones obey
H_FF q_ddot_F = tau_F, solved in closed form for the 2 x 2 case.

Two implementations of the same step: the compiled kernel (``virtual_hw.kernel``, numba; the
closed-form H and h of the planar chain with the link parameters read from the URDF once, many
steps per call), used by default, and the pure-Python reference :meth:`ArmPlant._step` (Pinocchio's
CRBA and nonLinearEffects every step, arithmetic on Python floats), used with ``kernel=False``, for
a chain that is not planar about z, and by the tests that compare the two. The state lives in one
float64 array that both write (:attr:`ArmPlant.q` and :attr:`ArmPlant.v` are views of it).
"""

from __future__ import annotations

import math
from importlib import resources
from pathlib import Path

import numpy as np
import pinocchio as pin

from virtual_hw import kernel as _k
from virtual_hw.friction import KarnoppFriction
from virtual_hw.kernel import FREE, HELD, SPUN
from virtual_hw.wall import ComplianceFrame, WallContact

__all__ = ["FREE", "HELD", "SPUN", "ArmPlant", "default_urdf_path", "inverse_kinematics"]

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


def default_urdf_path() -> Path:
    """The URDF shipped in the package (``virtual_hw/arm.urdf``)."""
    return Path(str(resources.files("virtual_hw") / "arm.urdf"))


def inverse_kinematics(
    x: tuple[float, float],
    frame: ComplianceFrame = ComplianceFrame(),
    l1: float = 0.30,
    l2: float = 0.27,
    elbow: int = 1,
) -> tuple[float, float]:
    """Joint angles (q1, q2) [rad] that put the tip at compliance-frame point x [m] (q2 > 0)."""
    xo = frame.to_base(np.asarray(x, dtype=float))
    r2 = float(xo @ xo)
    c2 = (r2 - l1 * l1 - l2 * l2) / (2 * l1 * l2)
    if not -1.0 <= c2 <= 1.0:
        raise ValueError(f"x = {tuple(x)} m is out of reach (|xo| = {math.sqrt(r2):.3f} m)")
    q2 = elbow * math.acos(c2)
    q1 = math.atan2(xo[1], xo[0]) - math.atan2(l2 * math.sin(q2), l1 + l2 * math.cos(q2))
    return q1, q2


class ArmPlant:
    """The planar 2R arm + wall contact + Karnopp friction, stepped at a fixed step ``step_s``.

    State: :attr:`q` [rad], :attr:`v` [rad/s] (numpy (2,), views of the state array: assigning
    copies into it), :attr:`force` (last contact force F1, N), :attr:`stuck` and
    :attr:`reaction` (constraint torque on each constrained joint, N m) of the last step.
    Constraints per joint in :attr:`mode`: FREE, HELD (at :attr:`target`, rad) or SPUN (at
    :attr:`target`, rad/s). ``kernel`` (default True) steps with the compiled kernel
    (:mod:`virtual_hw.kernel`, compiled or loaded from its cache here); False, or a chain that is
    not planar about z, steps with the pure-Python reference :meth:`_step`. :attr:`use_kernel`
    tells which, and can be switched at any time (same state).
    """

    def __init__(
        self,
        urdf: str | Path | None = None,
        friction: KarnoppFriction | None = None,
        wall: WallContact | None = None,
        frame: ComplianceFrame | None = None,
        step_s: float = 1e-4,
        q0: tuple[float, float] = (0.0, 1.0),
        kernel: bool = True,
    ) -> None:
        path = Path(urdf) if urdf is not None else default_urdf_path()
        self.model = pin.buildModelFromUrdf(str(path))
        if self.model.nq != 2 or self.model.nv != 2:
            raise ValueError(f"{path}: the arm must have 2 revolute joints (nq = {self.model.nq})")
        self.model.gravity.setZero()
        self.data = self.model.createData()
        if not self.model.existFrame("ee"):
            raise ValueError(f"{path}: no frame named 'ee' (tool point at the tip of link 2)")
        self._fid = self.model.getFrameId("ee")
        self._planar = self._planar_chain()
        self.friction = friction if friction is not None else KarnoppFriction()
        self.wall = wall if wall is not None else WallContact()
        self.frame = frame if frame is not None else ComplianceFrame()
        self.h = float(step_s)
        self._cb = math.cos(self.frame.beta)
        self._sb = math.sin(self.frame.beta)
        self._co = tuple(float(c) for c in self.frame.co)
        #: the state array the kernel and the reference step write (layout: ``kernel.X_*``)
        self._x = np.zeros(_k.N_X)
        self._q = self._x[_k.X_Q0 : _k.X_Q1 + 1]
        self._v = self._x[_k.X_V0 : _k.X_V1 + 1]
        self._q[:] = q0
        self.mode = [FREE, FREE]
        self.target = [0.0, 0.0]
        f = self.friction
        self._fc = tuple(float(x) for x in f.coulomb)
        self._fs = tuple(float(x) for x in f.stiction)
        self._cv = tuple(float(x) for x in f.viscous)
        self._dv = float(f.stick_velocity)
        self._can_stick = (f.can_stick(0), f.can_stick(1))
        self._chain = _k.arm_parameters(self.model, self._fid)
        self._p: np.ndarray | None = None
        self._p_wall: WallContact | None = None
        self._p_h = math.nan
        self._use_kernel = False
        self.use_kernel = kernel

    @property
    def use_kernel(self) -> bool:
        """Step with the compiled kernel (True) or the pure-Python reference :meth:`_step`."""
        return self._use_kernel

    @use_kernel.setter
    def use_kernel(self, on: bool) -> None:
        self._use_kernel = bool(on) and self._chain is not None
        if self._use_kernel:
            _k.ensure_compiled()

    # -- state (views of / properties over the state array) -----------------------------------
    @property
    def q(self) -> np.ndarray:
        """Joint angles (2,) [rad] (a view of the state: writes go to the plant)."""
        return self._q

    @q.setter
    def q(self, value) -> None:
        self._q[:] = value

    @property
    def v(self) -> np.ndarray:
        """Joint velocities (2,) [rad/s] (a view of the state: writes go to the plant)."""
        return self._v

    @v.setter
    def v(self, value) -> None:
        self._v[:] = value

    @property
    def force(self) -> float:
        """Contact force F1 of the last step [N] (<= 0: the wall pushes, compliance frame)."""
        return float(self._x[_k.X_F])

    @force.setter
    def force(self, value: float) -> None:
        self._x[_k.X_F] = value

    @property
    def stuck(self) -> list[bool]:
        """Per joint: stuck in stiction in the last step."""
        x = self._x
        return [bool(x[_k.X_S0]), bool(x[_k.X_S1])]

    @stuck.setter
    def stuck(self, value) -> None:
        self._x[_k.X_S0] = 1.0 if value[0] else 0.0
        self._x[_k.X_S1] = 1.0 if value[1] else 0.0

    @property
    def reaction(self) -> list[float]:
        """Constraint torque on each constrained joint in the last step [N m] (0 if free)."""
        x = self._x
        return [float(x[_k.X_R0]), float(x[_k.X_R1])]

    @reaction.setter
    def reaction(self, value) -> None:
        self._x[_k.X_R0] = value[0]
        self._x[_k.X_R1] = value[1]

    def kernel_parameters(self) -> np.ndarray:
        """The kernel's parameter array (layout ``kernel.P_*``): the arm's link parameters, step,
        compliance frame, wall and friction; rebuilt if :attr:`wall` or :attr:`h` changed."""
        if self._p is None or self.wall is not self._p_wall or self.h != self._p_h:
            if self._chain is None:
                raise ValueError("the arm is not a planar chain about z: no kernel parameters")
            p = self._chain.copy()
            w = self.wall
            p[_k.P_H] = self.h
            p[_k.P_CB], p[_k.P_SB], p[_k.P_CO0] = self._cb, self._sb, self._co[0]
            p[_k.P_WALL] = 1.0 if w.enabled else 0.0
            p[_k.P_K], p[_k.P_D] = float(w.stiffness), float(w.damping)
            p[_k.P_FC0], p[_k.P_FC1] = self._fc
            p[_k.P_FS0], p[_k.P_FS1] = self._fs
            p[_k.P_CV0], p[_k.P_CV1] = self._cv
            p[_k.P_DV] = self._dv
            p[_k.P_CS0], p[_k.P_CS1] = (1.0 if c else 0.0 for c in self._can_stick)
            self._p, self._p_wall, self._p_h = p, self.wall, self.h
        return self._p

    def _planar_chain(self) -> tuple[float, ...] | None:
        """(p0x, p0y, th0, p1x, p1y, th1, p2x, p2y) if the chain is planar about z (both joints
        revolute about z, placements rotating about z only), else None.

        Then the tool point and its Jacobian have a closed form read off the URDF's placements,
        xo = p0 + R(th0 + q1) p1 + R(th0 + th1 + q1 + q2) p2, cheaper per step than Pinocchio's
        frame Jacobian (the dynamics stay Pinocchio's).
        """
        m = self.model
        names = [m.joints[i].shortname() for i in (1, 2)]
        if any(n != "JointModelRZ" for n in names):
            return None
        frame = m.frames[self._fid]
        if frame.parentJoint != 2:
            return None
        out: list[float] = []
        for se3 in (m.jointPlacements[1], m.jointPlacements[2], frame.placement):
            R = se3.rotation
            if abs(R[2, 2] - 1.0) > 1e-12:
                return None
            out += [float(se3.translation[0]), float(se3.translation[1])]
            out.append(math.atan2(R[1, 0], R[0, 0]))
        p0x, p0y, th0, p1x, p1y, th1, p2x, p2y, _ = out
        return (p0x, p0y, th0, p1x, p1y, th1, p2x, p2y)

    def _tool_kinematics(
        self, q0: float, q1: float
    ) -> tuple[float, float, float, float, float, float]:
        """Tool point (xo1, xo2) [m] and Jacobian rows (J11, J12, J21, J22), base frame."""
        p0x, p0y, th0, p1x, p1y, th1, p2x, p2y = self._planar  # type: ignore[misc]
        a1 = th0 + q0
        a2 = a1 + th1 + q1
        c1, s1 = math.cos(a1), math.sin(a1)
        c2, s2 = math.cos(a2), math.sin(a2)
        r1x, r1y = c1 * p1x - s1 * p1y, s1 * p1x + c1 * p1y
        r2x, r2y = c2 * p2x - s2 * p2y, s2 * p2x + c2 * p2y
        return (
            p0x + r1x + r2x,
            p0y + r1y + r2y,
            -(r1y + r2y),
            -r2y,
            r1x + r2x,
            r2x,
        )

    # -- configuration -----------------------------------------------------------------------
    def reset(self, q: tuple[float, float], v: tuple[float, float] = (0.0, 0.0)) -> None:
        """Place the arm at joint angles q [rad] with velocities v [rad/s]."""
        self.q = np.array(q, dtype=float)
        self.v = np.array(v, dtype=float)
        self.stuck = [False, False]
        for i in range(2):
            if self.mode[i] == HELD:
                self.target[i] = float(self.q[i])
                self.v[i] = 0.0
            elif self.mode[i] == SPUN:
                self.v[i] = self.target[i]
        self.force = 0.0

    def hold(self, i: int, angle: float) -> None:
        """Bench: an operator's hand holds joint i at ``angle`` [rad] (placed there at once)."""
        self.mode[i] = HELD
        self.target[i] = float(angle)
        self.q[i] = float(angle)
        self.v[i] = 0.0

    def spin(self, i: int, rate: float) -> None:
        """Bench: joint i is driven at a constant ``rate`` [rad/s] (from now on)."""
        self.mode[i] = SPUN
        self.target[i] = float(rate)
        self.v[i] = float(rate)

    def release(self, i: int | None = None) -> None:
        """End bench constraints on joint i (None = both); the joint keeps its current velocity."""
        for j in (0, 1) if i is None else (i,):
            self.mode[j] = FREE

    # -- kinematics --------------------------------------------------------------------------
    def tool(self) -> tuple[np.ndarray, np.ndarray]:
        """Tool point x [m] and velocity x_dot [m/s] in the compliance frame, (2,) each."""
        J = pin.computeFrameJacobian(self.model, self.data, self.q, self._fid, _LWA)
        p = self.data.oMf[self._fid].translation
        R = self.frame.rotation
        x = np.asarray(self._co) + R @ p[:2]
        xd = R @ (J[:2, :] @ self.v)
        return x, xd

    def kinetic_energy(self) -> float:
        """0.5 v^T H(q) v [J]."""
        M = pin.crba(self.model, self.data, self.q)
        return 0.5 * float(self.v @ M @ self.v)

    def momentum(self) -> np.ndarray:
        """Generalised momentum H(q) v (2,); component 0 is the angular momentum about joint 1."""
        M = pin.crba(self.model, self.data, self.q)
        return M @ self.v

    # -- dynamics ----------------------------------------------------------------------------
    def step(self, tau0: float, tau1: float, n: int = 1) -> float:
        """Advance ``n`` steps with motor torques (tau0, tau1) [N m] held; returns F1 [N]."""
        if self.use_kernel:
            mode, tgt = self.mode, self.target
            _k.plant_steps(
                int(n),
                self._x,
                self.kernel_parameters(),
                float(tau0),
                float(tau1),
                int(mode[0]),
                int(mode[1]),
                float(tgt[0]),
                float(tgt[1]),
            )
        else:
            for _ in range(n):
                self._step(tau0, tau1)
        return self.force

    def _step_reference(self, tm0: float, tm1: float) -> None:
        """One step of the pure-Python reference (same as :meth:`_step`)."""
        self._step(tm0, tm1)

    def _step(self, tm0: float, tm1: float) -> None:  # one fused step, on purpose
        """One step of the pure-Python reference implementation (Pinocchio's CRBA and
        nonLinearEffects; the kernel's ``_plant_step`` is the same algorithm, compiled)."""
        model, data, h = self.model, self.data, self.h
        q, xs = self._q, self._x
        v0, v1 = self._v.tolist()
        (m00, m01), (_, m11) = pin.crba(model, data, q).tolist()
        b0, b1 = pin.nonLinearEffects(model, data, q, self._v).tolist()
        cv0, cv1 = self._cv
        tau0 = tm0 - b0 - cv0 * v0
        tau1 = tm1 - b1 - cv1 * v1

        wall = self.wall
        contact = False
        if wall.enabled:
            if self._planar is not None:
                px, py, ja0, ja1, jb0, jb1 = self._tool_kinematics(*q.tolist())
            else:
                J = pin.computeFrameJacobian(model, data, q, self._fid, _LWA)
                px, py = data.oMf[self._fid].translation.tolist()[:2]
                (ja0, ja1), (jb0, jb1) = J[:2, :].tolist()
            cb, sb = self._cb, self._sb
            x1 = self._co[0] + cb * px - sb * py
            j0 = cb * ja0 - sb * jb0
            j1 = cb * ja1 - sb * jb1
            # candidate for contact: inside, or would get inside within the step at this speed
            xd1 = j0 * v0 + j1 * v1
            contact = x1 > 0.0 or x1 + 2.0 * h * xd1 > 0.0
            k, d = wall.stiffness, wall.damping

        mode0, mode1 = self.mode
        fc0, fc1 = self._fc
        fs0, fs1 = self._fs
        dv = self._dv
        pres0, pres1 = mode0 != FREE, mode1 != FREE
        vp0 = self.target[0] if mode0 == SPUN else 0.0
        vp1 = self.target[1] if mode1 == SPUN else 0.0
        cs0, cs1 = self._can_stick
        s0 = (not pres0) and cs0 and abs(v0) < dv
        s1 = (not pres1) and cs1 and abs(v1) < dv
        brk0 = brk1 = 0.0
        crossing_checked = False
        F = 0.0
        qdd0 = qdd1 = 0.0
        n0 = n1 = 0.0
        for _ in range(8):
            c0 = pres0 or s0
            c1 = pres1 or s1
            # friction on free joints
            if c0:
                f0 = 0.0
            elif brk0:
                f0 = brk0 * fc0
            else:
                f0 = -fc0 if v0 > 0.0 else (fc0 if v0 < 0.0 else 0.0)
            if c1:
                f1 = 0.0
            elif brk1:
                f1 = brk1 * fc1
            else:
                f1 = -fc1 if v1 > 0.0 else (fc1 if v1 < 0.0 else 0.0)
            # mobility W = H_FF^-1 padded with zeros
            if c0 and c1:
                w00 = w01 = w11 = 0.0
            elif c0:
                w00 = w01 = 0.0
                w11 = 1.0 / m11
            elif c1:
                w11 = w01 = 0.0
                w00 = 1.0 / m00
            else:
                det = m00 * m11 - m01 * m01
                w00, w01, w11 = m11 / det, -m01 / det, m00 / det
            g0 = tau0 + f0
            g1 = tau1 + f1
            F = 0.0
            if contact:
                vn0 = vp0 if c0 else v0 + h * (w00 * g0 + w01 * g1)
                vn1 = vp1 if c1 else v1 + h * (w01 * g0 + w11 * g1)
                a0 = j0 * vn0 + j1 * vn1
                gm = j0 * (w00 * j0 + w01 * j1) + j1 * (w01 * j0 + w11 * j1)
                a = (a0 - h * gm * k * x1) / (1.0 + h * gm * (h * k + d))
                if x1 + h * a > 0.0:
                    F = -k * (x1 + h * a) - d * a
                    if F > 0.0:
                        F = 0.0
                g0 += j0 * F
                g1 += j1 * F
            qdd0 = w00 * g0 + w01 * g1
            qdd1 = w01 * g0 + w11 * g1
            # stick check: the friction torque needed to keep a stuck joint still
            if s0 or s1:
                worst, ratio, rsign = -1, 1.0, 0.0
                if s0:
                    r0 = m00 * qdd0 + m01 * qdd1 - (tau0 + j0 * F if contact else tau0)
                    rr = abs(r0) / fs0 if fs0 > 0 else (math.inf if r0 != 0 else 0.0)
                    if rr > ratio:
                        worst, ratio, rsign = 0, rr, math.copysign(1.0, r0)
                if s1:
                    r1 = m01 * qdd0 + m11 * qdd1 - (tau1 + j1 * F if contact else tau1)
                    rr = abs(r1) / fs1 if fs1 > 0 else (math.inf if r1 != 0 else 0.0)
                    if rr > ratio:
                        worst, ratio, rsign = 1, rr, math.copysign(1.0, r1)
                if worst == 0:
                    s0, brk0 = False, rsign
                    continue
                if worst == 1:
                    s1, brk1 = False, rsign
                    continue
            n0 = vp0 if pres0 else (0.0 if s0 else v0 + h * qdd0)
            n1 = vp1 if pres1 else (0.0 if s1 else v1 + h * qdd1)
            if not crossing_checked:
                crossing_checked = True
                flip0 = not c0 and not brk0 and cs0 and v0 * n0 < 0.0
                flip1 = not c1 and not brk1 and cs1 and v1 * n1 < 0.0
                if flip0 or flip1:
                    s0 = s0 or flip0
                    s1 = s1 or flip1
                    continue
            break
        n0 = vp0 if pres0 else (0.0 if s0 else v0 + h * qdd0)
        n1 = vp1 if pres1 else (0.0 if s1 else v1 + h * qdd1)
        xs[_k.X_S0] = s0
        xs[_k.X_S1] = s1
        xs[_k.X_R0] = (
            m00 * qdd0 + m01 * qdd1 - (tau0 + (j0 * F if contact else 0.0))
            if (s0 or pres0)
            else 0.0
        )
        xs[_k.X_R1] = (
            m01 * qdd0 + m11 * qdd1 - (tau1 + (j1 * F if contact else 0.0))
            if (s1 or pres1)
            else 0.0
        )
        xs[_k.X_F] = F
        xs[_k.X_V0] = n0
        xs[_k.X_V1] = n1
        if mode0 == HELD:
            q[0] = self.target[0]
        else:
            q[0] += h * n0
        if mode1 == HELD:
            q[1] = self.target[1]
        else:
            q[1] += h * n1
