"""Potentiometers q1, q2: the joint held at known angles (a jig or protractor marks).

``q = gain V + offset`` [rad/V, rad] by least squares; refused when the residuals show
non-linearity beyond tolerance (a worn or non-linear track). On the virtual rig the scripted
operator holds the joint with ``hold_joint``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Annotated

from pydantic import Field

from calibration.fitting import Tolerance
from calibration.procedures.base import Context, Procedure, spread
from calibration.procedures.constants import PARK_ANGLE
from calibration.procedures.params import Count, NonNegative
from calibration.procedures.steps import RELEASE, Step, hold

#: fewest points (angles) of a fit
MIN_POINTS = 3


@dataclass
class PotentiometerProcedure(Procedure):
    """Potentiometer of joint ``joint`` (1|2) held at known ``angles`` [rad]: ``q = gain V +
    offset`` (the other joint parked at :data:`PARK_ANGLE`).

    Default angles: 6 points over 1.6 rad covering the experiment's workspace (Fig. 5.5(e, f): q1
    0.8-1.5 rad, q2 0.7-1.4 rad). Tolerance: residuals within 5 mrad, non-linearity within 0.5 %
    of the span (a worn or non-linear track fails), gain uncertainty 0.2 % (1 sigma).
    """

    joint: int = 1
    #: () = the default angles
    angles: Annotated[tuple[float, ...], Field(min_length=MIN_POINTS)] = ()
    samples: Count = 300
    settle_s: NonNegative = 0.02
    tolerance: Tolerance = field(
        default_factory=lambda: Tolerance(
            max_residual=0.005,
            max_nonlinearity=0.005,
            max_gain_rel_stderr=0.002,
            min_points=MIN_POINTS,
        )
    )

    def __post_init__(self) -> None:
        if self.joint not in (1, 2):
            raise ValueError(f"joint = {self.joint!r} must be 1 or 2")
        self.signal = f"q{self.joint}"
        self.title = f"Joint {self.joint} potentiometer"
        if not self.angles:
            self.angles = spread(0.4, 2.0, 6) if self.joint == 1 else spread(0.2, 1.8, 6)

    def method_text(self) -> str:
        return f"held at {len(self.angles)} known angles, least squares"

    def steps(self, ctx: Context) -> list[Step]:
        i, other = self.joint - 1, 2 - self.joint
        steps = [
            Step(
                self.signal,
                f"Hold joint {self.joint} at {a:.4f} rad ({math.degrees(a):.2f} deg) on the jig, "
                f"joint {other + 1} parked at {PARK_ANGLE:g} rad; keep still.",
                a,
                actions=((hold(other, PARK_ANGLE),) if k == 0 else ()) + (hold(i, a),),
                settle_s=self.settle_s,
                samples=self.samples,
                ask_value=True,
            )
            for k, a in enumerate(self.angles)
        ]
        steps.append(
            Step(
                self.signal,
                "Let go of the arm.",
                0.0,
                actions=(hold(i, PARK_ANGLE), RELEASE),
                settle_s=0.0,
                samples=1,
                record=False,
            )
        )
        return steps
