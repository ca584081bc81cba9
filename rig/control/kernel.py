"""The discrete controller cycle of Appendix D.1, compiled (numba): the one definition of
:meth:`rig.control.controller.AdaptiveSlidingModeController.step` and of the gate logic.

Appendix D.1's ``Controller`` procedure per axis (``gating_sigs``, ``s_measurement``,
``minus_kp_measurement``, ``adaptation``, ``control_law``, ``alphas_calculation``,
``phi_p_calculation``, ``phi_s_calculation``) then theta_hat += theta_hat_dot dt, in the order
:mod:`rig.control.controller` documents. The equations themselves are those of
:mod:`rig.control.equations`, compiled from that very source (:func:`_compiled_twin`): a
function of that module is written once, and this module calls its compiled twin.

State lives in one float64 array ``S`` owned by the controller: ``S[W_*]`` the whole
controller (t, theta_hat, theta_hat_dot, the selected axis), then ``N_AXIS`` entries per axis
``i`` from ``axis_base(i)`` in the order of :data:`AXIS_FIELDS` (the fields of
:class:`rig.control.controller.AxisState`; gates are 0.0/1.0). Parameters: ``P[P_*]`` (scalars),
``U`` (n,), ``V`` and ``W`` (n, n) of Section 4.1.

The same source also runs interpreted (:data:`interpreted`: each kernel's ``py_func`` with the
equations as plain Python), so the tests can check the compilation against the source.
Compilation: on first call, cached on disk (``cache=True``); :func:`ensure_compiled` does it once
per process before a run and logs one warning when it really compiles (a cold cache).

Units: x, x_r [m], x_dot [m/s], u [m/s^2], F [N], t, dt [s], theta_hat [m/N].
"""

from __future__ import annotations

import logging
import math
import types

import numpy as np
from numba import njit
from numba.core.dispatcher import Dispatcher

from drivers.host.kernels import compile_once, interpreted_twins
from rig.control import equations as _eq
from rig.control import model as _model

__all__ = [
    "ARM_CYCLE_OK",
    "AXIS_FIELDS",
    "N_AXIS",
    "N_P",
    "N_WHOLE",
    "arm_cycle",
    "as_arm",
    "as_reference",
    "as_row3",
    "as_vector",
    "axis_base",
    "combine_theta_dot",
    "ensure_compiled",
    "gates",
    "interpreted",
    "step",
]

log = logging.getLogger(__name__)

#: the per-axis entries of the state array, in order (AxisState's fields)
AXIS_FIELDS = (
    "alpha", "alpha_dot", "alpha_ddot", "Phi_s", "phi_p", "int_x_error", "int_F_error",
    "omega_bar", "x_error0", "x_error_dot0", "F_error_at_gate", "F_error_dot_at_gate", "L_prev",
    "t_rise", "t_fall", "gate_lpf", "gate_adapt_prev", "gate_adapt", "gate_kp_prev", "gate_kp",
    "u", "s", "minus_kp", "theta_hat_dot_term",
)  # fmt: skip
N_AXIS = len(AXIS_FIELDS)
(
    A_ALPHA, A_ALPHA_DOT, A_ALPHA_DDOT, A_PHI_S, A_PHI_P, A_INT_X_ERROR, A_INT_F_ERROR,
    A_OMEGA_BAR, A_X_ERROR0, A_X_ERROR_DOT0, A_F_ERROR_AT_GATE, A_F_ERROR_DOT_AT_GATE, A_L_PREV,
    A_T_RISE, A_T_FALL, A_GATE_LPF, A_GATE_ADAPT_PREV, A_GATE_ADAPT, A_GATE_KP_PREV, A_GATE_KP,
    A_U, A_S, A_MINUS_KP, A_THETA_HAT_DOT_TERM,
) = range(N_AXIS)  # fmt: skip
#: the whole controller's entries (S[0:N_WHOLE])
W_T, W_THETA_HAT, W_THETA_HAT_DOT, W_SELECTED_AXIS = range(4)
N_WHOLE = 4

#: scalar parameters P
(
    P_LAM, P_F_D, P_MU, P_T1, P_T2, P_ZETA, P_OMEGA_N, P_RHO, P_GAMMA, P_ETA, P_PROJECTION,
    P_THETA_LO, P_THETA_HI, P_ADAPTATION,
) = range(14)  # fmt: skip
N_P = 14
#: P[P_ADAPTATION]: how the per-axis terms drive theta_hat (docs/design.md §6)
ADAPTATION = {"sum": 0.0, "select": 1.0, "off": 2.0}


def axis_base(i: int) -> int:
    """Index of axis ``i``'s first entry in the state array."""
    return N_WHOLE + N_AXIS * i


# -- the equations of rig.control.equations, compiled from their own source -------------------
_twin_scope: dict = dict(vars(_eq))


def _compiled_twin(name: str) -> Dispatcher:
    """``rig.control.equations.<name>`` compiled: the same code object, with globals in which
    the equations it calls are compiled twins too."""
    f = getattr(_eq, name)
    twin = types.FunctionType(f.__code__, _twin_scope, f.__name__, f.__defaults__, f.__closure__)
    twin.__qualname__, twin.__module__, twin.__doc__ = f.__qualname__, f.__module__, f.__doc__
    compiled = njit(cache=True)(twin)
    _twin_scope[name] = compiled
    return compiled


#: the equations the kernels call, each compiled from its own source (below)
_EQUATIONS = (
    "sat", "heav", "lpf_decay", "gate_lpf", "minus_kp", "omega_bar_dot", "alpha_ddot",
    "k_phi_target", "Phi_dot",
)  # fmt: skip
sat = _compiled_twin("sat")
heav = _compiled_twin("heav")
lpf_decay = _compiled_twin("lpf_decay")
gate_lpf = _compiled_twin("gate_lpf")
minus_kp = _compiled_twin("minus_kp")
omega_bar_dot = _compiled_twin("omega_bar_dot")
alpha_ddot = _compiled_twin("alpha_ddot")
k_phi_target = _compiled_twin("k_phi_target")
Phi_dot = _compiled_twin("Phi_dot")


#: the closed forms of the nominal arm (rig.control.model), compiled from their own source
task_state_closed_form = njit(cache=True)(_model.task_state_closed_form)
#: (here too: the closed forms read it from this scope when they run interpreted)
SINGULAR_DET_INDEX = _model.SINGULAR_DET_INDEX
torque_closed_form = njit(cache=True)(_model.torque_closed_form)


# -- the kernels ---------------------------------------------------------------------------------
@njit(cache=True)
def gates(S: np.ndarray, P: np.ndarray, i: int, t: float, F: float, L: int) -> None:
    """Appendix D ``gating_sigs`` for axis ``i`` at time ``t`` (L already evaluated): rise and
    fall instants of L, gate_adapt = L Heav(-F + F_d/100), the -kp gate after t1 / t2, and the
    low-pass filtered gate of eq. (4.14)."""
    k = N_WHOLE + N_AXIS * i
    if L - S[k + A_L_PREV] == 1:
        S[k + A_T_RISE] = t
    elif L - S[k + A_L_PREV] == -1:
        S[k + A_T_FALL] = t
    S[k + A_L_PREV] = L
    S[k + A_GATE_ADAPT_PREV] = S[k + A_GATE_ADAPT]
    S[k + A_GATE_ADAPT] = L * heav(-F + P[P_F_D] / 100.0)
    if S[k + A_GATE_ADAPT] and not S[k + A_GATE_ADAPT_PREV]:
        S[W_SELECTED_AXIS] = i  # S-R flip-flop of Fig. C.4: last axis entering contact
    S[k + A_GATE_KP_PREV] = S[k + A_GATE_KP]
    if L == 1 and (t - S[k + A_T_RISE]) >= P[P_T1]:
        S[k + A_GATE_KP] = 1.0
    if L == 0 and (t - S[k + A_T_FALL]) >= P[P_T2]:
        S[k + A_GATE_KP] = 0.0
    S[k + A_GATE_LPF] = gate_lpf(t, L, S[k + A_T_RISE], S[k + A_T_FALL], P[P_ZETA], P[P_OMEGA_N])


@njit(cache=True)
def combine_theta_dot(S: np.ndarray, P: np.ndarray, terms, theta_hat: float) -> float:
    """theta_hat_dot of eq. (4.16) from the per-axis terms: their sum, the selected axis's term,
    or 0 (``P[P_ADAPTATION]`` 0 / 1 / 2); 0 where projection holds theta_hat at a bound."""
    mode = P[P_ADAPTATION]
    if mode == 0.0:
        d = 0.0
        for term in terms:
            d += term
    elif mode == 1.0:
        d = terms[int(S[W_SELECTED_AXIS])]
    else:
        return 0.0
    if P[P_PROJECTION] != 0.0 and (
        (theta_hat <= P[P_THETA_LO] and d < 0.0) or (theta_hat >= P[P_THETA_HI] and d > 0.0)
    ):
        return 0.0
    return d


@njit(cache=True)
def step(S, P, U, V, W, t, dt, x, x_dot, F, x_r) -> np.ndarray:
    """One control cycle of Appendix D.1 at time ``t`` with step ``dt`` [s]; updates ``S`` and
    returns u (n,) [m/s^2]. ``x``, ``x_dot``, ``F``: tuples (n,) of floats; ``x_r``: n rows
    (x_r, x_r_dot, x_r_ddot). Coupling uses last cycle's u and this cycle's F; the adaptation of
    every axis is evaluated before the alpha equations (one theta_hat_dot for all axes)."""
    n = len(x)
    lam = P[P_LAM]
    lam2 = lam * lam
    F_d = P[P_F_D]
    theta = S[W_THETA_HAT]
    coupling = np.empty(n)
    for i in range(n):  # coupling_calculation: sum_{j != i} V_ij |u_j| + W_ij |F_j|
        c = 0.0
        for j in range(n):
            if j != i:
                c += V[i, j] * abs(S[N_WHOLE + N_AXIS * j + A_U]) + W[i, j] * abs(F[j])
        coupling[i] = c
    S[W_T] = t
    # Phase 1 (per axis): errors, gates, s, -kp, adaptation.
    terms = np.empty(n)
    errs = np.empty((n, 5))
    for i in range(n):
        k = N_WHOLE + N_AXIS * i
        xr, xr_dot, xr_ddot = x_r[i]
        # X_error_X_desired (last cycle's alphas)
        x_d = xr - S[k + A_ALPHA]
        x_d_dot = xr_dot - S[k + A_ALPHA_DOT]
        x_d_ddot = xr_ddot - S[k + A_ALPHA_DDOT]
        e = x[i] - x_d
        e_dot = x_dot[i] - x_d_dot
        gates(S, P, i, t, F[i], 1 if xr_dot + P[P_MU] * xr >= 0.0 else 0)
        # s_measurement
        S[k + A_INT_X_ERROR] += e * dt
        s = (
            (e_dot - S[k + A_X_ERROR_DOT0])
            + 2.0 * lam * (e - S[k + A_X_ERROR0])
            + lam2 * S[k + A_INT_X_ERROR]
        )
        # minus_kp_measurement (fictitious force -x/theta_hat)
        Fe = -x[i] / theta - F_d
        Fe_dot = -x_dot[i] / theta
        if S[k + A_GATE_KP] - S[k + A_GATE_KP_PREV] == 1:
            S[k + A_F_ERROR_AT_GATE] = Fe
            S[k + A_F_ERROR_DOT_AT_GATE] = Fe_dot
            S[k + A_INT_F_ERROR] = 0.0
        S[k + A_INT_F_ERROR] += Fe * S[k + A_GATE_KP] * dt
        mkp = minus_kp(
            Fe, Fe_dot, S[k + A_F_ERROR_AT_GATE], S[k + A_F_ERROR_DOT_AT_GATE],
            S[k + A_INT_F_ERROR], S[k + A_GATE_KP], lam,
        )  # fmt: skip
        # adaptation (Omega_bar per axis, eq. (4.15))
        if S[k + A_GATE_ADAPT] != S[k + A_GATE_ADAPT_PREV]:
            S[k + A_OMEGA_BAR] = 0.0
        S[k + A_OMEGA_BAR] += (
            omega_bar_dot(S[k + A_OMEGA_BAR], S[k + A_GATE_ADAPT], lam, F_d, P[P_RHO]) * dt
        )
        terms[i] = -P[P_GAMMA] * S[k + A_OMEGA_BAR] * (F[i] - F_d) * S[k + A_GATE_ADAPT]
        S[k + A_S] = s
        S[k + A_MINUS_KP] = mkp
        S[k + A_THETA_HAT_DOT_TERM] = terms[i]
        errs[i, 0] = x_d_ddot
        errs[i, 1] = e
        errs[i, 2] = e_dot
        errs[i, 3] = s
        errs[i, 4] = mkp
    theta_dot = combine_theta_dot(S, P, terms, theta)
    # Phase 2 (per axis): control law, alphas, phi_p, phi_s.
    u = np.empty(n)
    for i in range(n):
        k = N_WHOLE + N_AXIS * i
        xr, xr_dot, xr_ddot = x_r[i]
        x_d_ddot, e, e_dot, s, mkp = errs[i, 0], errs[i, 1], errs[i, 2], errs[i, 3], errs[i, 4]
        Vii = V[i, i]
        u_eq = x_d_ddot - 2.0 * lam * e_dot - lam2 * e
        Phi = S[k + A_PHI_S]
        ui = u_eq - (lam * Phi / Vii) * sat(s / Phi)
        # alphas_calculation (semi-implicit Euler exactly as Appendix D)
        S[k + A_ALPHA_DDOT] = alpha_ddot(
            S[k + A_ALPHA], S[k + A_ALPHA_DOT], S[k + A_GATE_LPF], theta, theta_dot,
            S[k + A_OMEGA_BAR], xr, xr_dot, xr_ddot, s, Phi, S[k + A_PHI_P], mkp, lam, F_d, Vii,
        )  # fmt: skip
        S[k + A_ALPHA_DOT] += S[k + A_ALPHA_DDOT] * dt
        S[k + A_ALPHA] += S[k + A_ALPHA_DOT] * dt
        # phi_p_calculation: quasi-static k phi (Appendix D)
        S[k + A_PHI_P] = k_phi_target(F[i], ui, coupling[i], P[P_ETA], U[i], W[i, i], Vii) * theta
        # phi_s_calculation
        S[k + A_PHI_S] += (
            Phi_dot(Phi, u_eq, F[i], coupling[i], P[P_ETA], U[i], W[i, i], Vii, lam) * dt
        )
        S[k + A_U] = ui
        u[i] = ui
    S[W_THETA_HAT_DOT] = theta_dot
    theta += theta_dot * dt
    if P[P_PROJECTION] != 0.0:  # min(max(theta, lo), hi), as Python's min/max order them
        lo, hi = P[P_THETA_LO], P[P_THETA_HI]
        m = lo if lo > theta else theta
        theta = hi if hi < m else m
    S[W_THETA_HAT] = theta
    return u


#: :func:`arm_cycle`'s outcome: computed; x, x_dot not finite (the controller did not step);
#: u not finite; |det J| below ``singular_det`` (tau undefined)
ARM_CYCLE_OK, ARM_CYCLE_X_NOT_FINITE, ARM_CYCLE_U_NOT_FINITE, ARM_CYCLE_SINGULAR = range(4)


@njit(cache=True)
def arm_cycle(S, P, U, V, W, A, t, dt, q1, q2, q1_dot, q2_dot, F1, r1, r2):
    """Appendix D.1's pass for the 2-link arm from ``JointToTask`` to ``u_to_tau`` in one call:
    x, x_dot = JointToTask(q, q_dot); u = :func:`step` (F = (F1, 0), "because NO corner");
    tau of eq. (2.5) with the same F. The arm ``A`` is :data:`rig.control.model.CLOSED_FORM_FIELDS`
    (an array), ``r1``, ``r2`` the rows (x_r, x_r_dot, x_r_ddot) of the axes (arrays (3,)).

    Returns (outcome, x1, x2, x1_dot, x2_dot, u1, u2, tau1, tau2): outcome
    :data:`ARM_CYCLE_OK` or the first check that failed, after which nothing further is
    computed (NaN); a state that is not finite leaves the controller's state as it was."""
    nan = math.nan
    x1, x2, x1_dot, x2_dot = task_state_closed_form(A, q1, q2, q1_dot, q2_dot)
    if not (
        math.isfinite(x1) and math.isfinite(x2) and math.isfinite(x1_dot) and math.isfinite(x2_dot)
    ):
        return ARM_CYCLE_X_NOT_FINITE, x1, x2, x1_dot, x2_dot, nan, nan, nan, nan
    x_r = ((r1[0], r1[1], r1[2]), (r2[0], r2[1], r2[2]))
    u = step(S, P, U, V, W, t, dt, (x1, x2), (x1_dot, x2_dot), (F1, 0.0), x_r)
    u1, u2 = u[0], u[1]
    if not (math.isfinite(u1) and math.isfinite(u2)):
        return ARM_CYCLE_U_NOT_FINITE, x1, x2, x1_dot, x2_dot, u1, u2, nan, nan
    tau1, tau2, det = torque_closed_form(A, q1, q2, q1_dot, q2_dot, u1, u2, F1, 0.0)
    if not abs(det) >= A[SINGULAR_DET_INDEX]:
        return ARM_CYCLE_SINGULAR, x1, x2, x1_dot, x2_dot, u1, u2, nan, nan
    return ARM_CYCLE_OK, x1, x2, x1_dot, x2_dot, u1, u2, tau1, tau2


# -- the kernels' arguments (the kernels do no bounds checks: the callers check with these) --
def as_vector(v, n: int, name: str) -> tuple[float, ...]:
    """``v`` (n,) as a tuple of floats, the kernel's argument type (checked: the kernel does no
    bounds checks)."""
    out = tuple(v.tolist()) if isinstance(v, np.ndarray) else tuple(map(float, v))
    if len(out) != n:
        raise ValueError(f"{name} has {len(out)} entries, the controller has {n} axes")
    return out


def as_reference(x_r, n: int) -> tuple[tuple[float, float, float], ...]:
    """``x_r`` (n, 3) as a tuple of (x_r, x_r_dot, x_r_ddot) float tuples (checked)."""
    if isinstance(x_r, np.ndarray):
        rows = x_r.tolist()
    else:
        rows = [r.tolist() if isinstance(r, np.ndarray) else r for r in x_r]
    if n == 1 and rows and not isinstance(rows[0], list | tuple):
        rows = [rows]
    try:
        out = tuple([(float(a), float(b), float(c)) for a, b, c in rows])
    except (TypeError, ValueError):
        out = ()
    if len(out) != n:
        raise ValueError(f"x_r must be {n} rows of (x_r, x_r_dot, x_r_ddot), got {x_r!r}")
    return out


_F64, _ROW3, _ARM = np.dtype(np.float64), (3,), (len(_model.CLOSED_FORM_FIELDS),)


def as_arm(arm) -> np.ndarray:
    """``arm`` if it is ``NominalArm.closed_form`` as a float64 array (:func:`arm_cycle`)."""
    if type(arm) is np.ndarray and arm.dtype is _F64 and arm.shape == _ARM:
        return arm
    raise ValueError(f"arm must be NominalArm.closed_form as a float64 array, got {arm!r}")


def as_row3(r) -> np.ndarray:
    """A reference row (x_r, x_r_dot, x_r_ddot) as a contiguous float64 array (3,), the
    kernel's argument type (checked: the kernel does no bounds checks)."""
    if type(r) is np.ndarray and r.dtype is _F64 and r.shape == _ROW3 and r.flags.c_contiguous:
        return r
    out = np.ascontiguousarray(r, dtype=np.float64)
    if out.shape != _ROW3:
        raise ValueError(f"a reference row is (x_r, x_r_dot, x_r_ddot), got {r!r}")
    return out


# -- compilation ---------------------------------------------------------------------------------
_compiled: set[int] = set()


def ensure_compiled(n: int) -> None:
    """Compile (or load from the on-disk cache) the kernels for ``n`` axes; once per process.
    Logs one warning if it has to compile."""
    if n in _compiled:
        return

    def warm_up() -> None:
        S = np.zeros(N_WHOLE + N_AXIS * n)
        S[W_THETA_HAT] = 1.0
        S[N_WHOLE + A_PHI_S :: N_AXIS] = 1.0
        S[N_WHOLE + A_PHI_P :: N_AXIS] = 1.0
        P, U, M = np.zeros(N_P), np.zeros(n), np.eye(n)
        z = (0.0,) * n
        step(S, P, U, M, M, 0.0, 0.0, z, z, z, ((0.0, 0.0, 0.0),) * n)
        gates(S, P, 0, 0.0, 0.0, 0)
        if n == 2:
            r = np.zeros(3)
            A = np.ones(len(_model.CLOSED_FORM_FIELDS))
            # (compiled whole; q1_dot = inf returns at the first check, before any arithmetic
            # that these zero parameters would make a division by zero)
            arm_cycle(S, P, U, M, M, A, 0.0, 1e-3, 0.5, 1.0, math.inf, 0.0, 0.0, r, r)

    compile_once(
        log, "rig.control: compiling the controller kernel (numba, first run only) ...", warm_up
    )
    _compiled.add(n)


# -- the same source, interpreted ----------------------------------------------------------------
#: the kernels as pure Python (``interpreted.step``, ``interpreted.gates``, ...): the same
#: source as the compiled functions, run by the interpreter
interpreted = interpreted_twins(globals(), {name: getattr(_eq, name) for name in _EQUATIONS})
