"""AD channel offsets: both joints held still, nothing on the wall, outputs at 0 V.

Every channel is averaged; the channels whose physical value is then known to be zero (gauge,
tachos) give their zero readings and every channel its noise. The reading is kept in the
:class:`~calibration.procedures.base.Context` as the zero point of the tacho fits.
"""

from __future__ import annotations

from dataclasses import dataclass

from calibration.procedures.base import Context, Procedure
from calibration.procedures.constants import PARK_ANGLE
from calibration.procedures.params import Count, NonNegative
from calibration.procedures.steps import RELEASE, AveragedReading, Point, Step, hold


@dataclass
class ZeroProcedure(Procedure):
    """AD channel offsets: both joints held still, nothing on the wall, DA at 0 V."""

    samples: Count = 1000
    settle_s: NonNegative = 0.3
    signal: str = "zero"
    title: str = "AD channel offsets (arm still, no contact)"

    def steps(self, ctx: Context) -> list[Step]:
        return [
            Step(
                "zero",
                "Hold both joints still (joint 1 and joint 2 at about 1 rad), nothing touching the "
                "wall; the outputs are held at 0 V.",
                0.0,
                actions=(RELEASE, hold(0, PARK_ANGLE), hold(1, PARK_ANGLE)),
                settle_s=self.settle_s,
                samples=self.samples,
                tag="zero",
            )
        ]

    def point(self, step: Step, m: AveragedReading, ctx: Context, value: float) -> Point:
        ctx.zero = m
        info = tuple((f"v{c}", float(m.mean[c])) for c in range(5)) + tuple(
            (f"noise{c}", float(m.std[c])) for c in range(5)
        )
        return Point(step, 0.0, 0.0, 0.0, info)

    def fit(self, points, ctx):  # pragma: no cover - the zero procedure has no fit of its own
        raise NotImplementedError
