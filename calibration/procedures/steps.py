"""What a procedure is made of: operator steps, bench actions, averaged readings and points.

A :class:`Step` is an instruction for the operator (the prompt), the bench actions a scripted
operator performs instead of a person's hands, the DA volts held meanwhile (or a time-varying
:class:`Drive`), and the known physical value at that point. The sampler measures each step into
an :class:`AveragedReading`; the procedure turns that into a :class:`Point` of its fit.
Units: rad, rad/s, N, N m, V, s.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np


@dataclass(frozen=True)
class BenchAction:
    """One bench action (``IoBackend.maintenance(op, **kwargs)``), standing in for the operator's
    hands on the virtual rig: ``hold_joint`` (index 0|1, value angle rad), ``spin_joint`` (index,
    value rate rad/s), ``press_gauge`` (value F1 [N], negative = a push), ``release`` (every joint
    and the gauge)."""

    op: str
    kwargs: tuple[tuple[str, Any], ...] = ()

    @classmethod
    def make(cls, op: str, **kwargs: Any) -> BenchAction:
        return cls(op, tuple(sorted(kwargs.items())))

    def as_kwargs(self) -> dict[str, Any]:
        return dict(self.kwargs)

    def __str__(self) -> str:
        args = ", ".join(
            f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in self.kwargs
        )
        return f"{self.op}({args})"


def hold(index: int, angle: float) -> BenchAction:
    """Hold joint ``index`` (0|1) at ``angle`` [rad] (a jig, a clamp)."""
    return BenchAction.make("hold_joint", index=index, value=float(angle))


def spin(index: int, rate: float) -> BenchAction:
    """Spin joint ``index`` (0|1) at ``rate`` [rad/s]."""
    return BenchAction.make("spin_joint", index=index, value=float(rate))


def press(force: float) -> BenchAction:
    """Press the gauge with ``force`` [N] (negative = a push on the wall)."""
    return BenchAction.make("press_gauge", value=float(force))


#: let go of every joint and of the gauge
RELEASE = BenchAction.make("release")


class Drive(Protocol):
    """A time-varying DA drive of a step (e.g. the motor procedure's ``MotorRamp``):
    ``drive(t, volts)`` -> the DA volts (channel 0, 1) to send at drive time ``t`` [s], given
    the AD volts of the last sample (None before the first)."""

    def __call__(self, t: float, volts: np.ndarray | None) -> tuple[float, float]: ...


@dataclass(frozen=True)
class Step:
    """One operator step and the measurement that follows it.

    ``reference`` is the known physical value at this point (rad, rad/s, N) - or, for a motor
    step, the peak torque of its ramp; ``da`` the DA volts (channel 0, 1) held while settling and
    measuring, or ``drive`` a time-varying DA drive (then ``settle_s`` and ``samples`` cover the
    drive); ``settle_s`` [s] the time waited before averaging ``samples`` samples; ``actions``
    what a scripted operator does; ``ask_value`` whether a person should type the value actually
    set (e.g. the angle read off the protractor); ``tag`` groups points (``"zero"``, ``"load"``,
    ``"repeat"``, ``"contact"``); ``record`` false for a step that only sets the rig up.
    """

    signal: str
    prompt: str
    reference: float
    actions: tuple[BenchAction, ...] = ()
    da: tuple[float, float] = (0.0, 0.0)
    settle_s: float = 0.05
    samples: int = 200
    ask_value: bool = False
    tag: str = ""
    record: bool = True
    drive: Drive | None = field(default=None, compare=False)


@dataclass(frozen=True)
class AveragedReading:
    """The samples of one step, averaged: per AD channel ``mean`` and ``std`` (5,) [V], the block
    ``volts`` (n, 5), the rig's times ``t`` (n,) [s], the DA volts in force while the rig advanced
    to each sample ``da`` (n, 2) and, for a driven step, the drive's time of those volts
    ``drive_t``. (Not :class:`drivers.signals.Measurement`, one sample in physical units.)"""

    mean: np.ndarray
    std: np.ndarray
    volts: np.ndarray
    t: np.ndarray
    da: np.ndarray
    drive_t: np.ndarray | None = None

    @property
    def n(self) -> int:
        return int(self.volts.shape[0])


@dataclass(frozen=True)
class Point:
    """A captured calibration point: ``x`` the averaged reading [V] (a motor: the DA volts), ``y``
    the known physical value, ``x_std`` the spread of the samples behind ``x``; ``info`` named
    extra numbers; ``series`` (x, y) pairs behind the point (a motor contact's ramp)."""

    step: Step
    x: float
    y: float
    x_std: float = 0.0
    info: tuple[tuple[str, float], ...] = ()
    series: tuple[tuple[float, float], ...] = ()

    def info_dict(self) -> dict[str, float]:
        return dict(self.info)
