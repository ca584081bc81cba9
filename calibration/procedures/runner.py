"""Running procedures with an operator: steps made true, measured, captured, fitted, reviewed."""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from calibration.errors import CalibrationAbortedError, WatchdogTrippedError
from calibration.procedures.base import Context, Procedure, SignalResult
from calibration.procedures.sampler import Sampler
from calibration.procedures.steps import AveragedReading, Point, Step
from calibration.procedures.zero import ZeroProcedure


def run_procedure(
    proc: Procedure,
    sampler: Sampler,
    operator: Any,
    ctx: Context,
    on_point: Callable[[Point, int, int], None] | None = None,
    on_step: Callable[[Procedure, int, list[Step]], None] | None = None,
) -> SignalResult | None:
    """Run ``proc``: for each step the operator makes it true (a person follows the prompt, a
    scripted operator performs the bench actions), the sampler measures, the point is captured
    (``on_point(point, k, n_steps)``); ``on_step(proc, k, steps)`` after each step, measured or
    lost (progress). Returns the fit (None for ``zero``). DA at 0 V after; cut short, the
    operator lets go of the bench actions it made (:meth:`calibration.prompts.Operator.let_go`)."""
    points: list[Point] = []
    steps = proc.steps(ctx)
    try:
        for k, step in enumerate(steps):
            sampler.set_da((0.0, 0.0))
            value = operator.prepare(step, sampler, index=k)
            try:
                m = sampler.measure(step)
            except WatchdogTrippedError as exc:
                if step.drive is None:
                    raise
                # a driven contact cut short by the watchdog is lost, not the whole procedure
                p = Point(step, 0.0, 0.0, 0.0, (("contact_lost", 1.0), ("watchdog", 1.0)))
                points.append(p)
                operator.notify(f"{proc.signal}: contact {k} lost: {exc}")
                if on_step is not None:
                    on_step(proc, k, steps)
                continue
            known = step.reference if value is None else float(value)
            p = proc.point(step, m, ctx, known)
            points.append(p)
            if on_point is not None and step.record:
                on_point(p, k, len(steps))
            if on_step is not None:
                on_step(proc, k, steps)
    except BaseException:
        # cut short (an abort, an E-STOP, a fault): no clamp or press is left on the rig, which
        # would hold it in bench mode (every run refused) with a joint free to swing
        with contextlib.suppress(Exception):
            sampler.set_da((0.0, 0.0))
            operator.let_go()
        raise
    finally:
        sampler.set_da((0.0, 0.0))
    if isinstance(proc, ZeroProcedure):
        return None
    return proc.fit(points, ctx)


@dataclass
class CalibrationReport:
    """All results of a calibration session in order, and the context they leave behind."""

    results: list[SignalResult]
    ctx: Context
    zero: AveragedReading | None = None

    @property
    def ok(self) -> bool:
        return bool(self.results) and all(r.ok for r in self.results)

    @property
    def failures(self) -> list[str]:
        return [reason for r in self.results for reason in r.verdict.reasons]

    def result(self, signal: str) -> SignalResult:
        for r in self.results:
            if r.signal == signal:
                return r
        raise KeyError(signal)


def calibrate(
    procedures: Sequence[Procedure],
    sampler: Sampler,
    operator: Any,
    ctx: Context | None = None,
    on_result: Callable[[SignalResult], None] | None = None,
    on_point: Callable[[Point, int, int], None] | None = None,
    on_step: Callable[[Procedure, int, list[Step]], None] | None = None,
) -> CalibrationReport:
    """Run every procedure in order; each accepted result updates ``ctx`` for the ones after.

    The operator reviews each result (``review`` returns ``"accept"``, ``"redo"`` or ``"abort"``).
    A result that fails its tolerance is kept in the report (and nothing is written); the
    procedures after it use the previous scaling of that signal.
    """
    ctx = ctx if ctx is not None else Context()
    results: list[SignalResult] = []
    for proc in procedures:
        missing = [s for s in proc.needs if s not in ctx.calibrated and s not in ctx.base]
        if missing:
            operator.notify(
                f"{proc.signal} uses {', '.join(missing)} at the nominal scaling (not calibrated)"
            )
        while True:
            operator.notify(f"--- {proc.title} ---")
            res = run_procedure(proc, sampler, operator, ctx, on_point, on_step)
            if res is None:
                break
            decision = operator.review(res)
            if decision == "redo":
                continue
            if decision == "abort":
                raise CalibrationAbortedError(f"operator aborted at {proc.signal}")
            results.append(res)
            if res.ok:
                ctx.accept(res)
            if on_result is not None:
                on_result(res)
            break
    return CalibrationReport(results, ctx, ctx.zero)
