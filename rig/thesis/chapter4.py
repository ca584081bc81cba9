"""``rig simulate ch4``: the two-axis simulation of Section 4.3 (Appendix C parameters).

Two axes of the "new plant" (:mod:`rig.thesis.task_plant`: x_ddot = G(X) u + f(X) + M(X) F, walls at
x_1 = 0 and x_2 = 0, k = 1e7 N/m, coupled uncertainty within U, V, W), the multivariable
controller of Section 4.2 (:mod:`rig.control.controller`, n = 2), integrated together in
continuous time by a stiff solver in segments between gate switchings (docs/design.md §6).
References: axis 1 ``chapter3_test_reference``, axis 2 ``chapter4_axis2_reference`` (the same
signal a quarter period later; both from :mod:`rig.control.trajectory`). 40 s,
theta_hat(0) = 1e-8 (k_hat(0) = 1e8 N/m),
F_d = -10 N, rho = 20, gamma = 1.2e-11 (Fig. C.2), adaptation ``"sum"`` (docs/design.md §6;
``--set adaptation=select`` gives the flip-flop of Fig. C.4), no projection.

Figures after the thesis's (each panel with one sub-plot per axis): fig4_1 (trajectories,
errors, before hitting / after leaving), fig4_2 (Phi_i, k phi_i, s_i, -kp_i, k_hat, Omega_bar_i),
fig4_3 (alpha_i, u_i, x_d_i and its magnification, F_i and the force error), fig4_4 (gates and
position/velocity portraits), fig4_5 (portraits just before hitting / just after leaving),
fig4_6_8 (the uncertainty functions f, M, G).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

from rig.control.controller import AdaptiveSlidingModeController
from rig.control.params import ControllerParams
from rig.control.trajectory import chapter3_test_reference, chapter4_axis2_reference
from rig.thesis import draw_figures
from rig.thesis.chapter3 import (
    MetricsConfig,
    PlantConfig,
    SolverConfig,
    _gate_plot,
    _panels,
    _plt,
    fig_trajectories,
    windows_from_references,
)
from rig.thesis.chapter3 import summary as _summary
from rig.thesis.task_plant import NewPlant, _runs, closed_loop_metrics, simulate

DEFAULT_CONFIG = "ch4.toml"

__all__ = ["DEFAULT_CONFIG", "Config", "run", "summary"]


class ReferenceConfig(BaseModel):
    """Parameters of ``chapter3_test_reference`` (axis 1) and ``chapter4_axis2_reference``."""

    model_config = ConfigDict(extra="forbid")
    sine_period: float = Field(2.0, description="period of the outer/inner sines [s]")
    sine_cycles: int = Field(2, description="sine periods per sine segment (even)")
    delay: float = Field(0.0, description="time shift of the axis-1 reference [s]")
    axis2_delay: float | None = Field(None, description="axis-2 shift [s] (default P/4)")


class Config(BaseModel):
    """``rig simulate ch4`` parameters (defaults in rig/scenarios/ch4.toml)."""

    model_config = ConfigDict(extra="forbid", populate_by_name=True)
    duration: float = Field(40.0, description="[s]")
    controller: ControllerParams = Field(default_factory=ControllerParams)
    plant: PlantConfig = Field(default_factory=PlantConfig)
    reference: ReferenceConfig = Field(default_factory=ReferenceConfig)
    solver: SolverConfig = Field(default_factory=SolverConfig)
    metrics: MetricsConfig = Field(default_factory=MetricsConfig)
    figures: bool = True

    @field_validator("controller")
    @classmethod
    def _two_axes(cls, v: ControllerParams) -> ControllerParams:
        if v.n_axes != 2:
            raise ValueError(f"n_axes = {v.n_axes} must be 2 for Section 4.3")
        return v

    @field_validator("duration")
    @classmethod
    def _duration(cls, v: float) -> float:
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"duration = {v!r} must be > 0 s")
        return v


THESIS = (
    "tracking error of order 1e-4 m (Fig. 4.1(c)), k_hat -> k in about 25 s (Fig. 4.2(e)), "
    "force overshoot < 0.5 % (Fig. 4.3(e, f)), u continuous (Fig. 4.3(b))"
)
#: the thesis's measurable claims of Section 4.3: tracking error of order 1e-4 m (Fig. 4.1(c)),
#: "k_hat converges to k in about 25 seconds" (Fig. 4.2(e); an independent port of the thesis,
#: docs/design.md §9, has it within 5 % of k after ~26 s), force overshoot under 0.5 % (Fig.
#: 4.3(e, f))
THESIS_TRACKING_ORDER_M = 1e-4
THESIS_K_HAT_AT_K_S = 25.0
THESIS_OVERSHOOT_PCT = 0.5


def against_thesis(m: dict) -> dict[str, dict]:
    """Each measurable claim of Section 4.3 beside this run's number: ``{claim: {"here",
    "thesis", "held"}}``. Tracking: the largest free-motion error of either axis has the order
    of magnitude 1e-4 m (rounded log10). k_hat: within 5 % of k (``k_hat_settle_s``) after
    about 25 s, within +-25 % of it (sooner is a faster adaptation than the thesis's, not a
    match). Overshoot: the larger axis's force overshoot under 0.5 %."""

    def worst(key: str) -> float:
        v = [x for x in (m.get(key) or []) if x is not None and math.isfinite(x)]
        return max(v) if v else math.nan

    track = worst("tracking_max_m")
    k_at = m.get("k_hat_settle_s")
    k_at = math.nan if k_at is None else float(k_at)
    over = worst("force_overshoot_pct")
    return {
        "tracking_max_m": {
            "here": track,
            "thesis": "of order 1e-4 m",
            "held": track > 0 and round(math.log10(track)) == round(math.log10(1e-4)),
        },
        "k_hat_settle_s": {
            "here": k_at,
            "thesis": f"about {THESIS_K_HAT_AT_K_S:g} s",
            "held": abs(k_at - THESIS_K_HAT_AT_K_S) <= 0.25 * THESIS_K_HAT_AT_K_S,
        },
        "force_overshoot_pct": {
            "here": over,
            "thesis": f"< {THESIS_OVERSHOOT_PCT:g} %",
            "held": over < THESIS_OVERSHOOT_PCT,
        },
    }


def summary(metrics: dict) -> str:
    """The summary of :func:`rig.thesis.chapter3.summary`, then each claim of the thesis with
    this run's number and whether it holds (:func:`against_thesis`)."""
    verdict = metrics.get("against_thesis") or against_thesis(metrics)
    words = {
        "tracking_max_m": ("tracking max", "{:.3g} m"),
        "k_hat_settle_s": ("k_hat within 5 % of k from", "{:.3g} s"),
        "force_overshoot_pct": ("force overshoot", "{:.3g} %"),
    }
    parts = []
    for key, (what, fmt) in words.items():
        v = verdict.get(key)
        if v is None:
            continue
        here = fmt.format(v["here"]) if v["here"] is not None else "-"
        parts.append(f"{what} {here} (thesis {v['thesis']}): {'yes' if v['held'] else 'NO'}")
    return _summary(metrics) + "\n  against the thesis: " + "; ".join(parts)


#: Fig. 4.1 zoom windows per axis: (c, d) tracking errors, (e) before hitting, (f) after leaving.
TRAJ_WINDOWS = {
    "err": [(9.0, 12.5), (12.0, 15.5)],
    "hit": [(2.6, 2.95), (5.35, 5.7)],
    "leave": [(8.0, 8.5), (10.8, 11.2)],
}
#: Fig. 4.3(d, f) magnification windows per axis (force control after k_hat has converged).
MAG_WINDOWS = [(25.5, 30.0), (28.5, 33.0)]


def magnification_windows(res, settle_s: float) -> list[tuple[float, float]]:
    """Fig. 4.3(d, f) windows: the force window (impact + ``settle_s`` to the fall of L) of the
    force-control episode that contains the thesis's window start (25.5 s / 28.5 s), else the
    thesis's window."""
    t = res.t
    out = []
    for i, (a0, b0) in enumerate(MAG_WINDOWS):
        win = (a0, b0)
        for a, b in _runs(res.gate_L[i] > 0.5):
            t_end = float(t[b - 1])
            if t[a] <= a0 <= t_end:
                hits = np.flatnonzero(res.F[i][a:b] < 0.0)
                if hits.size:
                    win = (float(t[a + hits[0]]) + settle_s, t_end)
                break
        out.append(win)
    return out


#: the simulation's share of a run with figures, for the progress bar (``rig simulate ch4`` on a
#: 2-core machine: 2.1 s simulating and ~5 s drawing the six figures; 4.3 s and 18 s loaded)
SIMULATION_SHARE = 0.25


def run(config: Config, out_dir: Path, progress: Callable[[float, str], None]) -> dict:
    """Simulate Section 4.3, write its figures to ``out_dir`` and return the metrics."""
    p = config.controller
    r = config.reference
    refs = [
        chapter3_test_reference(r.sine_period, r.sine_cycles, r.delay),
        chapter4_axis2_reference(r.sine_period, r.sine_cycles, r.axis2_delay),
    ]
    plant = NewPlant(
        U=tuple(p.U), W=tuple(tuple(w) for w in p.W), V=tuple(tuple(v) for v in p.V),
        k=config.plant.k,
    )  # fmt: skip
    res = simulate(
        AdaptiveSlidingModeController(p),
        plant,
        refs,
        config.duration,
        x0=config.plant.x0,
        x_dot0=config.plant.x_dot0,
        progress=lambda f, d: progress(SIMULATION_SHARE * f, f"ch4: simulating, {d}"),
        **config.solver.model_dump(),
    )
    m = closed_loop_metrics(res, p.F_d, config.plant.k, **config.metrics.model_dump())
    m.update(
        scenario="ch4",
        duration_s=config.duration,
        F_d=p.F_d,
        k=config.plant.k,
        adaptation=p.adaptation,
        thesis=THESIS,
    )
    m["against_thesis"] = against_thesis(m)
    if config.figures:
        windows = windows_from_references(refs, TRAJ_WINDOWS)
        k, F_d, settle = config.plant.k, p.F_d, config.metrics.impact_settle_s
        m["figures"] = draw_figures(
            [
                ("fig4_1.png", lambda: fig_trajectories(res, out_dir / "fig4_1.png", windows,
                                                        "Section 4.3")),
                ("fig4_2.png", lambda: fig_boundary_layers(res, out_dir / "fig4_2.png", k)),
                ("fig4_3.png", lambda: fig_alpha_u_force(res, out_dir / "fig4_3.png", F_d, settle)),
                ("fig4_4.png", lambda: fig_gates_portraits(res, out_dir / "fig4_4.png")),
                ("fig4_5.png", lambda: fig_portrait_zoom(res, out_dir / "fig4_5.png", windows)),
                ("fig4_6_8.png", lambda: fig_uncertainty(plant, out_dir / "fig4_6_8.png")),
            ],
            progress,
            start=SIMULATION_SHARE,
            label="ch4",
        )  # fmt: skip
    progress(1.0, "ch4: done")
    return m


# ----------------------------------------------------------------------------------------------
# Figures
# ----------------------------------------------------------------------------------------------
def _style(panels) -> None:
    for _, axs in panels:
        for ax in axs:
            ax.grid(True, alpha=0.3)
            ax.tick_params(labelsize=7)
        axs[-1].set_xlabel("Time [s]", fontsize=8)


def fig_boundary_layers(res, path: Path, k: float) -> None:
    """Fig. 4.2: (a) Phi_i, (b) k phi_i, (c) s_i, (d) -kp_i, (e) k_hat, (f) Omega_bar_i."""
    plt = _plt()
    t = res.t
    fig, panels = _panels(6, 2, "Section 4.3: boundary layers, perturbations, adaptation")
    spec = [
        ("(a) Position boundary layer thicknesses", res.Phi_s, "Phi{} [m/s]"),
        ("(b) Force boundary layer thicknesses", res.k_phi_p, "k phi{} [N/s]"),
        ("(c) Algebraic measure of perturbations", res.s, "s{} [m/s]"),
        ("(d) Algebraic measure of perturbations", res.minus_kp, "-kp{} [N/s]"),
        ("(e) Environment stiffness adaptation", None, None),
        ("(f) Adaptation time-varying gains", res.omega_bar, "Omega_bar{} [N/s]"),
    ]
    for (label, data, ylab), (sf, axs) in zip(spec, panels, strict=True):
        sf.suptitle(label, fontsize=9)
        if data is None:
            axs[0].plot(t, res.k_hat, label="k_hat")
            axs[0].axhline(k, color="k", ls="--", lw=0.8, label="k")
            axs[0].set_ylabel("k_hat [N/m]", fontsize=8)
            axs[0].legend(fontsize=7)
            axs[1].plot(t, np.abs(res.k_hat - k) / k * 100)
            axs[1].axhline(5.0, color="r", ls=":", lw=0.8)
            axs[1].set_yscale("log")
            axs[1].set_ylabel("|k_hat-k|/k [%]", fontsize=8)
            continue
        for i, ax in enumerate(axs):
            ax.plot(t, data[i])
            ax.set_ylabel(ylab.format(i + 1), fontsize=8)
    _style(panels)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def fig_alpha_u_force(res, path: Path, F_d: float, settle_s: float = 0.5) -> None:
    """Fig. 4.3: (a) alpha_i, (b) u_i, (c) x_d_i, (d) x_d magnified, (e) F_i, (f) F_i - F_d."""
    plt = _plt()
    t = res.t
    mag = magnification_windows(res, settle_s)
    fig, panels = _panels(6, 2, "Section 4.3: force control")
    labels = [
        "(a) Internal force-control signals",
        "(b) Control inputs",
        "(c) Desired trajectories",
        "(d) Desired traj. magnification",
        "(e) Reaction forces",
        "(f) Magnification of reaction forces (F - F_d)",
    ]
    for k, (sf, axs) in enumerate(panels):
        sf.suptitle(labels[k], fontsize=9)
        for i, ax in enumerate(axs):
            s = str(i + 1)
            m = (t >= mag[i][0]) & (t <= mag[i][1])
            if k == 0:
                ax.plot(t, res.alpha[i])
                ax.set_ylabel(f"alpha{s} [m]", fontsize=8)
            elif k == 1:
                ax.plot(t, res.u[i])
                ax.set_ylabel(f"u{s} [m/s^2]", fontsize=8)
            elif k == 2:
                ax.plot(t, res.x_d[i])
                ax.set_ylabel(f"x_d{s} [m]", fontsize=8)
            elif k == 3:
                ax.plot(t[m], res.x_d[i][m])
                ax.set_ylabel(f"x_d{s} [m]", fontsize=8)
            elif k == 4:
                ax.plot(t, res.F[i], label=f"F{s}")
                ax.axhline(F_d, color="k", ls="--", lw=0.8, label=f"F_d{s}")
                ax.set_ylabel("[N]", fontsize=8)
                ax.legend(fontsize=7)
            else:
                ax.plot(t[m], (res.F[i] - F_d)[m])
                ax.set_ylabel(f"F{s} - F_d [N]", fontsize=8)
    _style(panels)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def fig_gates_portraits(res, path: Path) -> None:
    """Fig. 4.4: (a) gating functions per axis, (b) position and velocity portraits."""
    plt = _plt()
    fig = plt.figure(figsize=(12, 7), layout="constrained")
    fig.suptitle("Section 4.3: gating functions and trajectory portraits")
    gs = fig.add_gridspec(2, 2)
    for i in range(2):
        ax = fig.add_subplot(gs[i, 0])
        _gate_plot(ax, res, i)
        ax.set_ylabel(f"Gate signals {i + 1}", fontsize=8)
        ax.set_xlabel("Time [s]", fontsize=8)
        ax.grid(True, alpha=0.3)
    ax = fig.add_subplot(gs[0, 1])
    ax.plot(res.x_r[0, 0], res.x_r[1, 0], label="x_r")
    ax.plot(res.x[0], res.x[1], "--", label="x")
    ax.set_xlabel("x1 [m]", fontsize=8)
    ax.set_ylabel("x2 [m]", fontsize=8)
    ax.set_title("Position trajectory", fontsize=9)
    ax.legend(fontsize=7)
    ax.grid(True, alpha=0.3)
    ax = fig.add_subplot(gs[1, 1])
    ax.plot(res.x_r[0, 1], res.x_r[1, 1], label="x_r_dot")
    ax.plot(res.x_dot[0], res.x_dot[1], "--", label="x_dot")
    ax.set_xlabel("x1_dot [m/s]", fontsize=8)
    ax.set_ylabel("x2_dot [m/s]", fontsize=8)
    ax.set_title("Velocity trajectory", fontsize=9)
    ax.legend(fontsize=7)
    ax.grid(True, alpha=0.3)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def fig_portrait_zoom(res, path: Path, windows: dict) -> None:
    """Fig. 4.5: portraits (a) just before axis 1 hits the wall, (b) just after it leaves it
    and the initial condition."""
    plt = _plt()
    t = res.t
    fig, axs = plt.subplots(2, 2, figsize=(12, 7), layout="constrained")
    fig.suptitle("Section 4.3: portraits at impact (H) and after leaving (I)")
    for c, (win, title) in enumerate(
        [(windows["hit"][0], "(a) Just before hitting environment, H"),
         ((0.0, windows["leave"][0][1]), "(b) Just after leaving, and initial condition, I")]
    ):  # fmt: skip
        m = (t >= win[0]) & (t <= win[1])
        ax = axs[0, c]
        ax.plot(res.x_r[0, 0][m], res.x_r[1, 0][m], label="x_r")
        ax.plot(res.x[0][m], res.x[1][m], "--", label="x")
        if c == 1:
            ax.plot(res.x[0][0], res.x[1][0], "ko", label="initial condition")
            ax.set_xlim(-0.41, 0.01)
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("x1 [m]", fontsize=8)
        ax.set_ylabel("x2 [m]", fontsize=8)
        ax.legend(fontsize=7)
        ax = axs[1, c]
        ax.plot(res.x_r[0, 1][m], res.x_r[1, 1][m], label="x_r_dot")
        ax.plot(res.x_dot[0][m], res.x_dot[1][m], "--", label="x_dot")
        ax.set_xlabel("x1_dot [m/s]", fontsize=8)
        ax.set_ylabel("x2_dot [m/s]", fontsize=8)
        ax.legend(fontsize=7)
    for ax in axs.ravel():
        ax.grid(True, alpha=0.3)
        ax.tick_params(labelsize=7)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def fig_uncertainty(plant, path: Path) -> None:
    """Figs. 4.6-4.8: f_i(X), m_ij(X), g_ij(X) along the diagonal x_1 = x_2, x_dot_1 = x_dot_2."""
    plt = _plt()
    xs = np.linspace(-0.5, 0.5, 31)
    vs = np.linspace(-1.0, 1.0, 31)
    names = ["f1", "f2", "m11", "m12", "m21", "m22", "g11", "g12", "g21", "g22"]
    Z = {nm: np.empty((vs.size, xs.size)) for nm in names}
    for a, v in enumerate(vs):
        for b, x in enumerate(xs):
            G, f, M = plant.matrices([x, x], [v, v])
            Z["f1"][a, b], Z["f2"][a, b] = f
            for i in range(2):
                for j in range(2):
                    Z[f"m{i + 1}{j + 1}"][a, b] = M[i][j]
                    Z[f"g{i + 1}{j + 1}"][a, b] = G[i][j]
    fig, axs = plt.subplots(3, 4, figsize=(14, 9), layout="constrained")
    fig.suptitle("Model uncertainty (x_1 = x_2 = x, x_dot_1 = x_dot_2 = x_dot)")
    slots = [(0, 0), (0, 1), (1, 0), (1, 1), (1, 2), (1, 3), (2, 0), (2, 1), (2, 2), (2, 3)]
    for nm, (r, c) in zip(names, slots, strict=True):
        ax = axs[r, c]
        cs = ax.pcolormesh(xs, vs, Z[nm], shading="auto", cmap="viridis")
        fig.colorbar(cs, ax=ax)
        ax.set_title(f"{nm}(X)", fontsize=9)
        ax.set_xlabel("x [m]", fontsize=7)
        ax.set_ylabel("x_dot [m/s]", fontsize=7)
        ax.tick_params(labelsize=6)
    for c in (2, 3):
        axs[0, c].axis("off")
    fig.savefig(path, dpi=80)
    plt.close(fig)
