"""The timed control loop (docs/design.md §3): one process, one thread, one job.

Per cycle k (Appendix D.1 main program, from ``AD_convert`` of one pass to ``DA_convert`` of the
next -- the Pascal loop samples at the end of a pass and computes at the start of the next,
which is the same sequence)::

    request_sample(period)  ->  s = read_sample(timeout)          (AD_convert; hw seq + time)
    t = s.hw_time - hw_time(0), dt = s.hw_time - previous hw_time  (controller dt from hardware)
    m = SignalMap.ad_to_physical(s.volts)                          (AD_convert scaling)
    x, x_dot = NominalArm.task_state(q, q_dot)                     (JointToTask)
    x_r = ref_sig1(t), ref_sig2(t)                                 (ref_sig1/2)
    u = controller.step(t, dt, x, x_dot, (F1, 0), x_r)             (coupling, Controller 1, 2,
                                                                    theta_hat update)
    tau = NominalArm.torque(q, q_dot, u, (F1, 0))                  (u_to_tau, eq. (2.5))
    v = SignalMap.torque_to_da(tau) -> SafetySupervisor.checked_da (DA_convert, -9.99 sat)
    write_da(v)

From JointToTask to u_to_tau, every pass but the first is one compiled call
(``controller.arm_cycle``), bit for bit the same numbers as the calls one at a time; the first
pass, and a pass with faults injected between the steps, make them one at a time.

On the first sample the controller is initialised as the Pascal main program does before its
``repeat`` (``reset``, then the first pass with the nominal dt). Because t and dt come from the
rig's timestamps, lockstep (the rig advances exactly one period per request) and real time run
the same code path; only the pacing differs, and the backend chooses it (``backend.timing``).

Pacing in real time (:class:`DeadlineClock`): absolute deadlines ``t0 + k * period``; sleep
until ``spin_us`` before the deadline, then spin. A cycle that ends after the next deadline
makes the loop skip the ticks whose deadlines have passed (``timing.skipped``, the metric
``deadline_misses``) -- never a burst to catch up.

Per-cycle accounting (record group ``timing``, microseconds): ``lateness_us`` wake-up minus
deadline; ``rtt_us`` request to sample received; ``compute_us`` sample received to DA written;
``cycle_us`` wake-up to DA written; ``sample_age_us`` request to DA written, the upper bound
on the age of the sampled state when the command made from it goes out (the computation delay
that docs/design.md §9 warns about); cumulative counters ``missed`` (no sample within the
timeout), ``stale`` (frames the backend dropped as stale/repeated), ``seq_gap`` (samples lost
by sequence number), ``skipped``, ``overruns``, ``log_dropped`` (records the logger refused).

After the record, ``backend.poll()`` reads what the carrier already holds, so that the next
cycle's wait for its sample carries nothing else. Every record goes into a
:class:`rig.run.ring.RecordRing`, drained by the MCAP writer off this thread (a thread here, or
the parent process). Events (start, faults, stop) go to ``emit``.

:func:`rig.run.loop_process.run_loop` opens the backend and runs a :class:`ControlLoop` with its
real-time settings; ``python -m rig.run.loop_process SPEC.json`` is the loop as a child process
of ``rig run``.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from drivers.backends.base import BackendError, sample_contract_error
from drivers.signals import SignalMap
from rig.control.controller import AdaptiveSlidingModeController
from rig.control.kernel import ARM_CYCLE_OK
from rig.control.model import NominalArm
from rig.run.experiment import LOCKSTEP_SAMPLE_TIMEOUT_S, ExperimentConfig
from rig.run.inject import FaultInjector
from rig.run.pacing import DeadlineClock
from rig.run.record import RecordLayout, controller_internal_names, record_groups, record_layout
from rig.run.ring import RecordRing
from rig.run.safety import SafetyStop, SafetySupervisor, StopRecord
from rig.run.start_pose import place_arm

Emit = Callable[..., None]


class ControlLoop:
    """The per-cycle work and its accounting (see the module docstring)."""

    def __init__(
        self,
        config: ExperimentConfig,
        backend: Any,
        ring: RecordRing | None,
        emit: Emit,
        *,
        layout: RecordLayout | None = None,
        signal_map: Any = None,
        supervisor: SafetySupervisor | None = None,
    ) -> None:
        self.config = config
        self.backend = backend
        self.ring = ring
        self.emit = emit
        self.layout = layout or record_layout(config)
        self.signals = signal_map or SignalMap()
        self.arm = NominalArm()
        self._arm = np.array(self.arm.closed_form)  # the compiled pass's argument
        self.controller = AdaptiveSlidingModeController(config.controller)
        self.traj = config.trajectory.build()
        self.supervisor = supervisor or SafetySupervisor(config.safety, emit=emit)
        self.supervisor.note = self._event  # a fault flag not stopped on is still an event
        self.period_s = config.run.period_s
        self.duration_s = config.run.duration_s
        #: the rig advances one period per request (lockstep), whatever the loop's pacing
        self._lockstep_rig = getattr(backend, "timing", "realtime") == "lockstep"
        self.realtime = not self._lockstep_rig or config.timing.pacing == "realtime"
        self.timeout_s = config.sample_timeout_s()
        if config.backend.sample_timeout_s is None:  # the default, by the pacing
            self.timeout_s = 0.7 * self.period_s if self.realtime else LOCKSTEP_SAMPLE_TIMEOUT_S
        self.clock = DeadlineClock(self.period_s, config.timing.spin_us)
        self._stall_ns = config.safety.dead_rig_s * 1e9  # a wake-up this late: the loop stalled
        self.inject = FaultInjector(config)
        self._rec = np.full(self.layout.width, np.nan)
        idx = self.layout.index
        names = controller_internal_names(config)
        ix = [idx[f"controller.{n}"] for n in names]
        contiguous = ix == list(range(ix[0], ix[0] + len(ix)))
        self._i_ctrl = slice(ix[0], ix[0] + len(ix)) if contiguous else np.array(ix)
        self._read_internals = self.controller.internals_reader(names)
        self._group = record_groups(self.layout)
        self._first = True
        # counters
        self.cycles = 0
        self.ticks = 0
        self.missed = 0
        self.skipped = 0
        self.overruns = 0
        self.seq_gap = 0
        self.log_dropped = 0
        self.stale = 0
        self._corrupted = 0  # samples the backend dropped as failing their E2E check
        self._asked_base = 0  # lockstep requests sent again before the first cycle
        self.rejected = 0  # samples rejected as implausible (also counted in missed)
        self.refused = 0  # frames the rig refused for authority since the run began
        self._back_after = 0  # missed in a row before the sample just accepted
        self._hw0: float | None = None
        self._prev_hw: float | None = None  # the last sample the controller used [s]
        self._seen_hw: float | None = None  # the last sample received [s]
        self._prev_seq: int | None = None
        self._missing_since: int | None = None
        self._stale_at_miss = 0  # the backend's stale count when the missing began
        #: the sample read this cycle until its record is out: a stop in between records it
        self._unrecorded: Any = None
        self.t = 0.0
        self.last_status = None

    # ---- helpers -----------------------------------------------------------------------------
    def _event(self, kind: str, message: str, **data: Any) -> None:
        with contextlib.suppress(Exception):
            self.emit(kind, message, t=self.t, cycle=self.cycles, **data)

    def _put(self, rec: np.ndarray) -> None:
        if self.ring is None:
            return
        if not self.ring.put(rec, block=not self.realtime):
            self.log_dropped += 1

    def _stats(self) -> None:
        try:
            st = self.backend.stats()
        except Exception:
            return
        self.stale = int(st.get("stale", 0)) + int(st.get("repeated", 0))
        corrupted = int(st.get("e2e_failed", 0))
        if corrupted and not self._corrupted:  # dropped and asked again: no sample missed
            self._event("fault", "samples from the rig fail their E2E check (corrupted on the "
                        "link): each is dropped, never used", e2e_failed=corrupted)  # fmt: skip
        self._corrupted = corrupted
        asked = int(st.get("retransmits", 0))  # lockstep requests sent again (no reply)
        if not self.cycles:
            self._asked_base = asked  # start-up's own: not the run's
        elif asked > self._asked_base >= 0:
            self._asked_base = -1  # said once
            self._event("fault", "a sample request was sent again (no reply within the backend's "
                        "retransmit_s: a frame lost on the link, or a rig that slow); a lost "
                        "command changes the run", retransmits=asked)  # fmt: skip

    # ---- start-up ----------------------------------------------------------------------------
    def wait_first_sample(self, timeout_s: float) -> Any:
        """Poll the rig until a sample arrives (the rig may still be starting). A lockstep rig
        gets one request, waited for (:meth:`_await_sample`)."""
        deadline = time.monotonic() + timeout_s
        attempt = 0
        while time.monotonic() < deadline:
            self.supervisor.check_requests()
            if attempt == 0 or not self._lockstep_rig:
                self.backend.request_sample(self.period_s)
            s = self.backend.read_sample(min(0.25, max(self.timeout_s, 0.05)))
            attempt += 1
            if s is not None:
                why = sample_contract_error(s)
                if why is not None:
                    raise BackendError(
                        f"backend {self.config.backend.name!r}: read_sample returned {why}"
                    )
                return s
        raise SafetyStop(
            "missed",
            f"no sample from the rig within {timeout_s:g} s of start-up ({attempt} reads)",
        )

    def _await_sample(self, timeout_s: float) -> Any:
        """``read_sample(timeout_s)``; a lockstep rig's answer is waited for up to the start-up
        timeout: a new request would advance its plant once more, and the run would no longer
        be the run of a prompt rig (the backend asks again for a lost reply, which the rig
        answers without advancing)."""
        s = self.backend.read_sample(timeout_s)
        if s is None and self._lockstep_rig:
            deadline = time.monotonic() + self.config.backend.startup_timeout_s
            while s is None and time.monotonic() < deadline:
                self.supervisor.check_requests()
                s = self.backend.read_sample(0.25)
        return s

    def prepare(self) -> None:
        """Open the link, get a first sample, arm the rig (DA 0 V), optional start pose."""
        cfg = self.config
        s = self.wait_first_sample(cfg.backend.startup_timeout_s)
        self.backend.write_da(np.zeros(2))
        m = self.signals.ad_to_physical(s.volts)
        x = self.arm.task_state(m.q1, m.q2, 0.0, 0.0)[:2]
        place_arm(cfg, self.backend, x, tuple(tr(0.0)[0] for tr in self.traj), self._event)
        if s.status.watchdog_tripped or s.status.any_fault:
            try:
                self.backend.maintenance("rearm_watchdog")
            except NotImplementedError:
                pass
            except Exception as exc:
                self._event("warning", f"rearm_watchdog failed: {type(exc).__name__}: {exc}")
        # flush the pipeline: a few fresh samples so the first cycle sees the rearmed status
        # (each answered by one 0 V command: the first sample has had its own, above)
        for _ in range(3):
            self.backend.request_sample(self.period_s)
            s2 = self._await_sample(max(self.timeout_s, 0.2))
            if s2 is not None:
                s = s2
            self.backend.write_da(np.zeros(2))
        if s.status.bench_mode:
            raise SafetyStop(
                "hw_fault",
                "the rig is in bench (maintenance) mode; not running: a bench action is still on "
                "(a joint held or spun, a load on the gauge, left by a tool): release it (the "
                "maintenance op 'release'; a virtual rig: restart virtual-hw) and start again",
            )
        self.supervisor.heard_from_rig()

    # ---- the loop ----------------------------------------------------------------------------
    def run(self) -> StopRecord:
        """Run until a stop; always ends in the safe stop. Returns how it stopped."""
        sup = self.supervisor
        kind, message, data = "end", "end of run", {}
        started_ns: int | None = None
        try:
            self.prepare()
            started_ns = time.perf_counter_ns()
            self._event(
                "start",
                f"loop started: {self.config.run.rate_hz:g} Hz, "
                f"{'real time' if self.realtime else 'lockstep'}, "
                f"backend {self.config.backend.name}",
                rate_hz=self.config.run.rate_hz,
                timing="realtime" if self.realtime else "lockstep",
                sample_timeout_s=self.timeout_s,
            )
            self._say_adopted_timing()
            message = self._loop()
        except BaseException as exc:  # every way out ends in the safe stop
            kind, message, data = SafetySupervisor.classify(exc)
        data.update(
            cycles=self.cycles,
            ticks=self.ticks,
            missed=self.missed,
            skipped=self.skipped,
            seq_gap=self.seq_gap,
            log_dropped=self.log_dropped,
            rejected=self.rejected,
        )
        if started_ns is not None:  # wall time of the cycles (real-time factor in lockstep)
            data["wall_s"] = (time.perf_counter_ns() - started_ns) * 1e-9
        s, at = self._unrecorded, self.t
        if s is not None and self._hw0 is not None:
            at = float(s.hw_time_s) - self._hw0
        stop = sup.safe_stop(
            self.backend, kind, message, stop_t=at if started_ns is not None else None,
            stop_cycle=self.cycles, **data,
        )  # fmt: skip
        if s is not None:  # the sample that stopped the run, after the outputs went to 0 V
            self._record_unused(s, at, self.supervisor.consecutive_missed)
        return stop

    def _say_adopted_timing(self) -> None:
        """A rig this run connected to decides the timing unless the run names one (docs/
        design.md §3; a named one the rig does not run is refused as the backend opens): say
        so when that is not the default ``run.mode`` (the run's config.toml says what ran)."""
        ran = "lockstep" if self._lockstep_rig else "realtime"
        asked = self.config.run.mode
        if self.config.backend.connect and ran != asked:
            self._event(
                "info",
                f"this run is {ran}, the timing of the rig it connected to (no --mode named; "
                "one named is required of the rig)",
                asked=asked,
                ran=ran,
            )

    def _loop(self) -> str:
        """The cycles, each pace -> read -> update -> write -> record -> poll (Appendix D.1's main
        loop); returns the message of a normal end, raises :class:`SafetyStop` otherwise."""
        end_t = self.duration_s - 0.5 * self.period_s
        check_requests = self.supervisor.check_requests
        poll = getattr(self.backend, "poll", None) or (lambda: None)  # a duck-typed plug-in's
        self.clock.start()
        while True:
            check_requests()
            wake, lateness_us = self._pace()
            req = time.perf_counter_ns()
            s = self.read()
            if s is None:
                self._record_missed(lateness_us)
            else:
                t, dt = self._sample_time(s)
                if t >= end_t:
                    self._unrecorded = None  # the end's sample: the run has its last cycle
                    return f"end of run at t = {t:.4f} s"
                cycle = self.update(s, t, dt)
                if isinstance(cycle, str):  # implausible: treated as a missed sample
                    self._reject(s, cycle, lateness_us, t)
                else:
                    self._prev_hw, self.t = float(s.hw_time_s), t  # the controller's last sample
                    self.write(cycle[-1])
                    done = time.perf_counter_ns()
                    self._unrecorded = None  # acted on: never recorded as "read, not acted on"
                    self._record(s, t, dt, cycle, (wake, req, s.rx_time_ns, done), lateness_us)
                    self.cycles += 1
                    if self._missing_since is not None:
                        self._samples_back()
                    poll()
            if self.realtime:
                self._next_tick()

    # ---- the steps of a cycle ------------------------------------------------------------------
    def _pace(self) -> tuple[int, float]:
        """Real time: wait for this tick's deadline; returns (wake-up [ns], lateness [us])."""
        if not self.realtime:
            return time.perf_counter_ns(), math.nan
        deadline = self.clock.deadline_ns()
        wake = self.clock.wait()
        late_ns = wake - deadline
        if late_ns > self._stall_ns:  # this loop itself did not run
            raise SafetyStop("missed", f"this loop did not run for {late_ns * 1e-9:.1f} s (its "
                             "process stopped, or the machine froze): the rig's watchdog has "
                             "zeroed the outputs")  # fmt: skip
        return wake, late_ns * 1e-3

    def _next_tick(self) -> None:
        """Skip the ticks whose deadlines have passed (counted), never burst to catch up."""
        n = self.clock.advance(time.perf_counter_ns())
        if n:
            self.skipped += n
            self.overruns += 1

    def read(self) -> Any:
        """AD_convert: request the sample of this tick and wait for it (None if it is missed)."""
        self.backend.request_sample(self.period_s)
        timeout = self.timeout_s
        if not self.realtime:  # a lockstep read never outlasts dead_rig_s of silence
            timeout = min(timeout, max(1e-3, self.supervisor.silence_left_s()))
        s = self.backend.read_sample(timeout)
        if s is not None and self._seen_hw is not None and float(s.hw_time_s) == self._seen_hw:
            # the rig's clock did not move (an emulated rig pauses its time over a stall of its
            # own): nothing new of the plant, a missed sample (a clock going back: _sample_time)
            s = None
        self.ticks += 1
        sup = self.supervisor
        if s is None:
            self.missed += 1
            if self._missing_since is None:
                self._missing_since = self.cycles
                self._stats()
                self._stale_at_miss = self.stale
                self._event("fault", "missed sample", first_cycle=self.cycles)
            return None
        self._unrecorded = s
        sup.check_status(s.status, s.codes)
        refused = s.status.refused
        if refused != self.refused:
            self._foreign(refused)
        self.last_status = s.status
        return s

    def _foreign(self, refused: int) -> None:
        """The rig refused command frames that were not this loop's: log the first, stop at
        ``safety.foreign_frames_max`` (docs/design.md §4, command authority)."""
        if self.refused == 0:
            self._event(
                "fault",
                f"the rig refused {refused} command frame(s) from another sender (not this "
                "loop's lease session): foreign commands on the bus",
                refused=refused,
            )
        self.refused = refused
        self.supervisor.check_foreign(refused)

    def _sample_time(self, s: Any) -> tuple[float, float]:
        """(t, dt) [s] from the hardware's timestamps: t since the first sample, dt since the
        last one the controller used (``_loop`` commits it; a missed or rejected one between is
        spanned), the period before the first pass (Appendix D: its nominal 3.1e-3 s, then the
        mean period of every 1000 cycles; here each sample's)."""
        hw = float(s.hw_time_s)
        if self._seen_hw is not None and not hw > self._seen_hw:
            step = hw - self._seen_hw
            raise SafetyStop(
                "exception", f"hardware time did not advance: dt = {step!r} s at seq {s.seq}"
            )
        if self._hw0 is None:
            self._hw0 = hw
        if self._prev_seq is not None and s.seq > self._prev_seq + 1:
            self.seq_gap += s.seq - self._prev_seq - 1
        self._prev_seq, self._seen_hw = s.seq, hw
        return hw - self._hw0, self.period_s if self._prev_hw is None else hw - self._prev_hw

    def update(self, s: Any, t: float, dt: float) -> tuple:
        """One pass of the controller: AD_convert scaling, JointToTask, ref_sig1/2, Controller
        (eqs. (4.10)-(4.18)), u_to_tau (eq. (2.5)), DA_convert with the safety gate.

        Returns (measurement (F1, q1, q1_dot, q2, q2_dot), state (x1, x2, x1_dot, x2_dot),
        reference rows r1, r2, u (u1, u2), tau, DA volts), or why the sample was rejected as
        physically implausible (then nothing is computed or sent for it)."""
        sup, inject = self.supervisor, self.inject
        m = self.signals.ad_to_physical(s.volts)
        F1, q1, q1d, q2, q2d = m.F1, m.q1, m.q1_dot, m.q2, m.q2_dot
        if inject.active:
            F1 = inject.value("measurement", t, F1)
        sup.check_measurement(F1, q1, q1d, q2, q2d)
        why = sup.plausible_step(q1, q2, t)
        if why is not None:
            return why
        self._back_after = sup.sample_accepted()
        traj1, traj2 = self.traj
        r1, r2 = traj1(t), traj2(t)
        if self._first or inject.active:
            x, u, tau = self._control_in_steps(t, dt, q1, q2, q1d, q2d, F1, r1, r2)
        else:
            done, x1, x2, x1d, x2d, u1, u2, tau1, tau2 = self.controller.arm_cycle(
                self._arm, t, dt, q1, q2, q1d, q2d, F1, r1, r2
            )
            x, u, tau = (x1, x2, x1d, x2d), (u1, u2), (tau1, tau2)
            if done != ARM_CYCLE_OK:
                self._control_failed(x, u, (q1, q2, q1d, q2d, F1))
        da = sup.checked_da(self.signals.torque_to_da(tau))
        return (F1, q1, q1d, q2, q2d), x, r1, r2, u, tau, da

    def _control_in_steps(self, t: float, dt: float, q1, q2, q1d, q2d, F1, r1, r2) -> tuple:
        """JointToTask, Controller, u_to_tau one call each (the first pass, which initialises
        the controller as the Pascal main program does, and a pass with faults injected
        between them); the same numbers as the compiled pass (``controller.arm_cycle``)."""
        sup, inject = self.supervisor, self.inject
        x = self.arm.task_state(q1, q2, q1d, q2d)
        sup.check_finite("task-space state x, x_dot", x)
        xl, xdl = [x[0], x[1]], [x[2], x[3]]
        x_r = [r1.tolist(), r2.tolist()]
        F = (F1, 0.0)  # F2 := 0, "because NO corner" (Appendix D.1)
        if self._first:
            self.controller.reset(t, xl, xdl, x_r)
            self._first = False
        if inject.active:
            inject.raise_in_controller(t)
        u = self.controller.step(t, dt, xl, xdl, F, x_r)
        u1, u2 = u.tolist()
        if inject.active:
            u1 = inject.value("u", t, u1)
        sup.check_finite("controller output u", (u1, u2))
        tau = self.arm.torque(q1, q2, q1d, q2d, u1, u2, F1, 0.0)
        if inject.active:
            tau = (tau[0], inject.value("tau", t, tau[1]))
        return x, (u1, u2), tau

    def _control_failed(self, x: tuple, u: tuple, joint: tuple) -> None:
        """The compiled pass stopped at a check: raise what the pass in steps raises there."""
        sup = self.supervisor
        sup.check_finite("task-space state x, x_dot", x)
        sup.check_finite("controller output u", u)
        q1, q2, q1d, q2d, F1 = joint
        self.arm.torque(q1, q2, q1d, q2d, u[0], u[1], F1, 0.0)  # raises: |det J| too small
        raise SafetyStop("exception", f"the compiled control pass failed at q = {joint[:2]}")

    def write(self, da: np.ndarray) -> None:
        """DA_convert: the checked volts to the card."""
        self.backend.write_da(da)

    # ---- the per-cycle record (after the command is out) ----------------------------------------
    def _record(
        self, s: Any, t: float, dt: float, cycle: tuple, stamps: tuple, lateness_us: float
    ) -> None:
        """Pack the cycle's record by group (:func:`record_layout`) and hand it to the logger."""
        meas, x, r1, r2, u, tau, da = cycle
        wake, req, rx, done = stamps
        rec, g = self._rec, self._group
        rec.fill(math.nan)
        rec[g["cycle"]] = (self.cycles, t, 1.0)  # cycle, t, valid
        rec[g["reference"]] = (*r1.tolist(), *r2.tolist())  # REFERENCE
        rec[g["ad_volts"]] = s.volts  # AD
        rec[g["measurement"]] = meas  # AD
        rec[g["state"]] = x  # STATE
        rec[self._i_ctrl] = self._read_internals()  # CONTROLLER
        rec[g["command"]] = (*u, *tau, *da.tolist())  # COMMAND
        st = s.status
        rec[g["hw"]] = (s.seq, float(s.hw_time_s), dt, st.flags, st.rx_errors, st.refused)
        timing = (
            lateness_us,
            (rx - req) * 1e-3,  # rtt: request -> sample
            (done - rx) * 1e-3,  # compute: sample -> DA written
            (done - wake) * 1e-3,  # cycle: wake-up -> DA written
            (done - req) * 1e-3,  # sample age when the command goes out
        )
        if self.cycles % 64 == 0:
            self._stats()
        rec[g["timing"]] = (*timing, *self._counters(0))  # TIMING
        self._put(rec)

    def _record_missed(self, lateness_us: float, s: Any = None, t: float | None = None) -> None:
        """The record of a tick without a sample (valid = 0); counts toward the missed limit.
        ``s``: the sample it had, rejected as implausible (its AD volts, measurement, hw), at
        its own time ``t``; without one, the tick's nominal time after the last sample used."""
        sup = self.supervisor
        rec, g = self._rec, self._group
        rec.fill(math.nan)
        consecutive = sup.consecutive_missed + 1
        at = self.t + self.period_s * consecutive if t is None else t
        rec[g["cycle"]] = (self.cycles, at, 0.0)
        if s is not None:
            self._fill_sample(rec, s)
        nan = math.nan
        rec[g["timing"]] = (lateness_us, nan, nan, nan, nan, *self._counters(consecutive))
        self._put(rec)
        sup.on_missed(self.cycles, self._late_replies)

    def _late_replies(self) -> str | None:
        """Why samples are missing when the rig did answer, only too late for them (replies
        the backend dropped as stale since the missing began): real time not held at this
        rate, not a lost link; None when no reply came."""
        self._stats()
        late = self.stale - self._stale_at_miss
        if late <= 0:
            return None
        return (
            f"the rig answers, too late: {late} replies came after their "
            f"{self.timeout_s * 1e6:.0f} us timeout (a rig or link that slow, or real time "
            "not held at this rate)"
        )

    def _record_unused(self, s: Any, t: float, consecutive: int) -> None:
        """The record (valid = 0) of the sample that stopped the run: read, not acted on (a
        limit, a fault flag of the rig, a failure inside the pass); never raises."""
        with contextlib.suppress(Exception):
            rec, g = self._rec, self._group
            rec.fill(math.nan)
            rec[g["cycle"]] = (self.cycles, t, 0.0)
            self._fill_sample(rec, s)
            nan = math.nan
            rec[g["timing"]] = (nan, nan, nan, nan, nan, *self._counters(consecutive))
            self._put(rec)

    def _fill_sample(self, rec: np.ndarray, s: Any) -> None:
        """A sample's AD volts, measurement and hw fields into ``rec`` (dt: NaN)."""
        g = self._group
        rec[g["ad_volts"]] = s.volts
        m = self.signals.ad_to_physical(s.volts)
        rec[g["measurement"]] = (m.F1, m.q1, m.q1_dot, m.q2, m.q2_dot)
        st = s.status
        rec[g["hw"]] = (s.seq, float(s.hw_time_s), math.nan, st.flags, st.rx_errors, st.refused)

    def _samples_back(self) -> None:
        n = self._back_after
        self._event("info", f"samples back after {n} missed", consecutive=n, quiet=True)
        self._missing_since = None

    def _reject(self, s: Any, why: str, lateness_us: float, t: float) -> None:
        """An implausible sample (at ``t``): logged (the first of each run of them), counted as
        missed; the controller's time stays at the last sample it used (``_sample_time``)."""
        self.rejected += 1
        self.missed += 1
        if self._missing_since is None:
            self._missing_since = self.cycles
            self._event("fault", "implausible sample rejected", detail=why, first_cycle=self.cycles)
        self._unrecorded = None  # recorded here (a stop on the missed limit must not again)
        self._record_missed(lateness_us, s, t)

    def _counters(self, consecutive: int) -> tuple:
        """The cumulative counters of TIMING (after its five per-cycle times)."""
        return (
            self.missed,
            consecutive,
            self.stale,
            self.seq_gap,
            self.skipped,
            self.overruns,
            self.log_dropped,
        )
