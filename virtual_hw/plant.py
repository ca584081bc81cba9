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

One definition of the step: :func:`virtual_hw.kernel.advance` (numba), driven by the closed-form
H, h and tool kinematics of the planar chain (link parameters read from the URDF once) in
:func:`virtual_hw.kernel.plant_steps`, many steps per call. It runs compiled by default, or
interpreted with ``kernel=False`` (the same source run by Python, ``kernel.interpreted``, for the
tests that check the compilation). A chain that is not planar about z takes H and h from
Pinocchio's CRBA and nonLinearEffects and the tool Jacobian from its frame Jacobian, and steps
with the interpreted :func:`~virtual_hw.kernel.advance`. The state lives in one float64 array
that the step writes (:attr:`ArmPlant.q` and :attr:`ArmPlant.v` are views of it).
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

__all__ = [
    "FREE",
    "HELD",
    "SPUN",
    "ArmPlant",
    "default_urdf_path",
    "inverse_kinematics",
    "load_arm_model",
]

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


def default_urdf_path() -> Path:
    """The URDF shipped in the package (``virtual_hw/arm.urdf``)."""
    return Path(str(resources.files("virtual_hw") / "arm.urdf"))


def load_arm_model(urdf: str | Path | None = None) -> pin.Model:
    """The Pinocchio model of the arm's URDF (None: :func:`default_urdf_path`); ``ValueError``
    saying what is wrong with the file: missing, not a URDF Pinocchio reads, not 2 revolute
    joints, no ``ee`` frame (the tool point at the tip of link 2)."""
    path = Path(urdf) if urdf is not None else default_urdf_path()
    if not path.is_file():
        where = "" if path.is_absolute() else " (a relative path is from the working directory)"
        raise ValueError(f"{path}: no such file{where}")
    try:
        model = pin.buildModelFromUrdf(str(path))
    except (ValueError, RuntimeError) as exc:
        raise ValueError(f"{path}: not a URDF model Pinocchio reads ({exc})") from None
    if model.nq != 2 or model.nv != 2:
        raise ValueError(f"{path}: the arm must have 2 revolute joints (nq = {model.nq})")
    if not model.existFrame("ee"):
        raise ValueError(f"{path}: no frame named 'ee' (tool point at the tip of link 2)")
    return model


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
    (:mod:`virtual_hw.kernel`, compiled or loaded from its cache here); False steps with the same
    source interpreted (``kernel.interpreted``); a chain that is not planar about z always steps
    interpreted, with Pinocchio's dynamics. :attr:`use_kernel` tells which, and can be switched
    at any time (same state).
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
        self.model = load_arm_model(urdf)
        self.model.gravity.setZero()
        self.data = self.model.createData()
        self._fid = self.model.getFrameId("ee")
        self.friction = friction if friction is not None else KarnoppFriction()
        self.wall = wall if wall is not None else WallContact()
        self.frame = frame if frame is not None else ComplianceFrame()
        self.h = float(step_s)
        self._cb = math.cos(self.frame.beta)
        self._sb = math.sin(self.frame.beta)
        self._co = tuple(float(c) for c in self.frame.co)
        #: the state array the step writes (layout: ``kernel.X_*``)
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
        """Step with the compiled kernel (True) or the same source interpreted (False)."""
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
        """The kernel's parameter array (layout ``kernel.P_*``): the arm's link parameters (0 for
        a chain that is not planar about z), step, compliance frame, wall and friction; rebuilt
        if :attr:`wall` or :attr:`h` changed."""
        if self._p is None or self.wall is not self._p_wall or self.h != self._p_h:
            p = self._chain.copy() if self._chain is not None else np.zeros(_k.N_P)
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
        self._contact_now()

    def hold(self, i: int, angle: float) -> None:
        """Bench: an operator's hand holds joint i at ``angle`` [rad] (placed there at once)."""
        self.mode[i] = HELD
        self.target[i] = float(angle)
        self.q[i] = float(angle)
        self.v[i] = 0.0
        self._contact_now()

    def _contact_now(self) -> None:
        """The contact force of the pose just placed (the wall's law at its x1, x1_dot), not the
        last step's: read before the next step (``read_true`` right after a bench move), it
        is the force of where the arm is."""
        x, xd = self.tool()
        self.force = self.wall.force(float(x[0]), float(xd[0]))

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
        if self._chain is None:
            steps = self._pinocchio_steps
        else:
            steps = _k.plant_steps if self._use_kernel else _k.interpreted.plant_steps
        mode, tgt = self.mode, self.target
        steps(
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
        return self.force

    def _step(self, tm0: float, tm1: float) -> None:
        """One step (:meth:`step` with n = 1; ``VirtualRig``'s Python path steps with it)."""
        self.step(tm0, tm1)

    def _pinocchio_steps(self, n: int, x: np.ndarray, p: np.ndarray, *torques_bench) -> None:
        """:func:`virtual_hw.kernel.plant_steps` for any chain (same arguments: ``torques_bench``
        is tm0, tm1, mode0, mode1, tgt0, tgt1): H and h from Pinocchio's CRBA and
        nonLinearEffects, the tool point and Jacobian from its frame Jacobian, then the
        interpreted :func:`virtual_hw.kernel.advance`."""
        model, data, fid = self.model, self.data, self._fid
        q, v = x[_k.X_Q0 : _k.X_Q1 + 1], x[_k.X_V0 : _k.X_V1 + 1]
        advance = _k.interpreted.advance
        tool = (0.0,) * 6
        for _ in range(n):
            (m00, m01), (_, m11) = pin.crba(model, data, q).tolist()
            b0, b1 = pin.nonLinearEffects(model, data, q, v).tolist()
            if p[_k.P_WALL] != 0.0:
                J = pin.computeFrameJacobian(model, data, q, fid, _LWA)
                (ja0, ja1), (jb0, jb1) = J[:2].tolist()
                px, py = data.oMf[fid].translation.tolist()[:2]
                tool = (px, py, ja0, ja1, jb0, jb1)
            advance(x, p, (m00, m01, m11, b0, b1), tool, *torques_bench)
