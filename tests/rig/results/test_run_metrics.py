"""Metrics of a run (docs/design.md §7) on synthetic columns with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from rig.results.metrics import compute_metrics, summary_lines


def _circle_run(rate=1000.0, duration=12.0, F_ss=-3.0, noise=0.0, track_err=2e-4, seed=0):
    """A synthetic Appendix D circle run: wall at x1 = 0, force F_ss in contact."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration, 1.0 / rate)
    w = 2 * np.pi / 4.0
    amp = 0.07
    xr1 = -amp * np.cos(w * t)
    xr1d = amp * w * np.sin(w * t)
    xr2 = -3 * amp + amp * np.sin(w * t)
    x1 = np.minimum(xr1 + track_err, 0.0)
    x2 = xr2 + track_err
    F = np.where(x1 >= 0.0, F_ss + noise * rng.standard_normal(t.size), 0.0)
    # an impact spike of -4.5 N lasting 20 ms at each first contact
    contact = x1 >= 0.0
    starts = np.flatnonzero(np.diff(contact.astype(int)) == 1) + 1
    for s in starts:
        F[s : s + int(0.02 * rate)] = -4.5
    k_hat = 1e4 * (1 - np.exp(-t / 2.0)) + 1e3
    n = t.size
    return {
        "cycle": np.arange(n, dtype=float),
        "t": t,
        "valid": np.ones(n),
        "reference.x_r1": xr1,
        "reference.x_r1_dot": xr1d,
        "reference.x_r2": xr2,
        "state.x1": x1,
        "state.x2": x2,
        "measurement.F1": F,
        "controller.k_hat": k_hat,
        "hw.hw_time_s": 10.0 + t,
        "timing.lateness_us": np.full(n, 20.0),
        "timing.compute_us": np.linspace(100, 200, n),
        "timing.sample_age_us": np.full(n, 50.0),
        "timing.skipped": np.zeros(n),
        "timing.missed": np.zeros(n),
        "timing.stale": np.zeros(n),
        "timing.overruns": np.zeros(n),
    }


def test_force_and_tracking_windows():
    cols = _circle_run()
    m = compute_metrics(cols, F_d=-3.0, mu=9.7, rate_hz=1000, mode="realtime")
    assert m["impact_times_s"] == pytest.approx([1.0, 5.0, 9.0], abs=2e-3)
    assert m["force_mean_N"] == pytest.approx(-3.0, abs=1e-9)  # spike excluded by the settle
    assert m["force_std_N"] == pytest.approx(0.0, abs=1e-9)
    assert m["force_peak_N"] == pytest.approx(-4.5)
    assert m["force_overshoot_pct"] == pytest.approx(50.0)
    # free-motion error is the constant offset on both axes (x1 clipped at the wall only in contact)
    assert m["tracking_rms_m"] == pytest.approx([2e-4, 2e-4], rel=1e-6)
    assert m["tracking_max_m"] == pytest.approx([2e-4, 2e-4], rel=1e-6)
    assert m["tracking_contact_rms_m"] == pytest.approx(2e-4, rel=1e-6)
    assert m["cycles"] == 12000
    assert m["achieved_rate_hz"] == pytest.approx(1000.0, rel=1e-6)
    assert m["lateness_p50_us"] == pytest.approx(20.0)
    assert m["compute_p99_us"] == pytest.approx(199.0, abs=0.1)
    assert m["deadline_misses"] == 0
    # k_hat = 1e3 + 1e4 (1 - exp(-t/2)) is within 5 % of its final value after ~ 5.7 s
    assert 5.0 < m["k_hat_settle_s"] < 6.5
    assert m["k_hat_final"] == pytest.approx(1e3 + 1e4 * (1 - np.exp(-12 / 2)), rel=1e-3)
    text = "\n".join(summary_lines(m))
    assert "force in contact" in text


def test_noise_statistics_and_lockstep_timing():
    cols = _circle_run(noise=0.15, seed=3)
    m = compute_metrics(cols, F_d=-3.0, mode="lockstep")
    assert m["force_mean_error_N"] == pytest.approx(0.0, abs=0.02)
    assert m["force_std_N"] == pytest.approx(0.15, rel=0.1)
    assert m["force_rms_error_N"] == pytest.approx(0.15, rel=0.1)
    assert m["lateness_p50_us"] is None  # no deadlines in lockstep
    assert m["deadline_misses"] == 0


def test_missed_ticks_are_not_cycles():
    cols = _circle_run(duration=2.0)
    cols["valid"][100:110] = 0
    cols["measurement.F1"][100:110] = np.nan
    cols["timing.missed"][100:] = 10
    m = compute_metrics(cols)
    assert m["cycles"] == 2000 - 10
    assert m["missed_samples"] == 10


def test_empty_run():
    assert compute_metrics({"t": np.array([])})["cycles"] == 0
    only_missed = {"t": np.array([0.001, 0.002]), "valid": np.zeros(2), "timing.missed": [1, 2]}
    m = compute_metrics(only_missed)
    assert m["cycles"] == 0 and m["missed_samples"] == 2


def test_realtime_verdict_says_plainly_when_the_rate_was_not_held():
    from rig.results.metrics import realtime_verdict, summary_lines

    bad = {"rate_hz": 250.0, "achieved_rate_hz": 211.0, "duration_s": 6.8,
           "deadline_misses": 277, "missed_samples": 3, "compute_p99_us": 3800.0}  # fmt: skip
    v = realtime_verdict(bad)
    assert v["realtime_held"] is False
    note = v["realtime_note"]
    assert "real time NOT held" in note and "211.0 Hz of 250 Hz" in note
    assert "277 deadline misses" in note and "compute p99 3800 us = 95 % of the 4000 us" in note
    assert "--mode lockstep" in note and "--rate" in note
    lines = summary_lines({**bad, **v, "stop_reason": "limit"})
    assert lines[-1] == note
    good = {"rate_hz": 250.0, "achieved_rate_hz": 249.8, "duration_s": 25.0,
            "deadline_misses": 5, "missed_samples": 0, "compute_p99_us": 300.0}  # fmt: skip
    v = realtime_verdict(good)
    assert v["realtime_held"] is True
    assert not any("NOT held" in ln for ln in summary_lines({**good, **v}))


def test_samples_lost_by_the_rig_are_not_blamed_on_the_machine():
    """A rig killed 5 s in (20 missed samples in a row, the loop on time): not held, but the
    note says the loop kept its deadlines, and gives no rate or lockstep advice."""
    from rig.results.metrics import realtime_verdict

    dead_rig = {"rate_hz": 250.0, "achieved_rate_hz": 250.0, "duration_s": 5.0, "cycles": 1250,
                "deadline_misses": 0, "missed_samples": 20, "compute_p99_us": 200.0}  # fmt: skip
    v = realtime_verdict(dead_rig)
    assert v["realtime_held"] is False
    assert "20 missed samples (1.6 % of the ticks)" in v["realtime_note"]
    assert "The loop kept its deadlines; the samples were lost on the way" in v["realtime_note"]
    assert "--mode lockstep" not in v["realtime_note"]
    # 5 % of the samples corrupted on the way (E2E CRC): the achieved rate counts valid cycles,
    # so it is below 99 % too; with no deadline missed that is still not the machine
    corrupted = {"rate_hz": 250.0, "achieved_rate_hz": 237.5, "duration_s": 10.0,
                 "cycles": 2375, "deadline_misses": 0, "missed_samples": 125,
                 "compute_p99_us": 120.0}  # fmt: skip
    v = realtime_verdict(corrupted)
    assert v["realtime_held"] is False
    assert "The loop kept its deadlines; the samples were lost on the way" in v["realtime_note"]
    assert "--mode lockstep" not in v["realtime_note"]


def test_a_run_stopped_at_once_counts_its_ticks_and_misses():
    """A rate far past the machine: 36 samples missed and 10 deadlines skipped in the few ms it
    ran (a share of the ticks at most 100 %); with no cycle at all the deadline misses are the
    loop's own count, not 0, and the run still gets its verdict."""
    from rig.results.metrics import compute_metrics, realtime_verdict

    v = realtime_verdict({"rate_hz": 5000.0, "achieved_rate_hz": None, "duration_s": 0.0,
                          "cycles": 4, "deadline_misses": 10, "missed_samples": 36})  # fmt: skip
    assert "(92.0 % of the ticks)" in v["realtime_note"] and "--rate" in v["realtime_note"]
    nan = float("nan")
    cols = {"t": np.array([nan, nan, nan]), "valid": np.zeros(3),
            "timing.missed": np.array([1.0, 2.0, 20.0]),
            "timing.skipped": np.array([10.0, 30.0, 46.0])}  # fmt: skip
    m = compute_metrics(cols, rate_hz=100000.0, mode="realtime")
    assert m["cycles"] == 0 and m["deadline_misses"] == 46 and m["missed_samples"] == 20
    assert m["realtime_held"] is False and "46 deadline misses" in m["realtime_note"]


def test_a_run_of_a_few_cycles_is_not_judged_on_its_rate():
    """A run killed two cycles in (rig recover, then rig report) read "real time NOT held:
    243.9 Hz of 250 Hz ... this machine did not keep the loop's rate": two cycles' spacing is no
    rate. With no tick lost it is not called a failure; losses still are, however short."""
    from rig.results.metrics import realtime_verdict

    two = {"rate_hz": 250.0, "achieved_rate_hz": 243.9, "duration_s": 0.008, "cycles": 2,
           "deadline_misses": 0, "missed_samples": 0, "compute_p99_us": 150.0}  # fmt: skip
    assert realtime_verdict(two)["realtime_held"] is True
    lossy = {**two, "missed_samples": 1}
    assert realtime_verdict(lossy)["realtime_held"] is False
    long = {**two, "duration_s": 25.0, "cycles": 6097}  # the same rate over 25 s: judged
    assert realtime_verdict(long)["realtime_held"] is False


@pytest.mark.parametrize("cycles", [1, 2, 5, 9])
def test_a_run_shorter_than_the_smoothing_window_has_its_metrics(cycles):
    """A run stopped within its first 10 ms (the window of tracking_max_smoothed_m) failed its
    report: numpy's convolve "same" returns the longer of signal and window, so the 5 errors of
    a 5 ms run came back as 10 ("boolean index did not match"), and no metrics.json was
    written. The window never exceeds the run."""
    cols = {k: v[:cycles] for k, v in _circle_run(duration=0.02).items()}
    m = compute_metrics(cols, F_d=-3.0, rate_hz=1000, mode="lockstep")
    assert m["cycles"] == cycles
    assert m["tracking_max_m"] == [None, None]  # all of it within the start's settling time
    m = compute_metrics(cols, F_d=-3.0, rate_hz=1000, mode="lockstep", start_settle_s=0.0)
    assert m["tracking_max_m"] == pytest.approx([2e-4, 2e-4], rel=1e-6)
    # a constant error smoothed over the whole run (zero-padded at its ends by "same")
    assert 0 < m["tracking_max_smoothed_m"][0] <= 2e-4 + 1e-12


def test_a_k_hat_on_the_projections_bound_is_said_to_be_one():
    """k_hat starts at 1/theta_hat(0) = controller.k_min and the projection keeps it there on a
    softer wall: 'final 1000 N/m' read as an identified stiffness. The bound is named."""
    from rig.results.report import projection_bound
    from rig.run.experiment import load_experiment

    cfg = load_experiment()
    assert projection_bound(cfg, 1000.2) == {"k_hat_at_bound": "k_min", "controller_k_min": 1e3}
    assert projection_bound(cfg, 1.2e3) == {"k_hat_at_bound": None}
    assert projection_bound(load_experiment(overrides=["projection=false"]), 1e3) == {
        "k_hat_at_bound": None
    }
    m = {"k_hat_final": 1000.0, "k_hat_settle_s": 0.0, "k_hat_at_bound": "k_min"}
    line = next(x for x in summary_lines(m) if x.startswith("k_hat"))
    assert "= controller.k_min, the projection's lower bound" in line, line
