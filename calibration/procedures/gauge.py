"""Strain gauge F1: the no-contact zero, known loads pressed and released, repeatability.

The offset comes from the no-contact reading; then known loads are pressed on the wall and
released, many times (``press_gauge`` on the virtual rig). The gain [N/V] is the mean of the
per-press ratios ``F / (V - V0)``: the right estimator for an unrepeatable gauge whose error is a
factor per contact (thesis Chapter 5.3, footnote 2: -3 N applied 20 times read within +-10 %).
The thesis's test itself (one load, 20 presses) gives the repeatability.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Annotated

import numpy as np
from pydantic import Field

from calibration.errors import ProcedureError
from calibration.fitting import Average, LinearFit, Tolerance, average, check, repeatability
from calibration.procedures.base import Context, Procedure, SignalResult
from calibration.procedures.constants import NOMINAL, PARK_ANGLE
from calibration.procedures.params import Count, NonNegative, Positive
from calibration.procedures.steps import RELEASE, Point, Step, hold, press

#: fewest points of a fit: the zero and the loads (averaged per load)
MIN_POINTS = 4
#: the loads [N] of a procedure: enough of them for a fit (with the zero)
Loads = Annotated[tuple[Positive, ...], Field(min_length=MIN_POINTS - 1)]


@dataclass
class GaugeProcedure(Procedure):
    """Strain gauge: the no-contact zero, known loads pressed and released, repeatability.

    ``loads`` are push magnitudes [N]; the reaction on the tip is ``F1 = -load`` (negative =
    pushing on the wall, the sign of F_d = -3 N). Each load is pressed ``repeats`` times, then
    ``repeat_load`` ``repeat_count`` times (the thesis's test: -3 N, 20 times). Offset: ``-gain
    V0`` with V0 the zero reading; gain: the mean of the per-press ratios ``F / (V - V0)``, whose
    spread gives the gain's uncertainty; the spread of the repeat-load presses, converted to N,
    is the repeatability, accepted up to 15 % (the thesis measured up to +-10 %).
    Non-linearity is judged on the load-averaged points.
    """

    loads: Loads = (2.0, 4.0, 6.0, 8.0, 10.0)
    repeats: Count = 80
    repeat_load: Positive = 3.0
    repeat_count: Annotated[int, Field(ge=0)] = 20
    samples: Count = 30
    #: wait after each press [s]: about ten time constants 1/(zeta w) of the default rig's gauge
    #: plate (20 Hz, zeta 0.38: 21 ms; it was 0.08 s for the former 100 Hz plate)
    settle_s: NonNegative = 0.2
    release_s: NonNegative = 0.02
    zero_samples: Count = 1000
    signal: str = "F1"
    title: str = "Strain gauge (contact force F1)"
    tolerance: Tolerance = field(
        default_factory=lambda: Tolerance(
            max_nonlinearity=0.03,
            max_gain_rel_stderr=0.0035,
            max_offset_stderr=0.02,
            max_repeatability=0.15,
            min_points=MIN_POINTS,
        )
    )

    def method_text(self) -> str:
        n = self.repeats * len(self.loads) + self.repeat_count
        return f"zero + {n} presses of known loads, mean of ratios"

    def _press(self, load: float, tag: str) -> list[Step]:
        return [
            Step(
                "F1",
                f"Press {load:g} N on the wall (hang the {load:g} N weight on the gauge), let go.",
                -load,
                actions=(press(-load),),
                settle_s=self.settle_s,
                samples=self.samples,
                ask_value=True,
                tag=tag,
            ),
            Step(
                "F1",
                "Remove the load.",
                0.0,
                actions=(RELEASE,),
                settle_s=self.release_s,
                samples=1,
                record=False,
            ),
        ]

    def steps(self, ctx: Context) -> list[Step]:
        steps = [
            Step(
                "F1",
                "Nothing touches the wall (no contact): zero load.",
                0.0,
                actions=(RELEASE, hold(0, PARK_ANGLE), hold(1, PARK_ANGLE)),
                settle_s=0.2,
                samples=self.zero_samples,
                tag="zero",
            )
        ]
        for _ in range(self.repeats):
            for load in self.loads:
                steps += self._press(load, "load")
        for _ in range(self.repeat_count):
            steps += self._press(self.repeat_load, "repeat")
        steps.append(
            Step("F1", "Let go of the arm.", 0.0, actions=(RELEASE,), samples=1, record=False)
        )
        return steps

    def fit(self, points: Sequence[Point], ctx: Context) -> SignalResult:
        pts = [p for p in points if p.step.record]
        zeros = [p for p in pts if p.step.tag == "zero"]
        loaded = [p for p in pts if p.step.tag != "zero"]
        if not zeros or len(loaded) < 2:
            raise ProcedureError("F1: the gauge needs its zero and at least two loaded points")
        z = zeros[0]
        v0 = z.x
        v0_sem = z.x_std / math.sqrt(max(1, z.step.samples))
        g = average(np.array([p.y / (p.x - v0) for p in loaded if abs(p.x - v0) > 1e-6]))
        fit = _load_averaged_fit(loaded, v0, v0_sem, g)
        rep_pts = [p for p in loaded if p.step.tag == "repeat"]
        rep = repeatability([fit.gain * (p.x - v0) for p in rep_pts]) if len(rep_pts) >= 2 else None
        verdict = check(
            fit,
            self.tolerance,
            signal="F1",
            unit="N",
            nominal_gain=NOMINAL["F1"][0],
            repeat=rep,
            hint="more presses: the gauge reads each contact within +-10 %",
        )
        res_ = SignalResult(
            "F1",
            fit.gain,
            fit.offset,
            fit,
            verdict,
            pts,
            NOMINAL["F1"],
            gain_rel_stderr=fit.gain_rel_stderr,
            offset_stderr=fit.offset_stderr,
            repeat=rep,
            method=self.method_text(),
        )
        res_.notes.append(
            f"per-press gain spread {100 * g.std / abs(fit.gain):.1f} % (1 sigma) over {g.n} "
            "presses"
        )
        return res_


def _load_averaged_fit(loaded: Sequence[Point], v0: float, v0_sem: float, g: Average) -> LinearFit:
    """The line ``gain = mean ratio``, ``offset = -gain V0`` with its residuals at the
    load-averaged points (what a straight line must pass through: residuals, linearity) and the
    standard errors of gain and offset."""
    gain = g.mean
    offset = -gain * v0
    by_load: dict[float, list[Point]] = {}
    for p in loaded:
        by_load.setdefault(round(p.y, 9), []).append(p)
    xs = [v0] + [float(np.mean([p.x for p in ps])) for ps in by_load.values()]
    ys = [0.0, *list(by_load.keys())]
    res = [y - (gain * x + offset) for x, y in zip(xs, ys, strict=True)]
    g_se = g.sem if g.n > 1 else 0.0
    o_se = math.hypot(gain * v0_sem, v0 * g.sem)
    return LinearFit(gain, offset, tuple(xs), tuple(ys), tuple(res), g_se, o_se)
