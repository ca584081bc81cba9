"""Run metrics (docs/design.md §7 keys) from the per-cycle columns of a run log.

Inputs are the flat columns of :func:`rig.run.runlog_reader.read_run` (or of the in-memory record
table):
``t``, ``valid``, ``reference.x_r{i}[_dot]``, ``state.x{i}``, ``measurement.F1``,
``controller.k_hat`` / ``controller.theta_hat``, ``timing.*``. SI units; timing in us.

Windows (the definitions every number below depends on):

* **force control** of axis 1 is where the gating signal of Appendix D ``gating_sigs`` is on:
  ``L = (x_r_dot + mu * x_r >= 0)`` (docs/design.md §6: Appendix D's form). For the Appendix D
  circle it is on for t in [0.90, 2.90] s of each 4 s period (the reference enters the wall at 1 s).
* **contact**: ``F1 < contact_threshold_N`` (default ``F_d / 10``: a tenth of the desired force,
  well above the gauge noise and below anything the controller regulates to).
* **impact** of a force-control episode: the first contact sample in it.
* **force window**: from ``force_settle_s`` (default 0.5 s: longer than the -kp gate's rise
  delay t1 = 0.29 s plus the impact transient) after the impact until the end of the episode
  (L falls). ``force_mean_error_N``, ``force_rms_error_N``, ``force_mean_N``, ``force_std_N``
  are over the force windows of all episodes; ``force_adapted_*`` the same over the episodes
  after the first one (the first contact is where k_hat adapts from theta_hat(0) = 1e-3, i.e.
  k_hat = 1e3 N/m, towards the wall's stiffness; docs/design.md §9's "after the first impact").
* **impact transient**: from the impact to the start of the force window;
  ``force_peak_N`` is the most negative F1 of the cycles the controller ran (valid = 1: a
  sample that stopped the run on a limit is recorded with valid = 0, and its value is in the
  stop message), ``force_overshoot_pct`` the worst
  ``(|min F1| - |F_d|) / |F_d|`` over the impact transients (0 when none exceeds F_d).
* **free motion**: L off for at least ``free_settle_s`` (default 0.3 s, about 7/lambda: the
  alpha dynamics ``alpha_ddot + 2 lambda alpha_dot + lambda^2 alpha`` have decayed), not in
  contact, and t >= ``start_settle_s`` (default 0.5 s: the initial transient from where the arm
  stands to the reference). ``tracking_rms_m`` / ``tracking_max_m`` are per axis,
  ``x_i - x_ri`` over the free-motion samples, from the *measured* x (12-bit potentiometers:
  one code is 1e-3 rad, about 0.2-0.5 mm of x, so the raw maximum is a noise maximum);
  ``tracking_max_smoothed_m`` is the maximum of the error averaged over a centred 10 ms window.
* ``tracking_contact_rms_m``: axis-2 (sliding) error ``x2 - x_r2`` over the force windows.
* ``k_hat_settle_s``: the first time after which k_hat stays within ``k_band`` (5 %) of
  ``k_hat_final``.

Timing keys come from the loop's accounting (see :mod:`rig.run.loop`): ``deadline_misses`` are ticks
skipped because a cycle overran its period, ``lateness_*`` the wake-up lateness of each cycle
relative to its absolute deadline (real time only; ``None`` in lockstep, which has no
deadlines), ``compute_p99_us`` the time from the sample received to the DA command written
(``timing.compute_us``; wake-up to DA written is ``timing.cycle_us``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

Columns = Mapping[str, np.ndarray]


def _get(cols: Columns, *names: str) -> np.ndarray | None:
    for n in names:
        if n in cols:
            return np.asarray(cols[n], dtype=float)
    return None


def _f(x: float | np.floating | None) -> float | None:
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def _episodes(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) index ranges where ``mask`` is true."""
    m = np.concatenate([[False], mask.astype(bool), [False]])
    d = np.diff(m.astype(np.int8))
    starts = np.flatnonzero(d == 1)
    stops = np.flatnonzero(d == -1)
    return list(zip(starts.tolist(), stops.tolist(), strict=True))


def _time_since_off(t: np.ndarray, on: np.ndarray) -> np.ndarray:
    """For each sample, the time since ``on`` was last true (inf if never, 0 while on)."""
    out = np.full(t.shape, np.inf)
    last = -np.inf
    for i in range(len(t)):
        if on[i]:
            last = t[i]
            out[i] = 0.0
        else:
            out[i] = t[i] - last
    return out


def _pct(x: np.ndarray, q: float) -> float | None:
    x = x[np.isfinite(x)]
    return _f(np.percentile(x, q)) if x.size else None


def compute_metrics(
    cols: Columns,
    *,
    F_d: float = -3.0,
    mu: float = 9.7,
    rate_hz: float | None = None,
    mode: str | None = None,
    contact_threshold_N: float | None = None,
    force_settle_s: float = 0.5,
    free_settle_s: float = 0.3,
    start_settle_s: float = 0.5,
    k_band: float = 0.05,
    n_axes: int = 2,
) -> dict[str, Any]:
    """The docs/design.md §7 metrics of a run (see the module docstring for every window)."""
    t_all = _get(cols, "t")
    if t_all is None or t_all.size == 0:
        return {"cycles": 0, "faults": []}
    valid_col = _get(cols, "valid")
    valid = np.isfinite(t_all) if valid_col is None else (valid_col > 0.5) & np.isfinite(t_all)
    t = t_all[valid]
    if t.size == 0:  # not one computed cycle (every sample missed)
        missed, skipped = _get(cols, "timing.missed"), _get(cols, "timing.skipped")
        realtime = mode != "lockstep"
        out0: dict[str, Any] = {
            "cycles": 0,
            "missed_samples": int(np.nanmax(missed)) if missed is not None else 0,
            "deadline_misses": int(np.nanmax(skipped)) if realtime and skipped is not None else 0,
            "faults": [],
            "mode": mode,
            "rate_hz": rate_hz,
        }
        if realtime and rate_hz:
            out0.update(realtime_verdict(out0))
        return out0
    thr = F_d / 10.0 if contact_threshold_N is None else contact_threshold_N
    out: dict[str, Any] = {}

    F = _get(cols, "measurement.F1", "F1")
    F = F[valid] if F is not None else np.zeros_like(t)
    xr1 = _get(cols, "reference.x_r1")
    xr1d = _get(cols, "reference.x_r1_dot")
    if xr1 is not None and xr1d is not None:
        L = (xr1d[valid] + mu * xr1[valid]) >= 0.0
    else:
        L = np.zeros_like(t, dtype=bool)
    contact = thr > F  # F below a tenth of F_d (F_d < 0)

    # ---- force -------------------------------------------------------------------------------
    force_mask = np.zeros_like(t, dtype=bool)
    adapted_mask = np.zeros_like(t, dtype=bool)
    overshoots: list[float] = []
    impacts: list[float] = []
    for a, b in _episodes(L):
        hits = np.flatnonzero(contact[a:b])
        if hits.size == 0:
            continue
        i0 = a + int(hits[0])
        impacts.append(float(t[i0]))
        settle = np.flatnonzero(t[i0:b] >= t[i0] + force_settle_s)
        i1 = i0 + int(settle[0]) if settle.size else b
        force_mask[i1:b] = True
        if len(impacts) > 1:
            adapted_mask[i1:b] = True
        if i1 > i0:
            peak = float(np.min(F[i0:i1]))
            overshoots.append(max(0.0, (abs(peak) - abs(F_d)) / abs(F_d) * 100.0))
    Fw = F[force_mask]
    out["force_peak_N"] = _f(np.min(F)) if F.size else None
    out["force_overshoot_pct"] = _f(max(overshoots)) if overshoots else None
    out["force_overshoot_pct_per_impact"] = [round(o, 3) for o in overshoots]
    out["impact_times_s"] = [round(x, 4) for x in impacts]
    if Fw.size:
        err = Fw - F_d
        out["force_mean_N"] = _f(np.mean(Fw))
        out["force_std_N"] = _f(np.std(Fw))
        out["force_mean_error_N"] = _f(np.mean(err))
        out["force_rms_error_N"] = _f(np.sqrt(np.mean(err**2)))
        out["force_window_s"] = _f(Fw.size * (np.median(np.diff(t)) if t.size > 1 else 0.0))
    else:
        for k in ("force_mean_N", "force_std_N", "force_mean_error_N", "force_rms_error_N"):
            out[k] = None
        out["force_window_s"] = 0.0
    Fa = F[adapted_mask]
    out["force_adapted_mean_N"] = _f(np.mean(Fa)) if Fa.size else None
    out["force_adapted_std_N"] = _f(np.std(Fa)) if Fa.size else None
    out["force_adapted_mean_error_N"] = _f(np.mean(Fa - F_d)) if Fa.size else None

    # ---- tracking ----------------------------------------------------------------------------
    since_L = _time_since_off(t, L)
    free = (since_L >= free_settle_s) & ~contact & (t >= t[0] + start_settle_s)
    rms, mx, mxs = [], [], []
    dt_med = float(np.median(np.diff(t))) if t.size > 1 else 1.0
    win = max(1, round(0.010 / dt_med)) if dt_med > 0 else 1
    for i in range(1, n_axes + 1):
        x = _get(cols, f"state.x{i}")
        xr = _get(cols, f"reference.x_r{i}")
        if x is None or xr is None:
            rms.append(None)
            mx.append(None)
            mxs.append(None)
            continue
        e_all = x[valid] - xr[valid]
        e = e_all[free]
        e = e[np.isfinite(e)]
        rms.append(_f(np.sqrt(np.mean(e**2))) if e.size else None)
        mx.append(_f(np.max(np.abs(e))) if e.size else None)
        w = min(win, e_all.size) or 1  # "same" returns the longer of the two: never the window
        smooth = np.convolve(np.nan_to_num(e_all), np.ones(w) / w, mode="same")[free]
        mxs.append(_f(np.max(np.abs(smooth))) if smooth.size else None)
    out["tracking_rms_m"] = rms
    out["tracking_max_m"] = mx
    out["tracking_max_smoothed_m"] = mxs
    out["free_motion_s"] = _f(free.sum() * (np.median(np.diff(t)) if t.size > 1 else 0.0))
    x2 = _get(cols, "state.x2")
    xr2 = _get(cols, "reference.x_r2")
    if n_axes >= 2 and x2 is not None and xr2 is not None and force_mask.any():
        e2 = (x2[valid] - xr2[valid])[force_mask]
        out["tracking_contact_rms_m"] = _f(np.sqrt(np.mean(e2**2)))
    else:
        out["tracking_contact_rms_m"] = None

    # ---- adaptation --------------------------------------------------------------------------
    k_hat = _get(cols, "controller.k_hat")
    if k_hat is None:
        th = _get(cols, "controller.theta_hat")
        k_hat = 1.0 / th if th is not None else None
    if k_hat is not None and k_hat[valid].size:
        kh = k_hat[valid]
        final = float(kh[-1])
        out["k_hat_final"] = _f(final)
        outside = np.flatnonzero(np.abs(kh - final) > k_band * abs(final))
        if outside.size == 0:
            out["k_hat_settle_s"] = 0.0
        elif outside[-1] + 1 < len(t):
            out["k_hat_settle_s"] = _f(t[outside[-1] + 1] - t[0])
        else:
            out["k_hat_settle_s"] = None
    else:
        out["k_hat_final"] = None
        out["k_hat_settle_s"] = None

    # ---- timing ------------------------------------------------------------------------------
    out["cycles"] = int(valid.sum())
    out["duration_s"] = _f(t[-1] - t[0]) if t.size > 1 else 0.0
    realtime = mode != "lockstep"
    lat = _get(cols, "timing.lateness_us")
    comp = _get(cols, "timing.compute_us")
    age = _get(cols, "timing.sample_age_us")

    def _last(name: str) -> int:
        c = _get(cols, name)
        if c is None:
            return 0
        c = c[np.isfinite(c)]
        return int(c[-1]) if c.size else 0

    out["deadline_misses"] = _last("timing.skipped") if realtime else 0
    out["missed_samples"] = _last("timing.missed")
    out["stale_samples"] = _last("timing.stale")
    out["overruns"] = _last("timing.overruns") if realtime else 0
    out["lateness_p50_us"] = _pct(lat[valid], 50) if (realtime and lat is not None) else None
    out["lateness_p99_us"] = _pct(lat[valid], 99) if (realtime and lat is not None) else None
    out["lateness_max_us"] = (
        _f(np.nanmax(lat[valid])) if (realtime and lat is not None and valid.any()) else None
    )
    out["compute_p50_us"] = _pct(comp[valid], 50) if comp is not None else None
    out["compute_p99_us"] = _pct(comp[valid], 99) if comp is not None else None
    out["sample_age_p99_us"] = _pct(age[valid], 99) if age is not None else None
    hw = _get(cols, "hw.hw_time_s")
    if hw is not None and valid.sum() > 1:
        span = hw[valid][-1] - hw[valid][0]
        out["achieved_rate_hz"] = _f((valid.sum() - 1) / span) if span > 0 else None
    else:
        out["achieved_rate_hz"] = None
    if rate_hz is not None:
        out["rate_hz"] = float(rate_hz)
    if mode is not None:
        out["mode"] = mode
    out.update(realtime_verdict(out) if realtime and rate_hz else {"realtime_held": None})
    out["faults"] = []
    return out


#: real time is held when the loop achieves this share of its rate ...
REALTIME_MIN_RATE = 0.99
#: ... and loses at most this share of its ticks (deadline misses + missed samples)
REALTIME_MAX_LOST = 0.005
#: the achieved rate is judged only over at least this many ticks (a run killed two cycles in
#: has no rate worth the name: its two cycles' spacing said "243.9 Hz of 250 Hz, NOT held")
REALTIME_RATE_MIN_TICKS = 100


def realtime_verdict(m: Mapping[str, Any]) -> dict[str, Any]:
    """Whether a real-time run held its rate: ``realtime_held`` and ``realtime_note``.

    Held means at least 99 % of the rate achieved (judged over at least
    :data:`REALTIME_RATE_MIN_TICKS` ticks) and at most 0.5 % of the ticks lost (deadline misses
    plus missed samples). When it is not held, the note says so in those terms, with the
    loop's compute p99 against the period, and what to do instead: a stop on a physical limit
    after the loop lost its rate is most likely a consequence, not the cause.
    """
    rate = float(m.get("rate_hz") or 0.0)
    achieved = m.get("achieved_rate_hz")
    skipped, missed = int(m.get("deadline_misses") or 0), int(m.get("missed_samples") or 0)
    lost = skipped + missed
    # the ticks the loop went through: each one a cycle, a skipped deadline or a missed sample
    ticks = max(1.0, float(m.get("duration_s") or 0.0) * rate, int(m.get("cycles") or 0) + lost)
    rate_kept = (achieved is not None and achieved >= REALTIME_MIN_RATE * rate) or (
        ticks < REALTIME_RATE_MIN_TICKS and not lost
    )
    held = rate_kept and lost <= REALTIME_MAX_LOST * ticks
    # the loop's own timing held (a tick it could not keep is a deadline miss), and what was
    # lost were the rig's answers: a missed sample lowers the achieved rate (valid cycles) too
    kept_time = skipped <= REALTIME_MAX_LOST * ticks
    period_us = 1e6 / rate if rate > 0 else float("nan")
    comp = m.get("compute_p99_us")
    comp_txt = (
        f"compute p99 {comp:.0f} us = {100 * comp / period_us:.0f} % of the {period_us:.0f} us "
        "period"
        if comp is not None
        else "compute p99 -"
    )
    ach_txt = f"{achieved:.1f} Hz" if achieved is not None else "-"
    note = (
        f"real time {'held' if held else 'NOT held'}: {ach_txt} of {rate:g} Hz, "
        f"{m.get('deadline_misses') or 0} deadline misses and {m.get('missed_samples') or 0} "
        f"missed samples ({100 * lost / ticks:.1f} % of the ticks), {comp_txt}"
    )
    if not held and kept_time:
        note += (
            ". The loop kept its deadlines; the samples were lost on the way (the rig or the "
            "link: see the stop reason)."
        )
    elif not held:
        note += (
            ". This machine did not keep the loop's rate, and a stop on a limit may follow "
            "from that. Run it with --mode lockstep (exact, as fast as the CPU allows) or at a "
            "lower --rate."
        )
    return {"realtime_held": bool(held), "realtime_note": note}


def _count(v: Any) -> str:
    """A counter for the summary ("-" when the run has none: no cycle ran)."""
    return "-" if v is None else str(v)


def _at_bound(m: Mapping[str, Any]) -> str:
    """The projection bound k_hat sits on, said (``rig.results.report.projection_bound``)."""
    name = m.get("k_hat_at_bound")
    if name == "k_min":
        return " (= controller.k_min, the projection's lower bound: a softer wall reads the same)"
    if name == "k_max":
        return " (= controller.k_max, the projection's upper bound: a stiffer wall reads the same)"
    return ""


def summary_lines(m: Mapping[str, Any]) -> list[str]:
    """Human-readable lines for the terminal (the CLI prints these after a run)."""

    def fmt(v: Any, scale: float = 1.0, unit: str = "", digits: int = 3) -> str:
        if v is None:
            return "-"
        if isinstance(v, list):
            return "[" + ", ".join(fmt(x, scale, "", digits) for x in v) + "]" + unit
        return f"{v * scale:.{digits}f}{unit}"

    lines = [
        f"stop reason        : {m.get('stop_reason', '-')}",
        f"cycles             : {m.get('cycles')}  ({fmt(m.get('duration_s'), 1, ' s', 2)}, "
        f"{fmt(m.get('achieved_rate_hz'), 1, ' Hz', 1)}, mode {m.get('mode', '-')})",
        f"force in contact   : mean {fmt(m.get('force_mean_N'), 1, ' N')}, "
        f"std {fmt(m.get('force_std_N'), 1, ' N')}, "
        f"rms error {fmt(m.get('force_rms_error_N'), 1, ' N')}, "
        f"peak {fmt(m.get('force_peak_N'), 1, ' N', 2)} (whole run), "
        f"impact overshoot {fmt(m.get('force_overshoot_pct'), 1, ' %', 1)}",
        f"  after 1st contact: mean {fmt(m.get('force_adapted_mean_N'), 1, ' N')}, "
        f"std {fmt(m.get('force_adapted_std_N'), 1, ' N')}",
        f"free-motion track  : rms {fmt(m.get('tracking_rms_m'), 1e3, ' mm')}, "
        f"max {fmt(m.get('tracking_max_m'), 1e3, ' mm')} "
        f"(10 ms smoothed {fmt(m.get('tracking_max_smoothed_m'), 1e3, ' mm')})",
        f"k_hat              : final {fmt(m.get('k_hat_final'), 1, ' N/m', 0)}"
        + _at_bound(m)
        + (
            ", within 5 % of it from the start"
            if m.get("k_hat_settle_s") == 0.0
            else f", settled (5 %) at {fmt(m.get('k_hat_settle_s'), 1, ' s', 2)}"
        ),
        f"timing             : lateness p50/p99 {fmt(m.get('lateness_p50_us'), 1, '', 0)}/"
        f"{fmt(m.get('lateness_p99_us'), 1, ' us', 0)}, compute p99 "
        f"{fmt(m.get('compute_p99_us'), 1, ' us', 0)}, deadline misses "
        f"{_count(m.get('deadline_misses'))}, missed samples {_count(m.get('missed_samples'))}, "
        f"stale {_count(m.get('stale_samples'))}"
        + (
            f", {m['realtime_factor']:.1f}x real time ({m['loop_wall_s']:.2f} s of wall time)"
            if m.get("mode") == "lockstep" and m.get("realtime_factor")
            else ""
        ),
        f"faults             : {', '.join(m.get('faults') or []) or 'none'}",
    ]
    if m.get("realtime_held") is False and m.get("realtime_note"):
        lines.append(str(m["realtime_note"]))
    return lines
