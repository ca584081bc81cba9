"""``rig simulate ch3 --stage 1|2|3``: the SISO simulations of Chapter 3 (Sections 3.1-3.3).

One axis, the "new plant" of :mod:`rig.thesis.task_plant` with the wall at x = 0 (k = 1e7 N/m),
the controller of :mod:`rig.control.controller` with n = 1, integrated together in continuous time
by a stiff solver (docs/design.md §6), on the Section 3.1.2 test reference
(``chapter3_test_reference``:
sine outside the wall, the Appendix B quintic crossing x_r = 0 at 1 m/s, sine inside).

Stages (what each section assumes; applied on top of ``rig/scenarios/ch3.toml``):

- 1 (Section 3.1): k known, no uncertain term multiplying u: plant G = 1, controller V = 1
  (the Section 3.1 controller is the Section 3.2 one with V = 1: then both branches of (3.39)
  read Phi_dot + lambda Phi = eta + U + W|F| and (V - 1)|u| drops from (3.40)), theta_hat held at
  1/k (``adaptation = "off"``).
- 2 (Section 3.2): k known, complete SISO dynamics: plant g(X) in [1/V, V], theta_hat = 1/k held.
- 3 (Section 3.3): k unknown: theta_hat(0) and gamma of the file (Appendix C: 1e-8, 1.2e-11),
  adaptation on.

For stages 1 and 2 theta_hat(0) is set to 1/k and phi_p0 scaled by the same factor (so k phi(0)
is unchanged). Parameters are the Appendix C ones ("all the other previous stages can be viewed
as special cases of the one below"): F_d = -10 N, lambda = 25, eta = 2, mu = 9.7, rho = 20,
U = 0.5, W = 0.2, V = 1.1. Duration: 25 s (stages 1, 2: Figs. 3.11-3.17) or 40 s (stage 3:
Figs. 3.19-3.22) unless ``duration`` is set.

Figures (PNG, thesis layout, file names after the thesis's figure numbers of the stage):
trajectories (a-f as Fig. 3.11), internals (alpha, x_d, Phi, k phi, s, -kp as Fig. 3.12), inputs
(u, F, gates, uncertainty functions as Fig. 3.13/3.16), and for stage 3 adaptation (k_hat,
Omega_bar, gates as Fig. 3.22). The module's figure helpers draw one stacked sub-plot per axis,
so :mod:`rig.thesis.chapter4` uses them for its two-axis figures.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

from rig.control.controller import AdaptiveSlidingModeController
from rig.control.params import ControllerParams
from rig.control.trajectory import chapter3_test_reference
from rig.thesis import draw_figures
from rig.thesis.task_plant import NewPlant, closed_loop_metrics, simulate

DEFAULT_CONFIG = "ch3.toml"


class ReferenceConfig(BaseModel):
    """Parameters of ``rig.control.trajectory.chapter3_test_reference``."""

    model_config = ConfigDict(extra="forbid")
    sine_period: float = Field(2.0, description="period of the outer/inner sines [s]")
    sine_cycles: int = Field(2, description="sine periods per sine segment (even)")
    delay: float = Field(0.0, description="time shift of the reference [s]")


class PlantConfig(BaseModel):
    """The new plant's wall (the uncertainty functions are fixed, see rig.thesis.task_plant)."""

    model_config = ConfigDict(extra="forbid")
    k: float = Field(1e7, description="environment stiffness [N/m]")
    x0: list[float] | None = Field(None, description="initial position [m] (default x_r(0))")
    x_dot0: list[float] | None = Field(
        None, description="initial velocity [m/s] (default x_r_dot(0))"
    )

    @field_validator("k")
    @classmethod
    def _k_positive(cls, v: float) -> float:
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"k = {v!r} must be > 0 N/m (wall stiffness, F = -k x)")
        return v


class SolverConfig(BaseModel):
    """Stiff solver (scipy.integrate.solve_ivp) settings.

    LSODA (the default) is the fastest here (about 1 s of CPU per 10 s simulated for one axis);
    BDF gives the same results (checked: tracking rms and force peaks agree to 5 digits) about
    20 times slower; Radau is correct but, at rtol = 1e-8, slower still (minutes).
    """

    model_config = ConfigDict(extra="forbid")
    method: Literal["LSODA", "Radau", "BDF"] = "LSODA"
    rtol: float = Field(1e-8, gt=0, lt=1e-2)
    atol_x: float = Field(1e-12, gt=0, description="absolute tolerance of positions [m]")
    max_step: float = Field(0.01, gt=0, description="largest solver step [s]")


class MetricsConfig(BaseModel):
    """Windows of :func:`rig.thesis.task_plant.closed_loop_metrics`."""

    model_config = ConfigDict(extra="forbid")
    impact_settle_s: float = Field(0.5, ge=0)
    free_settle_s: float = Field(0.5, ge=0)
    start_settle_s: float = Field(0.5, ge=0)
    k_band: float = Field(0.05, gt=0, lt=1, description="k_hat_settle_s band (5 %)")
    k_converged_band: float = Field(0.01, gt=0, lt=1, description="'converged' band (1 %)")


class Config(BaseModel):
    """``rig simulate ch3`` parameters (defaults in rig/scenarios/ch3.toml)."""

    model_config = ConfigDict(extra="forbid", populate_by_name=True)
    stage: Literal[1, 2, 3] = 3
    duration: float | None = Field(None, description="[s]; default 25 (stages 1, 2) or 40")
    controller: ControllerParams = Field(default_factory=lambda: ControllerParams(n_axes=1))
    plant: PlantConfig = Field(default_factory=PlantConfig)
    reference: ReferenceConfig = Field(default_factory=ReferenceConfig)
    solver: SolverConfig = Field(default_factory=SolverConfig)
    metrics: MetricsConfig = Field(default_factory=MetricsConfig)
    figures: bool = True

    @field_validator("controller")
    @classmethod
    def _one_axis(cls, v: ControllerParams) -> ControllerParams:
        if v.n_axes != 1:
            raise ValueError(f"n_axes = {v.n_axes} must be 1 for Chapter 3 (SISO)")
        return v

    @field_validator("duration")
    @classmethod
    def _duration(cls, v: float | None) -> float | None:
        if v is not None and not (math.isfinite(v) and v > 0):
            raise ValueError(f"duration = {v!r} must be > 0 s")
        return v


#: What the thesis reports for each stage (Sections 3.1.2, 3.2.2, 3.3.2), for the summary.
THESIS = {
    1: "tracking error of order 1e-4 m (Fig. 3.11(c)), u continuous (Fig. 3.13(a)), F -> F_d",
    2: "tracking error of order 1e-5..1e-4 m (Fig. 3.14(c)), no chattering at impact (Fig. 3.16b)",
    3: "as stage 2 with k_hat adapting to k (Fig. 3.22(a)), 40 s",
}
FIGURES = {
    1: ("fig3_11", "fig3_12", "fig3_13", None),
    2: ("fig3_14", "fig3_15", "fig3_16", None),
    3: ("fig3_19", "fig3_20", "fig3_21", "fig3_22"),
}
IMPACT_ZOOM = {1: None, 2: (2.6, 3.6), 3: (34.6, 35.8)}


def stage_controller(cfg: Config) -> tuple[ControllerParams, bool]:
    """Controller parameters and plant ``known_gain`` for the configured stage (module doc)."""
    p = cfg.controller
    k = cfg.plant.k
    if cfg.stage == 3:
        return p, False
    data = p.model_dump(by_alias=False)
    data["adaptation"] = "off"
    data["phi_p0"] = p.phi_p0 * (1.0 / k) / p.theta_hat0
    data["theta_hat0"] = 1.0 / k
    data["projection"] = False
    if cfg.stage == 1:
        data["V"] = [[1.0]]
    return ControllerParams.model_validate(data), cfg.stage == 1


#: the simulation's share of a run with figures, for the progress bar (``rig simulate ch3`` on
#: a 2-core machine: stage 3 1.5 s simulating, 6 s drawing its four figures; stage 1 0.2 s, 1.5 s)
SIMULATION_SHARE = 0.2


def run(config: Config, out_dir: Path, progress: Callable[[float, str], None]) -> dict:
    """Simulate the stage, write its figures to ``out_dir`` and return the metrics."""
    params, known_gain = stage_controller(config)
    duration = config.duration or (25.0 if config.stage in (1, 2) else 40.0)
    plant = NewPlant(
        U=tuple(params.U),
        W=tuple(tuple(r) for r in params.W),
        V=tuple(tuple(r) for r in config.controller.V),
        k=config.plant.k,
        known_gain=known_gain,
    )
    ref = chapter3_test_reference(**config.reference.model_dump())
    res = simulate(
        AdaptiveSlidingModeController(params),
        plant,
        [ref],
        duration,
        x0=config.plant.x0,
        x_dot0=config.plant.x_dot0,
        progress=lambda f, d: progress(
            SIMULATION_SHARE * f, f"ch3 stage {config.stage}: simulating, {d}"
        ),
        **config.solver.model_dump(),
    )
    m = closed_loop_metrics(res, params.F_d, config.plant.k, **config.metrics.model_dump())
    m.update(
        scenario="ch3",
        stage=config.stage,
        duration_s=duration,
        F_d=params.F_d,
        k=config.plant.k,
        thesis=THESIS[config.stage],
    )
    if config.figures:
        names = [f"{n}.png" if n else "" for n in FIGURES[config.stage]]
        windows = windows_from_references([ref], TRAJ_WINDOWS_CH3)
        section, F_d, zoom = f"Section 3.{config.stage}", params.F_d, IMPACT_ZOOM[config.stage]
        figures = [
            (names[0], lambda: fig_trajectories(res, out_dir / names[0], windows, section)),
            (names[1], lambda: fig_internals(res, out_dir / names[1], F_d)),
            (names[2], lambda: fig_inputs(res, plant, out_dir / names[2], F_d, zoom)),
        ]
        if names[3]:
            figures.append(
                (names[3], lambda: fig_adaptation(res, out_dir / names[3], config.plant.k))
            )
        m["figures"] = draw_figures(
            figures, progress, start=SIMULATION_SHARE, label=f"ch3 stage {config.stage}"
        )
    progress(1.0, f"ch3 stage {config.stage}: done")
    return m


def _fmt(v, scale=1.0, unit="", digits=3) -> str:
    if v is None:
        return "-"
    if isinstance(v, list):
        return "[" + ", ".join(_fmt(x, scale, "", digits) for x in v) + "]" + unit
    return f"{v * scale:.{digits}g}{unit}"


def summary(metrics: dict) -> str:
    """A few lines for the terminal (per-axis values in brackets)."""
    m = metrics
    head = f"{m.get('scenario')}" + (f" stage {m['stage']}" if "stage" in m else "")
    multi = len(m.get("tracking_max_m") or []) > 1

    def coupled(key: str, unit: str) -> str:
        return f" (incl. the other axis's transients {_fmt(m.get(key), 1, unit)})" if multi else ""

    return "\n".join(
        [
            f"{head}: {m.get('duration_s')} s simulated in {m.get('sim_wall_s', 0):.1f} s "
            f"({m.get('sim_steps')} solver steps, {m.get('sim_segments')} segments)",
            f"  free-motion tracking error: rms {_fmt(m.get('tracking_rms_m'), 1, ' m')}, "
            f"max {_fmt(m.get('tracking_max_m'), 1, ' m')}"
            + coupled("tracking_max_coupled_m", " m"),
            f"  force after the impact transient: mean error "
            f"{_fmt(m.get('force_mean_error_N'), 1, ' N')}, rms error "
            f"{_fmt(m.get('force_rms_error_N'), 1, ' N')}; peak "
            f"{_fmt(m.get('force_peak_N'), 1, ' N', 4)}, overshoot "
            f"{_fmt(m.get('force_overshoot_pct'), 1, ' %')}",
            f"  once k_hat is within 1 % of k (from {_fmt(m.get('k_hat_converged_s'), 1, ' s')}):"
            f" overshoot {_fmt(m.get('force_overshoot_converged_pct'), 1, ' %')}, steady max "
            f"|F - F_d| {_fmt(m.get('force_max_error_converged_N'), 1, ' N')}"
            + coupled("force_max_error_converged_coupled_N", " N"),
            f"  k_hat final {_fmt(m.get('k_hat_final'), 1, ' N/m', 5)}, within 5 % of k from "
            f"{_fmt(m.get('k_hat_settle_s'), 1, ' s', 3)}",
            f"  u: max |u| {_fmt(m.get('u_max_abs'), 1, ' m/s^2')}, largest change in 1 ms "
            f"{_fmt(m.get('u_max_step'), 1, ' m/s^2')}, direction reversals "
            f"{_fmt(m.get('u_reversals_per_s'), 1, '/s')}",
            f"  thesis: {m.get('thesis')}",
        ]
    )


# ----------------------------------------------------------------------------------------------
# Figures (thesis layout; one stacked sub-plot per axis in every panel)
# ----------------------------------------------------------------------------------------------
#: Zoom windows of Fig. 3.11 (c, d: tracking errors; e: before hitting; f: after leaving).
TRAJ_WINDOWS_CH3 = {"err": [(9.0, 12.5)], "hit": [(2.6, 2.95)], "leave": [(7.9, 8.25)]}


def windows_from_references(refs, fallback: dict) -> dict:
    """Fig. 3.11/4.1 zoom windows placed where each axis's reference crosses the wall.

    The thesis's windows, relative to its crossings (in at ~2.685 s, out at ~8.055 s): before
    hitting [c_in - 0.085, c_in + 0.265], after leaving [c_out - 0.155, c_out + 0.195], free-motion
    errors [c_out + 0.945, c_out + 4.445] s. References without ``crossing_in``/``crossing_out``
    (user trajectories) get ``fallback``.
    """
    out: dict[str, list] = {"err": [], "hit": [], "leave": []}
    for i, ref in enumerate(refs):
        c_in = getattr(ref, "crossing_in", None)
        c_out = getattr(ref, "crossing_out", None)
        if c_in is None or c_out is None:
            for key in out:
                out[key].append(_win(fallback[key], i))
            continue
        out["hit"].append((c_in - 0.085, c_in + 0.265))
        out["leave"].append((c_out - 0.155, c_out + 0.195))
        out["err"].append((c_out + 0.945, c_out + 4.445))
    return out


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _panels(n_panels: int, n_axes: int, title: str, width: float = 11.0):
    """Figure with ``n_panels`` panels (a, b, ...) in 2 columns, each ``n_axes`` stacked plots."""
    plt = _plt()
    rows = math.ceil(n_panels / 2)
    fig = plt.figure(figsize=(width, 2.6 * rows * (1 + 0.55 * (n_axes - 1))), layout="constrained")
    fig.suptitle(title)
    sub = fig.subfigures(rows, 2, squeeze=False)
    out = []
    for k in range(n_panels):
        sf = sub[k // 2][k % 2]
        axs = sf.subplots(n_axes, 1, squeeze=False)[:, 0]
        out.append((sf, axs))
    return fig, out


def _mask(t, window):
    if window is None:
        return slice(None)
    return (t >= window[0]) & (t <= window[1])


def _win(windows, i):
    if not windows:
        return None
    return windows[min(i, len(windows) - 1)]


def fig_trajectories(res, path: Path, windows: dict, title: str) -> None:
    """(a) x_r and x, (b) velocities, (c, d) position/velocity errors in free motion, (e) just
    before hitting, (f) just after leaving the environment (Figs. 3.11, 3.14, 3.19, 4.1)."""
    plt = _plt()
    t = res.t
    n = res.x.shape[0]
    fig, panels = _panels(6, n, f"{title}: trajectories")
    labels = [
        "(a) Position trajectories",
        "(b) Velocity trajectories",
        "(c) Trajectory control position-error",
        "(d) Trajectory control velocity-error",
        "(e) Just before hitting environment",
        "(f) Just after leaving environment",
    ]
    for k, (sf, axs) in enumerate(panels):
        sf.suptitle(labels[k], fontsize=9)
        for i, ax in enumerate(axs):
            s = str(i + 1) if n > 1 else ""
            if k == 0:
                ax.plot(t, res.x_r[i, 0], label=f"x_r{s}")
                ax.plot(t, res.x[i], "--", label=f"x{s}")
                ax.set_ylabel("[m]")
            elif k == 1:
                ax.plot(t, res.x_r[i, 1], label=f"x_r{s}_dot")
                ax.plot(t, res.x_dot[i], "--", label=f"x{s}_dot")
                ax.set_ylabel("[m/s]")
            elif k in (2, 3):
                m = _mask(t, _win(windows.get("err"), i))
                if k == 2:
                    ax.plot(t[m], (res.x[i] - res.x_r[i, 0])[m])
                    ax.set_ylabel(f"x{s}-x_r{s} [m]")
                else:
                    ax.plot(t[m], (res.x_dot[i] - res.x_r[i, 1])[m])
                    ax.set_ylabel(f"x{s}_dot-x_r{s}_dot [m/s]")
            else:
                m = _mask(t, _win(windows.get("hit" if k == 4 else "leave"), i))
                ax.plot(t[m], res.x_r[i, 0][m], label=f"x_r{s}")
                ax.plot(t[m], res.x[i][m], "--", label=f"x{s}")
                ax.set_ylabel("[m]")
                if np.any(m):  # zoom on the approach to / departure from the wall
                    lo = float(np.min(res.x[i][m]))
                    ax.set_ylim(lo - 0.1 * abs(lo) - 1e-3, 0.1 * abs(lo) + 1e-3)
            if k in (0, 1, 4, 5):
                ax.legend(fontsize=7, loc="best")
            ax.grid(True, alpha=0.3)
            ax.tick_params(labelsize=7)
        axs[-1].set_xlabel("Time [s]", fontsize=8)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def fig_internals(res, path: Path, F_d: float) -> None:
    """(a) alpha, (b) x_d, (c) Phi, (d) k phi, (e) s, (f) -kp (Figs. 3.12, 3.15, 3.20)."""
    plt = _plt()
    t = res.t
    n = res.x.shape[0]
    fig, panels = _panels(6, n, "Internal signals")
    spec = [
        ("(a) Internal force-control signal", res.alpha, "alpha [m]"),
        ("(b) Desired position", res.x_d, "x_d [m]"),
        ("(c) Position boundary layer thickness", res.Phi_s, "Phi [m/s]"),
        ("(d) Force boundary layer thickness", res.k_phi_p, "k phi [N/s]"),
        ("(e) Algebraic measure of perturbations", res.s, "s [m/s]"),
        ("(f) Algebraic measure of perturbations", res.minus_kp, "-kp [N/s]"),
    ]
    for (label, data, ylab), (sf, axs) in zip(spec, panels, strict=True):
        sf.suptitle(label, fontsize=9)
        for i, ax in enumerate(axs):
            ax.plot(t, data[i])
            ax.set_ylabel(ylab + (f" ({i + 1})" if n > 1 else ""), fontsize=8)
            ax.grid(True, alpha=0.3)
            ax.tick_params(labelsize=7)
        axs[-1].set_xlabel("Time [s]", fontsize=8)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _gate_plot(ax, res, i) -> None:
    t = res.t
    ax.plot(t, res.gate_L[i], label="L_mu")
    ax.plot(t, res.gate_lpf[i], label="L_mu (low-pass)")
    ax.plot(t, 0.95 * res.gate_kp[i], label="-kp gate")
    ax.plot(t, 0.9 * res.gate_adapt[i], label="adaptation gate")
    ax.set_ylim(-0.2, 1.2)
    ax.legend(fontsize=6, loc="best")


def _surface(ax, plant, which: str) -> None:
    """Contour plot over (x, x_dot) of one uncertainty function of axis 1 (Figs. 3.13, 3.16)."""
    xs = np.linspace(-1.0, 0.5, 41)
    vs = np.linspace(-2.0, 2.0, 41)
    Z = np.empty((vs.size, xs.size))
    n = plant.n
    for a, v in enumerate(vs):
        for b, x in enumerate(xs):
            G, f, M = plant.matrices([x] * n, [v] * n)
            Z[a, b] = {"f": f[0], "m": M[0][0], "g": G[0][0]}[which]
    cs = ax.pcolormesh(xs, vs, Z, shading="auto", cmap="viridis")
    ax.figure.colorbar(cs, ax=ax)
    ax.set_xlabel("x [m]", fontsize=8)
    ax.set_ylabel("x_dot [m/s]", fontsize=8)


def fig_inputs(res, plant, path: Path, F_d: float, impact_zoom) -> None:
    """u, (u at impact), F and F_d, gates, uncertainty functions (Figs. 3.13, 3.16, 3.21)."""
    plt = _plt()
    t = res.t
    has_g = not plant.known_gain
    spec = ["u"] + (["u_zoom"] if impact_zoom else []) + ["F", "gates"]
    spec += (["g"] if has_g else []) + ["f", "m"]
    fig, panels = _panels(len(spec), 1, "Control input, force, gates and model uncertainty")
    for name, (sf, axs) in zip(spec, panels, strict=True):
        ax = axs[0]
        if name == "u":
            sf.suptitle("Control input", fontsize=9)
            ax.plot(t, res.u[0])
            ax.set_ylabel("u [m/s^2]")
        elif name == "u_zoom":
            sf.suptitle("Control input at moment of impact", fontsize=9)
            m = _mask(t, impact_zoom)
            ax.plot(t[m], res.u[0][m])
            ax.set_ylabel("u [m/s^2]")
        elif name == "F":
            sf.suptitle("Reaction force", fontsize=9)
            ax.plot(t, res.F[0], label="F")
            ax.axhline(F_d, color="k", ls="--", lw=0.8, label="F_d")
            ax.set_ylabel("[N]")
            ax.legend(fontsize=7)
        elif name == "gates":
            sf.suptitle("Gating functions", fontsize=9)
            _gate_plot(ax, res, 0)
        else:
            sf.suptitle(f"Model uncertainty: {name}(X)", fontsize=9)
            _surface(ax, plant, name)
        if name not in ("f", "m", "g"):
            ax.set_xlabel("Time [s]", fontsize=8)
        ax.grid(True, alpha=0.3)
        ax.tick_params(labelsize=7)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def fig_adaptation(res, path: Path, k: float) -> None:
    """(a) k_hat, (b) Omega_bar, (c) gates (Fig. 3.22; Fig. 4.2(e, f), 4.4(a) for n = 2)."""
    plt = _plt()
    t = res.t
    n = res.x.shape[0]
    fig, panels = _panels(3, n, "Adaptation")
    sf, axs = panels[0]
    sf.suptitle("(a) Environment stiffness adaptation", fontsize=9)
    axs[0].plot(t, res.k_hat, label="k_hat")
    axs[0].axhline(k, color="k", ls="--", lw=0.8, label="k")
    axs[0].set_ylabel("k_hat [N/m]")
    axs[0].legend(fontsize=7)
    for ax in axs[1:]:
        ax.plot(t, np.abs(res.k_hat - k) / k * 100)
        ax.set_yscale("log")
        ax.set_ylabel("|k_hat - k|/k [%]", fontsize=8)
    sf, axs = panels[1]
    sf.suptitle("(b) Adaptation time-varying gain", fontsize=9)
    for i, ax in enumerate(axs):
        ax.plot(t, res.omega_bar[i])
        ax.set_ylabel("Omega_bar" + (f"{i + 1}" if n > 1 else "") + " [N/s]", fontsize=8)
    sf, axs = panels[2]
    sf.suptitle("(c) Gating functions", fontsize=9)
    for i, ax in enumerate(axs):
        _gate_plot(ax, res, i)
    for _, axs in panels:
        for ax in axs:
            ax.grid(True, alpha=0.3)
            ax.tick_params(labelsize=7)
        axs[-1].set_xlabel("Time [s]", fontsize=8)
    fig.savefig(path, dpi=90)
    plt.close(fig)
