"""Parameters of the adaptive sliding-mode controller (Section 4.2, eqs. (4.10)-(4.18)).

:class:`ControllerParams` holds every design constant of the controller with the defaults of the
arm experiment (Appendix D.1, ``Const`` block of ``Program Control`` and of ``gating_sigs``).
The Appendix C simulation values (F_d = -10 N, rho = 20, gamma = 1.2e-11, theta_hat(0) = 1e-8)
are set by the scenario files ``rig/scenarios/ch3.toml`` and ``ch4.toml``.

Units (SI): F_d [N]; lambda, rho, omega_n [rad/s]; eta, U [m/s^2]; mu [1/s]; gamma [m/N^3]
(theta_hat_dot [m/(N s)] = -gamma * Omega_bar [N/s] * (F - F_d) [N], eq. (4.16)); W [1/kg]
(bounds |m_ij| of M(X)); V [-] (bounds of G(X)); t1, t2 [s]; theta_hat = 1/k_hat [m/N];
phi_p = phi, the force boundary layer of eq. (4.13) [m/s] (k*phi is in N/s); Phi_s = Phi, the
position boundary layer of eq. (4.12) [m/s]; k_min, k_max [N/m].

Validation happens before anything runs; each message names the value, the condition it
breaks and the equation the condition comes from, e.g. ``rho = 60 must satisfy 0 < rho <
2*lambda = 50 (Lemma 3.3.1: W(q) = k(q+rho)/(q+lambda)^2 is SPR only if rho < 2*lambda, eq.
(4.15))``.
"""

from __future__ import annotations

import math
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationInfo, field_validator, model_validator

#: Appendix D.1 uncertainty bounds (two axes); a one-axis controller takes their (1,1) entries.
APPENDIX_D_U = (0.5, 0.5)
APPENDIX_D_W = ((0.2, 0.1), (0.1, 0.2))
APPENDIX_D_V = ((1.1, 0.1), (0.1, 1.1))


class ControllerParams(BaseModel):
    """Design constants of eqs. (4.10)-(4.18); defaults are the Appendix D.1 experiment values.

    ``adaptation`` selects how the one estimate theta_hat = 1/k_hat is driven when several axes
    are in contact (docs/design.md §6): ``"sum"`` adds the per-axis terms -gamma*Omega_bar_i*
    (F_i - F_d) (the Lyapunov argument of Appendix A.2 summed over i), ``"select"`` uses the
    term of the axis that entered contact last (the S-R flip-flop of Fig. C.4), ``"off"`` holds
    theta_hat at ``theta_hat0`` (known stiffness, Sections 3.1, 3.2 and 4.1).

    ``projection`` keeps theta_hat inside [1/k_max, 1/k_min] (a rig safeguard the thesis does
    not have; paper reproductions switch it off).
    """

    model_config = ConfigDict(extra="forbid", populate_by_name=True)

    n_axes: Literal[1, 2] = Field(2, description="number of task-space axes n (1: Ch. 3, 2: Ch. 4)")
    F_d: float = Field(-3.0, description="desired contact force F_d [N], negative (pushing)")
    lam: float = Field(25.0, alias="lambda", description="control bandwidth lambda [rad/s]")
    eta: float = Field(2.0, description="reaching margin eta [m/s^2], eqs. (4.12), (4.13)")
    mu: float = Field(9.7, description="slope of the gating line x_r_dot + mu*x_r = 0 [1/s]")
    rho: float = Field(10.0, description="pole of the Omega_bar filter rho [rad/s], eq. (4.15)")
    gamma: float = Field(1.2e-6, description="adaptation gain gamma, eq. (4.16)")
    U: list[float] = Field(default_factory=lambda: list(APPENDIX_D_U), description="|f_i| bounds")
    W: list[list[float]] = Field(
        default_factory=lambda: [list(r) for r in APPENDIX_D_W], description="|m_ij| bounds"
    )
    V: list[list[float]] = Field(
        default_factory=lambda: [list(r) for r in APPENDIX_D_V],
        description="g_ii in [1/V_ii, V_ii], |g_ij| <= V_ij",
    )
    zeta: float = Field(0.8, description="damping of the gating low-pass filter")
    omega_n: float = Field(31.0, description="natural frequency of the gating low-pass [rad/s]")
    t1: float = Field(0.29, description="rise delay of the -kp gate [s]")
    t2: float = Field(0.02, description="fall delay of the -kp gate [s]")
    theta_hat0: float = Field(1e-3, description="theta_hat(0) = 1/k_hat(0) [m/N]")
    phi_p0: float = Field(2.5e-3, description="force boundary layer phi(0) [m/s]")
    Phi_s0: float = Field(0.1, description="position boundary layer Phi(0) [m/s]")
    adaptation: Literal["sum", "select", "off"] = "sum"
    projection: bool = True
    k_min: float = Field(1e3, description="lower stiffness bound of the projection [N/m]")
    k_max: float = Field(1e8, description="upper stiffness bound of the projection [N/m]")

    @model_validator(mode="before")
    @classmethod
    def _bounds_for_one_axis(cls, data: Any) -> Any:
        """A one-axis controller (Chapter 3) takes the (1,1) entries of the Appendix D bounds."""
        if isinstance(data, dict) and data.get("n_axes") == 1:
            data = dict(data)
            data.setdefault("U", [APPENDIX_D_U[0]])
            data.setdefault("W", [[APPENDIX_D_W[0][0]]])
            data.setdefault("V", [[APPENDIX_D_V[0][0]]])
        return data

    @field_validator("*")
    @classmethod
    def _check_field(cls, value: Any, info: ValidationInfo) -> Any:
        """Per-field conditions (and those against earlier fields: rho vs lambda, shapes)."""
        check = _FIELD_CHECKS.get(info.field_name)
        if check is not None:
            msg = check(value, info.data)
            if msg:
                raise ValueError(msg)
        return value

    @model_validator(mode="after")
    def _check_projection(self) -> ControllerParams:
        if not self.k_min < self.k_max:
            raise ValueError(
                f"k_min = {self.k_min:g}, k_max = {self.k_max:g} must satisfy k_min < k_max "
                "(projection interval of theta_hat = 1/k_hat)"
            )
        lo, hi = 1.0 / self.k_max, 1.0 / self.k_min
        if self.projection and not lo * (1 - 1e-12) <= self.theta_hat0 <= hi * (1 + 1e-12):
            raise ValueError(
                f"theta_hat0 = {self.theta_hat0:g} must lie in [1/k_max, 1/k_min] = "
                f"[{lo:g}, {hi:g}] when projection is on (or set projection = false)"
            )
        return self

    # Convenience views used by the controller (plain floats/tuples, cheap to index).
    @property
    def k_hat0(self) -> float:
        """Initial stiffness estimate 1/theta_hat(0) [N/m]."""
        return 1.0 / self.theta_hat0

    @property
    def theta_bounds(self) -> tuple[float, float]:
        """Projection interval [1/k_max, 1/k_min] for theta_hat [m/N]."""
        return 1.0 / self.k_max, 1.0 / self.k_min


def _num(name: str, cond: str, ok, why: str):
    """A check ``value -> message`` for one number: finite and ``ok(value)``."""

    def check(v: float, data: dict) -> str | None:
        if not math.isfinite(v) or not ok(v):
            return f"{name} = {v:g} must satisfy {cond} ({why})"
        return None

    return check


def _check_rho(v: float, data: dict) -> str | None:
    lam = data.get("lam")
    if lam is None or not math.isfinite(lam) or lam <= 0:
        return None if (math.isfinite(v) and v > 0) else f"rho = {v:g} must satisfy rho > 0"
    if not (math.isfinite(v) and 0 < v < 2 * lam):
        return (
            f"rho = {v:g} must satisfy 0 < rho < 2*lambda = {2 * lam:g} (Lemma 3.3.1: "
            "W(q) = k(q+rho)/(q+lambda)^2 is SPR only if rho < 2 lambda; eqs. (4.15), (3.51))"
        )
    return None


def _check_vector(v: list[float], data: dict) -> str | None:
    n = data.get("n_axes", len(v))
    if len(v) != n:
        return f"U = {v} must have n_axes = {n} entries (bounds U(X)_i of |f_i|, Section 4.1)"
    if any(not math.isfinite(a) or a < 0 for a in v):
        return f"U = {v} must be finite and >= 0 (|f_i - f_hat_i| <= U_i, Section 4.1)"
    return None


def _check_matrix(name: str):
    def check(mat: list[list[float]], data: dict) -> str | None:
        n = data.get("n_axes", len(mat))
        if len(mat) != n or any(len(row) != n for row in mat):
            return f"{name} = {mat} must be an n_axes x n_axes = {n}x{n} matrix (Section 4.1)"
        if any(not math.isfinite(a) or a < 0 for row in mat for a in row):
            return f"{name} = {mat} must be finite and >= 0 (uncertainty bounds, Section 4.1)"
        if name == "V":
            for i in range(n):
                if mat[i][i] < 1:
                    return (
                        f"V[{i}][{i}] = {mat[i][i]:g} must satisfy V_ii >= 1 (1/V_ii <= g_ii <= "
                        "V_ii is empty otherwise, Section 4.1, eq. (4.12))"
                    )
        return None

    return check


_FIELD_CHECKS = {
    "F_d": _num("F_d", "F_d < 0", lambda v: v < 0, "the contact force pushes, F = -k x, Sec 3.1"),
    "lam": _num("lambda", "lambda > 0", lambda v: v > 0, "control bandwidth, eqs. (4.10), (4.17)"),
    "eta": _num("eta", "eta > 0", lambda v: v > 0, "reaching condition, eqs. (4.12), (4.13)"),
    "mu": _num("mu", "mu > 0", lambda v: v > 0, "gating line x_r_dot + mu*x_r = 0, eq. (4.14)"),
    "rho": _check_rho,
    "gamma": _num("gamma", "gamma > 0", lambda v: v > 0, "adaptation gain, eq. (4.16)"),
    "U": _check_vector,
    "W": _check_matrix("W"),
    "V": _check_matrix("V"),
    "zeta": _num(
        "zeta", "0 < zeta < 1", lambda v: 0 < v < 1,
        "underdamped gating low-pass omega_n^2/(q^2 + 2 zeta omega_n q + omega_n^2), Appendix B",
    ),
    "omega_n": _num("omega_n", "omega_n > 0", lambda v: v > 0, "gating low-pass, Appendix B"),
    "t1": _num("t1", "t1 >= 0", lambda v: v >= 0, "rise delay of the -kp gate [s], Appendix D.1"),
    "t2": _num("t2", "t2 >= 0", lambda v: v >= 0, "fall delay of the -kp gate [s], Appendix D.1"),
    "theta_hat0": _num(
        "theta_hat0", "theta_hat(0) > 0", lambda v: v > 0, "theta_hat = 1/k_hat, eq. (4.16)"
    ),
    "phi_p0": _num("phi_p0", "phi(0) > 0", lambda v: v > 0, "boundary layer, eq. (4.13)"),
    "Phi_s0": _num("Phi_s0", "Phi(0) > 0", lambda v: v > 0, "boundary layer, eq. (4.12)"),
    "k_min": _num("k_min", "k_min > 0", lambda v: v > 0, "projection bound [N/m]"),
    "k_max": _num("k_max", "k_max > 0", lambda v: v > 0, "projection bound [N/m]"),
}  # fmt: skip
