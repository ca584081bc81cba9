"""Safety supervisor: every way out ends at 0 V with the reason logged; nothing bad is sent."""

from __future__ import annotations

import dataclasses
import math
import os
import re
import signal
import threading

import numpy as np
import pytest
from loop_fakes import RigFake

from rig.run.experiment import ExperimentConfig, SafetySection, load_experiment
from rig.run.loop_process import run_loop
from rig.run.safety import SafetyStop, SafetySupervisor


def _cfg(*sets: str, rate: float = 500.0, duration: float = 1.5) -> ExperimentConfig:
    return load_experiment(
        overrides=[
            f"rate_hz={rate}",
            f"duration_s={duration}",
            "mode=lockstep",
            "telemetry.enabled=false",
            *sets,
        ]
    )


def _run(cfg: ExperimentConfig, backend: RigFake | None = None, install_signals: bool = False):
    be = backend or RigFake()
    events: list[tuple[str, str, dict]] = []
    stop = run_loop(
        cfg,
        None,
        lambda kind, msg, **d: events.append((kind, msg, d)),
        backend=be,
        apply_rt=False,
        install_signals=install_signals,
    )
    return stop, be, events


def _assert_safe(stop, be: RigFake, events, kind: str) -> None:
    assert stop.kind == kind, stop.message
    assert stop.outputs_zeroed
    assert be.zeroed >= 1 and be.closed
    assert be.rig.da_out == (0.0, 0.0)  # checked on the rig's side
    for v in be.writes:  # nothing non-finite or unsaturated ever went out
        assert np.all(np.isfinite(v)) and np.all(np.abs(v) <= 9.99)
    stops = [e for e in events if e[0] == "stop"]
    assert len(stops) == 1 and stops[0][2]["reason"] == kind


def test_end_of_run_stops_at_zero_volts():
    stop, be, ev = _run(_cfg(duration=0.5))
    _assert_safe(stop, be, ev, "end")
    assert 240 <= len(be.writes) <= 260  # 0.5 s at 500 Hz


def test_exception_inside_controller():
    stop, be, ev = _run(_cfg("controller_exception_at_s=0.2"))
    _assert_safe(stop, be, ev, "exception")
    assert "injected exception" in stop.message
    assert "traceback" in stop.data


@pytest.mark.parametrize("where", ["measurement", "u", "tau"])
def test_injected_nan_never_reaches_the_wire(where: str):
    stop, be, ev = _run(_cfg("nan_at_s=0.3", f"nan_in={where}"))
    _assert_safe(stop, be, ev, "non_finite")
    assert stop.data["cycles"] == 150  # cycles t = 0 .. 0.298 s; the one with the NaN sent nothing


def test_missed_samples_in_a_row_stop_the_loop():
    be = RigFake()
    be.drop_after_s = 0.4
    stop, be, ev = _run(_cfg("max_missed=20", "sample_timeout_s=0.001"), be)
    _assert_safe(stop, be, ev, "missed")
    assert stop.data["consecutive"] == 20
    assert any(k == "fault" and "missed" in m for k, m, _ in ev)


def test_missed_samples_say_lost_or_late():
    """No reply at all is a lost link or rig; replies that keep coming after their timeout (the
    backend counts them stale) are a rig that answers too late for the rate, said so instead."""
    be = RigFake()
    be.drop_after_s = 0.4
    stop, be, ev = _run(_cfg("max_missed=20", "sample_timeout_s=0.001"), be)
    assert stop.message.endswith("link or rig lost"), stop.message

    class LateRig(RigFake):
        """From 0.4 s on each reply comes after its timeout: dropped by the session as stale."""

        stale = 0

        def read_sample(self, timeout_s):
            if self.rig.time_s >= 0.4:
                self.stale += 1
                return None
            return super().read_sample(timeout_s)

        def stats(self):
            return {"stale": self.stale}

    late = LateRig()
    stop, late, ev = _run(_cfg("max_missed=20", "sample_timeout_s=0.001"), late)
    _assert_safe(stop, late, ev, "missed")
    assert stop.data["consecutive"] == 20
    # counted from the first miss on (its own late reply may be counted before it)
    assert re.search(
        r"the rig answers, too late: (19|20) replies came after their 1000 us "
        r"timeout \(a rig or link that slow, or real time not held at this rate\)",
        stop.message,
    ), stop.message
    assert "lost" not in stop.message


def test_hardware_fault_flag():
    be = RigFake()
    be.fault_after_s = 0.25
    stop, be, ev = _run(_cfg(), be)
    _assert_safe(stop, be, ev, "hw_fault")
    assert "amplifier_fault" in stop.message


def test_joint_limit():
    be = RigFake()
    be.override_volts = {3: 9.9}  # q2 potentiometer at the rail: 2.07 rad > q2_max
    be.override_after_s = 0.2
    stop, be, ev = _run(_cfg(), be)
    _assert_safe(stop, be, ev, "limit")
    assert "q2" in stop.message


def test_force_limit():
    be = RigFake()
    be.override_volts = {0: -6.0}  # -54 N on the gauge
    be.override_after_s = 0.2
    stop, be, ev = _run(_cfg("force_max_N=40"), be)
    _assert_safe(stop, be, ev, "limit")
    assert "F1" in stop.message


def test_singular_configuration():
    be = RigFake()
    be.override_volts = {3: 0.0}  # q2 = 0: the arm stretched, from the first sample on (a jump
    be.override_after_s = 0.0  # to it mid-run would be rejected as implausible, not used)
    stop, be, ev = _run(_cfg("q2_min=-1.0"), be)
    _assert_safe(stop, be, ev, "singular")


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signals_stop_safely(sig: int):
    be = RigFake()
    timer = threading.Timer(0.5, lambda: os.kill(os.getpid(), sig))
    timer.start()
    old = signal.getsignal(sig)
    try:
        # hold a point in free space (no impact) until the signal comes
        cfg = _cfg("trajectory.kind=hold", "x1=-0.07", "x2=-0.21", duration=1000.0)
        stop, be, ev = _run(cfg, be, install_signals=True)
    finally:
        timer.cancel()
        signal.signal(sig, old)
    _assert_safe(stop, be, ev, "signal")
    assert signal.Signals(sig).name in stop.message
    assert signal.getsignal(sig) is old  # handlers restored


def test_checked_da_refuses_nan_and_unsaturated():
    SafetySupervisor.checked_da([1.0, -9.99])
    with pytest.raises(SafetyStop) as e:
        SafetySupervisor.checked_da([math.nan, 0.0])
    assert e.value.kind == "non_finite"
    with pytest.raises(SafetyStop) as e:  # finite: a limit, not a NaN to look for
        SafetySupervisor.checked_da([10.5, 0.0])
    assert e.value.kind == "limit" and "beyond the +-9.99 V output limit" in e.value.message


def test_safe_stop_never_raises_on_a_dead_link():
    class Dead:
        def zero_outputs(self):
            raise OSError("link down")

    lines: list[str] = []
    sup = SafetySupervisor(SafetySection(), out=lines.append)
    rec = sup.safe_stop(Dead(), "missed", "gone")
    assert not rec.outputs_zeroed
    assert "watchdog" in lines[0]


def test_a_silent_rig_is_found_within_dead_rig_s_of_wall_time():
    """A lockstep sample may wait seconds: a rig that stops answering is found by wall time
    (dead_rig_s), long before max_missed such waits."""
    import time

    class SilentAfter(RigFake):
        def read_sample(self, timeout_s: float):
            if self.rig.time_s >= 0.4:
                time.sleep(timeout_s)  # a dead rig: the read waits its whole timeout
                return None
            return super().read_sample(timeout_s)

    be = SilentAfter()
    stop, be, ev = _run(_cfg("max_missed=1000", "sample_timeout_s=0.2", "dead_rig_s=0.5"), be)
    _assert_safe(stop, be, ev, "missed")
    assert "no sample from the rig for" in stop.message
    # each wait is >= 0.2 s, so 0.5 s of silence is reached by the third: not 1000 of them
    assert 1 <= stop.data["consecutive"] <= 3


def test_an_implausible_position_step_is_rejected_not_used():
    """A garbled sample (q1 jumping by 1 rad in one 4 ms period) is treated as missed: nothing is
    computed or sent for it, the run goes on, and the first of them is logged."""

    class OneGarbledSample(RigFake):
        def read_sample(self, timeout_s: float):
            s = super().read_sample(timeout_s)
            if s is not None and abs(self.rig.time_s - 0.5) < 1e-9:
                volts = s.volts.copy()
                volts[1] += 1.0 / ((math.pi / 2) / 7.5)  # q1 pot: +1 rad
                s = dataclasses.replace(s, volts=volts)
            return s

    be = OneGarbledSample()
    stop, be, ev = _run(_cfg(duration=1.0), be)
    assert stop.kind == "end", stop.message
    assert stop.data["rejected"] == 1 and stop.data["missed"] == 1
    assert any(k == "fault" and "implausible" in m for k, m, _ in ev)
    assert all(np.all(np.abs(v) <= 9.99) for v in be.writes)


def test_a_limit_no_reading_can_cross_is_named_with_its_sensor_range():
    """A reading ends at the AD rails (a cut cable reads its rail): a limit at or beyond the
    scaled rail could never trip. The defaults lie inside; each limit beyond is named with the
    sensor's range, which follows the calibration's scaling (a gauge of 20 N/V reads 200 N)."""
    from drivers.signals import SignalMap, SignalScale
    from rig.run.safety import limits_out_of_reach

    assert limits_out_of_reach(SafetySection(), SignalMap()) == []
    said = limits_out_of_reach(SafetySection(force_max_N=90.0, q2_min=-2.2), SignalMap())
    assert len(said) == 2
    assert said[0].startswith("safety.q2_min = -2.2 rad: the joint 2 potentiometer (q2) reads")
    assert said[1].startswith("safety.force_max_N = 90 N: the strain gauge (F1) reads -90 ..")
    # one side is enough to refuse: 89.98 N trips at -90 N but never at the +89.96 N rail
    assert len(limits_out_of_reach(SafetySection(force_max_N=89.98), SignalMap())) == 1
    stronger_gauge = SignalMap({"F1": SignalScale(20.0, 0.0)})
    assert limits_out_of_reach(SafetySection(force_max_N=150.0), stronger_gauge) == []
    tachos = limits_out_of_reach(SafetySection(q_dot_max=16.7), SignalMap())
    assert [m.split(":")[1].split(" reads")[0] for m in tachos] == [
        " the joint 1 tacho (q1_dot)",
        " the joint 2 tacho (q2_dot)",
    ]
