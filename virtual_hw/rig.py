"""VirtualRig: the emulated rig in-process (plant, amps, wall, gauge, sensors, card, watchdog).

Used by the ``virtual-hw`` server process (``virtual_hw.server``) and by the in-process ``sim``
backend of ``drivers``. The API::

    rig = VirtualRig(config, seed)
    rig.apply_da(volts)           # zero-order hold of both DA outputs [V]
    rig.advance(dt_s)             # integrate the plant at its fine fixed step (>= 10 kHz)
    codes, hw_time_s, status = rig.sample()
    rig.bench(op, index, value); rig.inject_fault(kind, value); rig.clear_faults()
    rig.true_state()              # q, q_dot, x, x_dot, F_true, tau_applied, da_volts, ...

Time is an integer count of plant steps (``step_s``, default 1e-4 s), so a run is bit-for-bit
deterministic for a seed: every random draw comes from generators spawned from
``numpy.random.SeedSequence(seed)`` (sensor errors, sample noise, gauge unrepeatability, frame
faults), each used in a fixed order. Units: SI (s, rad, rad/s, N, N m, V).
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

import numpy as np

from drivers.backends.base import RigStatus
from drivers.card import code_to_volts, volts_to_code
from drivers.e2e import seal_sample_meta
from drivers.protocol import (
    HW_TIME_MODULO,
    META_COUNT_MODULO,
    FaultKind,
    MaintOp,
    MaintStatus,
    ReadTrueIndex,
    ad_sample_payload,
    sample_meta_payload,
)
from virtual_hw.card import EmulatedCard
from virtual_hw.config import VirtualRigConfig
from virtual_hw.faults import FaultState, check_channel, check_share, fault_kind
from virtual_hw.friction import KarnoppFriction
from virtual_hw.kernel import G_NEW, rig_steps
from virtual_hw.motors import Amplifiers
from virtual_hw.plant import FREE, ArmPlant, inverse_kinematics
from virtual_hw.sensors import SensorBank
from virtual_hw.wall import ComplianceFrame, GaugePlate, WallContact
from virtual_hw.watchdog import Watchdog

__all__ = ["BENCH_OPS", "START_POINT", "VirtualRig"]

#: the tool's default start point: the reference circle at t = 0 (ref_sig1, ref_sig2 of App. D) [m]
START_POINT: tuple[float, float] = (-0.07, -0.21)

#: bench/maintenance op names accepted by :meth:`VirtualRig.bench`
BENCH_OPS: dict[str, MaintOp] = {
    "hold_joint": MaintOp.HOLD_JOINT,
    "spin_joint": MaintOp.SPIN_JOINT,
    "press_gauge": MaintOp.PRESS_GAUGE,
    "release": MaintOp.RELEASE,
    "rearm_watchdog": MaintOp.REARM_WATCHDOG,
    "read_da": MaintOp.READ_DA,
    "read_true": MaintOp.READ_TRUE,
    "set_fault": MaintOp.SET_FAULT,
    "clear_faults": MaintOp.CLEAR_FAULTS,
    "reset_plant": MaintOp.RESET_PLANT,
    "ping": MaintOp.PING,
}


class _BadIndexError(ValueError):
    pass


def _op(op: str | int) -> MaintOp:
    if isinstance(op, str):
        key = op.lower().removeprefix("maintop.")
        if key in BENCH_OPS:
            return BENCH_OPS[key]
        try:
            return MaintOp[op.upper()]
        except KeyError:
            raise KeyError(f"unknown op {op!r} (known: {', '.join(BENCH_OPS)})") from None
    return MaintOp(int(op))


class VirtualRig:
    """The emulated arm rig of Chapter 5 behind a DT2801-style card (see module docstring)."""

    def __init__(self, config: VirtualRigConfig | None = None, seed: int = 0) -> None:
        cfg = config if config is not None else VirtualRigConfig()
        self.config = cfg
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
            raise ValueError(f"seed = {seed!r} must be an integer >= 0 (numpy SeedSequence)")
        self.seed = int(seed)
        r_params, r_noise, r_gauge, r_frames = (
            np.random.default_rng(s) for s in np.random.SeedSequence(self.seed).spawn(4)
        )
        #: generator for the server's frame-level faults (drop/corrupt decisions)
        self.frame_rng = r_frames
        h = cfg.plant.step_s
        self.step_s = h
        self._h_ns = round(h * 1e9)
        frame = ComplianceFrame(cfg.wall.beta, tuple(cfg.wall.co))
        q0 = cfg.plant.q0 if cfg.plant.q0 is not None else inverse_kinematics(START_POINT, frame)
        self.plant = ArmPlant(
            urdf=cfg.plant.urdf,
            friction=KarnoppFriction(
                tuple(cfg.plant.viscous),
                tuple(cfg.plant.coulomb),
                tuple(cfg.plant.stiction),
                cfg.plant.stick_velocity,
            ),
            wall=WallContact(cfg.wall.stiffness, cfg.wall.damping, cfg.wall.enabled),
            frame=frame,
            step_s=h,
            q0=tuple(q0),
        )
        self.amps = Amplifiers(cfg.motors, h)
        self.gauge = GaugePlate(
            cfg.wall.plate_frequency_hz,
            cfg.wall.plate_damping_ratio,
            h,
            cfg.wall.unrepeatability,
            cfg.wall.recontact_s,
            r_gauge,
        )
        self.sensors = SensorBank(cfg.sensors, r_params, r_noise)
        self.card = EmulatedCard(self.sensors.ad_gains)
        self.card.disconnect_rail_v = cfg.faults.disconnect_rail_v
        self.watchdog = Watchdog(cfg.watchdog.timeout_ms * 1e-3, h, cfg.watchdog.enabled)
        self.faults = FaultState()
        self.step_count = 0
        #: rig time [s] at which the configured faults begin (None: begun)
        self._faults_at: float | None = cfg.faults.start_s
        if cfg.faults.start_s == 0.0:
            self._faults_at = None
            self._apply_initial_faults()
        self._target_ns = 0
        self.press_load = 0.0  # bench load on the gauge [N], F1 sign convention
        #: DA commands waiting for their time (motors.command_delay_s): (plant step, volts)
        self._pending_da: deque[tuple[int, tuple[float, float]]] = deque()
        self._delay_steps = round(cfg.motors.command_delay_s / h)
        self._sample_step = 0
        self.commanded_volts = (0.0, 0.0)  # last accepted DA command [V]
        self.da_out = (0.0, 0.0)  # DA outputs in force [V] (0 when the watchdog tripped)
        #: set by whoever drives the rig in lockstep (server, sim backend); reported in the status
        self.lockstep = False
        #: bad frames received (counted by the server / backend); reported in the status
        self.rx_errors = 0
        #: frames refused for authority (``virtual_hw.lease``); reported in the status
        self.refused = 0

    # -- configuration of faults at start ------------------------------------------------------
    def _apply_initial_faults(self) -> None:
        fc = self.config.faults
        if fc.drop_share:
            self.inject_fault("drop", fc.drop_share)
        if fc.delay_ms:
            self.inject_fault("delay", fc.delay_ms)
        if fc.corrupt_share:
            self.inject_fault("corrupt", fc.corrupt_share)
        if fc.stuck_channel is not None:
            self.inject_fault("stuck", fc.stuck_channel)
        if fc.disconnected_channel is not None:
            self.inject_fault("disconnect", fc.disconnected_channel)
        if fc.amplifier_fault:
            self.inject_fault("amplifier", 1)
        if fc.noise_burst:
            self.inject_fault("noise_burst", fc.noise_burst_rms_v)

    # -- time ----------------------------------------------------------------------------------
    @property
    def time_s(self) -> float:
        """The rig's clock [s] (plant steps times the step)."""
        return self.step_count * self._h_ns * 1e-9

    def advance(self, dt_s: float) -> None:
        """Integrate the plant for ``dt_s`` [s] with the held DA (whole steps; the remainder is
        carried to the next call, so many small calls add up exactly)."""
        if not (math.isfinite(dt_s) and dt_s >= 0):
            raise ValueError(f"dt_s = {dt_s!r} must be finite and >= 0")
        self._target_ns += round(dt_s * 1e9)
        self._run(self._target_ns // self._h_ns - self.step_count)

    def advance_to(self, t_s: float) -> None:
        """Integrate up to rig time ``t_s`` [s] (no-op if already there)."""
        self._target_ns = max(self._target_ns, round(t_s * 1e9))
        self._run(self._target_ns // self._h_ns - self.step_count)

    def _run(self, n: int) -> None:
        wd = self.watchdog
        pending = self._pending_da
        while n > 0:
            while pending and pending[0][0] <= self.step_count:
                self._hold(pending.popleft()[1])
            k = wd.steps_to_trip(self.step_count)
            if k == 0:
                self._trip()
                continue
            m = n if k is None else min(n, k)
            if pending:
                m = min(m, pending[0][0] - self.step_count)
            self._integrate(m)
            n -= m
        while pending and pending[0][0] <= self.step_count:
            self._hold(pending.popleft()[1])
        if wd.steps_to_trip(self.step_count) == 0:
            self._trip()

    def _hold(self, volts: tuple[float, float]) -> None:
        """A delayed DA command takes effect now (unless the watchdog tripped meanwhile)."""
        if self.watchdog.tripped:
            return
        self.da_out = volts
        self.amps.set_volts(*volts)

    def _trip(self) -> None:
        self._pending_da.clear()
        self.watchdog.trip(self.step_count)
        self.da_out = (0.0, 0.0)
        self.amps.set_volts(0.0, 0.0)

    def _integrate(self, m: int) -> None:
        plant, gauge, amps = self.plant, self.gauge, self.amps
        press = self.press_load
        if plant.use_kernel:
            # the compiled kernel (virtual_hw.kernel.rig_steps): amplifiers, plant and gauge for
            # m steps in as few calls as there are new contacts (their factor is drawn here)
            x, p, a, g = plant._x, plant.kernel_parameters(), amps._a, gauge._g
            mode, tgt = plant.mode, plant.target
            mode0, mode1, tgt0, tgt1 = int(mode[0]), int(mode[1]), float(tgt[0]), float(tgt[1])
            press = float(press)
            done = 0
            while done < m:
                done += rig_steps(m - done, x, p, a, g, press, mode0, mode1, tgt0, tgt1)
                if g[G_NEW]:
                    g[G_NEW] = 0.0
                    gauge.new_contact()
            self.step_count += m
            return
        # the pure-Python reference
        step, gstep = plant._step, gauge.step
        if not amps.lagged:
            t0, t1 = amps.step()
            for _ in range(m):
                step(t0, t1)
                gstep(plant.force + press)
        else:
            astep = amps.step
            for _ in range(m):
                t0, t1 = astep()
                step(t0, t1)
                gstep(plant.force + press)
        self.step_count += m

    # -- DA ------------------------------------------------------------------------------------
    def apply_da(
        self, volts: np.ndarray | tuple[float, float], *, arm: bool = False, zero: bool = False
    ) -> bool:
        """Hold DA volts (2,) [V] (zero-order hold, quantised by the 12-bit DAC).

        ``zero`` forces 0 V whatever the volts; ``arm`` re-arms a tripped watchdog. Returns False
        if the watchdog is tripped and the command was refused (outputs stay 0 V). Raises
        ValueError on a non-finite value (never applied).
        """
        v = np.asarray(volts, dtype=float)
        if v.shape != (2,):
            raise ValueError(f"DA volts shape {v.shape} must be (2,)")
        codes = (volts_to_code(float(v[0])), volts_to_code(float(v[1])))
        return self.apply_da_codes(codes, arm=arm, zero=zero)

    def apply_da_codes(
        self, codes: tuple[int, int], *, arm: bool = False, zero: bool = False
    ) -> bool:
        """Hold the DA codes of a DA_COMMAND (see :meth:`apply_da`)."""
        volts = (0.0, 0.0) if zero else (code_to_volts(codes[0]), code_to_volts(codes[1]))
        if not self.watchdog.command(self.step_count, arm=arm):
            return False
        self.commanded_volts = volts
        if zero:
            self._pending_da.clear()
        elif self._delay_steps:
            # takes effect command_delay_s after the sample it answers (motors.command_delay_s)
            self._pending_da.append((self._sample_step + self._delay_steps, volts))
            return True
        self.da_out = volts
        self.amps.set_volts(*volts)
        return True

    def zero_outputs(self) -> None:
        """Both DA outputs to 0 V now, whatever the watchdog says (shutdown, emergency)."""
        self._pending_da.clear()
        self.commanded_volts = (0.0, 0.0)
        self.da_out = (0.0, 0.0)
        self.amps.set_volts(0.0, 0.0)

    # -- AD ------------------------------------------------------------------------------------
    def physical(self) -> tuple[float, float, float, float, float]:
        """The quantities the sensors see: gauge force [N], q1, q1_dot, q2, q2_dot."""
        q0, q1 = self.plant.q.tolist()
        v0, v1 = self.plant.v.tolist()
        return (self.gauge.reading, q0, v0, q1, v1)

    def sample(self) -> tuple[np.ndarray, float, RigStatus]:
        """AD codes (5,) of F1, q1, q1_dot, q2, q2_dot now, the rig time [s], and the status."""
        return np.array(self._sample_codes(), dtype=np.int64), self.time_s, self.status()

    def _sample_codes(self) -> list[int]:
        """The AD codes of :meth:`sample` (0..4095 each)."""
        self._sample_step = self.step_count
        if self._faults_at is not None and self.time_s >= self._faults_at:
            self._faults_at = None
            self._apply_initial_faults()
        f = self.faults
        burst = f.noise_burst_rms_v if f.burst_active(self.step_count) else 0.0
        return self.card.convert_codes(self.sensors.volts(self.physical(), burst))

    def sample_reply(self, counter: int, session: int) -> tuple[bytes, bytes]:
        """:meth:`sample` as the payloads of the reply to SAMPLE_REQUEST ``counter`` of lease
        ``session``: AD_SAMPLE, and SAMPLE_META (hw_time_us = the rig clock, counts mod 64)
        sealed with the pair's E2E CRC-8 (``drivers.e2e.seal_sample_meta``)."""
        ad = ad_sample_payload(counter & 0xF, self._sample_codes())
        n = META_COUNT_MODULO
        hw_time_us = round(self.time_s * 1e6) % HW_TIME_MODULO
        meta = sample_meta_payload(
            counter & 0xF, self.status_flags(), hw_time_us, self.rx_errors % n, self.refused % n
        )
        return ad, seal_sample_meta(ad, meta, session)

    def status(self) -> RigStatus:
        """The rig's status now (SAMPLE_META's flags and counts)."""
        return RigStatus.from_flags(self.status_flags(), self.rx_errors, self.refused)

    def status_flags(self) -> int:
        """SAMPLE_META's status byte now (:class:`drivers.protocol.StatusFlag`)."""
        f, s = self.faults, self.step_count
        return RigStatus.flags_of(
            self.watchdog.tripped, f.sensor_fault(s), f.amplifier, self.bench_mode, self.lockstep,
            f.any(s),
        )  # fmt: skip

    @property
    def bench_mode(self) -> bool:
        return self.press_load != 0.0 or any(m != FREE for m in self.plant.mode)

    # -- bench actions -------------------------------------------------------------------------
    def bench(self, op: str | int, index: int = 0, value: float = 0.0) -> float:
        """A bench / maintenance action (op name as in :data:`BENCH_OPS` or a MaintOp).

        hold_joint(index, angle rad), spin_joint(index, rate rad/s), press_gauge(load N, F1 sign
        convention: -3 = a 3 N push), release, rearm_watchdog, reset_plant(index, angle rad),
        read_da(index) [V], read_true(index: ReadTrueIndex), set_fault(index: FaultKind, value),
        clear_faults, ping [s]. Returns the reply value; raises ValueError / KeyError on a bad
        index or value.
        """
        _status, reply = self._maintenance(_op(op), int(index), float(value))
        return reply

    def maintenance(self, op: int, index: int, value: float) -> tuple[int, float]:
        """MAINT_REQUEST -> (MaintStatus, reply value); never raises on bad input."""
        try:
            mop = MaintOp(int(op))
        except ValueError:
            return int(MaintStatus.UNKNOWN_OP), 0.0
        try:
            return self._maintenance(mop, int(index), float(value))
        except (_BadIndexError, KeyError):
            return int(MaintStatus.BAD_INDEX), 0.0
        except ValueError:
            return int(MaintStatus.BAD_VALUE), 0.0
        except Exception:  # a bad request must never kill the rig
            return int(MaintStatus.FAILED), 0.0

    def _joint(self, index: int) -> int:
        if index not in (0, 1):
            raise _BadIndexError(f"index = {index} must be a joint 0|1")
        return index

    def _maintenance(self, op: MaintOp, index: int, value: float) -> tuple[int, float]:
        ok = int(MaintStatus.OK)
        if not math.isfinite(value):
            raise ValueError(f"value = {value} must be finite")
        if op == MaintOp.HOLD_JOINT:
            self.plant.hold(self._joint(index), value)
            return ok, value
        if op == MaintOp.SPIN_JOINT:
            if abs(value) > 100.0:
                raise ValueError(f"rate = {value} rad/s must satisfy |rate| <= 100")
            self.plant.spin(self._joint(index), value)
            return ok, value
        if op == MaintOp.PRESS_GAUGE:
            if abs(value) > 1000.0:
                raise ValueError(f"load = {value} N must satisfy |load| <= 1000")
            self.press_load = value
            if value != 0.0:
                self.gauge.new_contact()
            return ok, value
        if op == MaintOp.RELEASE:
            self.plant.release()
            self.press_load = 0.0
            return ok, 0.0
        if op == MaintOp.REARM_WATCHDOG:
            self.watchdog.rearm()
            return ok, 0.0
        if op == MaintOp.READ_DA:
            return ok, float(self.da_out[self._joint(index)])
        if op == MaintOp.READ_TRUE:
            return ok, self._read_true(index)
        if op == MaintOp.SET_FAULT:
            self.inject_fault(index, value)
            return ok, value
        if op == MaintOp.CLEAR_FAULTS:
            self.clear_faults()
            return ok, 0.0
        if op == MaintOp.RESET_PLANT:
            i = self._joint(index)
            q = self.plant.q.copy()
            v = self.plant.v.copy()
            q[i] = value
            v[i] = 0.0
            self.plant.reset(tuple(q), tuple(v))
            return ok, value
        if op == MaintOp.PING:
            return ok, self.time_s
        return int(MaintStatus.UNSUPPORTED), 0.0

    def _read_true(self, index: int) -> float:
        try:
            idx = ReadTrueIndex(index)
        except ValueError:
            raise _BadIndexError(f"index = {index} is not a ReadTrueIndex") from None
        p = self.plant
        return {
            ReadTrueIndex.F1: p.force + self.press_load,
            ReadTrueIndex.Q1: float(p.q[0]),
            ReadTrueIndex.Q1_DOT: float(p.v[0]),
            ReadTrueIndex.Q2: float(p.q[1]),
            ReadTrueIndex.Q2_DOT: float(p.v[1]),
            ReadTrueIndex.TAU1: float(self.amps.torque[0]),
            ReadTrueIndex.TAU2: float(self.amps.torque[1]),
        }[idx]

    # -- faults --------------------------------------------------------------------------------
    def inject_fault(self, kind: str | int, value: float) -> None:
        """Start a fault (``virtual_hw.faults``): kind name or FaultKind, value per kind."""
        k = fault_kind(kind)
        value = float(value)
        f = self.faults
        if not math.isfinite(value):
            raise ValueError(f"fault value = {value} must be finite")
        if k == FaultKind.DROP:
            f.drop_share = check_share(value)
        elif k == FaultKind.CORRUPT:
            f.corrupt_share = check_share(value)
        elif k == FaultKind.DELAY:
            if not 0.0 <= value <= 10_000.0:
                raise ValueError(f"delay = {value} ms must satisfy 0 <= delay <= 10000")
            f.delay_ms = value
        elif k == FaultKind.STUCK:
            f.stuck.add(check_channel(value))
            self.card.stuck = f.stuck
        elif k == FaultKind.DISCONNECT:
            f.disconnected.add(check_channel(value))
            self.card.disconnected = f.disconnected
        elif k == FaultKind.AMPLIFIER:
            f.amplifier = value != 0.0
            self.amps.set_fault(f.amplifier)
        elif k == FaultKind.NOISE_BURST:
            if not 0.0 <= value <= 10.0:
                raise ValueError(f"noise burst = {value} V rms must satisfy 0 <= rms <= 10")
            f.noise_burst_rms_v = value
            steps = round(self.config.faults.noise_burst_s / self.step_s)
            f.noise_burst_end_step = self.step_count + steps if value > 0 else 0

    def clear_faults(self) -> None:
        """End every injected fault."""
        self.faults = FaultState()
        self.card.stuck = self.faults.stuck
        self.card.disconnected = self.faults.disconnected
        self.amps.set_fault(False)

    # -- readback ------------------------------------------------------------------------------
    def true_state(self) -> dict[str, Any]:
        """The true state (for tests and logs): q, q_dot [rad, rad/s], x, x_dot [m, m/s,
        compliance frame], F_true (wall on tool, F1) and F_wall (incl. bench load) [N],
        F_gauge (what the gauges see) [N], tau_applied [N m], da_volts [V], t [s], stuck joints,
        watchdog state, sensors' true scaling."""
        p = self.plant
        x, xd = p.tool()
        return {
            "t": self.time_s,
            "q": p.q.copy(),
            "q_dot": p.v.copy(),
            "x": x,
            "x_dot": xd,
            "F_true": p.force,
            "F_wall": p.force + self.press_load,
            "F_gauge": self.gauge.reading,
            "gauge_factor": self.gauge.factor,
            "tau_applied": np.array(self.amps.torque),
            "da_volts": np.array(self.da_out),
            "stuck": list(p.stuck),
            "watchdog": self.watchdog.state.name,
            "true_scaling": self.sensors.true_scaling(),
        }
