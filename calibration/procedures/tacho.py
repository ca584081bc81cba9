"""Tacho generators q1_dot, q2_dot: rate windows against known rates or the calibrated pot.

Method ``rate``: the joint is spun at known rates (``spin_joint`` on the virtual rig). Method
``pot``: the joint moves (by hand, or spun at any rate) and the rate of each window is the
least-squares slope of the calibrated potentiometer angle against the rig's time (the
differentiated pot signal). With the zero-rate reading of the AD offsets -> gain [rad/s/V] and
offset [rad/s].
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Annotated, Literal

import numpy as np
from pydantic import Field

from calibration.errors import ProcedureError
from calibration.fitting import Tolerance
from calibration.procedures.base import Context, Procedure, SignalResult
from calibration.procedures.constants import AD_CHANNELS, PARK_ANGLE
from calibration.procedures.params import Count, NonNegative
from calibration.procedures.steps import RELEASE, AveragedReading, Point, Step, hold, spin

#: fewest points of a fit: the rates and the zero rate
MIN_POINTS = 3
#: the rates [rad/s] of a procedure: enough of them for a fit (with the zero rate)
Rates = Annotated[tuple[float, ...], Field(min_length=MIN_POINTS - 1)]


@dataclass
class TachoProcedure(Procedure):
    """Tacho generator of joint ``joint``: ``q_dot = gain V + offset``.

    ``method="rate"``: spun at the known ``rates``; ``method="pot"``: the rate of each window is
    the least-squares slope of the calibrated potentiometer angle over the rig's time. The zero
    point is the ``zero`` procedure's reading (or a held joint). Rates alternate in sign so the
    joint comes back to where it started (1.2 rad; the other joint parked).
    """

    joint: int = 1
    rates: Rates = (1.0, -1.0, 2.0, -2.0, 3.0, -3.0)
    method: Literal["rate", "pot"] = "rate"
    samples: Count = 200
    settle_s: NonNegative = 0.01
    start_angle: float = 1.2
    tolerance: Tolerance = field(
        default_factory=lambda: Tolerance(
            max_residual=0.02,
            max_nonlinearity=0.01,
            max_gain_rel_stderr=0.002,
            min_points=MIN_POINTS,
        )
    )

    def __post_init__(self) -> None:
        if self.method not in ("rate", "pot"):
            raise ValueError(f"tacho method = {self.method!r} must be 'rate' or 'pot'")
        if self.joint not in (1, 2):
            raise ValueError(f"joint = {self.joint!r} must be 1 or 2")
        self.signal = f"q{self.joint}_dot"
        self.title = f"Joint {self.joint} tacho generator"
        self.needs = (f"q{self.joint}",) if self.method == "pot" else ()

    def method_text(self) -> str:
        if self.method == "rate":
            return f"spun at {len(self.rates)} known rates + zero, least squares"
        return f"{len(self.rates)} windows vs the differentiated potentiometer + zero"

    def steps(self, ctx: Context) -> list[Step]:
        i, other = self.joint - 1, 2 - self.joint
        setup = (hold(other, PARK_ANGLE), hold(i, self.start_angle))
        steps: list[Step] = []
        if ctx.zero is None:
            steps.append(self._zero_step(setup))
            setup = ()
        for k, r in enumerate(self.rates):
            steps.append(
                Step(
                    self.signal,
                    self._window_prompt(r),
                    r,
                    actions=(setup if k == 0 else ()) + (spin(i, r),),
                    settle_s=self.settle_s,
                    samples=self.samples,
                    ask_value=self.method == "rate",
                )
            )
        steps.append(
            Step(
                self.signal,
                f"Stop joint {self.joint} and let go.",
                0.0,
                actions=(hold(i, self.start_angle), RELEASE),
                settle_s=0.0,
                samples=1,
                record=False,
            )
        )
        return steps

    def _zero_step(self, setup: tuple) -> Step:
        """The zero-rate reading, when the AD offsets did not run before."""
        return Step(
            self.signal,
            f"Hold joint {self.joint} still (zero rate).",
            0.0,
            actions=setup,
            settle_s=self.settle_s,
            samples=max(self.samples, 500),
            tag="zero",
        )

    def _window_prompt(self, rate: float) -> str:
        if self.method == "rate":
            return f"Spin joint {self.joint} at {rate:+.3f} rad/s and keep the rate steady."
        return (
            f"Move joint {self.joint} steadily at about {rate:+.1f} rad/s through the window "
            "(the rate is taken from the potentiometer)."
        )

    def point(self, step: Step, m: AveragedReading, ctx: Context, value: float) -> Point:
        ch = AD_CHANNELS[self.signal]
        if self.method == "pot" and step.tag != "zero" and step.record:
            qch = AD_CHANNELS[f"q{self.joint}"]
            q = np.asarray(ctx.physical(f"q{self.joint}", m.volts[:, qch]))
            t = m.t - m.t[0]
            if np.ptp(t) <= 0:
                raise ProcedureError("the samples carry no time stamps: cannot differentiate q")
            slope = float(np.polyfit(t, q, 1)[0])
            return Point(step, float(m.mean[ch]), slope, float(m.std[ch]), (("commanded", value),))
        return Point(step, float(m.mean[ch]), float(value), float(m.std[ch]))

    def fit(self, points: Sequence[Point], ctx: Context) -> SignalResult:
        pts = [p for p in points if p.step.record]
        if ctx.zero is not None and not any(p.step.tag == "zero" for p in pts):
            ch = AD_CHANNELS[self.signal]
            zstep = Step(self.signal, "zero rate (AD channel offsets)", 0.0, tag="zero")
            pts.insert(0, Point(zstep, float(ctx.zero.mean[ch]), 0.0, float(ctx.zero.std[ch])))
        return super().fit(pts, ctx)
