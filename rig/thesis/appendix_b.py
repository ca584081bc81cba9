"""Appendix B: zeta / omega_n optimisation of the gating low-pass filter (``rig simulate appB``).

A port of the Matlab 5.0 listing of Appendix B.1. At the switch to force control (t = 0 here,
where the Appendix B quintic reference x_r(t) = s - 1.1510 s^3 + 0.5633 s^5, s = t - 0.1012, is
at x_r = -0.1000 m moving at 0.9649 m/s) the gate L steps from 0 to 1 and its second-order
low-pass ``lpf_gate`` = step response of omega_n^2 / (s^2 + 2 zeta omega_n s + omega_n^2) blends
the desired-trajectory dynamics from trajectory to force control. x_d is the output of

    x_d'' + 2 lambda x_d' + lambda^2 x_d = input_Xd,
    input_Xd = -(lambda^2 F_d / k) lpf_gate - (x_r'' + 2 lambda x_r' + lambda^2 x_r)(lpf_gate - 1),

from x_d(0) = -0.10 m, x_d'(0) = 0.9649 m/s. The listing's initial state ``[0.9649 -0.10]`` is in
the state order of Matlab's ``tf2ss([0 0 1], [1 2l l^2])``, i.e. [x_d'; x_d] (A = [-2l -l^2; 1 0],
C = [0 1]): the first state is the output's derivative. A point (zeta, omega_n) of the grid is
feasible if x_d never overshoots the wall by more than half the steady penetration,
max(x_d) < -1.5 F_d / k, and its cost is the listing's

    cost = sum_i (-x_d(t_i) - F_d/k)^2 t_i * 1000

(a time-weighted squared distance of x_d from its final value -F_d/k, summed over the samples;
the factor 1000 = 1/dt makes it 1e6 times the integral of (x_d + F_d/k)^2 t dt in m^2 s^2 for the
listing's dt = 1 ms; we keep the listing's sum and factor so the numbers are the thesis's, 9.87 at
the optimum). The optimum is the feasible point of least cost, the first one in the listing's loop
order (zeta outer, omega_n inner) on ties, as Matlab's ``min`` returns.

Numerics: Matlab's ``step`` samples the exact step response; ``lsim`` with this smooth input
interpolates it linearly between samples (first-order hold). We discretise both systems exactly
(matrix exponential; zero-order hold for the step input, first-order hold for ``input_Xd``, as
``scipy.signal.lsim`` does) and run the whole grid as one vectorised recursion over time.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

DEFAULT_CONFIG = "appB.toml"

_MAX_GRID = 2_000_000  # grid points
_MAX_SAMPLES = 1_000_000  # time samples
_CHUNK_ELEMENTS = 4_000_000  # grid points x samples per vectorised chunk (memory bound)


def _count(start: float, step: float, stop: float) -> int:
    """Number of points of Matlab's ``start:step:stop`` (tolerant of rounding, as Matlab is)."""
    return math.floor((stop - start) / step + 1e-9) + 1


def matlab_range(start: float, step: float, stop: float) -> np.ndarray:
    """Matlab's colon ``start:step:stop``: start + k step for k = 0 .. floor((stop-start)/step)."""
    return start + step * np.arange(_count(start, step, stop))


class Config(BaseModel):
    """Parameters of the Appendix B.1 listing (SI units)."""

    model_config = ConfigDict(extra="forbid", populate_by_name=True)

    lam: float = Field(25.0, alias="lambda", description="lambda [1/s], eq. (3.16)")
    F_d: float = Field(-10.0, description="desired contact force [N] (< 0: pushing on the wall)")
    k: float = Field(1e9, description="environment stiffness [N/m]")
    t_start: float = Field(0.0, description="[s] first sample (t = 0 is the switch to force)")
    t_step: float = Field(1e-3, description="[s] sample interval")
    t_end: float = Field(0.75, description="[s] last sample")
    zeta_min: float = 0.3
    zeta_step: float = 0.01
    zeta_max: float = 0.9
    wn_min: float = Field(20.0, description="omega_n grid start [rad/s]")
    wn_step: float = Field(0.25, description="omega_n grid step [rad/s]")
    wn_max: float = Field(35.0, description="omega_n grid end [rad/s]")
    x_d0: float = Field(-0.10, description="x_d(0) [m] (second entry of the listing's IC)")
    x_d_dot0: float = Field(0.9649, description="x_d'(0) [m/s] (first entry, tf2ss order)")
    spline: list[float] = Field(
        [1.0, -1.1510, 0.5633], description="quintic x_r = c1 s + c3 s^3 + c5 s^5: [c1, c3, c5]"
    )
    spline_offset: float = Field(0.1012, description="[s] s = t - spline_offset")
    feasibility_factor: float = Field(1.5, description="feasible if max(x_d) < -factor F_d/k")
    cost_factor: float = Field(1000.0, description="the listing's factor on the cost sum")

    @model_validator(mode="after")
    def _check(self) -> Config:
        def need(ok: bool, msg: str) -> None:
            if not ok:
                raise ValueError(msg)

        for name in self.__class__.model_fields:
            value = getattr(self, name)
            values = value if isinstance(value, list) else [value]
            need(
                all(math.isfinite(v) for v in values),
                f"{name} = {value!r} must be finite",
            )
        need(self.lam > 0, f"lambda = {self.lam} must be > 0 (eq. (3.16), x_d dynamics stable)")
        need(self.F_d < 0, f"F_d = {self.F_d} must be < 0 N (the arm pushes on the wall, x >= 0)")
        need(self.k > 0, f"k = {self.k} must be > 0 N/m (environment stiffness)")
        need(self.t_step > 0, f"t_step = {self.t_step} must be > 0 s")
        need(self.t_start >= 0, f"t_start = {self.t_start} must be >= 0 s (the cost weights by t)")
        need(self.t_end > self.t_start, f"t_end = {self.t_end} must be > t_start = {self.t_start}")
        for p in ("zeta", "wn"):
            lo, step, hi = (
                getattr(self, f"{p}_min"),
                getattr(self, f"{p}_step"),
                getattr(self, f"{p}_max"),
            )
            need(lo > 0, f"{p}_min = {lo} must be > 0 (the gate filter must be stable)")
            need(step > 0, f"{p}_step = {step} must be > 0")
            need(hi >= lo, f"{p}_max = {hi} must be >= {p}_min = {lo}")
        need(len(self.spline) == 3, f"spline = {self.spline} must be [c1, c3, c5]")
        need(self.feasibility_factor > 0, f"feasibility_factor = {self.feasibility_factor} > 0")
        need(self.cost_factor > 0, f"cost_factor = {self.cost_factor} must be > 0")
        n_grid = _count(self.zeta_min, self.zeta_step, self.zeta_max) * _count(
            self.wn_min, self.wn_step, self.wn_max
        )
        need(n_grid <= _MAX_GRID, f"the zeta x omega_n grid has {n_grid} points (> {_MAX_GRID})")
        n_t = _count(self.t_start, self.t_step, self.t_end)
        need(n_t <= _MAX_SAMPLES, f"t_start:t_step:t_end has {n_t} samples (> {_MAX_SAMPLES})")
        need(n_t >= 2, f"t_start:t_step:t_end has {n_t} sample; need >= 2")
        return self


# --------------------------------------------------------------------------------------------
# Exact discretisations (the same formulas as scipy.signal.lsim)
# --------------------------------------------------------------------------------------------
def _second_order(a1: np.ndarray, a0: np.ndarray) -> np.ndarray:
    """Batch of tf2ss A matrices for 1/(s^2 + a1 s + a0): [[-a1, -a0], [1, 0]], state [y'; y]."""
    A = np.zeros((*np.shape(a1), 2, 2))
    A[..., 0, 0] = -a1
    A[..., 0, 1] = -a0
    A[..., 1, 0] = 1.0
    return A


def _zoh(A: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretisation for B = [1, 0]^T: x+ = Ad x + Bd u."""
    from scipy.linalg import expm

    M = np.zeros((*A.shape[:-2], 3, 3))
    M[..., :2, :2] = A * dt
    M[..., 0, 2] = dt
    E = expm(M)
    return E[..., :2, :2], E[..., :2, 2]


def _foh(A: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """First-order-hold discretisation for B = [1, 0]^T: x+ = Ad x + B0 u_k + B1 u_{k+1}."""
    from scipy.linalg import expm

    M = np.zeros((4, 4))
    M[:2, :2] = A * dt
    M[0, 2] = dt  # B dt
    M[2, 3] = 1.0
    E = expm(M)
    Ad = E[:2, :2]
    B1 = E[:2, 3]
    B0 = E[:2, 2] - B1
    return Ad, B0, B1


#: the grid's share of ``run``, for the progress bar (``rig simulate appB`` on a 2-core machine:
#: 1.9 s for the grid, 0.9 s for Figs. B.1/B.2)
GRID_SHARE = 0.65


def evaluate_grid(cfg: Config, progress: Callable[[float, str], None] | None = None) -> dict:
    """Cost and overshoot of every grid point; arrays shaped (n_zeta, n_wn)."""
    t = matlab_range(cfg.t_start, cfg.t_step, cfg.t_end)
    dt = cfg.t_step
    c1, c3, c5 = cfg.spline
    s = t - cfg.spline_offset
    xr = c1 * s + c3 * s**3 + c5 * s**5
    xr_dot = c1 + 3 * c3 * s**2 + 5 * c5 * s**4
    xr_2dot = 6 * c3 * s + 20 * c5 * s**3
    lam, F_d, k = cfg.lam, cfg.F_d, cfg.k
    drive = xr_2dot + 2 * lam * xr_dot + lam**2 * xr  # (n_t,)
    x_final = -F_d / k  # [m] steady x_d in force control

    zetas = matlab_range(cfg.zeta_min, cfg.zeta_step, cfg.zeta_max)
    wns = matlab_range(cfg.wn_min, cfg.wn_step, cfg.wn_max)
    Z, W = np.meshgrid(zetas, wns, indexing="ij")
    z_flat, w_flat = Z.ravel(), W.ravel()
    n_pts, n_t = z_flat.size, t.size

    # The x_d filter is the same for every grid point: FOH (linear interpolation of the input).
    Ad, B0, B1 = _foh(_second_order(np.array(2 * lam), np.array(lam**2)), dt)

    cost = np.empty(n_pts)
    overshoot = np.empty(n_pts)  # max(x_d) [m]
    chunk = max(1, _CHUNK_ELEMENTS // n_t)
    for start in range(0, n_pts, chunk):
        zc, wc = z_flat[start : start + chunk], w_flat[start : start + chunk]
        m = zc.size
        # lpf_gate: step response of wn^2/(s^2 + 2 zeta wn s + wn^2); tf2ss gives C = [0 wn^2].
        Ag, Bg = _zoh(_second_order(2 * zc * wc, wc**2), dt)  # (m,2,2), (m,2)
        xg = np.zeros((m, 2))
        gate = np.empty((m, n_t))
        gate[:, 0] = 0.0
        for i in range(1, n_t):
            xg = np.einsum("mij,mj->mi", Ag, xg) + Bg
            gate[:, i] = xg[:, 1]
        gate *= (wc**2)[:, None]
        u = -(lam**2 * F_d / k) * gate - drive[None, :] * (gate - 1.0)
        # x_d: lsim from state [x_d'; x_d] = [x_d_dot0; x_d0].
        x = np.empty((m, 2))
        x[:, 0], x[:, 1] = cfg.x_d_dot0, cfg.x_d0
        xd = np.empty((m, n_t))
        xd[:, 0] = x[:, 1]
        for i in range(1, n_t):
            x = x @ Ad.T + np.outer(u[:, i - 1], B0) + np.outer(u[:, i], B1)
            xd[:, i] = x[:, 1]
        overshoot[start : start + m] = xd.max(axis=1)
        # The listing's sum(((-x_d - (F_d/k)).^2) .* t * 1000): (x_d - x_final)^2 times t.
        cost[start : start + m] = (
            np.sum((-xd - F_d / k) ** 2 * t[None, :], axis=1) * cfg.cost_factor
        )
        if progress is not None:
            progress(min(1.0, (start + m) / n_pts) * GRID_SHARE, "appB: grid")
    feasible = overshoot < cfg.feasibility_factor * x_final
    shape = Z.shape
    return {
        "t": t,
        "zetas": zetas,
        "wns": wns,
        "cost": cost.reshape(shape),
        "max_x_d": overshoot.reshape(shape),
        "feasible": feasible.reshape(shape),
    }


def optimum(grid: dict) -> tuple[float, float, float] | None:
    """(zeta, omega_n, cost) of the least-cost feasible point (first in loop order on ties)."""
    cost = np.where(grid["feasible"], grid["cost"], np.inf).ravel()
    if not np.any(np.isfinite(cost)):
        return None
    i = int(np.argmin(cost))  # first occurrence, zeta-major = the listing's loop order
    iz, iw = np.unravel_index(i, grid["cost"].shape)
    return float(grid["zetas"][iz]), float(grid["wns"][iw]), float(cost[i])


def _figures(grid: dict, best: tuple[float, float, float], out_dir: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    zetas, wns, cost, feas = grid["zetas"], grid["wns"], grid["cost"], grid["feasible"]
    zf = np.broadcast_to(zetas[:, None], cost.shape)[feas]
    wf = np.broadcast_to(wns[None, :], cost.shape)[feas]
    cf = cost[feas]
    has = feas.any(axis=1)
    masked = np.where(feas, cost, np.inf)
    min_cost = masked.min(axis=1)[has]
    best_wn = wns[np.argmin(masked, axis=1)][has]
    zb, wb, cb = best
    files = []

    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    ax.plot(zf, cf, color="0.7", lw=0.6, label=r"all feasible $\omega_n$ (listing's plot)")
    ax.plot(zetas[has], min_cost, "b.-", label=r"least cost over $\omega_n$")
    ax.plot([zb], [cb], "ro")
    ax.set_xlabel(r"$\zeta$")
    ax.set_ylabel(r"Area under $x_d$ curve (cost)")
    ax.set_title(f"Fig. B.1: optimum cost = {cb:.2f} at ζ = {zb:.2f}")
    ax.grid(True)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(out_dir / "fig_B1_cost_vs_zeta.png", dpi=120)
    plt.close(fig)
    files.append("fig_B1_cost_vs_zeta.png")

    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    ax.plot(zf, wf, ".", color="0.7", ms=3, label=r"feasible ($\zeta$, $\omega_n$)")
    ax.plot(zetas[has], best_wn, "b.-", label=r"least-cost $\omega_n$ at each $\zeta$")
    ax.plot([zb], [wb], "ro")
    ax.set_xlabel(r"$\zeta$")
    ax.set_ylabel(r"$\omega_n$ [rad/s]")
    ax.set_title(f"Fig. B.2: optimum at ω_n = {wb:.2f}, ζ = {zb:.2f}")
    ax.grid(True)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(out_dir / "fig_B2_wn_vs_zeta.png", dpi=120)
    plt.close(fig)
    files.append("fig_B2_wn_vs_zeta.png")
    return files


def run(
    config: Config, out_dir: Path, progress: Callable[[float, str], None] | None = None
) -> dict[str, Any]:
    """Evaluate the grid, pick the optimum, write Figs. B.1/B.2; returns the metrics."""
    t0 = time.perf_counter()
    grid = evaluate_grid(config, progress)
    best = optimum(grid)
    out_dir = Path(out_dir)
    metrics: dict[str, Any] = {
        "zeta": None,
        "omega_n": None,
        "cost": None,
        "feasible_points": int(grid["feasible"].sum()),
        "grid_points": int(grid["feasible"].size),
    }
    if best is not None:
        if progress is not None:
            progress(GRID_SHARE, "appB: figures B.1, B.2")
        zeta, wn, cost = best
        iz = int(np.argmin(np.abs(grid["zetas"] - zeta)))
        iw = int(np.argmin(np.abs(grid["wns"] - wn)))
        metrics.update(
            zeta=round(zeta, 12),
            omega_n=round(wn, 12),
            cost=cost,
            max_x_d_m=float(grid["max_x_d"][iz, iw]),
            figures=_figures(grid, best, out_dir),
        )
    metrics["elapsed_s"] = round(time.perf_counter() - t0, 3)
    if progress is not None:
        progress(1.0, "appB: done")
    return metrics


def summary(metrics: dict[str, Any]) -> str:
    """One or two lines for the terminal."""
    n = f"{metrics['feasible_points']} of {metrics.get('grid_points', '?')} grid points feasible"
    if metrics.get("zeta") is None:
        return f"Appendix B: no feasible (zeta, omega_n) on the grid ({n})."
    return (
        f"Appendix B optimum: zeta = {metrics['zeta']:.2f}, omega_n = {metrics['omega_n']:.2f} "
        f"rad/s, cost = {metrics['cost']:.4g} ({n}; thesis defaults: 0.80, 29.75, 9.87)"
    )
