"""Test-only fault injection inside the control cycle (``[inject]`` of the experiment): an
exception raised in the controller, or NaN in place of the measurement, u or tau from a given
time, so the safe stop on a fault inside the loop can be shown
(tests/rig/run/test_safety_process.py).
"""

from __future__ import annotations

import math

from rig.run.experiment import ExperimentConfig

__all__ = ["FaultInjector"]


class FaultInjector:
    """Test-only fault injection (``[inject]``): an exception in the controller, a NaN."""

    def __init__(self, config: ExperimentConfig) -> None:
        inj = config.inject
        self.exc_at = inj.controller_exception_at_s
        self.nan_at = inj.nan_at_s
        self.nan_in = inj.nan_in
        self.active = self.exc_at is not None or self.nan_at is not None

    def value(self, where: str, t: float, value: float) -> float:
        """NaN in place of ``value`` at ``where`` (measurement | u | tau) from ``nan_at_s``."""
        if self.nan_at is not None and self.nan_in == where and t >= self.nan_at:
            return math.nan
        return value

    def raise_in_controller(self, t: float) -> None:
        if self.exc_at is not None and t >= self.exc_at:
            raise RuntimeError(f"injected exception inside the controller at t = {t:.4f} s")
