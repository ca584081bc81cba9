"""Motor channels tau1, tau2: the amplifier ratio from the static torque balance on the wall.

The other joint is clamped so that the tip of the arm can reach the wall, and the motor drives
the free joint onto the wall with a torque ramped up and down (:class:`MotorRamp`). In contact
the motor torque balances the wall, ``-J(q)^T F`` (the static form of the thesis's eq. (2.5),
F = (F1, 0) the wall's force on the tip in the compliance frame), the joint's Coulomb friction,
which opposes the motion and so flips sign between the up and the down ramp, and the joint's
inertia ``H_ii q_ddot_i`` (eq. (2.1) with the other joint still). Per contact
``-(J^T F)_i = a V + c dir + b + kappa q_ddot`` (kappa = -H_ii; dir = +1 up, -1 down) is fitted by
instrumental variables: the noise-free ramp command instruments V (V also carries the damping term
below, i.e. tacho noise, which would dilute an ordinary least-squares slope), and the
potentiometer's second derivative instruments the tacho's derivative q_ddot (their noises are
independent). The inertia is fitted, not taken from the nominal model: on a soft wall the joint
turns by ~0.1 rad over a ramp and swings at each turn of the ramp, and Appendix D's point-mass arm
has 2-3 times the distributed-mass arm's H_ii, so either leaving the term out or using the nominal
H_ii reads the ratio several per cent off. The amplifier ratio of ``DA_convert``
(``V = -ratio tau``, Appendix D.1) is ``-1/a`` averaged over contacts.

F1 and q come from the calibrated gauge and potentiometers and J from
:class:`rig.control.model.NominalArm`; velocity feedback from the calibrated tacho damps the
lightly-damped contact (a damping torque ``-c q_dot``, zero at rest, so it does not bias the
static balance). Because every contact draws a new gauge factor (Chapter 5.3: within +-10 %),
the ratio is only as good as ``unrepeatability / sqrt(contacts)``: the result states that
uncertainty.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Annotated

import numpy as np
from pydantic import Field

from calibration.errors import ProcedureError
from calibration.fitting import LinearFit, Tolerance, average, check, repeatability
from calibration.procedures.base import Context, Procedure, SignalResult
from calibration.procedures.constants import AD_CHANNELS, DA_CHANNELS, NOMINAL
from calibration.procedures.params import NonNegative, Positive
from calibration.procedures.steps import RELEASE, AveragedReading, Point, Step, hold

#: per motor: clamp angle of the other joint [rad], tau_lo, tau_hi [N m], damping [N m s/rad],
#: ramp time [s]. Joint 2 clamped at 0.5 rad: link 1 reaches the wall with a lever of ~0.15 m;
#: joint 1 clamped at 1.25 rad: link 2 reaches it with a lever of ~0.11 m. The damping gives the
#: contact about critical damping for the default wall, 1e3 N/m since issue 11 (it was 6.0 and
#: 1.0 N m s/rad for 1e4 N/m, now virtual_hw/rig_stiff_wall.toml: critical damping goes with
#: sqrt(k), and on the 1e3 N/m wall those values read the ratios 5-8 % off and bowed); motor 2's
#: 0.45 was chosen from 0.32 / 0.45 / 0.6 on the off-nominal rig, seed 1 (+1.9 % / +0.4 % /
#: +1.8 % of ratio error against a 0.8 % 1-sigma). Link 1 drives the whole arm onto the wall: its
#: ramps are longer, so that what is left of the contact's oscillation averages out.
MOTOR_DEFAULTS: dict[int, tuple[float, float, float, float, float]] = {
    1: (0.5, 0.5, 2.0, 2.0, 0.6),
    2: (1.25, 0.25, 1.0, 0.45, 0.3),
}
#: fewest points of a fit (the contact-averaged bins of the ramps)
MIN_POINTS = 4
#: Savitzky-Golay windows [samples] of the joint acceleration from the tacho (the regressor of
#: the inertia term) and from the potentiometer (its instrument); 21 and 41 ms at 1 kHz
ACCEL_WINDOW = 21
ACCEL_INSTRUMENT_WINDOW = 41


@dataclass(frozen=True)
class MotorRamp:
    """DA drive of a motor step: approach, then a torque ramp up and down, with damping.

    The commanded torque of the free joint is ``push * tau(t) - damping * q_dot`` (q_dot from the
    tacho through ``tacho`` = (channel, gain, offset)), sent as ``V = -ratio * torque`` on DA
    ``channel`` (``DA_convert`` with the current ratio). tau(t) rises from 0 to ``tau_lo`` over
    ``approach_s`` (the tip creeps onto the wall), ramps linearly to ``tau_hi`` over ``ramp_s``
    and back to ``tau_lo`` over ``ramp_s``. Units: N m, s, V, N m s/rad.
    """

    channel: int
    push: float
    ratio: float
    tau_lo: float
    tau_hi: float
    approach_s: float
    ramp_s: float
    damping: float
    tacho: tuple[int, float, float]

    @property
    def duration_s(self) -> float:
        return self.approach_s + 2 * self.ramp_s

    def torque(self, t: float) -> tuple[float, int, float]:
        """(tau(t) [N m], direction +1 up / -1 down / 0 approach, fraction of the current ramp)."""
        if t < self.approach_s:
            return self.tau_lo * min(1.0, t / (0.5 * self.approach_s)), 0, 0.0
        u = (t - self.approach_s) / self.ramp_s
        if u < 1.0:
            return self.tau_lo + (self.tau_hi - self.tau_lo) * u, 1, u
        u = min(u - 1.0, 1.0)
        return self.tau_hi - (self.tau_hi - self.tau_lo) * u, -1, u

    def __call__(self, t: float, volts: np.ndarray | None) -> tuple[float, float]:
        tau, _, _ = self.torque(t)
        qd = 0.0
        if volts is not None:
            ch, g, o = self.tacho
            qd = g * float(volts[ch]) + o
        v = -self.ratio * (self.push * tau - self.damping * qd)
        v = max(-9.99, min(9.99, v))
        return (v, 0.0) if self.channel == 0 else (0.0, v)


@dataclass
class MotorProcedure(Procedure):
    """Motor channel ``motor`` (1|2): the amplifier ratio [V/Nm] from the static torque balance.

    The other joint is clamped at ``clamp_angle`` [rad]; for each of ``contacts`` contacts the
    free joint is set ``gap`` [rad] short of the angle where the tip touches the wall (from the
    nominal geometry), let go, and driven by a :class:`MotorRamp` between ``tau_lo`` and
    ``tau_hi`` [N m] (nominal torque) with velocity damping ``damping`` [N m s/rad]. The samples
    of each ramp (after ``skip`` of each ramp's start, where the joint turns round) give
    ``tau = a V + c dir + b``; the ratio is ``-1 / mean(a)`` and its uncertainty the spread of
    the contacts' slopes over sqrt(contacts) - the gauge's unrepeatability over the contacts.
    Unset parameters take the motor's :data:`MOTOR_DEFAULTS`.
    """

    motor: int = 1
    clamp_angle: float | None = None
    tau_lo: Positive | None = None
    tau_hi: Positive | None = None
    damping: NonNegative | None = None
    #: at least two: the fit is the mean over the contacts
    contacts: Annotated[int, Field(ge=2)] = 60
    gap: NonNegative = 0.01
    quiet_s: NonNegative = 0.105
    approach_s: Positive = 0.2
    ramp_s: Positive | None = None
    skip: Annotated[float, Field(ge=0, lt=1)] = 0.1
    bins: Annotated[int, Field(ge=MIN_POINTS)] = 6
    tolerance: Tolerance = field(
        default_factory=lambda: Tolerance(
            max_nonlinearity=0.03,
            max_gain_rel_stderr=0.02,
            max_repeatability=0.25,
            gain_range=(0.5, 2.0),
            min_points=MIN_POINTS,
        )
    )

    def __post_init__(self) -> None:
        if self.motor not in (1, 2):
            raise ValueError(f"motor = {self.motor!r} must be 1 or 2")
        self.signal = f"tau{self.motor}"
        self.title = f"Motor {self.motor} amplifier (DA channel {self.motor - 1})"
        self.needs = ("F1", "q1", "q2", f"q{self.motor}_dot")
        d = MOTOR_DEFAULTS[self.motor]
        if self.clamp_angle is None:
            self.clamp_angle = d[0]
        if self.tau_lo is None:
            self.tau_lo = d[1]
        if self.tau_hi is None:
            self.tau_hi = d[2]
        if self.damping is None:
            self.damping = d[3]
        if self.ramp_s is None:
            self.ramp_s = d[4]
        if not self.tau_lo < self.tau_hi:
            raise ValueError(
                f"{self.signal}.tau_lo = {self.tau_lo:g} must be < {self.signal}.tau_hi = "
                f"{self.tau_hi:g} N m"
            )

    def method_text(self) -> str:
        return f"{self.contacts} contacts, torque ramps on the wall, tau = -J^T F + H_ii q_ddot"

    def contact_angle(self, ctx: Context) -> tuple[float, float]:
        """(angle [rad] of the free joint at which the tip touches the wall x1 = 0, sign of the
        torque that pushes the tip into the wall), from the nominal geometry (``JointToTask``);
        of the crossings, the one with the largest lever |dx1/dq| away from q2 = 0, pi."""
        arm = ctx.arm
        free = self.motor - 1
        clamp = float(self.clamp_angle)
        best: tuple[float, float] | None = None
        for a in _wall_crossings(arm, free, clamp):
            q = _joint_angles(free, a, clamp)
            if abs(math.sin(q[1])) < 0.2:
                continue
            lever = float(arm.jacobian(q)[0, free])
            if best is None or abs(lever) > abs(best[1]):
                best = (a, lever)
        if best is None:
            raise ProcedureError(
                f"with joint {2 - free} clamped at {clamp:.3f} rad the tip cannot reach the wall "
                "x1 = 0 (choose another clamp angle)"
            )
        return best[0], 1.0 if best[1] > 0 else -1.0

    def ramp(self, ctx: Context, push: float) -> MotorRamp:
        """The drive of every contact, with the current ratio and tacho scaling."""
        tacho = f"q{self.motor}_dot"
        return MotorRamp(
            channel=DA_CHANNELS[self.signal],
            push=push,
            ratio=ctx.gains[self.signal],
            tau_lo=float(self.tau_lo),
            tau_hi=float(self.tau_hi),
            approach_s=self.approach_s,
            ramp_s=self.ramp_s,
            damping=float(self.damping),
            tacho=(AD_CHANNELS[tacho], ctx.gains[tacho], ctx.offsets[tacho]),
        )

    def steps(self, ctx: Context) -> list[Step]:
        free = self.motor - 1
        contact, push = self.contact_angle(ctx)
        start = contact - push * self.gap
        drive = self.ramp(ctx, push)
        steps: list[Step] = []
        for k in range(self.contacts):
            steps += self._contact(k, start, drive)
        steps.append(
            Step(
                self.signal,
                "Outputs to 0 V; unclamp the arm.",
                0.0,
                actions=(hold(free, start), RELEASE),
                samples=1,
                record=False,
            )
        )
        return steps

    def _contact(self, k: int, start: float, drive: MotorRamp) -> list[Step]:
        """Contact ``k``: set the free joint at ``start`` (outputs 0 V), then let go and drive."""
        free = self.motor - 1
        other = 1 - free
        clamp = float(self.clamp_angle)
        return [
            Step(
                self.signal,
                f"Clamp joint {other + 1} at {self.clamp_angle:.3f} rad; set joint {free + 1} "
                f"at {start:.3f} rad, just short of the wall (outputs 0 V).",
                0.0,
                actions=(RELEASE, hold(free, start), hold(other, clamp)),
                settle_s=self.quiet_s,
                samples=1,
                record=False,
            ),
            Step(
                self.signal,
                f"Let go of joint {free + 1}: motor {self.motor} pushes the tip onto the wall "
                f"and ramps {self.tau_lo:g} -> {self.tau_hi:g} -> {self.tau_lo:g} N m "
                f"(contact {k + 1} of {self.contacts}); keep clear.",
                float(self.tau_hi),
                actions=(RELEASE, hold(other, clamp)),
                settle_s=0.0,
                samples=round(drive.duration_s / 1e-3),
                tag="contact",
                drive=drive,
            ),
        ]

    def cost_s(self, ctx: Context | None = None) -> float:
        return self.contacts * (self.quiet_s + self.approach_s + 2 * self.ramp_s)

    def point(self, step: Step, m: AveragedReading, ctx: Context, value: float) -> Point:
        if not step.record or step.drive is None:
            return Point(step, 0.0, 0.0)
        drive = step.drive
        F1 = np.asarray(ctx.physical("F1", m.volts[:, AD_CHANNELS["F1"]]))
        tau = self._balance_torque(m, ctx, F1)
        V = m.da[:, drive.channel]
        t = m.drive_t if m.drive_t is not None else np.arange(len(V)) * 1e-3
        phases = [drive.torque(float(tt)) for tt in t]
        dirs = np.array([p[1] for p in phases], dtype=float)
        frac = np.array([p[2] for p in phases])
        use = (dirs != 0) & (frac >= self.skip)
        if use.sum() < 10:
            raise ProcedureError(f"{self.signal}: too few samples on the ramps")
        if np.max(np.abs(F1[use])) < 0.5 or np.min(np.abs(F1[use])) < 0.2:
            return Point(step, 0.0, 0.0, 0.0, (("contact_lost", 1.0),))
        # Instrumental variables: V holds the damping term, i.e. the tacho's noise, which the
        # arm's inertia filters out of the contact force; ordinary least squares on V would
        # dilute the slope. The noise-free ramp command is the instrument. The inertia term
        # kappa q_ddot (kappa = -H_ii) is linear in kappa: (a, c, b) = theta0 - kappa theta1, so
        # the contact keeps both and :meth:`fit` sets the one kappa of all contacts (one
        # contact's own kappa, instrumented by the potentiometer, is too noisy to use alone).
        ramp = np.array([-drive.ratio * drive.push * p[0] for p in phases])
        qdd, qdd_instrument = self._acceleration(m, ctx)
        ones = np.ones(int(use.sum()))
        X = np.column_stack([V[use], dirs[use], ones])
        Z = np.column_stack([ramp[use], dirs[use], ones])
        ZX = Z.T @ X
        a0, c0, b0 = (float(v) for v in np.linalg.solve(ZX, Z.T @ tau[use]))
        a1, c1, b1 = (float(v) for v in np.linalg.solve(ZX, Z.T @ qdd[use]))
        X4 = np.column_stack([X, qdd[use]])
        Z4 = np.column_stack([Z, qdd_instrument[use]])
        kappa = float(np.linalg.solve(Z4.T @ X4, Z4.T @ tau[use])[3])
        vu, y0 = V[use], tau[use] - c0 * dirs[use]
        dy = qdd[use] - c1 * dirs[use]  # y(kappa) = y0 - kappa dy
        series = self._binned(vu, y0, ramp[use])
        dy_bins = self._binned(vu, dy, ramp[use])
        return Point(
            step,
            float(vu.mean()),
            float(y0.mean()),
            0.0,
            (
                ("a0", a0),
                ("c0", c0),
                ("b0", b0),
                ("a1", a1),
                ("c1", c1),
                ("b1", b1),
                ("kappa", kappa),
                ("F1_max", float(F1.min())),
                *((f"dy{j}", float(d)) for j, (_, d) in enumerate(dy_bins)),
            ),
            series,
        )

    def _acceleration(self, m: AveragedReading, ctx: Context) -> tuple[np.ndarray, np.ndarray]:
        """The free joint's acceleration q_ddot [rad/s^2] per sample, twice: the derivative of the
        calibrated tacho (Savitzky-Golay, ``ACCEL_WINDOW`` samples, the regressor) and the second
        derivative of the calibrated potentiometer (``ACCEL_INSTRUMENT_WINDOW`` samples, its
        instrument: its noise is independent of the tacho's)."""
        from scipy.signal import savgol_filter

        i = self.motor
        q = np.asarray(ctx.physical(f"q{i}", m.volts[:, AD_CHANNELS[f"q{i}"]]), dtype=float)
        qd = np.asarray(ctx.physical(f"q{i}_dot", m.volts[:, AD_CHANNELS[f"q{i}_dot"]]))
        if len(q) < ACCEL_INSTRUMENT_WINDOW:
            raise ProcedureError(f"{self.signal}: too few samples in a contact")
        dt = float(np.median(np.diff(m.t))) if len(m.t) > 1 else 1e-3
        x = savgol_filter(qd, ACCEL_WINDOW, 2, deriv=1, delta=dt)
        z = savgol_filter(q, ACCEL_INSTRUMENT_WINDOW, 3, deriv=2, delta=dt)
        return x, z

    def _balance_torque(self, m: AveragedReading, ctx: Context, F1: np.ndarray) -> np.ndarray:
        """Per sample, the motor torque that balances the wall: ``-(J(q)^T F)_i``, F = (F1, 0)."""
        i = self.motor - 1
        q1 = np.asarray(ctx.physical("q1", m.volts[:, AD_CHANNELS["q1"]]))
        q2 = np.asarray(ctx.physical("q2", m.volts[:, AD_CHANNELS["q2"]]))
        tau = np.empty(m.da.shape[0])
        for k in range(len(tau)):
            J = ctx.arm.jacobian(np.array([q1[k], q2[k]]))
            tau[k] = -J[0, i] * F1[k]
        return tau

    def _binned(self, vu: np.ndarray, yu: np.ndarray, ru: np.ndarray) -> tuple:
        """Direction-corrected (V, tau) averaged in ``bins`` bins of the ramp command (not of the
        noisy V): the (x, y) series of a contact, for plots and residuals."""
        edges = np.linspace(ru.min(), ru.max(), self.bins + 1)
        series = []
        for lo, hi in itertools.pairwise(edges):
            sel = (ru >= lo) & (ru <= hi)
            if sel.any():
                series.append((float(vu[sel].mean()), float(yu[sel].mean())))
        return tuple(series)

    def fit(self, points: Sequence[Point], ctx: Context) -> SignalResult:
        pts = [p for p in points if p.step.record]
        good = [p for p in pts if "a0" in p.info_dict()]
        lost = len(pts) - len(good)
        if len(good) < 2:
            raise ProcedureError(
                f"{self.signal}: the tip did not stay on the wall ({lost} of {len(pts)} contacts "
                "lost): check the clamp angle, the gap and the torques"
            )
        # the inertia term: the median of the contacts' own estimates (robust to a contact
        # whose acceleration barely moved), never of the wrong sign (kappa = -H_ii <= 0: an
        # estimate above 0 is the noise of a weakly excited joint, read without the term), then
        # every contact's line with it
        kappa = min(0.0, float(np.median([p.info_dict()["kappa"] for p in good])))
        contacts = [_Contact.at(p, kappa) for p in good]
        slopes = average([k.a for k in contacts])
        fit = _contact_averaged_fit(contacts, slopes.mean, slopes.sem)
        rep = repeatability([k.a for k in contacts])
        verdict = check(
            fit,
            self.tolerance,
            signal=self.signal,
            unit="N m",
            nominal_gain=-1.0 / NOMINAL[self.signal][0],
            repeat=rep,
            hint="more contacts: each contact reads the gauge within +-10 %",
        )
        if lost > 0.2 * len(pts):
            verdict.fail(
                f"{self.signal}: {lost} of {len(pts)} contacts lost (the tip left the wall, or "
                "the watchdog cut the drive because commands came late)"
            )
        out = SignalResult(
            self.signal,
            -1.0 / fit.gain,
            0.0,
            fit,
            verdict,
            pts,
            NOMINAL[self.signal],
            gain_rel_stderr=fit.gain_rel_stderr,
            repeat=rep,
            method=self.method_text(),
        )
        c = float(np.mean([k.c for k in contacts]))
        out.notes.append(
            f"joint friction seen on the ramps: +-{abs(c):.3f} N m (direction term), bias "
            f"{fit.offset:+.3f} N m; joint {self.motor} inertia "
            + (f"seen {-kappa:.4f} kg m^2" if kappa < 0 else "not resolved (read without it)")
            + f"; slopes vary by {100 * slopes.std / abs(fit.gain):.1f} % between contacts "
            "(gauge unrepeatability)"
        )
        return out


def _joint_angles(free: int, a: float, clamp: float) -> np.ndarray:
    """Both joint angles: the free joint (index ``free``) at ``a``, the other at ``clamp``."""
    return np.array([a, clamp]) if free == 0 else np.array([clamp, a])


def _wall_crossings(arm, free: int, clamp: float) -> list[float]:
    """Angles [rad] of the free joint (in -pi..pi) at which the tip crosses the wall x1 = 0:
    sign changes on a 0.5 deg grid, each refined by 60 bisections."""

    def x1(a: float) -> float:
        return float(arm.joint_to_task(_joint_angles(free, a, clamp), np.zeros(2))[0][0])

    grid = np.linspace(-math.pi, math.pi, 721)
    vals = np.array([x1(a) for a in grid])
    out: list[float] = []
    for k in range(len(grid) - 1):
        if (vals[k] < 0) == (vals[k + 1] < 0):
            continue
        lo, hi = float(grid[k]), float(grid[k + 1])
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            if (x1(lo) < 0) == (x1(mid) < 0):
                lo = mid
            else:
                hi = mid
        out.append(0.5 * (lo + hi))
    return out


@dataclass(frozen=True)
class _Contact:
    """One contact's line ``tau = a V + c dir + b`` and its binned (V, tau) series, for the
    inertia term ``kappa`` [kg m^2, -H_ii] set (:meth:`MotorProcedure.point` keeps both parts)."""

    a: float
    c: float
    b: float
    series: tuple[tuple[float, float], ...]

    @classmethod
    def at(cls, p: Point, kappa: float) -> _Contact:
        d = p.info_dict()
        series = tuple((x, y - kappa * d[f"dy{j}"]) for j, (x, y) in enumerate(p.series))
        return cls(
            d["a0"] - kappa * d["a1"], d["c0"] - kappa * d["c1"], d["b0"] - kappa * d["b1"], series
        )


def _contact_averaged_fit(contacts: Sequence[_Contact], a: float, a_sem: float) -> LinearFit:
    """The line ``tau = a V + b`` (``a`` the mean contact slope, ``b`` the mean bias) with its
    residuals at the contact-averaged bins."""
    b = float(np.mean([k.b for k in contacts]))
    nb = min(len(k.series) for k in contacts)
    xs = [float(np.mean([k.series[j][0] for k in contacts])) for j in range(nb)]
    ys = [float(np.mean([k.series[j][1] for k in contacts])) for j in range(nb)]
    res = [y - (a * x + b) for x, y in zip(xs, ys, strict=True)]
    return LinearFit(a, b, tuple(xs), tuple(ys), tuple(res), a_sem, 0.0)
