"""Adaptive sliding-mode trajectory/force controller of Section 4.2 (eqs. (4.10)-(4.18)).

The controller is the one Appendix D.1 ran on the arm, with its state named for what it is
(``states[14, i]`` is :attr:`AxisState.t_rise`, see the table at :class:`AxisState`).

The equations (4.10)-(4.18) and the gates are written out, one function each, in
:mod:`rig.control.equations`.

Decisions where the thesis or Appendix D leave room (docs/design.md §6):

- Omega_bar is per axis (eq. (4.15)). Appendix D keeps ONE omega_bar (``states[1,2]``) shared by
  both axes; with at most one axis in contact the two are the same, because Omega_bar of an
  axis outside the adaptation gate is zero (it is reset when the gate changes and held there).
- With several axes in contact, theta_hat_dot is the sum of the per-axis terms
  (``adaptation="sum"``, what the Lyapunov argument of Appendix A.2 supports) or the term of the
  axis that entered contact last (``"select"``, the S-R flip-flop of Fig. C.4). ``"off"`` holds
  theta_hat (known k, Sections 3.1, 3.2). The same combined theta_hat_dot is used in every
  axis's alpha equation (4.14) (Appendix D passes each axis its own term; with one axis in
  contact that is the same number). To have it, the discrete step evaluates the adaptation of
  all axes before their alpha equations; no other quantity crosses axes within a cycle in
  Appendix D, so this reordering changes nothing else.
- Projection (``projection=True``, the rig default): theta_hat is kept in [1/k_max, 1/k_min].
  The thesis has no bound; paper reproductions switch it off.

One definition, two uses (docs/design.md §6)
----------------------------------------------
The equations above are written once, as the small functions of :mod:`rig.control.equations`,
and composed two ways (the second restates them inline, plain floats for an ODE right-hand
side, and is checked against the first: tests/rig/control/test_controller_pieces.py):

1. :meth:`AdaptiveSlidingModeController.step` is one cycle of Appendix D.1's ``Controller``
   procedure for each axis (compiled: :func:`rig.control.kernel.step`, which calls these
   functions compiled from their own source, on the state array the class owns), at the
   measured dt, explicit Euler in Appendix D's order: the errors
   use last cycle's alpha, alpha_dot and alpha_ddot; the integrators add ``value*dt`` before they
   are used; alpha_dot += alpha_ddot dt then alpha += alpha_dot dt (the new alpha_dot); k phi
   takes its quasi-static value ``phi = (eta + ... + (V_ii-1)|u_i|) * theta_hat`` (the limit of
   (4.13) for k_hat -> infinity, Appendix D ``phi_p_calculation``; the ODE itself, with its pole at
   -k_hat ~ -1e7 rad/s, cannot be stepped at 250 Hz); coupling uses last cycle's u and this
   cycle's F; theta_hat += theta_hat_dot dt after all axes.
2. :meth:`AdaptiveSlidingModeController.derivatives` gives the time derivatives of the
   continuous controller states z (alpha, alpha_dot, Phi, phi, int x_error, int F~, Omega_bar per
   axis, then theta_hat), for a stiff ODE solver that integrates them together with the plant
   (what Simulink did, Appendix C): there the current alpha_ddot and u are used (no algebraic
   loop: alpha_ddot does not depend on u) and phi obeys (4.13) with k -> k_hat. The gates are
   piecewise constant between switching instants and are the discrete part of the hybrid
   system: the simulation integrates in segments that end where a gate may change (L crosses,
   -kp gate delays expire, F crosses F_d/100 in contact) and calls
   :meth:`AdaptiveSlidingModeController.update_gates` there, which runs the same gate logic as
   the discrete step and applies its jumps (-kp integrator reset, Omega_bar reset). Only
   gate_lpf varies inside a segment, in closed form of t.

Units: x, x_r [m], x_dot [m/s], u [m/s^2], F [N], t [s], theta_hat [m/N].
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from rig.control import kernel as kn
from rig.control.equations import (
    NEVER,
    fictitious_force_error,
    gate_L,
    gate_lpf,
    minus_kp,
    sat,
    sliding_variable,
)
from rig.control.internals import AXIS_INTERNALS, WHOLE_INTERNALS, internal_names
from rig.control.params import ControllerParams

#: Continuous controller states per axis, in the order of the vector z (then theta_hat).
AXIS_STATE_NAMES = (
    "alpha",
    "alpha_dot",
    "Phi_s",
    "phi_p",
    "int_x_error",
    "int_F_error",
    "omega_bar",
)
N_AXIS_STATES = len(AXIS_STATE_NAMES)


# ----------------------------------------------------------------------------------------------
# State
# ----------------------------------------------------------------------------------------------
@dataclass(slots=True)
class AxisState:
    """The state of one axis i, named (Appendix D ``states[k, i]`` in brackets).

    Continuous states: alpha [4], alpha_dot [5], Phi_s [3], phi_p [2] (phi, so k phi =
    phi_p/theta_hat), int_x_error [12], int_F_error [9], omega_bar [1,2] (per axis here).
    Latched values: alpha_ddot [6] (last computed), x_error0 [10], x_error_dot0 [11],
    F_error_at_gate [7], F_error_dot_at_gate [8] (F~ and F~_dot when the -kp gate last rose).
    Gates: L_prev [13], t_rise [14], t_fall [15], gate_lpf [16], gate_adapt_prev [17],
    gate_adapt [18], gate_kp_prev [19], gate_kp [20].
    Outputs of the last cycle (for logs): u, s, minus_kp, theta_hat_dot_term.
    """

    alpha: float = 0.0
    alpha_dot: float = 0.0
    alpha_ddot: float = 0.0
    Phi_s: float = 0.1
    phi_p: float = 2.5e-3
    int_x_error: float = 0.0
    int_F_error: float = 0.0
    omega_bar: float = 0.0
    x_error0: float = 0.0
    x_error_dot0: float = 0.0
    F_error_at_gate: float = 0.0
    F_error_dot_at_gate: float = 0.0
    L_prev: int = 0
    t_rise: float = NEVER
    t_fall: float = NEVER
    gate_lpf: float = 0.0
    gate_adapt_prev: int = 0
    gate_adapt: int = 0
    gate_kp_prev: int = 0
    gate_kp: int = 0
    u: float = 0.0
    s: float = 0.0
    minus_kp: float = 0.0
    theta_hat_dot_term: float = 0.0


@dataclass(slots=True)
class ControllerState:
    """Whole controller state: one theta_hat = 1/k_hat (eq. (4.16)) and one AxisState per axis."""

    t: float = 0.0
    theta_hat: float = 1e-3
    theta_hat_dot: float = 0.0
    selected_axis: int = 0  # "select" adaptation: the axis whose term drives theta_hat (Fig. C.4)
    axes: list[AxisState] = field(default_factory=list)

    @property
    def k_hat(self) -> float:
        """Stiffness estimate k_hat = 1/theta_hat [N/m]."""
        return 1.0 / self.theta_hat


def _floats(v) -> list[float]:
    if isinstance(v, np.ndarray):
        return v.tolist()
    return [float(a) for a in v]


def _rows(x_r, n: int) -> list[list[float]]:
    rows = x_r.tolist() if isinstance(x_r, np.ndarray) else [list(map(float, r)) for r in x_r]
    if n == 1 and rows and not isinstance(rows[0], list):
        rows = [rows]
    return rows


#: AxisState fields that hold integers (gates, L); the state array holds them as 0.0 / 1.0
_INT_FIELDS = ("L_prev", "gate_adapt_prev", "gate_adapt", "gate_kp_prev", "gate_kp")
#: state-array index of each whole-controller internal
_WHOLE_INDEX = {"t": kn.W_T, "theta_hat": kn.W_THETA_HAT, "theta_hat_dot": kn.W_THETA_HAT_DOT}
#: per-axis state-array offsets of the continuous states z (AXIS_STATE_NAMES order)
_Z_INDEX = tuple(kn.AXIS_FIELDS.index(name) for name in AXIS_STATE_NAMES)


# ----------------------------------------------------------------------------------------------
# The controller
# ----------------------------------------------------------------------------------------------
class AdaptiveSlidingModeController:
    """Equations (4.10)-(4.18) with the discrete logic of Appendix D.1 (see module docstring).

    ``reset`` initialises as Appendix D's main program does; ``step`` is one control cycle (the
    compiled kernel :func:`rig.control.kernel.step`); ``derivatives``/``update_gates`` serve the
    continuous-time simulations. The state is one float64 array (layout:
    :mod:`rig.control.kernel`); :attr:`state` gives it as named :class:`ControllerState`.
    """

    def __init__(self, params: ControllerParams):
        self.params = p = params
        self.n = n = p.n_axes
        self._lam = p.lam
        self._F_d = p.F_d
        self._U = list(p.U)
        self._Wd = [p.W[i][i] for i in range(n)]
        self._Vd = [p.V[i][i] for i in range(n)]
        self._Voff = [[p.V[i][j] if j != i else 0.0 for j in range(n)] for i in range(n)]
        self._Woff = [[p.W[i][j] if j != i else 0.0 for j in range(n)] for i in range(n)]
        lo, hi = p.theta_bounds
        P = np.zeros(kn.N_P)
        P[kn.P_LAM], P[kn.P_F_D], P[kn.P_MU] = p.lam, p.F_d, p.mu
        P[kn.P_T1], P[kn.P_T2], P[kn.P_ZETA], P[kn.P_OMEGA_N] = p.t1, p.t2, p.zeta, p.omega_n
        P[kn.P_RHO], P[kn.P_GAMMA], P[kn.P_ETA] = p.rho, p.gamma, p.eta
        P[kn.P_PROJECTION] = 1.0 if p.projection else 0.0
        P[kn.P_THETA_LO], P[kn.P_THETA_HI] = lo, hi
        P[kn.P_ADAPTATION] = kn.ADAPTATION[p.adaptation]
        self._P = P
        self._Ua = np.array(p.U, dtype=float)
        self._Va = np.array(p.V, dtype=float).reshape(n, n)
        self._Wa = np.array(p.W, dtype=float).reshape(n, n)
        self._S = np.zeros(kn.N_WHOLE + kn.N_AXIS * n)
        self._base = [kn.axis_base(i) for i in range(n)]
        kn.ensure_compiled(n)
        self.reset(0.0, [0.0] * n, [0.0] * n, [[0.0, 0.0, 0.0]] * n)

    # -- initialisation -------------------------------------------------------------------
    def reset(self, t: float, x, x_dot, x_r) -> np.ndarray:
        """Initialise as the Pascal main program does and return the initial u (n,) [m/s^2].

        x, x_dot: measured position/velocity (n,) [m, m/s]; x_r: reference (n, 3) rows of
        (position, velocity, acceleration). alpha = alpha_dot = alpha_ddot = 0, so
        x_error(0) = x - x_r, x_error_dot(0) = x_dot - x_r_dot and u = x_r_ddot -
        2 lambda x_error_dot(0) - lambda^2 x_error(0).
        """
        p = self.params
        x = _floats(x)
        x_dot = _floats(x_dot)
        rows = _rows(x_r, self.n)
        lam = self._lam
        S = self._S
        S[:] = 0.0
        S[kn.W_T] = float(t)
        S[kn.W_THETA_HAT] = p.theta_hat0
        for i, k in enumerate(self._base):
            ax = AxisState(Phi_s=p.Phi_s0, phi_p=p.phi_p0)
            ax.F_error_at_gate = -p.F_d
            ax.x_error0 = x[i] - rows[i][0] + ax.alpha
            ax.x_error_dot0 = x_dot[i] - rows[i][1] + ax.alpha_dot
            ax.u = (
                (rows[i][2] - ax.alpha_ddot) - 2 * lam * ax.x_error_dot0 - lam * lam * ax.x_error0
            )
            S[k : k + kn.N_AXIS] = [float(getattr(ax, f)) for f in kn.AXIS_FIELDS]
        return np.array([S[k + kn.A_U] for k in self._base])

    @property
    def state(self) -> ControllerState:
        """The controller state, named (a snapshot: use :meth:`internals` per cycle)."""
        v = self._S.tolist()
        axes = []
        for k in self._base:
            ax = AxisState(**dict(zip(kn.AXIS_FIELDS, v[k : k + kn.N_AXIS], strict=True)))
            for f in _INT_FIELDS:
                setattr(ax, f, int(getattr(ax, f)))
            axes.append(ax)
        return ControllerState(
            t=v[kn.W_T],
            theta_hat=v[kn.W_THETA_HAT],
            theta_hat_dot=v[kn.W_THETA_HAT_DOT],
            selected_axis=int(v[kn.W_SELECTED_AXIS]),
            axes=axes,
        )

    def internal_names(self) -> list[str]:
        """The names of :meth:`internals` in order: shared, then per axis (suffix 1..n)."""
        return internal_names(self.n)

    def internals(self) -> dict[str, float]:
        """Flat named internals for logs and telemetry (suffix = axis number 1..n)."""
        names = self.internal_names()
        return dict(zip(names, self.internals_reader(names)().tolist(), strict=True))

    def internals_reader(self, names: Sequence[str]) -> Callable[[], np.ndarray]:
        """A function giving the :meth:`internals` called ``names``, in that order, as a float64
        array: the same values without building the dict (the loop's record of every cycle)."""
        idx, k_hat, k_phi = [], [], []
        for j, name in enumerate(names):
            kind, at = self._internal_index(name)
            idx.append(at)
            if kind == "k_hat":
                k_hat.append(j)
            elif kind == "k_phi_p":
                k_phi.append(j)
        S, take = self._S, np.array(idx, dtype=np.intp)
        theta_at = kn.W_THETA_HAT
        if not k_hat and not k_phi:
            return lambda: S[take]

        def read() -> np.ndarray:
            out = S[take]
            theta = S[theta_at]
            for j in k_hat:
                out[j] = 1.0 / theta
            for j in k_phi:
                out[j] = out[j] / theta
            return out

        return read

    def _internal_index(self, name: str) -> tuple[str, int]:
        """(kind, index into the state array) of the internal ``name``; k_hat = 1/theta_hat
        (the index of theta_hat), k_phi_p = phi_p/theta_hat (the index of phi_p)."""
        if name in WHOLE_INTERNALS:
            if name == "k_hat":
                return "k_hat", kn.W_THETA_HAT
            return "value", _WHOLE_INDEX[name]
        base = name.rstrip("0123456789")
        if base == name or base not in AXIS_INTERNALS:
            raise KeyError(f"no controller internal {name!r}")
        i = int(name[len(base) :]) - 1
        if not 0 <= i < self.n:
            raise KeyError(f"no controller internal {name!r} (axes 1..{self.n})")
        k = self._base[i]
        if base == "k_phi_p":
            return "k_phi_p", k + kn.A_PHI_P
        attr = "L_prev" if base == "gate_L" else base
        return "value", k + kn.AXIS_FIELDS.index(attr)

    # -- discrete use: one Appendix D cycle -----------------------------------------------
    def step(self, t: float, dt: float, x, x_dot, F, x_r) -> np.ndarray:
        """One control cycle of Appendix D.1 at time t with step dt [s]; returns u (n,) [m/s^2]
        (:func:`rig.control.kernel.step`).

        x, x_dot, F: (n,) measured position [m], velocity [m/s], contact force [N] (F = (F1, 0)
        on the arm); x_r: (n, 3) reference position/velocity/acceleration.
        """
        n = self.n
        return kn.step(
            self._S,
            self._P,
            self._Ua,
            self._Va,
            self._Wa,
            float(t),
            float(dt),
            kn.as_vector(x, n, "x"),
            kn.as_vector(x_dot, n, "x_dot"),
            kn.as_vector(F, n, "F"),
            kn.as_reference(x_r, n),
        )

    def arm_cycle(
        self, arm: np.ndarray, t: float, dt: float, q1: float, q2: float, q1_dot: float,
        q2_dot: float, F1: float, r1: np.ndarray, r2: np.ndarray,
    ) -> tuple[int, float, float, float, float, float, float, float, float]:  # fmt: skip
        """Appendix D.1's pass for the 2-link arm, ``JointToTask`` -> :meth:`step` (F = (F1, 0))
        -> ``u_to_tau`` (eq. (2.5)), as one compiled call (:func:`rig.control.kernel.arm_cycle`):
        the numbers of NominalArm.task_state, :meth:`step` and NominalArm.torque in turn.

        ``arm``: ``NominalArm.closed_form`` as a float64 array; q [rad], q_dot [rad/s], F1 [N];
        ``r1``, ``r2``: (x_r, x_r_dot, x_r_ddot) (3,) per axis. Returns (outcome, x1, x2,
        x1_dot, x2_dot, u1, u2, tau1, tau2); outcome ``kernel.ARM_CYCLE_*``, the first check
        that failed (the caller names it)."""
        if self.n != 2:
            raise ValueError(f"arm_cycle is the 2-link arm's: this controller has {self.n} axes")
        return kn.arm_cycle(
            self._S, self._P, self._Ua, self._Va, self._Wa, kn.as_arm(arm), float(t), float(dt),
            q1, q2, q1_dot, q2_dot, F1, kn.as_row3(r1), kn.as_row3(r2),
        )  # fmt: skip

    # -- continuous use: derivatives + gate updates ----------------------------------------
    @property
    def n_continuous(self) -> int:
        """Length of the continuous controller state vector z: 7 per axis + theta_hat."""
        return N_AXIS_STATES * self.n + 1

    def continuous_state(self) -> np.ndarray:
        """The continuous state z (layout: AXIS_STATE_NAMES per axis, then theta_hat)."""
        S = self._S
        z = [float(S[k + j]) for k in self._base for j in _Z_INDEX]
        z.append(float(S[kn.W_THETA_HAT]))
        return np.array(z)

    def set_continuous_state(self, z) -> None:
        """Load z (layout of :meth:`continuous_state`) into the state."""
        z = _floats(z)
        S = self._S
        m = 0
        for k in self._base:
            for j in _Z_INDEX:
                S[k + j] = z[m]
                m += 1
        S[kn.W_THETA_HAT] = z[m]

    def update_gates(self, t: float, x, x_dot, F, x_r, z=None) -> np.ndarray:
        """Run the gate logic at a segment boundary t and apply its jumps; returns the new z.

        Same logic as a discrete cycle's ``gating_sigs`` (:func:`rig.control.kernel.gates`) plus
        the resets of ``minus_kp_measurement`` (-kp integrator, at the rise of the -kp gate) and
        ``adaptation`` (Omega_bar, when the adaptation gate changes). ``F`` and ``x_r`` are those
        the gates see (the caller evaluates them just past the switching instant, so that a
        crossing is seen on its far side).
        """
        if z is not None:
            self.set_continuous_state(z)
        p = self.params
        S, P = self._S, self._P
        S[kn.W_T] = t
        x = _floats(x)
        x_dot = _floats(x_dot)
        F = _floats(F)
        rows = _rows(x_r, self.n)
        for i, k in enumerate(self._base):
            xr, xr_dot, _ = rows[i]
            kn.gates(S, P, i, float(t), float(F[i]), gate_L(xr, xr_dot, p.mu))
            if S[k + kn.A_GATE_KP] - S[k + kn.A_GATE_KP_PREV] == 1:
                Fe, Fe_dot = fictitious_force_error(x[i], x_dot[i], float(S[kn.W_THETA_HAT]), p.F_d)
                S[k + kn.A_F_ERROR_AT_GATE] = Fe
                S[k + kn.A_F_ERROR_DOT_AT_GATE] = Fe_dot
                S[k + kn.A_INT_F_ERROR] = 0.0
            if S[k + kn.A_GATE_ADAPT] != S[k + kn.A_GATE_ADAPT_PREV]:
                S[k + kn.A_OMEGA_BAR] = 0.0
            # consume the edges: the next boundary must not see them again
            S[k + kn.A_GATE_KP_PREV] = S[k + kn.A_GATE_KP]
            S[k + kn.A_GATE_ADAPT_PREV] = S[k + kn.A_GATE_ADAPT]
        return self.continuous_state()

    def next_gate_time(self) -> float:
        """Earliest future instant at which the -kp gate delays (t1/t2) can switch it [s]."""
        p = self.params
        v = self._S.tolist()
        nxt = math.inf
        for k in self._base:
            if v[k + kn.A_L_PREV] == 1 and v[k + kn.A_GATE_KP] == 0:
                nxt = min(nxt, v[k + kn.A_T_RISE] + p.t1)
            elif v[k + kn.A_L_PREV] == 0 and v[k + kn.A_GATE_KP] == 1:
                nxt = min(nxt, v[k + kn.A_T_FALL] + p.t2)
        return nxt

    def derivatives(self, t: float, z, x, x_dot, F, x_r) -> tuple[list[float], list[float]]:
        """(u, z_dot) of the continuous controller at time t (gates held from the last update).

        z: continuous state (layout of :meth:`continuous_state`); x, x_dot, F: plant position,
        velocity and contact force (n,); x_r: (n, 3) reference. Returns u (n,) [m/s^2] and
        z_dot as plain lists (cheap inside an ODE right-hand side).
        """
        p = self.params
        v = self._S.tolist()
        n = self.n
        lam = self._lam
        lam2 = lam * lam
        F_d = self._F_d
        theta = z[-1]
        zeta, wn = p.zeta, p.omega_n
        terms = [0.0] * n
        pre = []
        for i in range(n):
            k = N_AXIS_STATES * i
            omega_bar = z[k + 6]
            terms[i] = -p.gamma * omega_bar * (F[i] - F_d) * v[self._base[i] + kn.A_GATE_ADAPT]
        theta_dot = kn.combine_theta_dot(self._S, self._P, np.array(terms), float(theta))
        u = [0.0] * n
        zd = [0.0] * (N_AXIS_STATES * n + 1)
        for i in range(n):
            b = self._base[i]
            gate_adapt, gate_kp = v[b + kn.A_GATE_ADAPT], v[b + kn.A_GATE_KP]
            k = N_AXIS_STATES * i
            alpha, alpha_dot, Phi, phi, int_e, int_F, omega_bar = z[k : k + N_AXIS_STATES]
            xr, xr_dot, xr_ddot = x_r[i]
            xi = x[i]
            xdi = x_dot[i]
            e = xi - xr + alpha
            e_dot = xdi - xr_dot + alpha_dot
            s = (
                (e_dot - v[b + kn.A_X_ERROR_DOT0])
                + 2.0 * lam * (e - v[b + kn.A_X_ERROR0])
                + (lam2 * int_e)
            )
            Fe = -xi / theta - F_d
            if gate_kp:
                mkp = (
                    (-xdi / theta - v[b + kn.A_F_ERROR_DOT_AT_GATE])
                    + 2.0 * lam * (Fe - v[b + kn.A_F_ERROR_AT_GATE])
                    + lam2 * int_F
                )
            else:
                mkp = 0.0
            L = v[b + kn.A_L_PREV]
            g = gate_lpf(t, L, v[b + kn.A_T_RISE], v[b + kn.A_T_FALL], zeta, wn)
            Vii = self._Vd[i]
            sat_s = (lam * Phi / Vii) * sat(s / Phi)
            if g != 0.0:
                forcing = (
                    lam2 * F_d * theta
                    + theta_dot * omega_bar
                    + (xr_ddot + 2.0 * lam * xr_dot + lam2 * xr)
                    - sat_s
                    - (phi / theta) * sat(mkp * theta / phi)
                )
                a_dd = forcing * g - 2.0 * lam * alpha_dot - lam2 * alpha
            else:
                a_dd = -2.0 * lam * alpha_dot - lam2 * alpha
            u_eq = (xr_ddot - a_dd) - 2.0 * lam * e_dot - lam2 * e
            u[i] = u_eq - sat_s
            zd[k] = alpha_dot
            zd[k + 1] = a_dd
            zd[k + 4] = e
            zd[k + 5] = Fe * gate_kp
            zd[k + 6] = (lam2 * F_d - p.rho * omega_bar) * gate_adapt
            pre.append((u_eq, Phi, phi))
        for i in range(n):
            u_eq, Phi, phi = pre[i]
            k = N_AXIS_STATES * i
            c = 0.0
            if n > 1:
                Vi = self._Voff[i]
                Wi = self._Woff[i]
                for j in range(n):
                    if j != i:
                        c += Vi[j] * abs(u[j]) + Wi[j] * abs(F[j])
            Vii = self._Vd[i]
            base = p.eta + self._U[i] + c + self._Wd[i] * abs(F[i])
            d = (1.0 - 1.0 / Vii) * abs(u_eq) + base - lam * Phi / (Vii * Vii)
            if d >= 0.0:
                d *= Vii * Vii
            zd[k + 2] = d
            zd[k + 3] = base + (Vii - 1.0) * abs(u[i]) - phi / theta
        zd[-1] = theta_dot
        return u, zd

    def record_outputs(self, t: float, z, x, x_dot, F, x_r) -> dict[str, list[float]]:
        """Evaluate the continuous controller's named signals at one instant (for figures).

        Returns per-axis lists: u, s, minus_kp, k_phi_p, alpha, x_d, gate_lpf, and theta_dot.
        """
        p = self.params
        v = self._S.tolist()
        u, zd = self.derivatives(t, z, x, x_dot, F, x_r)
        theta = z[-1]
        out: dict[str, list[float]] = {
            k: [] for k in ("u", "s", "minus_kp", "k_phi_p", "alpha", "x_d", "gate_lpf")
        }
        for i in range(self.n):
            b = self._base[i]
            k = N_AXIS_STATES * i
            alpha, alpha_dot, _Phi, phi, int_e, int_F, _ = z[k : k + N_AXIS_STATES]
            xr, xr_dot, _ = x_r[i]
            e = x[i] - xr + alpha
            e_dot = x_dot[i] - xr_dot + alpha_dot
            s = sliding_variable(
                e, e_dot, v[b + kn.A_X_ERROR0], v[b + kn.A_X_ERROR_DOT0], int_e, p.lam
            )
            Fe, Fe_dot = fictitious_force_error(x[i], x_dot[i], theta, p.F_d)
            mkp = minus_kp(
                Fe, Fe_dot, v[b + kn.A_F_ERROR_AT_GATE], v[b + kn.A_F_ERROR_DOT_AT_GATE], int_F,
                v[b + kn.A_GATE_KP], p.lam,
            )  # fmt: skip
            out["u"].append(u[i])
            out["s"].append(s)
            out["minus_kp"].append(mkp)
            out["k_phi_p"].append(phi / theta)
            out["alpha"].append(alpha)
            out["x_d"].append(xr - alpha)
            out["gate_lpf"].append(
                gate_lpf(t, v[b + kn.A_L_PREV], v[b + kn.A_T_RISE], v[b + kn.A_T_FALL],
                         p.zeta, p.omega_n)
            )  # fmt: skip
        out["theta_dot"] = [zd[-1]]
        return out
