"""The loop's compiled pass (JointToTask -> Controller -> u_to_tau in one call,
``AdaptiveSlidingModeController.arm_cycle``) against the same pass one call at a time."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rig.control import kernel as kn
from rig.control.controller import AdaptiveSlidingModeController
from rig.control.geometry import pose_for_task_point
from rig.control.model import NominalArm
from rig.control.params import ControllerParams
from rig.run.experiment import ExperimentConfig


def _experiment_references() -> tuple:
    """The thesis experiment's reference (Appendix D's circle about the wall, as configured)."""
    return tuple(ExperimentConfig().trajectory.build())


def _pair(adaptation: str = "sum") -> tuple:
    """Two controllers in the same state (the first pass of a run done on both)."""
    p = ControllerParams(adaptation=adaptation)
    a, b = AdaptiveSlidingModeController(p), AdaptiveSlidingModeController(p)
    traj1, traj2 = _experiment_references()
    r1, r2 = traj1(0.2), traj2(0.2)
    x_r = [r1.tolist(), r2.tolist()]
    for c in (a, b):
        c.reset(0.2, [r1[0], r2[0]], [r1[1], r2[1]], x_r)
    return a, b


@pytest.mark.parametrize("adaptation", ["sum", "select"])
def test_compiled_pass_is_the_pass_in_steps_bit_for_bit(adaptation):
    """Free motion, impact and contact with adaptation: x, u, tau and the controller's whole
    state are the same floats, cycle after cycle, through a run that reaches the wall."""
    arm = NominalArm()
    A = np.array(arm.closed_form)
    in_steps, compiled = _pair(adaptation)
    traj1, traj2 = _experiment_references()
    rng = np.random.default_rng(3)
    t, in_contact = 0.2, 0
    for _ in range(1500):
        dt = float(rng.uniform(0.5e-3, 4e-3))
        t += dt
        r1, r2 = traj1(t), traj2(t)
        # the arm follows the circle up to the wall x1 = 0 and presses on it past there
        target = np.array([min(r1[0], 0.0), r2[0]]) + 1e-3 * rng.standard_normal(2)
        q1, q2 = (float(v) for v in pose_for_task_point(target))
        q1d, q2d = (float(v) for v in 0.3 * rng.standard_normal(2))
        F1 = float(rng.uniform(-6.0, 0.0)) if r1[0] > 0 else 0.0
        in_contact += F1 < 0
        x = arm.task_state(q1, q2, q1d, q2d)
        x_r = [r1.tolist(), r2.tolist()]
        u = in_steps.step(t, dt, [x[0], x[1]], [x[2], x[3]], (F1, 0.0), x_r).tolist()
        tau = arm.torque(q1, q2, q1d, q2d, u[0], u[1], F1, 0.0)
        out = compiled.arm_cycle(A, t, dt, q1, q2, q1d, q2d, F1, r1, r2)
        assert out == (kn.ARM_CYCLE_OK, *x, *u, *tau)
        assert compiled._S.tolist() == in_steps._S.tolist()
    assert in_contact > 100


def test_compiled_pass_is_its_source_interpreted():
    arm = NominalArm()
    A = np.array(arm.closed_form)
    ctrl, _ = _pair()
    S_i = ctrl._S.copy()
    args = (ctrl._P, ctrl._Ua, ctrl._Va, ctrl._Wa, A)
    r1, r2 = (traj(0.3) for traj in _experiment_references())
    q1, q2 = (float(v) for v in pose_for_task_point([r1[0], r2[0]]))
    for k in range(50):
        t = 0.3 + k * 1e-3
        a = kn.arm_cycle(ctrl._S, *args, t, 1e-3, q1, q2, 0.1, -0.2, -1.0, r1, r2)
        b = kn.interpreted.arm_cycle(S_i, *args, t, 1e-3, q1, q2, 0.1, -0.2, -1.0, r1, r2)
        assert a == b
    assert ctrl._S.tolist() == S_i.tolist()


def test_compiled_pass_names_the_check_that_failed():
    arm = NominalArm()
    A = np.array(arm.closed_form)
    ctrl, _ = _pair()
    r1, r2 = (traj(0.3) for traj in _experiment_references())
    q1, q2 = (float(v) for v in pose_for_task_point([r1[0], r2[0]]))
    before = ctrl._S.tolist()
    out = ctrl.arm_cycle(A, 0.3, 1e-3, q1, q2, math.inf, 0.0, 0.0, r1, r2)
    assert out[0] == kn.ARM_CYCLE_X_NOT_FINITE
    assert ctrl._S.tolist() == before  # a state that is not finite never reaches the controller
    out = ctrl.arm_cycle(A, 0.3, math.nan, q1, q2, 0.0, 0.0, 0.0, r1, r2)
    assert out[0] == kn.ARM_CYCLE_U_NOT_FINITE and math.isnan(out[7])
    ctrl, _ = _pair()
    out = ctrl.arm_cycle(A, 0.3, 1e-3, 0.4, 0.0, 0.0, 0.0, 0.0, r1, r2)  # q2 = 0: stretched
    assert out[0] == kn.ARM_CYCLE_SINGULAR and math.isnan(out[7]) and math.isnan(out[8])


def test_compiled_pass_checks_its_arguments():
    """The kernel does no bounds checks: the controller refuses what it cannot take."""
    A = np.array(NominalArm().closed_form)
    r = np.zeros(3)
    ctrl, _ = _pair()
    with pytest.raises(ValueError, match="closed_form"):
        ctrl.arm_cycle(A[:5], 0.3, 1e-3, 0.4, 1.0, 0.0, 0.0, 0.0, r, r)
    with pytest.raises(ValueError, match="reference row"):
        ctrl.arm_cycle(A, 0.3, 1e-3, 0.4, 1.0, 0.0, 0.0, 0.0, np.zeros(2), r)
    one_axis = AdaptiveSlidingModeController(ControllerParams(n_axes=1))
    with pytest.raises(ValueError, match="2-link arm"):
        one_axis.arm_cycle(A, 0.3, 1e-3, 0.4, 1.0, 0.0, 0.0, 0.0, r, r)
    # a row that is not a contiguous float64 array is converted, not misread
    ok = ctrl.arm_cycle(A, 0.3, 1e-3, 0.4, 1.0, 0.0, 0.0, 0.0, [0, 0, 0], np.zeros((3, 2))[:, 0])
    assert ok[0] == kn.ARM_CYCLE_OK
