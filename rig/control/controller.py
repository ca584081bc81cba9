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
The equations above are written once, as the small functions of this module, and composed two
ways:

1. :meth:`AdaptiveSlidingModeController.step` is one cycle of Appendix D.1's ``Controller``
   procedure for each axis, at the measured dt, explicit Euler in Appendix D's order: the errors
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

import copy
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from rig.control.equations import (
    NEVER,
    Phi_dot,
    alpha_ddot,
    fictitious_force_error,
    gate_L,
    gate_lpf,
    heav,
    k_phi_target,
    minus_kp,
    omega_bar_dot,
    sat,
    sliding_variable,
)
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
#: shared entries of :meth:`AdaptiveSlidingModeController.internals` (ControllerState fields;
#: k_hat = 1/theta_hat is derived)
_WHOLE_INTERNALS = ("t", "theta_hat", "k_hat", "theta_hat_dot")
#: per-axis entries of :meth:`AdaptiveSlidingModeController.internals` (AxisState fields, the
#: name taking the axis number 1..n; gate_L is L_prev; k_phi_p = phi_p/theta_hat is derived)
_AXIS_INTERNALS = (
    "alpha", "alpha_dot", "alpha_ddot", "s", "minus_kp", "Phi_s", "phi_p", "k_phi_p",
    "omega_bar", "gate_L", "gate_lpf", "gate_adapt", "gate_kp", "u",
)  # fmt: skip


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
    Outputs of the last cycle (for logs): u, s, minus_kp, k_phi_p, theta_hat_dot_term.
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


# ----------------------------------------------------------------------------------------------
# The controller
# ----------------------------------------------------------------------------------------------
class AdaptiveSlidingModeController:
    """Equations (4.10)-(4.18) with the discrete logic of Appendix D.1 (see module docstring).

    ``reset`` initialises as Appendix D's main program does; ``step`` is one control cycle;
    ``derivatives``/``update_gates`` serve the continuous-time simulations.
    """

    def __init__(self, params: ControllerParams):
        self.params = params
        p = params
        self.n = p.n_axes
        self._lam = p.lam
        self._F_d = p.F_d
        self._U = list(p.U)
        self._Wd = [p.W[i][i] for i in range(self.n)]
        self._Vd = [p.V[i][i] for i in range(self.n)]
        self._Voff = [[p.V[i][j] if j != i else 0.0 for j in range(self.n)] for i in range(self.n)]
        self._Woff = [[p.W[i][j] if j != i else 0.0 for j in range(self.n)] for i in range(self.n)]
        self._lo, self._hi = p.theta_bounds
        self._adapt_mode = p.adaptation
        self._state = ControllerState()
        self.reset(0.0, [0.0] * self.n, [0.0] * self.n, [[0.0, 0.0, 0.0]] * self.n)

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
        st = ControllerState(t=float(t), theta_hat=p.theta_hat0, theta_hat_dot=0.0)
        lam = self._lam
        for i in range(self.n):
            ax = AxisState(Phi_s=p.Phi_s0, phi_p=p.phi_p0)
            ax.F_error_at_gate = -p.F_d
            ax.x_error0 = x[i] - rows[i][0] + ax.alpha
            ax.x_error_dot0 = x_dot[i] - rows[i][1] + ax.alpha_dot
            ax.u = (
                (rows[i][2] - ax.alpha_ddot) - 2 * lam * ax.x_error_dot0 - lam * lam * ax.x_error0
            )
            st.axes.append(ax)
        self._state = st
        return np.array([ax.u for ax in st.axes])

    @property
    def state(self) -> ControllerState:
        """A snapshot (deep copy) of the controller state (use :meth:`internals` per cycle)."""
        return copy.deepcopy(self._state)

    @property
    def live_state(self) -> ControllerState:
        """The controller's own state object, not a copy: read it, do not modify it."""
        return self._state

    def internal_names(self) -> list[str]:
        """The names of :meth:`internals` in order: shared, then per axis (suffix 1..n)."""
        n = len(self._state.axes)
        return [*_WHOLE_INTERNALS, *(f"{b}{i}" for i in range(1, n + 1) for b in _AXIS_INTERNALS)]

    def internals(self) -> dict[str, float]:
        """Flat named internals for logs and telemetry (suffix = axis number 1..n)."""
        names = self.internal_names()
        return dict(zip(names, self.internals_reader(names)(), strict=True))

    def internals_reader(self, names: Sequence[str]) -> Callable[[], list[float]]:
        """A function giving the :meth:`internals` called ``names``, in that order, as a list:
        the same values without building the dict (the loop's record of every cycle)."""
        getters = [self._internal_getter(n) for n in names]
        return lambda: [g() for g in getters]

    def _internal_getter(self, name: str) -> Callable[[], float]:
        if name in _WHOLE_INTERNALS:
            if name == "k_hat":
                return lambda: 1.0 / self._state.theta_hat
            return lambda: float(getattr(self._state, name))
        base = name.rstrip("0123456789")
        if base == name or base not in _AXIS_INTERNALS:
            raise KeyError(f"no controller internal {name!r}")
        i = int(name[len(base) :]) - 1
        if not 0 <= i < len(self._state.axes):
            raise KeyError(f"no controller internal {name!r} (axes 1..{len(self._state.axes)})")
        if base == "k_phi_p":
            return lambda: self._state.axes[i].phi_p / self._state.theta_hat
        attr = "L_prev" if base == "gate_L" else base
        return lambda: float(getattr(self._state.axes[i], attr))

    # -- gate logic (shared by both uses) -------------------------------------------------
    def _gates(self, ax: AxisState, i: int, t: float, F: float, L: int) -> None:
        """Appendix D ``gating_sigs`` for axis i at time t (L already evaluated)."""
        p = self.params
        if L - ax.L_prev == 1:
            ax.t_rise = t
        elif L - ax.L_prev == -1:
            ax.t_fall = t
        ax.L_prev = L
        ax.gate_adapt_prev = ax.gate_adapt
        ax.gate_adapt = L * heav(-F + self._F_d / 100.0)
        if ax.gate_adapt and not ax.gate_adapt_prev:
            self._state.selected_axis = i  # S-R flip-flop of Fig. C.4: last axis entering contact
        ax.gate_kp_prev = ax.gate_kp
        if L == 1 and (t - ax.t_rise) >= p.t1:
            ax.gate_kp = 1
        if L == 0 and (t - ax.t_fall) >= p.t2:
            ax.gate_kp = 0
        ax.gate_lpf = gate_lpf(t, L, ax.t_rise, ax.t_fall, p.zeta, p.omega_n)

    def _combine_theta_dot(self, terms: Sequence[float], theta_hat: float) -> float:
        """theta_hat_dot from the per-axis terms (sum / select / off), with projection."""
        mode = self._adapt_mode
        if mode == "sum":
            d = sum(terms)
        elif mode == "select":
            d = terms[self._state.selected_axis]
        else:
            return 0.0
        if self.params.projection and (
            (theta_hat <= self._lo and d < 0.0) or (theta_hat >= self._hi and d > 0.0)
        ):
            return 0.0
        return d

    def _coupling(self, i: int, u: Sequence[float], F: Sequence[float]) -> float:
        """coupling_i = sum_{j != i} V_ij |u_j| + W_ij |F_j| (``coupling_calculation``)."""
        c = 0.0
        Vi = self._Voff[i]
        Wi = self._Woff[i]
        for j in range(self.n):
            if j != i:
                c += Vi[j] * abs(u[j]) + Wi[j] * abs(F[j])
        return c

    # -- discrete use: one Appendix D cycle -----------------------------------------------
    def step(self, t: float, dt: float, x, x_dot, F, x_r) -> np.ndarray:
        """One control cycle of Appendix D.1 at time t with step dt [s]; returns u (n,) [m/s^2].

        x, x_dot, F: (n,) measured position [m], velocity [m/s], contact force [N] (F = (F1, 0)
        on the arm); x_r: (n, 3) reference position/velocity/acceleration.
        """
        p = self.params
        st = self._state
        n = self.n
        lam = self._lam
        lam2 = lam * lam
        F_d = self._F_d
        x = _floats(x)
        x_dot = _floats(x_dot)
        F = _floats(F)
        rows = _rows(x_r, n)
        theta = st.theta_hat
        u_prev = [ax.u for ax in st.axes]
        coupling = [self._coupling(i, u_prev, F) for i in range(n)]
        st.t = t
        # Phase 1 (per axis): errors, gates, s, -kp, adaptation.
        errs = []
        terms = [0.0] * n
        for i in range(n):
            ax = st.axes[i]
            xr, xr_dot, xr_ddot = rows[i]
            # X_error_X_desired (last cycle's alphas)
            x_d = xr - ax.alpha
            x_d_dot = xr_dot - ax.alpha_dot
            x_d_ddot = xr_ddot - ax.alpha_ddot
            e = x[i] - x_d
            e_dot = x_dot[i] - x_d_dot
            # gating_sigs
            self._gates(ax, i, t, F[i], 1 if xr_dot + p.mu * xr >= 0.0 else 0)
            # s_measurement
            ax.int_x_error += e * dt
            s = (e_dot - ax.x_error_dot0) + 2.0 * lam * (e - ax.x_error0) + lam2 * ax.int_x_error
            # minus_kp_measurement (fictitious force -x/theta_hat)
            Fe = -x[i] / theta - F_d
            Fe_dot = -x_dot[i] / theta
            if ax.gate_kp - ax.gate_kp_prev == 1:
                ax.F_error_at_gate = Fe
                ax.F_error_dot_at_gate = Fe_dot
                ax.int_F_error = 0.0
            ax.int_F_error += Fe * ax.gate_kp * dt
            mkp = minus_kp(
                Fe, Fe_dot, ax.F_error_at_gate, ax.F_error_dot_at_gate, ax.int_F_error,
                ax.gate_kp, lam,
            )  # fmt: skip
            # adaptation (Omega_bar per axis, eq. (4.15))
            if ax.gate_adapt != ax.gate_adapt_prev:
                ax.omega_bar = 0.0
            ax.omega_bar += omega_bar_dot(ax.omega_bar, ax.gate_adapt, lam, F_d, p.rho) * dt
            terms[i] = -p.gamma * ax.omega_bar * (F[i] - F_d) * ax.gate_adapt
            ax.s = s
            ax.minus_kp = mkp
            ax.theta_hat_dot_term = terms[i]
            errs.append((x_d_ddot, e, e_dot, s, mkp))
        theta_dot = self._combine_theta_dot(terms, theta)
        # Phase 2 (per axis): control law, alphas, phi_p, phi_s.
        for i in range(n):
            ax = st.axes[i]
            xr, xr_dot, xr_ddot = rows[i]
            x_d_ddot, e, e_dot, s, mkp = errs[i]
            Vii = self._Vd[i]
            u_eq = x_d_ddot - 2.0 * lam * e_dot - lam2 * e
            Phi = ax.Phi_s
            u = u_eq - (lam * Phi / Vii) * sat(s / Phi)
            # alphas_calculation (semi-implicit Euler exactly as Appendix D)
            ax.alpha_ddot = alpha_ddot(
                ax.alpha, ax.alpha_dot, ax.gate_lpf, theta, theta_dot, ax.omega_bar, xr, xr_dot,
                xr_ddot, s, Phi, ax.phi_p, mkp, lam, F_d, Vii,
            )  # fmt: skip
            ax.alpha_dot += ax.alpha_ddot * dt
            ax.alpha += ax.alpha_dot * dt
            # phi_p_calculation: quasi-static k phi (Appendix D)
            ax.phi_p = (
                k_phi_target(F[i], u, coupling[i], p.eta, self._U[i], self._Wd[i], Vii) * theta
            )
            # phi_s_calculation
            ax.Phi_s += (
                Phi_dot(Phi, u_eq, F[i], coupling[i], p.eta, self._U[i], self._Wd[i], Vii, lam) * dt
            )
            ax.u = u
        st.theta_hat_dot = theta_dot
        theta += theta_dot * dt
        if p.projection:
            theta = min(max(theta, self._lo), self._hi)
        st.theta_hat = theta
        return np.array([ax.u for ax in st.axes])

    # -- continuous use: derivatives + gate updates ----------------------------------------
    @property
    def n_continuous(self) -> int:
        """Length of the continuous controller state vector z: 7 per axis + theta_hat."""
        return N_AXIS_STATES * self.n + 1

    def continuous_state(self) -> np.ndarray:
        """The continuous state z (layout: AXIS_STATE_NAMES per axis, then theta_hat)."""
        z = []
        for ax in self._state.axes:
            z += [getattr(ax, name) for name in AXIS_STATE_NAMES]
        z.append(self._state.theta_hat)
        return np.array(z)

    def set_continuous_state(self, z) -> None:
        """Load z (layout of :meth:`continuous_state`) into the state."""
        z = _floats(z)
        k = 0
        for ax in self._state.axes:
            for name in AXIS_STATE_NAMES:
                setattr(ax, name, z[k])
                k += 1
        self._state.theta_hat = z[k]

    def update_gates(self, t: float, x, x_dot, F, x_r, z=None) -> np.ndarray:
        """Run the gate logic at a segment boundary t and apply its jumps; returns the new z.

        Same logic as a discrete cycle's ``gating_sigs`` plus the resets of
        ``minus_kp_measurement`` (-kp integrator, at the rise of the -kp gate) and ``adaptation``
        (Omega_bar, when the adaptation gate changes). ``F`` and ``x_r`` are those the gates see
        (the caller evaluates them just past the switching instant, so that a crossing is seen
        on its far side).
        """
        if z is not None:
            self.set_continuous_state(z)
        p = self.params
        st = self._state
        st.t = t
        x = _floats(x)
        x_dot = _floats(x_dot)
        F = _floats(F)
        rows = _rows(x_r, self.n)
        for i, ax in enumerate(st.axes):
            xr, xr_dot, _ = rows[i]
            self._gates(ax, i, t, F[i], gate_L(xr, xr_dot, p.mu))
            if ax.gate_kp - ax.gate_kp_prev == 1:
                ax.F_error_at_gate, ax.F_error_dot_at_gate = fictitious_force_error(
                    x[i], x_dot[i], st.theta_hat, p.F_d
                )
                ax.int_F_error = 0.0
            if ax.gate_adapt != ax.gate_adapt_prev:
                ax.omega_bar = 0.0
            # consume the edges: the next boundary must not see them again
            ax.gate_kp_prev = ax.gate_kp
            ax.gate_adapt_prev = ax.gate_adapt
        return self.continuous_state()

    def next_gate_time(self) -> float:
        """Earliest future instant at which the -kp gate delays (t1/t2) can switch it [s]."""
        p = self.params
        nxt = math.inf
        for ax in self._state.axes:
            if ax.L_prev == 1 and ax.gate_kp == 0:
                nxt = min(nxt, ax.t_rise + p.t1)
            elif ax.L_prev == 0 and ax.gate_kp == 1:
                nxt = min(nxt, ax.t_fall + p.t2)
        return nxt

    def derivatives(self, t: float, z, x, x_dot, F, x_r) -> tuple[list[float], list[float]]:
        """(u, z_dot) of the continuous controller at time t (gates held from the last update).

        z: continuous state (layout of :meth:`continuous_state`); x, x_dot, F: plant position,
        velocity and contact force (n,); x_r: (n, 3) reference. Returns u (n,) [m/s^2] and
        z_dot as plain lists (cheap inside an ODE right-hand side).
        """
        p = self.params
        st = self._state
        n = self.n
        lam = self._lam
        lam2 = lam * lam
        F_d = self._F_d
        theta = z[-1]
        zeta, wn = p.zeta, p.omega_n
        terms = [0.0] * n
        pre = []
        for i in range(n):
            ax = st.axes[i]
            k = N_AXIS_STATES * i
            omega_bar = z[k + 6]
            terms[i] = -p.gamma * omega_bar * (F[i] - F_d) * ax.gate_adapt
        theta_dot = self._combine_theta_dot(terms, theta)
        u = [0.0] * n
        zd = [0.0] * (N_AXIS_STATES * n + 1)
        for i in range(n):
            ax = st.axes[i]
            k = N_AXIS_STATES * i
            alpha, alpha_dot, Phi, phi, int_e, int_F, omega_bar = z[k : k + N_AXIS_STATES]
            xr, xr_dot, xr_ddot = x_r[i]
            xi = x[i]
            xdi = x_dot[i]
            e = xi - xr + alpha
            e_dot = xdi - xr_dot + alpha_dot
            s = (e_dot - ax.x_error_dot0) + 2.0 * lam * (e - ax.x_error0) + lam2 * int_e
            Fe = -xi / theta - F_d
            if ax.gate_kp:
                mkp = (
                    (-xdi / theta - ax.F_error_dot_at_gate)
                    + 2.0 * lam * (Fe - ax.F_error_at_gate)
                    + lam2 * int_F
                )
            else:
                mkp = 0.0
            L = ax.L_prev
            g = gate_lpf(t, L, ax.t_rise, ax.t_fall, zeta, wn)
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
            zd[k + 5] = Fe * ax.gate_kp
            zd[k + 6] = (lam2 * F_d - p.rho * omega_bar) * ax.gate_adapt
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
        st = self._state
        u, zd = self.derivatives(t, z, x, x_dot, F, x_r)
        theta = z[-1]
        out: dict[str, list[float]] = {
            k: [] for k in ("u", "s", "minus_kp", "k_phi_p", "alpha", "x_d", "gate_lpf")
        }
        for i in range(self.n):
            ax = st.axes[i]
            k = N_AXIS_STATES * i
            alpha, alpha_dot, _Phi, phi, int_e, int_F, _ = z[k : k + N_AXIS_STATES]
            xr, xr_dot, _ = x_r[i]
            e = x[i] - xr + alpha
            e_dot = x_dot[i] - xr_dot + alpha_dot
            s = sliding_variable(e, e_dot, ax.x_error0, ax.x_error_dot0, int_e, p.lam)
            Fe, Fe_dot = fictitious_force_error(x[i], x_dot[i], theta, p.F_d)
            mkp = minus_kp(
                Fe, Fe_dot, ax.F_error_at_gate, ax.F_error_dot_at_gate, int_F, ax.gate_kp, p.lam
            )
            out["u"].append(u[i])
            out["s"].append(s)
            out["minus_kp"].append(mkp)
            out["k_phi_p"].append(phi / theta)
            out["alpha"].append(alpha)
            out["x_d"].append(xr - alpha)
            out["gate_lpf"].append(gate_lpf(t, ax.L_prev, ax.t_rise, ax.t_fall, p.zeta, p.omega_n))
        out["theta_dot"] = [zd[-1]]
        return out
