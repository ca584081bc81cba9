"""The "new plant" of Section 2.3 and its closed loop with the controller, in continuous time.

Plant (eq. (2.7) / (4.1)), one coordinate per axis of the compliance frame, wall at x_i = 0:

    x_ddot = G(X) u + f(X) + M(X) F,        F_i = -k x_i if x_i > 0 (penetration) else 0,

with k = 1e7 N/m in the thesis's simulations. The controller's nominal model is G_hat = I,
f_hat = 0, M_hat = 0 (Section 3.1.1), so G, f, M are the uncertainty, bounded as Section 4.1
states: 1/V_ii <= g_ii <= V_ii, |g_ij| <= V_ij (j != i), |f_i| <= U_i, |m_ij| <= W_ij.

Uncertainty functions (ours: the thesis plots its own in Figs. 3.13, 3.16, 4.6-4.8 but does not
print them). Like the thesis, each axis has smooth internal "dummy" functions of (x_i, x_dot_i)
in [-1, 1], and every entry uses 80 % of its bound, so all of them are inside the bounds and far
from zero:

    a_i = sin(5 x_i + 2 x_dot_i + 0.3 i)        (drives f)
    b_i = cos(4 x_i - 3 x_dot_i + 0.7 i)        (drives M)
    c_i = sin(3 x_i + 1.5 x_dot_i + 1.1 i)      (drives G)        i = 0 .. n-1

    f_i  = 0.8 U_i (0.7 a_i + 0.3 a_j)           (n = 1: 0.8 U_1 a_1)
    m_ii = 0.8 W_ii b_i,        m_ij = 0.8 W_ij b_j
    g_ii = V_ii ** (0.8 c_i)  in [V_ii^-0.8, V_ii^0.8],        g_ij = 0.8 V_ij c_j

(j the other axis). ``known_gain=True`` (Section 3.1: no uncertain term multiplying u) sets
G = I. g has mean 1 over its argument, as the thesis's g(X) (Fig. 3.16(d)).

Closed loop (docs/design.md §6): controller states and plant are integrated together by a stiff
solver (LSODA by default; Radau or BDF selectable) in *segments* between the instants where a
gate can switch, because the gates are discrete and their switching comes with jumps (the -kp
integrator reset, the Omega_bar reset). Segment ends are

- the instants where L_mu switches on each axis: the roots of x_r_dot + mu x_r, a function of
  time only, found in advance on a 1 ms grid and refined with brentq;
- the instants where the -kp gate's delays t1/t2 expire (controller.next_gate_time());
- the crossings of F_i = F_d/100 (x_i = -F_d/(100 k)) while L_i = 1, found by solver events
  (the adaptation gate).

At each end the controller's gate logic runs once (``update_gates``) just past the instant, and
the next segment starts from the (possibly reset) state. The solver's steps are kept for the
output, so short impact transients are resolved.

Units: x [m], x_dot [m/s], u [m/s^2], F [N], k [N/m], t [s].
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from rig.control.controller import (
    AXIS_STATE_NAMES,
    N_AXIS_STATES,
    AdaptiveSlidingModeController,
)
from rig.control.equations import gating_line

# Coefficients of the internal functions (see module docstring).
_A = (5.0, 2.0, 0.3)
_B = (4.0, -3.0, 0.7)
_C = (3.0, 1.5, 1.1)
_SHARE = 0.8  # fraction of each bound used


@dataclass(frozen=True)
class NewPlant:
    """x_ddot = G(X) u + f(X) + M(X) F with the wall at x_i = 0 (Section 2.3, eq. (4.1)).

    ``U`` (n,), ``W`` and ``V`` (n, n) are the uncertainty bounds of Section 4.1 the functions
    respect; ``k`` the wall stiffness [N/m]; ``known_gain`` sets G = I (Section 3.1).
    """

    U: tuple[float, ...]
    W: tuple[tuple[float, ...], ...]
    V: tuple[tuple[float, ...], ...]
    k: float = 1e7
    known_gain: bool = False
    n: int = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "n", len(self.U))

    def force(self, x: Sequence[float]) -> list[float]:
        """Contact force F_i = -k x_i for x_i > 0, else 0 [N]."""
        k = self.k
        return [-k * xi if xi > 0.0 else 0.0 for xi in x]

    def internal(self, x: Sequence[float], x_dot: Sequence[float]):
        """The internal functions (a_i, b_i, c_i) of the module docstring, each in [-1, 1]."""
        a = [math.sin(_A[0] * x[i] + _A[1] * x_dot[i] + _A[2] * i) for i in range(self.n)]
        b = [math.cos(_B[0] * x[i] + _B[1] * x_dot[i] + _B[2] * i) for i in range(self.n)]
        c = [math.sin(_C[0] * x[i] + _C[1] * x_dot[i] + _C[2] * i) for i in range(self.n)]
        return a, b, c

    def matrices(self, x: Sequence[float], x_dot: Sequence[float]):
        """(G, f, M) at X = (x, x_dot) as nested lists."""
        n = self.n
        a, b, c = self.internal(x, x_dot)
        U, W, V = self.U, self.W, self.V
        f = []
        G = [[0.0] * n for _ in range(n)]
        M = [[0.0] * n for _ in range(n)]
        for i in range(n):
            if n == 1:
                f.append(_SHARE * U[i] * a[i])
            else:
                j = 1 - i
                f.append(_SHARE * U[i] * (0.7 * a[i] + 0.3 * a[j]))
            for j in range(n):
                if j == i:
                    M[i][i] = _SHARE * W[i][i] * b[i]
                    G[i][i] = 1.0 if self.known_gain else V[i][i] ** (_SHARE * c[i])
                else:
                    M[i][j] = _SHARE * W[i][j] * b[j]
                    G[i][j] = 0.0 if self.known_gain else _SHARE * V[i][j] * c[j]
        return G, f, M

    def acceleration(self, x, x_dot, u, F) -> list[float]:
        """x_ddot = G u + f + M F [m/s^2]."""
        G, f, M = self.matrices(x, x_dot)
        n = self.n
        return [
            sum(G[i][j] * u[j] for j in range(n)) + f[i] + sum(M[i][j] * F[j] for j in range(n))
            for i in range(n)
        ]


# ----------------------------------------------------------------------------------------------
# Closed loop
# ----------------------------------------------------------------------------------------------
RefFn = Callable[[float], Sequence[float]]


def _fast_ref(ref) -> RefFn:
    """A reference as a float-tuple function (stream A's TestReference has a scalar ``_eval``)."""
    ev = getattr(ref, "_eval", None)
    if ev is not None:
        return ev
    return lambda t: tuple(float(v) for v in ref(t))


def gate_switch_times(ref: RefFn, mu: float, t0: float, t_end: float, grid: float = 1e-3):
    """Instants in (t0, t_end) where x_r_dot + mu x_r changes sign (L_mu switches)."""
    ts = np.arange(t0, t_end + grid, grid)
    g = np.array([gating_line(*ref(t)[:2], mu) for t in ts])
    out = []
    on = g >= 0.0
    for k in np.nonzero(on[1:] != on[:-1])[0]:
        a, b = ts[k], ts[k + 1]
        r = brentq(lambda t: gating_line(*ref(t)[:2], mu), a, b, xtol=1e-13)
        if t0 < r < t_end:
            out.append(float(r))
    return out


@dataclass
class SimResult:
    """Samples of a closed-loop run (solver steps), shape (N,) or (n, N)."""

    t: np.ndarray
    x: np.ndarray
    x_dot: np.ndarray
    x_r: np.ndarray  # (n, 3, N)
    F: np.ndarray
    u: np.ndarray
    alpha: np.ndarray
    x_d: np.ndarray
    s: np.ndarray
    minus_kp: np.ndarray
    Phi_s: np.ndarray
    k_phi_p: np.ndarray
    omega_bar: np.ndarray
    gate_L: np.ndarray
    gate_lpf: np.ndarray
    gate_adapt: np.ndarray
    gate_kp: np.ndarray
    theta_hat: np.ndarray
    f: np.ndarray
    m_diag: np.ndarray
    g_diag: np.ndarray
    segments: int
    rhs_calls: int
    wall_s: float

    @property
    def k_hat(self) -> np.ndarray:
        return 1.0 / self.theta_hat


def simulate(
    ctrl: AdaptiveSlidingModeController,
    plant: NewPlant,
    refs: Sequence,
    t_end: float,
    x0: Sequence[float] | None = None,
    x_dot0: Sequence[float] | None = None,
    method: str = "LSODA",
    rtol: float = 1e-8,
    atol_x: float = 1e-12,
    max_step: float = 0.01,
    progress: Callable[[float, str], None] | None = None,
) -> SimResult:
    """Integrate controller and plant together from t = 0 to t_end [s] (module docstring).

    ``refs``: one trajectory per axis (``traj(t) -> (x_r, x_r_dot, x_r_ddot)``); x0, x_dot0 the
    plant's initial state (default: at rest on the reference). ``atol_x`` [m] is the absolute
    tolerance of the positions (1e-12 m is 1e-5 N at k = 1e7); the other states get tolerances
    scaled to their size.
    """
    wall0 = time.perf_counter()
    n = plant.n
    p = ctrl.params
    refs_f = [_fast_ref(r) for r in refs]
    r0 = [refs_f[i](0.0) for i in range(n)]
    x0 = [r0[i][0] for i in range(n)] if x0 is None else list(map(float, x0))
    x_dot0 = [r0[i][1] for i in range(n)] if x_dot0 is None else list(map(float, x_dot0))
    ctrl.reset(0.0, x0, x_dot0, r0)
    eps = 1e-9  # the gates are evaluated this long after a switching instant
    F0 = plant.force(x0)
    z0 = ctrl.update_gates(eps, x0, x_dot0, F0, [refs_f[i](eps) for i in range(n)])
    y = np.concatenate([x0, x_dot0, z0])
    switch_L = sorted(t for i in range(n) for t in gate_switch_times(refs_f[i], p.mu, 0.0, t_end))
    x_thr = -p.F_d / (100.0 * plant.k)  # x where F = F_d/100
    calls = [0]
    k = plant.k

    def rhs(t, yv):
        calls[0] += 1
        yl = yv.tolist()
        x = yl[:n]
        xd = yl[n : 2 * n]
        F = [-k * xi if xi > 0.0 else 0.0 for xi in x]
        xr = [rf(t) for rf in refs_f]
        u, zd = ctrl.derivatives(t, yl[2 * n :], x, xd, F, xr)
        acc = plant.acceleration(x, xd, u, F)
        return xd + acc + zd

    # Absolute tolerances, per state, from what each one's error costs (k = 1e7 N/m: 1e-12 m of
    # x is 1e-5 N of F); rtol applies on top.
    nz = ctrl.n_continuous
    atol = np.empty(2 * n + nz)
    atol[:n] = atol_x
    atol[n : 2 * n] = 1e3 * atol_x
    scale = {
        "alpha": atol_x,
        "alpha_dot": 1e3 * atol_x,
        "Phi_s": 1e-8,
        "phi_p": 1e-4 * p.theta_hat0,
        "int_x_error": 10 * atol_x,
        "int_F_error": 1e-8,
        "omega_bar": 1e-6,
    }
    for i in range(n):
        for j, name in enumerate(AXIS_STATE_NAMES):
            atol[2 * n + N_AXIS_STATES * i + j] = scale[name]
    atol[-1] = 1e-6 * p.theta_hat0

    ts_out: list[np.ndarray] = []
    ys_out: list[np.ndarray] = []
    rec_out: list[dict] = []
    t = 0.0
    segments = 0
    last_report = -1.0
    while t < t_end - 1e-12:
        st = ctrl.state
        t_next = min([t_end, *(s for s in switch_L if s > t + 1e-12), ctrl.next_gate_time()])
        t_next = max(t_next, t + 1e-12)
        events = []
        for i in range(n):
            ax = st.axes[i]
            if ax.L_prev == 1:

                def ev(tt, yv, i=i):
                    return yv[i] - x_thr

                ev.terminal = True
                # adaptation gate on: watch F rising above F_d/100 (x falling below x_thr)
                ev.direction = -1.0 if ax.gate_adapt else 1.0
                ev.axis = i
                events.append(ev)
        sol = solve_ivp(
            rhs,
            (t, t_next),
            y,
            method=method,
            rtol=rtol,
            atol=atol,
            max_step=max_step,
            events=events or None,
        )
        if sol.status < 0:
            raise RuntimeError(f"solver failed at t = {sol.t[-1]:.6f} s: {sol.message}")
        segments += 1
        if segments > 1000 + 200 * t_end:
            raise RuntimeError(
                f"{segments} integration segments by t = {t:.6f} s: the gates are switching "
                "without end (chattering at a threshold)"
            )
        seg_t = sol.t
        seg_y = sol.y
        # record the segment with the gates it was integrated with
        rec_out.append(_record(ctrl, plant, refs_f, seg_t, seg_y, n))
        ts_out.append(seg_t)
        ys_out.append(seg_y)
        t = float(seg_t[-1])
        y = seg_y[:, -1].copy()
        yl = y.tolist()
        x = yl[:n]
        xd = yl[n : 2 * n]
        F_gate = plant.force(x)
        if sol.status == 1:  # an adaptation-gate event: nudge F past the threshold
            for ev, te in zip(events, sol.t_events, strict=True):
                if len(te):
                    i = ev.axis
                    F_gate[i] = p.F_d / 100.0 + (1e-9 if ev.direction < 0 else -1e-9)
        z = ctrl.update_gates(
            t + eps, x, xd, F_gate, [refs_f[i](t + eps) for i in range(n)], yl[2 * n :]
        )
        y[2 * n :] = z
        if progress is not None and t - last_report >= 0.05 * t_end:
            progress(t / t_end, f"t = {t:5.1f} s")
            last_report = t
    if progress is not None:
        progress(1.0, "done")
    tt = np.concatenate(ts_out)
    yy = np.concatenate(ys_out, axis=1)
    rec = {key: np.concatenate([r[key] for r in rec_out], axis=-1) for key in rec_out[0]}
    return SimResult(
        t=tt,
        x=yy[:n],
        x_dot=yy[n : 2 * n],
        theta_hat=yy[-1],
        segments=segments,
        rhs_calls=calls[0],
        wall_s=time.perf_counter() - wall0,
        **rec,
    )


def _record(ctrl, plant: NewPlant, refs_f, ts, ys, n) -> dict[str, np.ndarray]:
    """Controller/plant signals at the solver's steps of one segment."""
    st = ctrl.state
    N = len(ts)
    out = {
        k: np.empty((n, N))
        for k in (
            "F", "u", "alpha", "x_d", "s", "minus_kp", "Phi_s", "k_phi_p", "omega_bar",
            "gate_L", "gate_lpf", "gate_adapt", "gate_kp", "f", "m_diag", "g_diag",
        )
    }  # fmt: skip
    out["x_r"] = np.empty((n, 3, N))
    for kk in range(N):
        t = float(ts[kk])
        yl = ys[:, kk].tolist()
        x = yl[:n]
        xd = yl[n : 2 * n]
        z = yl[2 * n :]
        F = plant.force(x)
        xr = [rf(t) for rf in refs_f]
        r = ctrl.record_outputs(t, z, x, xd, F, xr)
        G, f, M = plant.matrices(x, xd)
        for i in range(n):
            base = N_AXIS_STATES * i
            out["F"][i, kk] = F[i]
            out["u"][i, kk] = r["u"][i]
            out["alpha"][i, kk] = z[base]
            out["x_d"][i, kk] = r["x_d"][i]
            out["s"][i, kk] = r["s"][i]
            out["minus_kp"][i, kk] = r["minus_kp"][i]
            out["Phi_s"][i, kk] = z[base + 2]
            out["k_phi_p"][i, kk] = r["k_phi_p"][i]
            out["omega_bar"][i, kk] = z[base + 6]
            out["gate_L"][i, kk] = st.axes[i].L_prev
            out["gate_lpf"][i, kk] = r["gate_lpf"][i]
            out["gate_adapt"][i, kk] = st.axes[i].gate_adapt
            out["gate_kp"][i, kk] = st.axes[i].gate_kp
            out["f"][i, kk] = f[i]
            out["m_diag"][i, kk] = M[i][i]
            out["g_diag"][i, kk] = G[i][i]
            out["x_r"][i, :, kk] = xr[i]
    return out


# ----------------------------------------------------------------------------------------------
# Metrics of a closed-loop run (docs/design.md §7 keys where they apply)
# ----------------------------------------------------------------------------------------------
def _weights(t: np.ndarray) -> np.ndarray:
    """Trapezoid time weights of non-uniform samples (solver steps) [s]."""
    w = np.zeros_like(t)
    if t.size > 1:
        d = np.diff(t)
        w[:-1] += d / 2
        w[1:] += d / 2
    return w


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) index ranges where ``mask`` is true."""
    m = np.concatenate([[False], mask.astype(bool), [False]])
    d = np.diff(m.astype(np.int8))
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist(), strict=True))


def _wrms(e: np.ndarray, w: np.ndarray) -> float | None:
    s = w.sum()
    return float(math.sqrt(np.sum(w * e * e) / s)) if e.size and s > 0 else None


def _wmean(e: np.ndarray, w: np.ndarray) -> float | None:
    s = w.sum()
    return float(np.sum(w * e) / s) if e.size and s > 0 else None


def _max_abs(e: np.ndarray) -> float | None:
    return float(np.max(np.abs(e))) if e.size else None


def closed_loop_metrics(
    res: SimResult,
    F_d: float,
    k: float,
    impact_settle_s: float = 0.5,
    free_settle_s: float = 0.5,
    start_settle_s: float = 0.5,
    event_window_s: tuple[float, float] = (0.05, 0.5),
    k_band: float = 0.05,
    k_converged_band: float = 0.01,
) -> dict:
    """Metrics of a simulation; per-axis keys are lists (one entry per axis). Windows:

    - **force-control episode** of axis i: an interval where its gate L_i = 1.
    - **impact**: the first instant of an episode at which F_i < F_d/100 (the adaptation gate's
      contact test); the **impact transient** lasts ``impact_settle_s`` from it.
    - **force window**: the rest of the episode after the impact transient ("in contact after
      the impact transient"). ``force_mean_error_N``, ``force_rms_error_N``,
      ``force_max_error_N`` are over the force windows (time-weighted);
      ``force_overshoot_pct`` is the worst (|min F| - |F_d|)/|F_d| over impact transients
      (0 if F never goes beyond F_d); ``force_peak_N`` the most negative F.
    - **k_hat convergence**: ``k_hat_settle_s`` is the first time after which |k_hat - k| <=
      ``k_band`` k (5 %) until the end; ``k_hat_converged_s`` the same with
      ``k_converged_band`` (1 %). The ``*_converged`` keys repeat the force metrics over the
      impacts and force windows that start after ``k_hat_converged_s`` (``None`` if there are
      none); ``force_max_error_converged_N`` ("steady") also leaves out the other axes' event
      windows (below), ``force_max_error_converged_coupled_N`` keeps them. The tighter band
      is needed because -kp regulates the *fictitious* force
      -x/theta_hat to F_d (docs/design.md §6), so the steady force is F_d k/k_hat: within
      0.1 N of F_d = -10 N only once k_hat is within 1 % of k.
    - **free motion** of axis i: L_i = 0 for at least ``free_settle_s`` since its last fall
      (the departure transient: x lags x_r leaving the wall, Fig. 3.11(f)), no contact
      (F_i = 0), t >= ``start_settle_s``. ``tracking_*_m`` exclude, in addition, the *other
      axes' event windows* [t_e - 0.05 s, t_e + 0.5 s] (``event_window_s``) around every
      switching of L and every impact of another axis (their cross-coupling spikes, Section
      4.3); the ``*_coupled_m`` keys keep those windows.
    - **control input**: on a uniform 1 ms resampling, ``u_max_step`` is the largest change of
      u in 1 ms (a jump would show here) and ``u_reversals_per_s`` the rate of sign changes of
      its increments (chattering would make it of order 1/(2 ms); a smooth u gives a few per s).
    """
    t = res.t
    n = res.x.shape[0]
    w = _weights(t)
    thr = F_d / 100.0
    k_hat = res.k_hat
    out: dict = {}
    rel = np.abs(k_hat - k) / k

    def _settle(band: float) -> float | None:
        outside = np.flatnonzero(rel > band)
        if outside.size == 0:
            return float(t[0])
        if outside[-1] + 1 < t.size:
            return float(t[outside[-1] + 1])
        return None

    out["k_hat_final"] = float(k_hat[-1])
    out["k_hat_settle_s"] = _settle(k_band)
    settle = _settle(k_converged_band)
    out["k_hat_converged_s"] = settle
    out["k_hat_final_error_pct"] = float((k_hat[-1] - k) / k * 100)

    impacts: list[dict] = []
    events: list[list[float]] = [[] for _ in range(n)]  # per axis: L switches and impacts
    fmasks, fmasks_conv, overs, overs_conv = [], [], [], []
    for i in range(n):
        F = res.F[i]
        fmask = np.zeros(t.size, bool)
        fmask_conv = np.zeros(t.size, bool)
        over, over_conv = [], []
        for a, b in _runs(res.gate_L[i] > 0.5):
            events[i].append(float(t[a]))
            if b < t.size:
                events[i].append(float(t[b]))
            hits = np.flatnonzero(F[a:b] < thr)
            if hits.size == 0:
                continue
            i0 = a + int(hits[0])
            t_imp = float(t[i0])
            events[i].append(t_imp)
            i1 = i0 + int(np.searchsorted(t[i0:b], t_imp + impact_settle_s))
            peak = float(np.min(F[i0:i1])) if i1 > i0 else float(F[i0])
            ov = max(0.0, (abs(peak) - abs(F_d)) / abs(F_d) * 100.0)
            converged = settle is not None and t_imp >= settle
            impacts.append(
                {
                    "axis": i + 1,
                    "t_s": round(t_imp, 4),
                    "k_hat": float(k_hat[i0]),
                    "peak_N": peak,
                    "overshoot_pct": ov,
                    "after_k_hat_converged": bool(converged),
                }
            )
            over.append(ov)
            fmask[i1:b] = True
            if converged:
                over_conv.append(ov)
                fmask_conv[i1:b] = True
        fmasks.append(fmask)
        fmasks_conv.append(fmask_conv)
        overs.append(over)
        overs_conv.append(over_conv)

    def quiet(i: int) -> np.ndarray:
        """Samples away from the other axes' L switchings and impacts."""
        q = np.ones(t.size, bool)
        for j in range(n):
            if j != i:
                for te in events[j]:
                    q &= ~((t >= te - event_window_s[0]) & (t <= te + event_window_s[1]))
        return q

    per: dict[str, list] = {}

    def put(key: str, value) -> None:
        per.setdefault(key, []).append(value)

    for i in range(n):
        e = res.F[i] - F_d
        fm, fc = fmasks[i], fmasks_conv[i]
        fq = fc & quiet(i)
        put("force_peak_N", float(np.min(res.F[i])))
        put("force_overshoot_pct", max(overs[i]) if overs[i] else None)
        put("force_mean_error_N", _wmean(e[fm], w[fm]))
        put("force_rms_error_N", _wrms(e[fm], w[fm]))
        put("force_max_error_N", _max_abs(e[fm]))
        put("force_overshoot_converged_pct", max(overs_conv[i]) if overs_conv[i] else None)
        put("force_mean_error_converged_N", _wmean(e[fc], w[fc]))
        put("force_rms_error_converged_N", _wrms(e[fc], w[fc]))
        put("force_max_error_converged_N", _max_abs(e[fq]))
        put("force_max_error_converged_coupled_N", _max_abs(e[fc]))
    out.update(per)
    out["impacts"] = impacts

    rms, mx, rms_c, mx_c, free_s = [], [], [], [], []
    for i in range(n):
        L = res.gate_L[i] > 0.5
        last_on = np.maximum.accumulate(np.where(L, t, -np.inf))
        free = (~L) & (t - last_on >= free_settle_s) & (res.F[i] == 0.0) & (t >= start_settle_s)
        fq = free & quiet(i)
        e = res.x[i] - res.x_r[i, 0]
        rms.append(_wrms(e[fq], w[fq]))
        mx.append(_max_abs(e[fq]))
        rms_c.append(_wrms(e[free], w[free]))
        mx_c.append(_max_abs(e[free]))
        free_s.append(float(w[fq].sum()))
    out["tracking_rms_m"] = rms
    out["tracking_max_m"] = mx
    out["tracking_rms_coupled_m"] = rms_c
    out["tracking_max_coupled_m"] = mx_c
    out["free_motion_s"] = free_s

    tg = np.arange(t[0], t[-1], 1e-3)
    ustep, urev, umax = [], [], []
    for i in range(n):
        ug = np.interp(tg, t, res.u[i])
        du = np.diff(ug)
        ustep.append(float(np.max(np.abs(du))) if du.size else 0.0)
        sig = np.sign(du[np.abs(du) > 1e-7])
        urev.append(float(np.count_nonzero(sig[1:] != sig[:-1]) / max(tg[-1] - tg[0], 1e-9)))
        umax.append(float(np.max(np.abs(res.u[i]))))
    out["u_max_abs"] = umax
    out["u_max_step"] = ustep
    out["u_reversals_per_s"] = urev
    out["sim_segments"] = res.segments
    out["sim_rhs_calls"] = res.rhs_calls
    out["sim_steps"] = int(t.size)
    out["sim_wall_s"] = res.wall_s
    return out
