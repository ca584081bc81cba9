"""The planar 2R arm's parameters and the compliance frame of its task space (Lanzon 1997,
Chapter 2 and Appendix D), and the pose that puts the tool at a task point: without Pinocchio,
for what only needs the geometry (the live view's scene, the log writer, ``rig run``'s start-up
checks). :mod:`rig.control.model` builds the nominal model from them.
Lengths in m, masses in kg, inertias in kg m^2, angles in rad."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["ArmParameters", "ComplianceFrame", "pose_for_task_point"]


@dataclass(frozen=True)
class ArmParameters:
    """Link parameters of the planar 2R arm (Appendix D.1 ``Robot Parameters``).

    m1, m2 [kg] link masses; l1, l2 [m] link lengths; lc1, lc2 [m] distance from each joint to its
    link's centre of mass; I1, I2 [kg m^2] each link's moment of inertia about the vertical axis
    through its centre of mass. Defaults are Appendix D's lumped nominal model (lc = l, I = 0).
    """

    m1: float = 0.484
    m2: float = 0.260
    l1: float = 0.30
    l2: float = 0.27
    lc1: float = 0.30
    lc2: float = 0.27
    I1: float = 0.0
    I2: float = 0.0

    def __post_init__(self) -> None:
        for name in ("m1", "m2", "l1", "l2"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} = {value!r} must be finite and > 0 (ArmParameters)")
        for name in ("lc1", "lc2", "I1", "I2"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} = {value!r} must be finite and >= 0 (ArmParameters)")

    @classmethod
    def uniform_rods(
        cls, m1: float = 0.484, m2: float = 0.260, l1: float = 0.30, l2: float = 0.27
    ) -> ArmParameters:
        """Distributed-mass arm: uniform rods, lc = l/2 and I = m l^2 / 12 about the centre."""
        return cls(
            m1=m1,
            m2=m2,
            l1=l1,
            l2=l2,
            lc1=l1 / 2,
            lc2=l2 / 2,
            I1=m1 * l1**2 / 12,
            I2=m2 * l2**2 / 12,
        )


@dataclass(frozen=True)
class ComplianceFrame:
    """Placement of the compliance frame C relative to the base frame O (Appendix D.1 constants).

    beta [rad]: rotation from C to O, anticlockwise; co [m]: the vector from C to O expressed in C.
    A base-frame point xo maps to x = co + cRo(beta) xo.
    """

    beta: float = -math.pi / 2
    co: tuple[float, float] = (-0.532, -0.210)
    rotation: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        c, s = math.cos(self.beta), math.sin(self.beta)
        rot = np.array([[c, -s], [s, c]])
        rot.setflags(write=False)
        object.__setattr__(self, "rotation", rot)
        object.__setattr__(self, "co", (float(self.co[0]), float(self.co[1])))


def pose_for_task_point(x: np.ndarray, arm: Any = None, frame: Any = None) -> np.ndarray:
    """Joint angles (q1, q2) [rad] that put the tool at x (compliance frame) [m], elbow q2 > 0.

    Inverse of Appendix D ``JointToTask``: xo = cRo^T (x - CO), then the planar 2R solution
    cos q2 = (|xo|^2 - l1^2 - l2^2) / (2 l1 l2), q1 = atan2(xo2, xo1) - atan2(l2 sin q2,
    l1 + l2 cos q2). Raises ValueError if x is out of reach.
    """
    arm = arm or ArmParameters()
    frame = frame or ComplianceFrame()
    R = np.asarray(frame.rotation)
    xo = R.T @ (np.asarray(x, dtype=float) - np.asarray(frame.co))
    d2 = float(xo @ xo)
    c2 = (d2 - arm.l1**2 - arm.l2**2) / (2 * arm.l1 * arm.l2)
    if not -1.0 <= c2 <= 1.0:
        raise ValueError(f"task point x = {x!r} m is out of the arm's reach")
    q2 = math.acos(c2)
    q1 = math.atan2(xo[1], xo[0]) - math.atan2(arm.l2 * math.sin(q2), arm.l1 + arm.l2 * c2)
    return np.array([q1, q2])
