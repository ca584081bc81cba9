"""The names of the controller's logged internals (:meth:`AdaptiveSlidingModeController.internals`),
in their fixed order for a number of axes: what a run's record holds of the controller, known
without building a controller (and without loading its compiled kernel)."""

from __future__ import annotations

__all__ = ["AXIS_INTERNALS", "WHOLE_INTERNALS", "internal_names"]

#: shared entries (ControllerState fields; k_hat = 1/theta_hat is derived)
WHOLE_INTERNALS = ("t", "theta_hat", "k_hat", "theta_hat_dot")
#: per-axis entries (AxisState fields, the name taking the axis number 1..n; gate_L is L_prev;
#: k_phi_p = phi_p/theta_hat is derived)
AXIS_INTERNALS = (
    "alpha", "alpha_dot", "alpha_ddot", "s", "minus_kp", "Phi_s", "phi_p", "k_phi_p",
    "omega_bar", "gate_L", "gate_lpf", "gate_adapt", "gate_kp", "u",
)  # fmt: skip


def internal_names(n_axes: int) -> list[str]:
    """The internals' names in order: shared, then per axis (suffix 1..n_axes)."""
    return [*WHOLE_INTERNALS, *(f"{b}{i}" for i in range(1, n_axes + 1) for b in AXIS_INTERNALS)]
