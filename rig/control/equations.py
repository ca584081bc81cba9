"""The equations of the adaptive sliding-mode controller of Section 4.2 (eqs. (4.10)-(4.18)) and
its gating signals (Appendix D ``gating_sigs``), one small function each, on plain floats: they
run every cycle. :mod:`rig.control.controller` composes them into the discrete step of
Appendix D.1 and the continuous-time derivatives of the Chapter 3/4 simulations.

Per axis i (task-space coordinate x_i of the compliance frame, wall at x_i = 0):

- x_d = x_r - alpha, x_error = x - x_d                                            (4.11)
- s = (x_error_dot - x_error_dot(0)) + 2 lambda (x_error - x_error(0)) + lambda^2 int x_error (4.17)
- -kp = (F~_dot - F~_dot(t_g)) + 2 lambda (F~ - F~(t_g)) + lambda^2 int_{t_g} F~  times gate_kp,
  with the fictitious force F~ = -x/theta_hat - F_d (p. 24; Appendix D ``minus_kp_measurement``),
  t_g the instant the -kp gate last rose (integrator reset on entering force control)      (4.18)
- Omega_bar_dot = (lambda^2 F_d - rho Omega_bar) gate_adapt, reset to 0 when gate_adapt changes
                                                                                         (4.15)
- theta_hat_dot = -gamma Omega_bar (F - F_d) gate_adapt, one theta_hat = 1/k_hat for all axes
                                                                                         (4.16)
- u = x_d_ddot - 2 lambda x_error_dot - lambda^2 x_error - (lambda Phi / V_ii) sat(s/Phi)   (4.10)
- alpha_ddot = [lambda^2 F_d theta_hat + theta_hat_dot Omega_bar + (x_r_ddot + 2 lambda x_r_dot
  + lambda^2 x_r) - (lambda Phi/V_ii) sat(s/Phi) - (k phi) sat(-kp/(k phi))] gate_lpf
  - 2 lambda alpha_dot - lambda^2 alpha                                                   (4.14)
- k phi: phi_dot + k_hat phi = eta + U_i + coupling_i + W_ii |F_i| + (V_ii - 1)|u_i|       (4.13)
- Phi: Phi_dot = P [(1 - 1/V_ii)|x_d_ddot - 2 lambda x_error_dot - lambda^2 x_error|
  + (eta + U_i + coupling_i + W_ii |F_i|) - lambda Phi / V_ii^2], P = V_ii^2 if that bracket
  is >= 0 else 1 (the branch of (4.12) chosen on the sign of Phi_dot, as Appendix D does)  (4.12)
- coupling_i = sum_{j != i} V_ij |u_j| + W_ij |F_j|                                       (4.12)

Gates (Appendix D ``gating_sigs``; the thesis's L_mu^{zeta,omega_n}):

- L = 1 if x_r_dot + mu x_r >= 0 else 0. docs/design.md §6: this is Appendix D's form; the
  text's ``x_r + mu x_r_dot`` contradicts the switching point of Appendix B.
- gate_lpf: the step response of omega_n^2/(q^2 + 2 zeta omega_n q + omega_n^2) from the last
  rise of L (or its complement from the last fall), evaluated in closed form as Appendix D does.
- gate_adapt = L * Heav(-F + F_d/100): in force-control mode and pushing with more than 1 % of F_d.
- gate_kp: rises when L has been 1 for t1 [s], falls when L has been 0 for t2 [s].

Units: x, x_r [m], x_dot [m/s], u [m/s^2], F [N], t [s], theta_hat [m/N].
"""

from __future__ import annotations

import math

#: Appendix D marks "never happened" rise/fall instants with 1e9 s and tests ``< 5e8``.
NEVER = 1e9
_NEVER_TEST = 5e8


# ----------------------------------------------------------------------------------------------
# The equations, one small function each (plain floats: these run every cycle).
# ----------------------------------------------------------------------------------------------
def sat(a: float) -> float:
    """Saturation function of Section 3.1.1 (Appendix D ``sat``)."""
    if a > 1.0:
        return 1.0
    if a < -1.0:
        return -1.0
    return a


def heav(a: float) -> int:
    """Heaviside function of Appendix D: 1 if a > 0 else 0."""
    return 1 if a > 0.0 else 0


def gating_line(x_r: float, x_r_dot: float, mu: float) -> float:
    """Gating function argument ``x_r_dot + mu*x_r`` (L_mu = 1 when >= 0; Appendix D form)."""
    return x_r_dot + mu * x_r


def gate_L(x_r: float, x_r_dot: float, mu: float) -> int:
    """L_mu(x_r, x_r_dot) of Section 3.1.1 in the form of Appendix D ``gating_sigs``."""
    return 1 if x_r_dot + mu * x_r >= 0.0 else 0


def lpf_decay(tau: float, zeta: float, omega_n: float) -> float:
    """1 - (unit step response of omega_n^2/(q^2 + 2 zeta omega_n q + omega_n^2)) at tau >= 0.

    ``exp(-zeta wn tau) (cos(wd tau) + zeta/sqrt(1-zeta^2) sin(wd tau))``, wd = wn sqrt(1-zeta^2)
    (Appendix D ``gating_sigs``).
    """
    r = math.sqrt(1.0 - zeta * zeta)
    wd = omega_n * r
    return math.exp(-zeta * omega_n * tau) * (math.cos(wd * tau) + (zeta / r) * math.sin(wd * tau))


def gate_lpf(t: float, L: int, t_rise: float, t_fall: float, zeta: float, omega_n: float) -> float:
    """The low-pass filtered gate L_mu^{zeta,omega_n} of eq. (4.14), Appendix D ``states[16]``.

    After a rise of L at t_rise it is the filter's step response, after a fall at t_fall one
    minus it; before any transition it equals L.
    """
    if L:
        if t_rise < _NEVER_TEST:
            return 1.0 - lpf_decay(t - t_rise, zeta, omega_n)
        return 1.0
    if t_fall < _NEVER_TEST:
        return lpf_decay(t - t_fall, zeta, omega_n)
    return 0.0


def sliding_variable(
    x_error: float, x_error_dot: float, x_error0: float, x_error_dot0: float, int_x_error: float,
    lam: float,
) -> float:  # fmt: skip
    """s of eq. (4.17): (e_dot - e_dot(0)) + 2 lambda (e - e(0)) + lambda^2 int_0^t e [m/s]."""
    return (x_error_dot - x_error_dot0) + 2.0 * lam * (x_error - x_error0) + lam * lam * int_x_error


def fictitious_force_error(x: float, x_dot: float, theta_hat: float, F_d: float):
    """(F~, F~_dot) of the fictitious environment of p. 24: F~ = -x/theta_hat - F_d [N, N/s]."""
    return -x / theta_hat - F_d, -x_dot / theta_hat


def minus_kp(
    F_error: float, F_error_dot: float, F_error_at_gate: float, F_error_dot_at_gate: float,
    int_F_error: float, gate_kp: int, lam: float,
) -> float:  # fmt: skip
    """-kp of eq. (4.18) with the modifications of p. 24, gated by the -kp gate [N/s]."""
    if not gate_kp:
        return 0.0
    return (
        (F_error_dot - F_error_dot_at_gate)
        + 2.0 * lam * (F_error - F_error_at_gate)
        + lam * lam * int_F_error
    )


def omega_bar_dot(omega_bar: float, gate_adapt: int, lam: float, F_d: float, rho: float) -> float:
    """Omega_bar_dot = (lambda^2 F_d - rho Omega_bar) gate_adapt, eq. (4.15) [N/s^2]."""
    return (lam * lam * F_d - rho * omega_bar) * gate_adapt


def theta_hat_dot_term(omega_bar: float, F: float, F_d: float, gamma: float, gate_adapt: int):
    """One axis's term -gamma Omega_bar_i (F_i - F_d) gate_adapt of eq. (4.16) [m/(N s)]."""
    return -gamma * omega_bar * (F - F_d) * gate_adapt


def equivalent_control(x_d_ddot: float, x_error: float, x_error_dot: float, lam: float) -> float:
    """x_d_ddot - 2 lambda e_dot - lambda^2 e, the part of (4.10) shared with (4.12) [m/s^2]."""
    return x_d_ddot - 2.0 * lam * x_error_dot - lam * lam * x_error


def control_law(u_eq: float, s: float, Phi_s: float, lam: float, V_ii: float) -> float:
    """u_i of eq. (4.10): u_eq - (lambda Phi_i / V_ii) sat(s_i/Phi_i) [m/s^2]."""
    return u_eq - (lam * Phi_s / V_ii) * sat(s / Phi_s)


def alpha_ddot(
    alpha: float, alpha_dot: float, gate: float, theta_hat: float, theta_hat_dot: float,
    omega_bar: float, x_r: float, x_r_dot: float, x_r_ddot: float, s: float, Phi_s: float,
    phi_p: float, mkp: float, lam: float, F_d: float, V_ii: float,
) -> float:  # fmt: skip
    """alpha_ddot of eq. (4.14) (Appendix D ``alphas_calculation``) [m/s^2].

    k phi = phi/theta_hat; (k phi) sat(-kp/(k phi)) is written as Appendix D writes it.
    """
    forcing = (
        lam * lam * F_d * theta_hat
        + theta_hat_dot * omega_bar
        + (x_r_ddot + 2.0 * lam * x_r_dot + lam * lam * x_r)
        - (lam * Phi_s / V_ii) * sat(s / Phi_s)
        - (phi_p / theta_hat) * sat(mkp * theta_hat / phi_p)
    )
    return forcing * gate - 2.0 * lam * alpha_dot - lam * lam * alpha


def k_phi_target(
    F: float, u: float, coupling: float, eta: float, U_i: float, W_ii: float, V_ii: float
) -> float:
    """Right-hand side of eq. (4.13): eta + U_i + coupling_i + W_ii|F_i| + (V_ii-1)|u_i| [N/s]."""
    return eta + U_i + coupling + W_ii * abs(F) + (V_ii - 1.0) * abs(u)


def Phi_dot(
    Phi_s: float, u_eq: float, F: float, coupling: float, eta: float, U_i: float, W_ii: float,
    V_ii: float, lam: float,
) -> float:  # fmt: skip
    """Phi_dot of eq. (4.12), the branch chosen on the sign of Phi_dot (Appendix D) [m/s^2]."""
    d = (
        (1.0 - 1.0 / V_ii) * abs(u_eq)
        + (eta + U_i + coupling + W_ii * abs(F))
        - lam * Phi_s / (V_ii * V_ii)
    )
    if d >= 0.0:
        d *= V_ii * V_ii
    return d
