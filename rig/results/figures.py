"""Thesis-style figures of a run: the panels of Figs. 5.5 and 5.6, plus controller and timing.

* ``fig5_5.png`` (Fig. 5.5): (a) x_r1, (b) x_r2, (c) x1, (d) x2 [m], (e) q1, (f) q2 [rad];
* ``fig5_6.png`` (Fig. 5.6): (a) u1, (b) u2 [m/s^2], (c) tau1, (d) tau2 [N m], (e) F1 [N] with
  F_d, (f) the end-effector path in the x1-x2 plane (x2 on the abscissa, as in the thesis);
* ``controller.png``: k_hat = 1/theta_hat [N/m], the gates, alpha and s per axis;
* ``timing.png``: wake-up lateness, compute time and sample age per cycle [us].

Input: the flat columns of :func:`rig.run.runlog_reader.read_run`. Missing columns leave a panel
empty.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

from drivers.host.paths import replace_file


def _axes_grid(title: str):
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    # a fixed layout: constrained layout measures every label by drawing it first (a third of
    # the figures' time on a 25 s run)
    fig, axes = plt.subplots(3, 2, figsize=(11, 10))
    fig.subplots_adjust(left=0.085, right=0.98, bottom=0.055, top=0.93, wspace=0.24, hspace=0.42)
    fig.suptitle(title)
    return fig, axes


#: a trace of more points than this is drawn as its envelope over half as many bins
ENVELOPE_POINTS = 4000


def envelope(
    t: np.ndarray, y: np.ndarray, points: int = ENVELOPE_POINTS
) -> tuple[np.ndarray, np.ndarray]:
    """``(t, y)`` reduced to the minimum and the maximum of ``y`` in each of at most
    ``points / 2`` consecutive bins, each at its own time and in time order: the same picture at the
    resolution of a figure (no extreme is lost), at a fraction of the drawing time of a long
    run (a 1 kHz run of 25 s has 25 000 points a trace). Non-finite values stay gaps."""
    n = len(y)
    bins = points // 2
    if n <= points or bins < 1:
        return t, y
    size = -(-n // bins)  # points per bin
    bins = -(-n // size)  # the last one shorter (padded here, never empty)
    pad = bins * size - n
    yy = np.concatenate([y, np.full(pad, np.nan)]).reshape(bins, size)
    finite = np.isfinite(yy)
    if not finite.all():
        rows = finite.any(axis=1)
        lo = np.where(finite, yy, np.inf).argmin(axis=1)
        hi = np.where(finite, yy, -np.inf).argmax(axis=1)
    else:
        rows = np.ones(bins, bool)
        lo, hi = yy.argmin(axis=1), yy.argmax(axis=1)
    first, second = np.minimum(lo, hi), np.maximum(lo, hi)
    idx = np.stack([first, second], axis=1) + (np.arange(bins) * size)[:, None]
    idx = np.minimum(idx, n - 1)
    out_t, out_y = t[idx], y[idx]
    out_y[~rows] = np.nan  # a bin without a finite value: a gap, as in the full trace
    return out_t.ravel(), out_y.ravel()


def _plot(ax, t, y, label=None, **kw):
    if t is None or y is None:
        ax.text(0.5, 0.5, "no data", ha="center", va="center", transform=ax.transAxes)
        return
    ax.plot(*envelope(t, y), lw=0.8, label=label, **kw)


def _panel(ax, letter: str, title: str, ylabel: str, xlabel: str = "Time [s]") -> None:
    ax.set_title(f"({letter}) {title}", fontsize=10)
    ax.set_ylabel(ylabel)
    ax.set_xlabel(xlabel)
    ax.grid(True, lw=0.3)


def make_figures(
    cols: Mapping[str, np.ndarray],
    out_dir: Path | str,
    *,
    F_d: float = -3.0,
    title: str = "",
) -> list[Path]:
    """Write the PNG figures into ``out_dir``; returns their paths."""
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)

    def c(name: str) -> np.ndarray | None:
        v = cols.get(name)
        return None if v is None else np.asarray(v, dtype=float)

    valid = c("valid")
    t_raw = c("t")
    if t_raw is None:
        return []
    mask = np.isfinite(t_raw) if valid is None else (valid > 0.5) & np.isfinite(t_raw)

    def v(name: str) -> np.ndarray | None:
        x = c(name)
        return None if x is None else x[mask]

    t = t_raw[mask]
    paths: list[Path] = []
    suffix = f" - {title}" if title else ""

    # ---- Fig. 5.5 ----------------------------------------------------------------------------
    fig, ax = _axes_grid(f"Experimental results (cf. Fig. 5.5){suffix}")
    _plot(ax[0, 0], t, v("reference.x_r1"), color="tab:green")
    _panel(ax[0, 0], "a", "End-effector reference position 1", "x_r1 [m]")
    _plot(ax[0, 1], t, v("reference.x_r2"), color="tab:green")
    _panel(ax[0, 1], "b", "End-effector reference position 2", "x_r2 [m]")
    _plot(ax[1, 0], t, v("reference.x_r1"), color="0.75", label="x_r1")
    _plot(ax[1, 0], t, v("state.x1"), color="tab:red", label="x1")
    ax[1, 0].axhline(0.0, color="k", lw=0.6, ls=":")
    ax[1, 0].legend(fontsize=8, loc="upper right")
    _panel(ax[1, 0], "c", "End-effector actual position 1 (wall at x1 = 0)", "x1 [m]")
    _plot(ax[1, 1], t, v("reference.x_r2"), color="0.75", label="x_r2")
    _plot(ax[1, 1], t, v("state.x2"), color="tab:red", label="x2")
    ax[1, 1].legend(fontsize=8, loc="upper right")
    _panel(ax[1, 1], "d", "End-effector actual position 2", "x2 [m]")
    _plot(ax[2, 0], t, v("measurement.q1"))
    _panel(ax[2, 0], "e", "Joint angular position 1", "q1 [rad]")
    _plot(ax[2, 1], t, v("measurement.q2"))
    _panel(ax[2, 1], "f", "Joint angular position 2", "q2 [rad]")
    p = out / "fig5_5.png"
    replace_file(p, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    plt.close(fig)
    paths.append(p)

    # ---- Fig. 5.6 ----------------------------------------------------------------------------
    fig, ax = _axes_grid(f"Experimental results (cf. Fig. 5.6){suffix}")
    _plot(ax[0, 0], t, v("command.u1"), color="tab:orange")
    _panel(ax[0, 0], "a", "Internal control input 1", "u1 [m s^-2]")
    _plot(ax[0, 1], t, v("command.u2"), color="tab:orange")
    _panel(ax[0, 1], "b", "Internal control input 2", "u2 [m s^-2]")
    _plot(ax[1, 0], t, v("command.tau1"), color="tab:purple")
    _panel(ax[1, 0], "c", "Joint torque 1", "tau1 [N m]")
    _plot(ax[1, 1], t, v("command.tau2"), color="tab:purple")
    _panel(ax[1, 1], "d", "Joint torque 2", "tau2 [N m]")
    _plot(ax[2, 0], t, v("measurement.F1"), color="tab:blue", label="F1")
    ax[2, 0].axhline(F_d, color="k", lw=0.6, ls="--", label=f"F_d = {F_d:g} N")
    ax[2, 0].legend(fontsize=8, loc="lower right")
    _panel(ax[2, 0], "e", "Reaction force", "F1 [N]")
    x1, x2 = v("state.x1"), v("state.x2")
    xr1, xr2 = v("reference.x_r1"), v("reference.x_r2")
    if xr1 is not None and xr2 is not None:
        ax[2, 1].plot(xr2, xr1, color="0.8", lw=0.8, label="reference")
    if x1 is not None and x2 is not None:
        ax[2, 1].plot(x2, x1, color="tab:red", lw=0.8, label="end effector")
    ax[2, 1].axhline(0.0, color="k", lw=0.8, ls=":", label="wall x1 = 0")
    ax[2, 1].set_aspect("equal", adjustable="datalim")
    ax[2, 1].legend(fontsize=8, loc="lower right")
    _panel(ax[2, 1], "f", "End-effector motion in x1-x2 plane", "x1 [m]", xlabel="x2 [m]")
    p = out / "fig5_6.png"
    replace_file(p, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    plt.close(fig)
    paths.append(p)

    # ---- controller internals ----------------------------------------------------------------
    fig, ax = _axes_grid(f"Controller internals{suffix}")
    k_hat = v("controller.k_hat")
    if k_hat is None and v("controller.theta_hat") is not None:
        k_hat = 1.0 / v("controller.theta_hat")
    _plot(ax[0, 0], t, k_hat)
    if k_hat is not None and np.all(k_hat[np.isfinite(k_hat)] > 0):
        ax[0, 0].set_yscale("log")
    _panel(ax[0, 0], "a", "Stiffness estimate k_hat = 1/theta_hat", "k_hat [N/m]")
    for name, style in (
        ("gate_L", "-"),
        ("gate_lpf", "--"),
        ("gate_adapt", ":"),
        ("gate_kp", "-."),
    ):
        for i in (1, 2):
            y = v(f"controller.{name}{i}")
            if y is not None:
                ax[0, 1].plot(*envelope(t, y + (i - 1) * 1.2), ls=style, lw=0.8, label=f"{name}{i}")
    ax[0, 1].legend(fontsize=7, ncol=2, loc="upper right")
    _panel(ax[0, 1], "b", "Gates (axis 2 offset by 1.2)", "[-]")
    for i in (1, 2):
        _plot(ax[1, 0], t, v(f"controller.alpha{i}"), label=f"alpha{i}")
        _plot(ax[1, 1], t, v(f"controller.s{i}"), label=f"s{i}")
    ax[1, 0].legend(fontsize=8)
    ax[1, 1].legend(fontsize=8)
    _panel(ax[1, 0], "c", "Fictitious-environment offset alpha", "alpha [m]")
    _panel(ax[1, 1], "d", "Sliding variable s", "s [m/s]")
    for i in (1, 2):
        _plot(ax[2, 0], t, v(f"controller.minus_kp{i}"), label=f"-kp{i}")
        _plot(ax[2, 1], t, v(f"controller.Phi_s{i}"), label=f"Phi_s{i}")
    ax[2, 0].legend(fontsize=8)
    ax[2, 1].legend(fontsize=8)
    _panel(ax[2, 0], "e", "Force sliding variable -kp", "-kp")
    _panel(ax[2, 1], "f", "Position boundary layer Phi", "Phi [m/s]")
    p = out / "controller.png"
    replace_file(p, lambda tmp: fig.savefig(tmp, dpi=100, format="png"))
    plt.close(fig)
    paths.append(p)

    # ---- timing --------------------------------------------------------------------------------
    import matplotlib.pyplot as plt2
    import matplotlib.ticker as mticker

    fig, ax = plt2.subplots(1, 3, figsize=(13, 3.6))
    fig.subplots_adjust(left=0.05, right=0.99, bottom=0.14, top=0.82, wspace=0.2)
    fig.suptitle(f"Loop timing{suffix}")
    for a, (name, label) in zip(
        ax,
        (
            ("timing.lateness_us", "wake-up lateness [us]"),
            ("timing.compute_us", "compute time [us]"),
            ("timing.sample_age_us", "sample age at use [us]"),
        ),
        strict=True,
    ):
        y = v(name)
        if y is not None and np.isfinite(y).any():
            a.plot(t, y, ",", color="tab:blue")
            a.set_yscale("symlog", linthresh=10.0)
            # ticks at 1, 2 and 5 of each decade, labelled as numbers: data within one decade
            # (compute of 40-90 us) had no tick of the default decades, hence no label
            a.yaxis.set_major_locator(
                mticker.SymmetricalLogLocator(base=10, linthresh=10.0, subs=(1.0, 2.0, 5.0))
            )
            a.yaxis.set_major_formatter(mticker.FuncFormatter(lambda val, _pos: f"{val:g}"))
        else:  # lateness in lockstep: the loop does not wait for a time
            a.text(0.5, 0.5, "no data", ha="center", va="center", transform=a.transAxes)
        a.set_title(label, fontsize=10)
        a.set_xlabel("Time [s]")
        a.grid(True, lw=0.3)
    p = out / "timing.png"
    replace_file(p, lambda tmp: fig.savefig(tmp, dpi=100, format="png"))
    plt2.close(fig)
    paths.append(p)
    return paths
