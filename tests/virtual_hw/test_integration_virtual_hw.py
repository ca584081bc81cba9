"""``virtual-hw`` as a separate process, talked to only through ``drivers``.

Every test runs once over python-can ``udp_multicast`` and once over Zenoh (``drivers.zenoh_bus``
as the python-can interface ``zenoh``), with its own multicast group/port or loopback TCP port.
The rig processes are module fixtures, always terminated (terminate, wait, kill) also on failure.
Time checks use the rig's own clock (hardware timestamps, PING), never the wall clock.
"""

from __future__ import annotations

import math
import os
import random
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import can
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from drivers import protocol as p
from drivers.backends import load_backend
from drivers.backends.carrier import free_udp_multicast_config
from drivers.card import code_to_volts, volts_to_code
from drivers.host.ports import free_tcp_endpoint
from drivers.host.processes import stop_process
from drivers.signals import SignalMap
from virtual_hw.config import VirtualRigConfig

pytestmark = pytest.mark.slow

TRANSPORTS = ("udp_multicast", "zenoh")
DT = 1e-3  # control period [s]
K_WALL = VirtualRigConfig().wall.stiffness  # default wall stiffness [N/m] (1e3, issue 11)
FRICTIONLESS = """
[plant]
viscous = [0.0, 0.0]
coulomb = [0.0, 0.0]
stiction = [0.0, 0.0]
"""


# -- the independent model: Lanzon's arm as uniform rods, closed form (not the rig's URDF) --------
M1, M2, L1, L2 = 0.484, 0.260, 0.30, 0.27
BETA, CO = -math.pi / 2, (-0.532, -0.210)


def arm_rhs(_t: float, y: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """Planar 2R arm, links uniform rods (lc = l/2, I = m l^2/12), no gravity, no friction."""
    _, q2, w1, w2 = y
    lc1, lc2 = L1 / 2, L2 / 2
    i1, i2 = M1 * L1**2 / 12, M2 * L2**2 / 12
    c2, s2 = math.cos(q2), math.sin(q2)
    h11 = M1 * lc1**2 + i1 + M2 * (L1**2 + lc2**2 + 2 * L1 * lc2 * c2) + i2
    h12 = M2 * (lc2**2 + L1 * lc2 * c2) + i2
    h22 = M2 * lc2**2 + i2
    h = M2 * L1 * lc2 * s2
    b = np.array([-h * (2 * w1 * w2 + w2**2), h * w1**2])
    qdd = np.linalg.solve(np.array([[h11, h12], [h12, h22]]), tau - b)
    return np.array([w1, w2, qdd[0], qdd[1]])


def integrate_arm(q0: tuple[float, float], tau: np.ndarray, T: float) -> np.ndarray:
    sol = solve_ivp(arm_rhs, (0.0, T), [*q0, 0.0, 0.0], args=(tau,), rtol=1e-10, atol=1e-12)
    return sol.y[:, -1]


def task_x(q1: float, q2: float) -> tuple[float, float]:
    """Appendix D JointToTask position: x = CO + R(beta) xo."""
    xo1 = L1 * math.cos(q1) + L2 * math.cos(q1 + q2)
    xo2 = L1 * math.sin(q1) + L2 * math.sin(q1 + q2)
    c, s = math.cos(BETA), math.sin(BETA)
    return CO[0] + c * xo1 - s * xo2, CO[1] + s * xo1 + c * xo2


def ik(x1: float, x2: float) -> tuple[float, float]:
    """Joint angles (elbow q2 > 0) for compliance-frame point (x1, x2)."""
    c, s = math.cos(BETA), math.sin(BETA)
    d1, d2 = x1 - CO[0], x2 - CO[1]
    xo1, xo2 = c * d1 + s * d2, -s * d1 + c * d2
    c2 = (xo1**2 + xo2**2 - L1**2 - L2**2) / (2 * L1 * L2)
    q2 = math.acos(c2)
    q1 = math.atan2(xo2, xo1) - math.atan2(L2 * math.sin(q2), L1 + L2 * math.cos(q2))
    return q1, q2


def f32(x: float) -> float:
    """What a float survives as in a MAINT_REQUEST (float32)."""
    return float(np.float32(x))


# -- processes -------------------------------------------------------------------------------------


@dataclass
class Carrier:
    """How to reach one rig: the virtual-hw arguments and the drivers/python-can bus keywords."""

    transport: str
    rig_args: list[str]
    bus_kwargs: dict

    def raw_bus(self) -> can.BusABC:
        kw = dict(self.bus_kwargs)
        if self.transport == "zenoh":
            bus = can.Bus(**kw, close_timeout=1.0)
            assert bus.wait_for_peer(10.0)
            return bus
        return can.Bus(**kw)


#: the loop side's zenoh tx queue (as virtual-hw sets its own, virtual_hw.process.ZENOH_TX_JSON5):
#: with zenoh's defaults (drop after 1 ms, 2 batches) a loaded 2-core machine loses ~1 frame in
#: 200
ZENOH_TX_JSON5 = (
    "{transport: {link: {tx: {queue: {size: {real_time: 8}, "
    "congestion_control: {drop: {wait_before_drop: 20000}}}}}}}"
)


def make_carrier(transport: str, rig_id: str) -> Carrier:
    if transport == "udp_multicast":
        cfg = free_udp_multicast_config()
        args = ["--transport", "can", "--can-interface", "udp_multicast"]
        args += ["--can-channel", cfg["channel"], "--can-port", str(cfg["port"])]
        return Carrier(transport, args, cfg)
    ep = free_tcp_endpoint()
    args = ["--transport", "zenoh", "--endpoint", ep, "--rig-id", rig_id]
    kw = {"interface": "zenoh", "channel": rig_id, "connect": ep, "config_json5": ZENOH_TX_JSON5}
    return Carrier(transport, args, kw)


@dataclass
class RigProcess:
    carrier: Carrier
    proc: subprocess.Popen
    lines: list[str] = field(default_factory=list)

    @property
    def log(self) -> str:
        return "".join(self.lines)

    def backend(self, **kw):
        # maintenance replies can be late on a loaded machine, never lost: wait for them
        kw.setdefault("maintenance_timeout_s", 10.0)
        be = load_backend("can", **self.carrier.bus_kwargs, open_timeout_s=10.0, **kw)
        be.open()
        return be


@contextmanager
def virtual_hw(carrier: Carrier, *extra: str, ready_timeout: float = 60.0) -> Iterator[RigProcess]:
    cmd = [sys.executable, "-m", "virtual_hw", *carrier.rig_args, *extra]
    proc = subprocess.Popen(
        cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
    )
    rp = RigProcess(carrier, proc)
    ready = threading.Event()

    def reader() -> None:
        assert proc.stderr is not None
        for line in proc.stderr:
            rp.lines.append(line)
            if "serving on" in line:
                ready.set()

    threading.Thread(target=reader, daemon=True).start()
    try:
        deadline = time.monotonic() + ready_timeout
        while not ready.wait(0.1):
            if proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"virtual-hw did not start (rc {proc.poll()}):\n{rp.log}")
        yield rp
    finally:
        stop_process(proc)


def _config_file(tmp_path_factory, text: str) -> str:
    path = Path(tmp_path_factory.mktemp("vhw")) / "rig.toml"
    path.write_text(text)
    return str(path)


@pytest.fixture(scope="module", params=TRANSPORTS)
def realtime_rig(request, tmp_path_factory) -> Iterator[RigProcess]:
    carrier = make_carrier(request.param, f"rt{os.getpid()}")
    cfg = _config_file(tmp_path_factory, FRICTIONLESS)
    with virtual_hw(carrier, "--mode", "realtime", "--seed", "3", "--virtual-config", cfg) as rp:
        yield rp


@pytest.fixture(scope="module", params=TRANSPORTS)
def lockstep_rig(request, tmp_path_factory) -> Iterator[RigProcess]:
    carrier = make_carrier(request.param, f"ls{os.getpid()}")
    cfg = _config_file(tmp_path_factory, FRICTIONLESS)
    # a lease of 5 s, not 0.5: these tests are about frames and exactness, and a loaded machine
    # can deschedule the test process (the lease holder) for longer than 0.5 s (the lease's own
    # timeout is tested in test_virtual_hw_lease.py and tests/system)
    lease = ("--lease-timeout-s", "5")
    with virtual_hw(
        carrier, "--mode", "lockstep", "--seed", "3", "--virtual-config", cfg, *lease
    ) as rp:
        yield rp


def _fresh(be) -> None:
    """Bring a shared rig back to a known state: outputs 0 V, no bench, no faults, armed."""
    be.zero_outputs()
    be.maintenance("release")
    be.maintenance("clear_faults")
    be.maintenance("rearm_watchdog")


#: how long a test waits for the rig before calling it unresponsive [s] (wall clock, generous: a
#: loaded CI machine can deschedule the rig process or the test for seconds)
PATIENCE_S = 30.0
WATCHDOG_S = 0.050  # virtual-hw's default --watchdog-ms
TRIALS = 5  # attempts at a real-time measurement that a stall of this process can spoil


def _sample(be, step: float = DT, timeout: float = 2.0):
    """Request a sample and return it.

    Lockstep: the rig answers every request exactly once and the carriers are lossless (CAN-like),
    so the test waits for that answer (re-requesting would advance the plant a second time and
    change the run); no answer within PATIENCE_S is a lost frame, reported with the backend's
    counters. Real time: any fresh sample is as good as the one asked for, so a read that times
    out (the rig or this process descheduled, a datagram lost) is re-requested; the late answer
    to the first request is dropped by the backend as ``stale``.
    """
    be.request_sample(step)
    if be.timing == "lockstep":
        s = be.read_sample(PATIENCE_S)
        assert s is not None, f"lockstep: no answer within {PATIENCE_S} s (lost?) {be.stats()}"
        return s
    deadline = time.monotonic() + PATIENCE_S
    while (s := be.read_sample(timeout)) is None:
        assert time.monotonic() < deadline, f"no sample within {PATIENCE_S} s: {be.stats()}"
        be.request_sample(step)
    return s


def _cycle(be, volts, step=DT, timeout=2.0):
    """One loop cycle: a sample (see :func:`_sample`), then the DA command answering it."""
    s = _sample(be, step, timeout)
    if volts is not None:
        be.write_da(volts)
    return s


def _pace(t_next: float) -> float:
    """Sleep until perf_counter t_next (realtime loops in the tests); returns the next deadline."""
    while True:
        dt = t_next - time.perf_counter()
        if dt <= 0:
            return t_next + DT
        time.sleep(min(dt, 0.0005))


# -- the tests -------------------------------------------------------------------------------------
@pytest.mark.realtime
def test_reads_all_five_signals_in_physical_units(realtime_rig):
    with realtime_rig.backend() as be:
        assert be.timing == "realtime"
        _fresh(be)
        be.maintenance("hold_joint", joint=0, angle=1.0)
        be.maintenance("spin_joint", joint=1, rate=0.5)
        be.maintenance("press_gauge", load=-3.0)
        sm = SignalMap()  # nominal Appendix D scaling (= the default rig's true sensors)
        meas, hw = [], []
        t_next = time.perf_counter()
        for _ in range(150):
            s = _cycle(be, None)
            meas.append(sm.ad_to_physical(s.volts).as_array())
            hw.append(s.hw_time_s)
            t_next = _pace(t_next)
        t_a = be.maintenance("ping")["value"]  # rig time before ...
        true = be.maintenance("read_true")
        t_b = be.maintenance("ping")["value"]  # ... and after the true values were read
        be.maintenance("release")
    hw = np.array(hw)
    m = np.array(meas)[hw - hw[0] >= 0.05]  # after the gauge plate settled (50 ms, rig time)
    assert len(m) >= 50
    assert s.status.bench_mode
    assert np.mean(m[:, 0]) == pytest.approx(-3.0, rel=0.16)  # gauge: +-10 % per contact
    assert m[-1, 1] == pytest.approx(1.0, abs=0.03)
    assert np.mean(m[:, 2]) == pytest.approx(0.0, abs=0.05)
    # q2 turns at exactly 0.5 rad/s: back from the read (between t_a and t_b) to the last sample
    # (float32 times in the replies: a few us)
    q2_lo = true["q2"] - 0.5 * (t_b - hw[-1])
    q2_hi = true["q2"] - 0.5 * (t_a - hw[-1])
    assert q2_lo - 0.05 <= m[-1, 3] <= q2_hi + 0.05, (m[-1, 3], q2_lo, q2_hi)
    assert np.mean(m[:, 4]) == pytest.approx(0.5, rel=0.05)
    assert true["F1"] == pytest.approx(-3.0)
    assert true["q1"] == pytest.approx(1.0) and true["q2_dot"] == pytest.approx(0.5)


TAU = np.array([0.2, 0.06])  # N m: joint 1 swings, joint 2 folds: the tool stays off the wall


def _da_for(tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The loop's DA volts for tau (DA_convert) and the torque the quantised volts stand for."""
    volts = SignalMap().torque_to_da(tau)
    quant = np.array([code_to_volts(volts_to_code(float(v))) for v in volts])
    return volts, -quant / np.array([10 / 20, 10 / 5])


def test_commanded_torque_moves_arm_like_the_model_lockstep(lockstep_rig):
    q0 = (1.0, 1.3)
    volts, tau = _da_for(TAU)
    n = 400
    with lockstep_rig.backend() as be:
        assert be.timing == "lockstep"
        _fresh(be)
        be.maintenance("reset_plant", q1=q0[0], q2=q0[1])
        start = be.maintenance("read_true")
        for _ in range(n):
            _cycle(be, volts)
        true = be.maintenance("read_true")
        be.zero_outputs()
    q0 = (start["q1"], start["q2"])
    # cycle 1 advanced with 0 V (the DA came after its sample): torque acted for n - 1 periods
    ref = integrate_arm(q0, tau, (n - 1) * DT)
    got = np.array([true["q1"], true["q2"], true["q1_dot"], true["q2_dot"]])
    moved = ref[:2] - np.array(q0)
    assert abs(moved[0]) > 0.3 and np.sign(got[0] - q0[0]) == np.sign(moved[0])
    assert got[:2] - np.array(q0) == pytest.approx(moved, rel=0.01, abs=2e-4)
    assert got[2:] == pytest.approx(ref[2:], rel=0.01, abs=2e-3)


def _realtime_motion(be, q0, volts):
    """Reset, then command ``volts`` for 0.4 s of rig time at ~1 kHz. Returns the first and last
    sample, the rig time by which the first command had certainly arrived (PING after it), and
    whether the watchdog tripped on the way (a stall of the test process longer than 50 ms)."""
    _fresh(be)
    be.maintenance("reset_plant", q1=q0[0], q2=q0[1])
    first = s = _cycle(be, volts)
    t_cmd = be.maintenance("ping")["value"]
    tripped = False
    t_next = time.perf_counter()
    while s.hw_time_s - first.hw_time_s < 0.4:  # rig clock
        t_next = _pace(t_next)
        s = _cycle(be, volts)
        tripped |= s.status.watchdog_tripped
    last = _cycle(be, None)
    be.zero_outputs()
    return first, last, t_cmd, tripped


@pytest.mark.realtime
def test_commanded_torque_moves_arm_like_the_model_realtime(realtime_rig):
    q0 = (1.0, 1.3)
    volts, tau = _da_for(TAU)
    sm = SignalMap()
    with realtime_rig.backend() as be:
        for _ in range(TRIALS):  # a loaded machine may stall the test loop past the watchdog
            first, last, t_cmd, tripped = _realtime_motion(be, q0, volts)
            if not tripped:
                break
    assert not tripped, "the test loop kept stalling past the 50 ms watchdog"
    m0 = sm.ad_to_physical(first.volts)
    m1 = sm.ad_to_physical(last.volts)
    q_start = np.array([m0.q1, m0.q2])
    got = np.array([m1.q1, m1.q2]) - q_start
    # the torque acted from the first command's arrival (between the first sample and t_cmd)
    # until the last sample
    longest = integrate_arm(tuple(q_start), tau, last.hw_time_s - first.hw_time_s)[:2] - q_start
    shortest = integrate_arm(tuple(q_start), tau, last.hw_time_s - t_cmd)[:2] - q_start
    assert abs(longest[0]) > 0.2
    assert np.sign(got[0]) == np.sign(longest[0])
    # sensor gains a few % off (seeded), 12-bit pots
    lo = np.minimum(shortest, longest)
    hi = np.maximum(shortest, longest)
    slack = 0.06 * np.abs(longest) + 0.005
    assert np.all(got >= lo - slack) and np.all(got <= hi + slack), (got, shortest, longest)


@pytest.mark.parametrize("depth", [1e-3, 2e-4])
@pytest.mark.realtime
def test_pressing_on_the_wall_gives_force_of_right_sign_and_size(realtime_rig, depth):
    q = ik(depth, -0.21)
    q32 = (f32(q[0]), f32(q[1]))
    pen = task_x(*q32)[0]  # x1 > 0: inside the wall
    sm = SignalMap()
    with realtime_rig.backend() as be:
        _fresh(be)
        be.maintenance("reset_plant", q1=q32[0], q2=q32[1])
        be.maintenance("hold_joint", joint=0, angle=q32[0])
        be.maintenance("hold_joint", joint=1, angle=q32[1])
        forces = []
        t_next = time.perf_counter()
        for _ in range(200):
            s = _cycle(be, None)
            forces.append(sm.ad_to_physical(s.volts).F1)
            t_next = _pace(t_next)
        true = be.maintenance("read_true")
        # and just outside the wall: no force at all
        qo = ik(-depth, -0.21)
        be.maintenance("hold_joint", joint=0, angle=qo[0])
        be.maintenance("hold_joint", joint=1, angle=qo[1])
        outside = be.maintenance("read_true")
        be.maintenance("release")
    assert pen == pytest.approx(depth, rel=1e-3)
    assert true["F1"] == pytest.approx(-K_WALL * pen, rel=1e-3)  # F1 = -k x1 (held: x1_dot = 0)
    measured = float(np.mean(forces[100:]))
    assert measured < 0.0  # pushing on the wall reads negative (F_d = -3 N convention)
    # the gauge: +-10 % unrepeatability per contact, a few % gain error, offset, noise
    assert measured == pytest.approx(-K_WALL * pen, rel=0.16, abs=0.3)
    assert outside["F1"] == 0.0


def _watchdog_trial(be, volts):
    """Command ``volts`` for 100 cycles at ~1 kHz, then keep sampling without commanding.

    Returns ``(t_last_sample, t_ping, da_before, samples)``, or a string saying why this trial
    cannot tell (this process, not the rig, was descheduled at the wrong moment: past the
    watchdog while commanding, before reading the DA back, or for so long that no two samples
    bracket the trip closely); the caller then tries again. Rig times only, no wall clock."""
    _fresh(be)
    be.maintenance("hold_joint", joint=0, angle=1.0)  # keep the arm where it is
    be.maintenance("hold_joint", joint=1, angle=1.3)
    t_next = time.perf_counter()
    for _ in range(100):
        s = _cycle(be, volts)
        if s.status.watchdog_tripped:
            return "the test loop stalled past the watchdog while commanding"
        t_next = _pace(t_next)
    t_last_sample = s.hw_time_s  # the last DA_COMMAND answered this sample
    t_ping = be.maintenance("ping")["value"]  # rig time after that DA_COMMAND arrived
    da_before = be.maintenance("read_da")["volts"]
    t_read = be.maintenance("ping")["value"]  # rig time after that read
    samples = []
    for _ in range(150):  # keep sampling, stop commanding
        samples.append(_cycle(be, None))
        t_next = _pace(t_next)
    if t_read >= t_last_sample + WATCHDOG_S:
        return "the DA read-back came after the watchdog could have tripped"
    healthy = [x.hw_time_s for x in samples if not x.status.watchdog_tripped]
    tripped = [x.hw_time_s for x in samples if x.status.watchdog_tripped]
    if tripped and min(tripped) - max(healthy, default=t_read) >= 0.02:
        return "no two samples within 20 ms around the trip"
    return t_last_sample, t_ping, da_before, samples


@pytest.mark.realtime
def test_watchdog_zeroes_outputs_and_sets_flag_realtime(realtime_rig):
    volts, _ = _da_for(np.array([0.2, 0.05]))
    with realtime_rig.backend() as be:
        for _ in range(TRIALS):
            trial = _watchdog_trial(be, volts)
            if not isinstance(trial, str):
                break
        assert not isinstance(trial, str), f"{TRIALS} trials, none conclusive; last: {trial}"
        t_last_sample, t_ping, da_before, samples = trial
        da_after = be.maintenance("read_da")["volts"]
        true = be.maintenance("read_true")
        # latched until re-armed: a plain command is refused ...
        _cycle(be, volts)
        refused = be.maintenance("read_da")["volts"]
        latched = _cycle(be, None).status.watchdog_tripped
        # ... the maintenance re-arm clears it, and the next command is applied (read back
        # before the watchdog could trip again, by the rig's clock; else once more)
        for _ in range(TRIALS):
            be.maintenance("rearm_watchdog")
            s = _cycle(be, volts)
            applied = be.maintenance("read_da")["volts"]
            if be.maintenance("ping")["value"] < s.hw_time_s + WATCHDOG_S:
                break
        be.zero_outputs()
        be.maintenance("release")
    assert da_before == pytest.approx(volts, abs=0.005)
    timeout = WATCHDOG_S
    tripped = [x.hw_time_s for x in samples if x.status.watchdog_tripped]
    healthy = [x.hw_time_s for x in samples if not x.status.watchdog_tripped]
    assert tripped, "the watchdog never tripped"
    # the DA_COMMAND reached the rig between t_last_sample and t_ping; the trip is due strictly
    # after the timeout (within one 0.1 ms plant step), and no sample after that is healthy: the
    # outputs are 0 V by the first sample after timeout + one control period (stricter, in fact)
    # (t_ping is a float32 in the MAINT_REPLY: a few us of rounding after a minute of rig time)
    trip_due = t_ping + timeout + 1e-4 + 1e-4
    last_ok = max(healthy, default=t_last_sample)
    assert last_ok <= trip_due, (last_ok, trip_due)
    assert all(t > last_ok for t in tripped)  # latched once set
    assert min(tripped) > t_last_sample + timeout  # not early
    assert da_after == [0.0, 0.0]
    assert true["tau1"] == 0.0 and true["tau2"] == 0.0
    assert refused == [0.0, 0.0] and latched
    assert applied == pytest.approx(volts, abs=0.005)


def test_watchdog_lockstep_is_exact(lockstep_rig):
    volts, _ = _da_for(np.array([0.2, 0.05]))
    with lockstep_rig.backend() as be:
        _fresh(be)
        be.maintenance("hold_joint", joint=0, angle=1.0)
        be.maintenance("hold_joint", joint=1, angle=1.3)
        for _ in range(20):
            s = _cycle(be, volts)
        t_last = s.hw_time_s
        after = [_cycle(be, None) for _ in range(60)]
        da = be.maintenance("read_da")["volts"]
        be.maintenance("release")
    flags = {round((x.hw_time_s - t_last) * 1e3): x.status.watchdog_tripped for x in after}
    assert not flags[50]  # exactly the timeout without a command: still armed
    assert flags[51]  # one period later: outputs 0 V, flag set
    assert all(flags[k] for k in range(51, 61))
    assert da == [0.0, 0.0]


def _lockstep_run(be, n: int = 200) -> list[tuple[tuple[int, ...], float, int]]:
    out = []
    for k in range(n):
        volts = SignalMap().torque_to_da([0.25 * math.sin(k / 20), 0.05 * math.cos(k / 30)])
        s = _cycle(be, volts)
        out.append((tuple(int(c) for c in s.codes), s.hw_time_s, s.status.flags))
    return out


def test_lockstep_same_seed_bit_identical(lockstep_rig, tmp_path):
    cfg = tmp_path / "rig.toml"
    cfg.write_text(FRICTIONLESS)
    transport = lockstep_rig.carrier.transport
    runs = []
    for i in range(2):
        carrier = make_carrier(transport, f"det{os.getpid()}x{i}")
        with (
            virtual_hw(carrier, "--mode", "lockstep", "--seed", "42") as rp,
            rp.backend() as be,
        ):
            runs.append(_lockstep_run(be))
    assert runs[0] == runs[1]
    # and the same as the in-process virtual rig (the sim backend) with that seed
    with load_backend("sim", seed=42) as sim:  # it opens with a step-0 sample as can does
        assert _lockstep_run(sim) == runs[0]
    codes = np.array([r[0] for r in runs[0]])
    assert np.ptp(codes[:, 1]) > 10  # the arm moved: not a trivially constant record


def _barrier(bus: can.BusABC, tag: int) -> None:
    """Return once the rig has handled every frame sent on ``bus`` so far: a PING sent on that
    same bus (one sender's frames arrive in order) and its reply (no wall-clock waits)."""
    bus.send(p.encode(p.MaintenanceRequest(p.MaintOp.PING, 0, 0.0, tag)))
    deadline = time.monotonic() + PATIENCE_S
    while time.monotonic() < deadline:
        m = bus.recv(0.5)
        if m is None:
            continue
        try:
            f = p.decode(m)
        except p.ProtocolError:
            continue  # our own random frames looped back (udp_multicast)
        if type(f) is p.MaintenanceReply and f.tag == tag and f.op == p.MaintOp.PING:
            return
    raise AssertionError(f"the rig did not answer PING {tag} within {PATIENCE_S} s")


def test_random_frames_are_counted_and_survived(lockstep_rig):
    rng = random.Random(1234)
    frames = []
    for _ in range(10_000):
        ext = rng.random() < 0.1
        ident = rng.getrandbits(29 if ext else 11)
        n = rng.randint(0, 8)
        data = bytes(rng.getrandbits(8) for _ in range(n))
        frames.append(can.Message(arbitration_id=ident, is_extended_id=ext, data=data, dlc=n))
    # over udp_multicast the rig's socket filter drops the ids the rig sends (they never reach
    # it, like its own looped-back frames); it reads, and counts as errors, all the others
    filtered = lockstep_rig.carrier.transport == "udp_multicast"
    rejected = 0
    for m in frames:
        if filtered and not m.is_extended_id and m.arbitration_id in p.RIG_TO_LOOP_IDS:
            continue
        try:
            p.decode(m)
        except p.ProtocolError:
            rejected += 1
    with lockstep_rig.backend() as be:
        _fresh(be)
        before = _cycle(be, None).status.rx_errors
        bus = lockstep_rig.carrier.raw_bus()
        try:
            for i, m in enumerate(frames):
                bus.send(m)
                if i % 50 == 49:  # never more than 50 frames queued: no socket buffer overrun
                    _barrier(bus, tag=i % 15 + 1)
                    # SAMPLE_META counts modulo 64: a sample per 50 frames keeps the total
                    s = None
                    for _ in range(5):
                        be.request_sample(0.0)
                        s = be.read_sample(2.0)
                        if s is not None:
                            break
                    assert s is not None, f"the rig stopped answering:\n{lockstep_rig.log[-3000:]}"
        finally:
            bus.shutdown()
        _fresh(be)
        last = _cycle(be, None).status
        after = last.rx_errors
    counted = after - before
    assert rejected > 9000
    tail = lockstep_rig.log[-3000:]
    assert counted >= rejected, (counted, rejected, tail)  # paced by _barrier: nothing is lost
    assert counted <= len(frames) + 10, (counted, tail)
    assert "Traceback" not in lockstep_rig.log


def test_sigterm_and_sigint_stop_cleanly():
    for sig in (signal.SIGTERM, signal.SIGINT):
        carrier = make_carrier("udp_multicast", "sig")
        with virtual_hw(carrier) as rp:
            with rp.backend() as be:
                _cycle(be, SignalMap().torque_to_da([0.1, 0.0]))
            rp.proc.send_signal(sig)
            rc = rp.proc.wait(10)
        assert rc == 0, rp.log
        assert "outputs 0 V" in rp.log and "stopped cleanly" in rp.log


def test_bad_config_is_refused_naming_the_key(tmp_path):
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[wall]\nstiffness = 1e9\n")
    r = subprocess.run(
        [sys.executable, "-m", "virtual_hw", "--virtual-config", str(cfg)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2
    assert "wall.stiffness" in r.stderr
