"""The fine-step plant of the virtual rig, compiled (numba): many plant steps in one call.

The one definition of the arm + wall + friction + bench-constraint step (:func:`advance`), of the
planar chain's closed-form H, h and tool kinematics, and of the rig's amplifier + plant + gauge
steps (:func:`rig_steps`; :meth:`virtual_hw.wall.GaugePlate.step` and
:meth:`virtual_hw.motors.Amplifiers.step` are the Python forms of its gauge and amplifier parts).
The same source runs two ways: compiled (the functions of this module, the default of
:class:`virtual_hw.plant.ArmPlant`) and interpreted (:data:`interpreted`: each kernel's
``py_func``, calling the other kernels' ``py_func`` too; ``ArmPlant(kernel=False)``), so the
tests can check the compilation against the source and the physics against Pinocchio.

Dynamics. With ``ci`` the centre of mass of link i and ``Ii`` its inertia about the vertical axis
through ``ci`` (both in the frame of joint i), ``p1`` / ``th1`` the placement of joint 2 in the
frame of joint 1 and ``phi = th1 + q2``, the kinetic energy of the two rigid bodies gives

    H11 = m1 |c1|^2 + I1 + m2 (|p1|^2 + |c2|^2 + 2 D) + I2,
    H12 = m2 (|c2|^2 + D) + I2,        H22 = m2 |c2|^2 + I2,
    D(q2) = (p1 . c2) cos(phi) + (p1y c2x - p1x c2y) sin(phi),

and from the Christoffel symbols of H (only H11, H12 depend on q, through q2),

    h1 = m2 D' (2 q1_dot q2_dot + q2_dot^2),     h2 = -m2 D' q1_dot^2,     D' = dD/dq2.

For uniform rods on the x axis of their joints (``virtual_hw/arm.urdf``) this is the textbook
H11 = m1 lc1^2 + I1 + m2 (l1^2 + lc2^2 + 2 l1 lc2 cos q2) + I2, h1 = -m2 l1 lc2 sin q2 (...).
The joint placement of joint 1 (``p0``, ``th0``) only moves the tool point, not the dynamics. The
link parameters are read once from the Pinocchio model (:func:`arm_parameters`); the tests check
H, h and the accelerations against ``crba`` / ``nonLinearEffects`` / ``aba``.

Integration, contact, friction and constraints (:func:`advance`, given H, h and the tool
Jacobian, from the closed form or, for a chain that is not planar about z, from Pinocchio): the
algorithm documented in :mod:`virtual_hw.plant` (semi-implicit Euler; backward-Euler contact
force through the arm's mobility, clamped <= 0; Karnopp stick-slip with up to 8 passes of the
stick / break-away / zero-crossing logic; HELD / SPUN bench constraints). Units: SI (rad, rad/s,
N m, N, m, s).

State lives in small float64 arrays owned by the Python objects (layouts: the ``X_*``, ``P_*``,
``A_*`` and ``G_*`` indices below), so ``plant.q``, ``plant.v``, ``gauge.y``, ``amps.torque`` are
views of, or properties over, the very memory the kernel writes. Randomness stays in Python:
:func:`rig_steps` returns right after the step in which the gauge sees a new contact (flag
``G_NEW``), so the caller draws the unrepeatability factor from its seeded generator in the same
order as :meth:`virtual_hw.wall.GaugePlate.step` (the factor only scales the reading, never the
dynamics).

Compilation: numba compiles on first call and caches the machine code on disk (``cache=True``,
in ``__pycache__``); :func:`ensure_compiled` does that once per process and logs one warning
when it actually compiles (a cold cache), nothing when the cache is warm.
"""

from __future__ import annotations

import logging
import math

import numpy as np
from numba import njit

from drivers.host.kernels import compile_once, interpreted_twins

__all__ = [
    "advance",
    "arm_parameters",
    "dynamics",
    "ensure_compiled",
    "forward_dynamics",
    "interpreted",
    "mass_matrix",
    "nonlinear_effects",
    "plant_steps",
    "rig_steps",
    "tool_kinematics",
]

log = logging.getLogger(__name__)

FREE, HELD, SPUN = 0, 1, 2

# -- plant state x -------------------------------------------------------------------------------
X_Q0, X_Q1, X_V0, X_V1 = 0, 1, 2, 3  # q [rad], q_dot [rad/s]
X_F = 4  # last contact force F1 [N]
X_S0, X_S1 = 5, 6  # stuck flags (1.0 / 0.0)
X_R0, X_R1 = 7, 8  # constraint torques [N m]
N_X = 9

# -- plant parameters p --------------------------------------------------------------------------
P_H = 0  # step [s]
P_H11C, P_H22C, P_E, P_F = 1, 2, 3, 4  # H11 - 2 m2 D, H22, m2 (p1 . c2), m2 (p1y c2x - p1x c2y)
P_P0X, P_P0Y, P_TH0, P_P1X, P_P1Y, P_TH1, P_P2X, P_P2Y = 5, 6, 7, 8, 9, 10, 11, 12  # chain [m, rad]
P_CB, P_SB, P_CO0 = 13, 14, 15  # compliance frame: cos beta, sin beta, CO_1 [m]
P_WALL, P_K, P_D = 16, 17, 18  # wall enabled (1/0), stiffness [N/m], damping [N s/m]
P_FC0, P_FC1, P_FS0, P_FS1, P_CV0, P_CV1 = 19, 20, 21, 22, 23, 24  # Coulomb, stiction, viscous
P_DV, P_CS0, P_CS1 = 25, 26, 27  # stick velocity [rad/s], joint can stick (1/0)
N_P = 28

# -- amplifiers a --------------------------------------------------------------------------------
A_TAU0, A_TAU1, A_TGT0, A_TGT1, A_ALPHA = 0, 1, 2, 3, 4  # torque, target [N m], lag factor
N_A = 5

# -- gauge g -------------------------------------------------------------------------------------
G_Y, G_YD, G_QUIET, G_NEED = 0, 1, 2, 3  # y [N], y_dot [N/s], quiet steps, steps for new contact
G_P00, G_P01, G_P10, G_P11, G_G0, G_G1 = 4, 5, 6, 7, 8, 9  # ZOH transition and input matrices
G_NEW = 10  # set to 1.0 by rig_steps in the step a new contact began
N_G = 11


def arm_parameters(model, frame_id: int) -> np.ndarray | None:
    """Kernel parameters of the arm (``P_H11C`` .. ``P_P2Y`` filled, the rest 0) read from a
    Pinocchio model, or None if the chain is not planar about z (then the plant takes H, h and
    the tool Jacobian from Pinocchio and steps with the interpreted :func:`advance`).

    Planar: both joints revolute about z, the joint placements and the tool frame's placement
    rotate about z only, and the tool frame hangs on joint 2. Only the inertias about z and the
    centres of mass in the x-y plane enter the z-axis dynamics of such a chain.
    """
    if model.nq != 2 or model.nv != 2:
        return None
    if any(model.joints[i].shortname() != "JointModelRZ" for i in (1, 2)):
        return None
    frame = model.frames[frame_id]
    if frame.parentJoint != 2:
        return None
    chain: list[float] = []
    for se3 in (model.jointPlacements[1], model.jointPlacements[2], frame.placement):
        R = se3.rotation
        if abs(R[2, 2] - 1.0) > 1e-12:
            return None
        chain += [float(se3.translation[0]), float(se3.translation[1])]
        chain.append(math.atan2(R[1, 0], R[0, 0]))
    p0x, p0y, th0, p1x, p1y, th1, p2x, p2y, _ = chain
    i1, i2 = model.inertias[1], model.inertias[2]
    m1, m2 = float(i1.mass), float(i2.mass)
    c1x, c1y = (float(c) for c in i1.lever[:2])
    c2x, c2y = (float(c) for c in i2.lever[:2])
    izz1, izz2 = float(i1.inertia[2, 2]), float(i2.inertia[2, 2])
    p = np.zeros(N_P)
    p[P_H22C] = m2 * (c2x * c2x + c2y * c2y) + izz2
    p[P_H11C] = m1 * (c1x * c1x + c1y * c1y) + izz1 + m2 * (p1x * p1x + p1y * p1y) + p[P_H22C]
    p[P_E] = m2 * (p1x * c2x + p1y * c2y)
    p[P_F] = m2 * (p1y * c2x - p1x * c2y)
    p[P_P0X : P_P2Y + 1] = (p0x, p0y, th0, p1x, p1y, th1, p2x, p2y)
    return p


# -- closed-form dynamics and kinematics (also used by the tests against Pinocchio) -------------
@njit(cache=True)
def dynamics(
    q1: float, v0: float, v1: float, p: np.ndarray
) -> tuple[float, float, float, float, float]:
    """(H11, H12, H22) [kg m^2] and the Coriolis / centrifugal torques h = C(q, q_dot) q_dot
    (h1, h2) [N m] (no gravity) at elbow angle ``q1`` (joint 2, rad; H and h do not depend on q0)
    and joint velocities (v0, v1) [rad/s]."""
    phi = p[P_TH1] + q1
    cphi, sphi = math.cos(phi), math.sin(phi)
    md = p[P_E] * cphi + p[P_F] * sphi  # m2 D
    mdp = p[P_F] * cphi - p[P_E] * sphi  # m2 D'
    m11 = p[P_H22C]
    return p[P_H11C] + 2.0 * md, m11 + md, m11, mdp * (2.0 * v0 * v1 + v1 * v1), -mdp * v0 * v0


@njit(cache=True)
def mass_matrix(q1: float, p: np.ndarray) -> tuple[float, float, float]:
    """(H11, H12, H22) [kg m^2] at elbow angle ``q1`` (see :func:`dynamics`)."""
    m00, m01, m11, _, _ = dynamics(q1, 0.0, 0.0, p)
    return m00, m01, m11


@njit(cache=True)
def nonlinear_effects(q1: float, v0: float, v1: float, p: np.ndarray) -> tuple[float, float]:
    """Coriolis / centrifugal torques h = C(q, q_dot) q_dot [N m] (see :func:`dynamics`)."""
    _, _, _, b0, b1 = dynamics(q1, v0, v1, p)
    return b0, b1


@njit(cache=True)
def _mobility(m00: float, m01: float, m11: float, c0: bool, c1: bool) -> tuple[float, float, float]:
    """(W11, W12, W22): W = H_FF^-1 padded with zeros, for joints constrained (c0, c1) or free."""
    if c0 and c1:
        return 0.0, 0.0, 0.0
    if c0:
        return 0.0, 0.0, 1.0 / m11
    if c1:
        return 1.0 / m00, 0.0, 0.0
    det = m00 * m11 - m01 * m01
    return m11 / det, -m01 / det, m00 / det


@njit(cache=True)
def forward_dynamics(
    q1: float, v0: float, v1: float, t0: float, t1: float, p: np.ndarray
) -> tuple[float, float]:
    """q_ddot = H^-1 (tau - h) [rad/s^2] for joint torques (t0, t1) [N m], both joints free."""
    m00, m01, m11, b0, b1 = dynamics(q1, v0, v1, p)
    w00, w01, w11 = _mobility(m00, m01, m11, False, False)
    g0, g1 = t0 - b0, t1 - b1
    return w00 * g0 + w01 * g1, w01 * g0 + w11 * g1


@njit(cache=True)
def tool_kinematics(
    q0: float, q1: float, p: np.ndarray
) -> tuple[float, float, float, float, float, float]:
    """Tool point (xo1, xo2) [m] and Jacobian rows (J11, J12, J21, J22) [m/rad], base frame:
    xo = p0 + R(th0 + q0) p1 + R(th0 + th1 + q0 + q1) p2."""
    a1 = p[P_TH0] + q0
    a2 = a1 + p[P_TH1] + q1
    c1, s1 = math.cos(a1), math.sin(a1)
    c2, s2 = math.cos(a2), math.sin(a2)
    p1x, p1y, p2x, p2y = p[P_P1X], p[P_P1Y], p[P_P2X], p[P_P2Y]
    r1x, r1y = c1 * p1x - s1 * p1y, s1 * p1x + c1 * p1y
    r2x, r2y = c2 * p2x - s2 * p2y, s2 * p2x + c2 * p2y
    return p[P_P0X] + r1x + r2x, p[P_P0Y] + r1y + r2y, -(r1y + r2y), -r2y, r1x + r2x, r2x


# -- one fine step -------------------------------------------------------------------------------
@njit(cache=True)
def _coulomb(constrained: bool, brk: float, fc: float, v: float) -> float:
    """Coulomb torque on a joint [N m]: 0 if constrained, ``brk`` fc when breaking away in the
    direction ``brk`` (+-1), else -fc sgn(v)."""
    if constrained:
        return 0.0
    if brk != 0.0:
        return brk * fc
    return -fc if v > 0.0 else (fc if v < 0.0 else 0.0)


@njit(cache=True)
def _stick_ratio(r: float, fs: float) -> float:
    """|r| / fs: the friction torque r [N m] a stuck joint needs, in units of its stiction."""
    if fs > 0:
        return abs(r) / fs
    return math.inf if r != 0 else 0.0


@njit(cache=True)
def _next_v(pres: bool, vp: float, s: bool, v: float, h: float, qdd: float) -> float:
    """Velocity at the end of the step: prescribed, stuck (0) or v + h q_ddot."""
    return vp if pres else (0.0 if s else v + h * qdd)


@njit(cache=True)
def advance(
    x: np.ndarray,
    p: np.ndarray,
    dyn: tuple[float, float, float, float, float],
    tool: tuple[float, float, float, float, float, float],
    tm0: float,
    tm1: float,
    mode0: int,
    mode1: int,
    tgt0: float,
    tgt1: float,
) -> None:
    """One semi-implicit Euler step of the state ``x`` with motor torques (tm0, tm1) [N m], the
    bench constraints (``mode``, ``tgt``) and the arm's (H11, H12, H22, h1, h2) ``dyn`` and tool
    point and Jacobian ``tool`` (as :func:`tool_kinematics`; unused when the wall is off) at the
    state's q and q_dot: the contact, friction and constraint algorithm of :mod:`virtual_hw.plant`.
    """
    h = p[P_H]
    q0, q1, v0, v1 = x[X_Q0], x[X_Q1], x[X_V0], x[X_V1]
    m00, m01, m11, b0, b1 = dyn
    tau0 = tm0 - b0 - p[P_CV0] * v0
    tau1 = tm1 - b1 - p[P_CV1] * v1

    contact = False
    x1 = j0 = j1 = 0.0
    k = d = 0.0
    if p[P_WALL] != 0.0:
        px, py, ja0, ja1, jb0, jb1 = tool
        cb, sb = p[P_CB], p[P_SB]
        x1 = p[P_CO0] + cb * px - sb * py
        j0 = cb * ja0 - sb * jb0
        j1 = cb * ja1 - sb * jb1
        # candidate for contact: inside, or would get inside within the step at this speed
        xd1 = j0 * v0 + j1 * v1
        contact = x1 > 0.0 or x1 + 2.0 * h * xd1 > 0.0
        k, d = p[P_K], p[P_D]

    fc0, fc1 = p[P_FC0], p[P_FC1]
    fs0, fs1 = p[P_FS0], p[P_FS1]
    dv = p[P_DV]
    pres0, pres1 = mode0 != FREE, mode1 != FREE
    vp0 = tgt0 if mode0 == SPUN else 0.0
    vp1 = tgt1 if mode1 == SPUN else 0.0
    cs0, cs1 = p[P_CS0] != 0.0, p[P_CS1] != 0.0
    s0 = (not pres0) and cs0 and abs(v0) < dv
    s1 = (not pres1) and cs1 and abs(v1) < dv
    brk0 = brk1 = 0.0
    crossing_checked = False
    F = 0.0
    qdd0 = qdd1 = 0.0
    for _ in range(8):
        c0 = pres0 or s0
        c1 = pres1 or s1
        w00, w01, w11 = _mobility(m00, m01, m11, c0, c1)
        g0 = tau0 + _coulomb(c0, brk0, fc0, v0)
        g1 = tau1 + _coulomb(c1, brk1, fc1, v1)
        F = 0.0
        if contact:
            # backward-Euler contact force through the mobility, clamped <= 0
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
                rr = _stick_ratio(r0, fs0)
                if rr > ratio:
                    worst, ratio, rsign = 0, rr, math.copysign(1.0, r0)
            if s1:
                r1 = m01 * qdd0 + m11 * qdd1 - (tau1 + j1 * F if contact else tau1)
                rr = _stick_ratio(r1, fs1)
                if rr > ratio:
                    worst, ratio, rsign = 1, rr, math.copysign(1.0, r1)
            if worst == 0:
                s0, brk0 = False, rsign
                continue
            if worst == 1:
                s1, brk1 = False, rsign
                continue
        # zero-crossing check (once): a slipping joint that would reverse becomes a candidate
        if not crossing_checked:
            crossing_checked = True
            n0 = _next_v(pres0, vp0, s0, v0, h, qdd0)
            n1 = _next_v(pres1, vp1, s1, v1, h, qdd1)
            flip0 = not c0 and brk0 == 0.0 and cs0 and v0 * n0 < 0.0
            flip1 = not c1 and brk1 == 0.0 and cs1 and v1 * n1 < 0.0
            if flip0 or flip1:
                s0 = s0 or flip0
                s1 = s1 or flip1
                continue
        break
    n0 = _next_v(pres0, vp0, s0, v0, h, qdd0)
    n1 = _next_v(pres1, vp1, s1, v1, h, qdd1)
    x[X_S0] = 1.0 if s0 else 0.0
    x[X_S1] = 1.0 if s1 else 0.0
    if s0 or pres0:
        x[X_R0] = m00 * qdd0 + m01 * qdd1 - (tau0 + (j0 * F if contact else 0.0))
    else:
        x[X_R0] = 0.0
    if s1 or pres1:
        x[X_R1] = m01 * qdd0 + m11 * qdd1 - (tau1 + (j1 * F if contact else 0.0))
    else:
        x[X_R1] = 0.0
    x[X_F] = F
    x[X_V0] = n0
    x[X_V1] = n1
    x[X_Q0] = tgt0 if mode0 == HELD else q0 + h * n0
    x[X_Q1] = tgt1 if mode1 == HELD else q1 + h * n1


# -- many steps ----------------------------------------------------------------------------------
_NO_TOOL = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


@njit(cache=True)
def plant_steps(
    n: int,
    x: np.ndarray,
    p: np.ndarray,
    tm0: float,
    tm1: float,
    mode0: int,
    mode1: int,
    tgt0: float,
    tgt1: float,
) -> None:
    """``n`` plant steps with the motor torques (tm0, tm1) [N m] held (``ArmPlant.step``): the
    closed-form :func:`dynamics` and :func:`tool_kinematics`, then :func:`advance`."""
    for _ in range(n):
        q1 = x[X_Q1]
        dyn = dynamics(q1, x[X_V0], x[X_V1], p)
        tool = tool_kinematics(x[X_Q0], q1, p) if p[P_WALL] != 0.0 else _NO_TOOL
        advance(x, p, dyn, tool, tm0, tm1, mode0, mode1, tgt0, tgt1)


@njit(cache=True)
def rig_steps(
    n: int,
    x: np.ndarray,
    p: np.ndarray,
    a: np.ndarray,
    g: np.ndarray,
    press: float,
    mode0: int,
    mode1: int,
    tgt0: float,
    tgt1: float,
) -> int:
    """Up to ``n`` rig steps: amplifiers (target held, first-order lag if ``a[A_ALPHA] < 1``),
    plant, gauge plate driven by F1 + ``press`` [N]. Returns the steps done: ``n``, or fewer when
    the gauge saw a new contact in the last step done (then ``g[G_NEW]`` is set to 1.0 and the
    caller draws the new factor before calling again)."""
    alpha = a[A_ALPHA]
    need = g[G_NEED]
    p00, p01, p10, p11 = g[G_P00], g[G_P01], g[G_P10], g[G_P11]
    gi0, gi1 = g[G_G0], g[G_G1]
    for i in range(n):
        # amplifiers (Amplifiers.step)
        if alpha >= 1.0:
            a[A_TAU0] = a[A_TGT0]
            a[A_TAU1] = a[A_TGT1]
        else:
            a[A_TAU0] += alpha * (a[A_TGT0] - a[A_TAU0])
            a[A_TAU1] += alpha * (a[A_TGT1] - a[A_TAU1])
        plant_steps(1, x, p, a[A_TAU0], a[A_TAU1], mode0, mode1, tgt0, tgt1)
        # gauge plate (GaugePlate.step)
        f = x[X_F] + press
        new = False
        if f != 0.0:
            if g[G_QUIET] >= need:
                new = True
            g[G_QUIET] = 0.0
        else:
            g[G_QUIET] += 1.0
        y, yd = g[G_Y], g[G_YD]
        g[G_Y] = p00 * y + p01 * yd + gi0 * f
        g[G_YD] = p10 * y + p11 * yd + gi1 * f
        if new:
            g[G_NEW] = 1.0
            return i + 1
    return n


# -- compilation ---------------------------------------------------------------------------------
_compiled = False


def ensure_compiled() -> None:
    """Compile (or load from the on-disk cache) the kernels for the argument types the plant and
    the rig use; once per process. Logs one warning if it has to compile."""
    global _compiled
    if _compiled:
        return

    def warm_up() -> None:
        x, p = np.zeros(N_X), np.zeros(N_P)
        a, g = np.zeros(N_A), np.zeros(N_G)
        plant_steps(0, x, p, 0.0, 0.0, FREE, FREE, 0.0, 0.0)
        rig_steps(0, x, p, a, g, 0.0, FREE, FREE, 0.0, 0.0)

    compile_once(log, "virtual_hw: compiling the plant kernel (numba, first run only) ...", warm_up)
    _compiled = True


#: the kernels as pure Python (``interpreted.plant_steps``, ``interpreted.rig_steps``, ...):
#: the same source as the compiled functions, run by the interpreter
interpreted = interpreted_twins(globals())
