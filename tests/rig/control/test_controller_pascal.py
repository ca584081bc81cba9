"""The discrete controller step against a literal transliteration of Appendix D.1 (the oracle).

The oracle below is the Pascal ``Controller`` procedure and the main loop of ``Program Control``
(Appendix D.1) transcribed line by line, with the same ``states[1..20, 1..2]`` array (1-based, a
dict here) and the same order of statements. Appendix D keeps ONE omega_bar (``states[1,2]``)
shared by both axes, where docs/design.md §6 (and eq. (4.15)) keeps one per axis; the two agree
while at most one axis is in contact, which is the arm experiment's case (``F2 := 0``), so the
comparison feeds F = (F1, 0).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from rig.control.controller import AdaptiveSlidingModeController
from rig.control.params import ControllerParams


class PascalController:
    """Literal transliteration of Appendix D.1 (``Controller`` and the main loop's body)."""

    def __init__(self, p: ControllerParams):
        self.F_d = p.F_d
        self.lamda = p.lam
        self.neta = p.eta
        self.mu = p.mu
        self.rho = p.rho
        self.gamma = p.gamma
        self.U_x = {1: p.U[0], 2: p.U[1]}
        self.W_x = {(i + 1, j + 1): p.W[i][j] for i in range(2) for j in range(2)}
        self.V_x = {(i + 1, j + 1): p.V[i][j] for i in range(2) for j in range(2)}
        self.zeta = p.zeta
        self.wn = p.omega_n
        self.t1 = p.t1
        self.t2 = p.t2
        self.p = p
        self.states = {(r, c): 0.0 for r in range(1, 21) for c in (1, 2)}

    @staticmethod
    def sat(a):
        if abs(a) <= 1:
            r = a
        if a > 1:
            r = 1
        if a < -1:
            r = -1
        return r

    @staticmethod
    def Heav(a):
        return 1 if a > 0 else 0

    def control_law(self, i, s, phi_s, X_d, X_error):
        lamda = self.lamda
        return (
            X_d[2]
            - 2 * lamda * X_error[1]
            - lamda**2 * X_error[0]
            - (lamda * phi_s / self.V_x[i, i]) * self.sat(s / phi_s)
        )

    def s_measurement(self, i, dt, X_error):
        st, lamda = self.states, self.lamda
        st[12, i] = st[12, i] + X_error[0] * dt
        return (
            (X_error[1] - st[11, i]) + 2 * lamda * (X_error[0] - st[10, i]) + lamda**2 * st[12, i]
        )

    def minus_kp_measurement(self, i, dt, x, x_dot):
        st, lamda = self.states, self.lamda
        F_error = -x / st[1, 1] - self.F_d
        F_error_dot = -x_dot / st[1, 1]
        if (st[20, i] - st[19, i]) == 1:
            st[7, i] = F_error
            st[8, i] = F_error_dot
            st[9, i] = 0
        st[9, i] = st[9, i] + F_error * st[20, i] * dt
        return (
            (F_error_dot - st[8, i]) + 2 * lamda * (F_error - st[7, i]) + lamda**2 * st[9, i]
        ) * st[20, i]

    def adaptation(self, i, dt, F):
        st = self.states
        F_error = F - self.F_d
        if st[18, i] != st[17, i]:
            st[1, 2] = 0
        omega_bar_dot = (self.lamda**2 * self.F_d - self.rho * st[1, 2]) * st[18, i]
        st[1, 2] = st[1, 2] + omega_bar_dot * dt
        return -self.gamma * st[1, 2] * F_error * st[18, i]

    def gating_sigs(self, i, t, F, X_r):
        st, zeta, wn = self.states, self.zeta, self.wn
        L = 1 if (X_r[1] + self.mu * X_r[0]) >= 0 else 0
        if (L - st[13, i]) == 1:
            st[14, i] = t
        if (L - st[13, i]) == -1:
            st[15, i] = t
        st[13, i] = L
        st[17, i] = st[18, i]
        st[18, i] = L * self.Heav(-F + self.F_d / 100)
        st[19, i] = st[20, i]
        if (L == 1) and ((t - st[14, i]) >= self.t1):
            st[20, i] = 1
        if (L == 0) and ((t - st[15, i]) >= self.t2):
            st[20, i] = 0
        st[16, i] = L
        r = math.sqrt(1 - zeta**2)
        if (L == 1) and (st[14, i] < 5e8):
            tau = t - st[14, i]
            st[16, i] = 1 - math.exp(-zeta * wn * tau) * (
                math.cos(wn * r * tau) + (zeta / r) * math.sin(wn * r * tau)
            )
        if (L == 0) and (st[15, i] < 5e8):
            tau = t - st[15, i]
            st[16, i] = math.exp(-zeta * wn * tau) * (
                math.cos(wn * r * tau) + (zeta / r) * math.sin(wn * r * tau)
            )

    def X_error_X_desired(self, i, x, x_dot, X_r):
        st = self.states
        X_d = [X_r[0] - st[4, i], X_r[1] - st[5, i], X_r[2] - st[6, i]]
        X_error = [x - X_d[0], x_dot - X_d[1], 0]
        return X_d, X_error

    def coupling_calculation(self, u1, u2, F1, F2):
        return {
            1: self.V_x[1, 2] * abs(u2) + self.W_x[1, 2] * abs(F2),
            2: self.V_x[2, 1] * abs(u1) + self.W_x[2, 1] * abs(F1),
        }

    def alphas_calculation(self, i, dt, s, minus_kp, theta_hat_dot, X_r):
        st, lamda = self.states, self.lamda
        st[6, i] = (
            (
                lamda**2 * self.F_d * st[1, 1]
                + theta_hat_dot * st[1, 2]
                + (X_r[2] + 2 * lamda * X_r[1] + lamda**2 * X_r[0])
                - (lamda * st[3, i] * 1 / self.V_x[i, i]) * self.sat(s / st[3, i])
                - (st[2, i] * 1 / st[1, 1]) * self.sat(minus_kp * st[1, 1] * 1 / st[2, i])
            )
            * st[16, i]
            - 2 * lamda * st[5, i]
            - lamda**2 * st[4, i]
        )
        st[5, i] = st[5, i] + st[6, i] * dt
        st[4, i] = st[4, i] + st[5, i] * dt

    def phi_p_calculation(self, i, dt, F, u, coupling):
        st = self.states
        st[2, i] = (
            self.neta
            + self.U_x[i]
            + coupling
            + self.W_x[i, i] * abs(F)
            + (self.V_x[i, i] - 1) * abs(u)
        ) * st[1, 1]

    def phi_s_calculation(self, i, dt, F, coupling, X_d, X_error):
        st, lamda, V = self.states, self.lamda, self.V_x[i, i]
        phi_s_dot = (
            (1 - 1 / V) * abs(X_d[2] - 2 * lamda * X_error[1] - lamda**2 * X_error[0])
            + (self.neta + self.U_x[i] + coupling + self.W_x[i, i] * abs(F))
            - lamda * st[3, i] * 1 / V**2
        )
        if phi_s_dot >= 0:
            phi_s_dot = phi_s_dot * V**2
        st[3, i] = st[3, i] + phi_s_dot * dt

    def Controller(self, i, dt, t, x, x_dot, F, coupling, X_r):
        X_d, X_error = self.X_error_X_desired(i, x, x_dot, X_r)
        self.gating_sigs(i, t, F, X_r)
        s = self.s_measurement(i, dt, X_error)
        minus_kp = self.minus_kp_measurement(i, dt, x, x_dot)
        theta_hat_dot = self.adaptation(i, dt, F)
        u = self.control_law(i, s, self.states[3, i], X_d, X_error)
        self.alphas_calculation(i, dt, s, minus_kp, theta_hat_dot, X_r)
        self.phi_p_calculation(i, dt, F, u, coupling)
        self.phi_s_calculation(i, dt, F, coupling, X_d, X_error)
        return u, theta_hat_dot

    def init(self, x, x_dot, X_r):
        """The initialisation block of the main program."""
        st, p, lamda = self.states, self.p, self.lamda
        st[1, 1] = p.theta_hat0
        st[1, 2] = 0
        for i in (1, 2):
            st[2, i] = p.phi_p0
            st[3, i] = p.Phi_s0
            st[4, i] = st[5, i] = st[6, i] = 0
            st[7, i] = -self.F_d
            st[8, i] = st[9, i] = 0
            st[10, i] = x[i - 1] - X_r[i - 1][0] + st[4, i]
            st[11, i] = x_dot[i - 1] - X_r[i - 1][1] + st[5, i]
            st[12, i] = st[13, i] = 0
            st[14, i] = st[15, i] = 1e9
            for r in range(16, 21):
                st[r, i] = 0
        self.u = [
            (X_r[i - 1][2] - st[6, i]) - 2 * lamda * st[11, i] - lamda**2 * st[10, i]
            for i in (1, 2)
        ]
        return list(self.u)

    def cycle(self, dt, t, x, x_dot, F, X_r):
        """One pass of the main ``repeat`` loop up to ``states[1,1] := ... theta_hat_dot*dt``."""
        coupling = self.coupling_calculation(self.u[0], self.u[1], F[0], F[1])
        u1, thd1 = self.Controller(1, dt, t, x[0], x_dot[0], F[0], coupling[1], X_r[0])
        u2, _thd2 = self.Controller(2, dt, t, x[1], x_dot[1], F[1], coupling[2], X_r[1])
        theta_hat_dot = thd1  # since there is NO corner
        self.states[1, 1] = self.states[1, 1] + theta_hat_dot * dt
        self.u = [u1, u2]
        return list(self.u)


def _circle(t, amp=0.07, period=4.0):
    w = 2 * math.pi / period
    r1 = [-amp * math.cos(w * t), amp * w * math.sin(w * t), amp * w * w * math.cos(w * t)]
    r2 = [
        -3 * amp + amp * math.sin(w * t),
        amp * w * math.cos(w * t),
        -amp * w * w * math.sin(w * t),
    ]
    return [r1, r2]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_step_matches_pascal_transliteration(seed):
    """1200 random cycles (random dt, x, x_dot, F1 < 0 or 0) agree to rounding.

    The run spans a rise and a fall of L on axis 1 (t = 0.3 .. ~4.5 s on the circle), so the
    -kp gate delays, both low-pass branches, the integrator and Omega_bar resets all happen.
    """
    rng = np.random.default_rng(seed)
    p = ControllerParams(projection=False, gamma=1.2e-4)  # faster adaptation: visible effect
    oracle = PascalController(p)
    ctrl = AdaptiveSlidingModeController(p)
    t = 0.3  # start where L is about to rise on axis 1 so every gate switches in the run
    X_r = _circle(t)
    x = [X_r[0][0] + 1e-3 * rng.standard_normal(), X_r[1][0] + 1e-3 * rng.standard_normal()]
    x_dot = [X_r[0][1], X_r[1][1]]
    u_o = oracle.init(x, x_dot, X_r)
    u_c = ctrl.reset(t, np.array(x), np.array(x_dot), np.array(X_r))
    np.testing.assert_allclose(u_c, u_o, rtol=1e-12, atol=1e-12)
    n_adapt = 0
    n_kp = 0
    for _ in range(1200):
        dt = float(rng.uniform(2e-3, 5e-3))
        X_r = _circle(t)
        x = [X_r[0][0] + 2e-3 * rng.standard_normal(), X_r[1][0] + 2e-3 * rng.standard_normal()]
        x_dot = [X_r[0][1] + 0.01 * rng.standard_normal(), X_r[1][1] + 0.01 * rng.standard_normal()]
        F1 = float(rng.uniform(-6.0, 0.0)) if rng.random() < 0.7 else 0.0
        F = [F1, 0.0]
        u_o = oracle.cycle(dt, t, x, x_dot, F, X_r)
        u_c = ctrl.step(t, dt, np.array(x), np.array(x_dot), np.array(F), np.array(X_r))
        np.testing.assert_allclose(u_c, u_o, rtol=1e-9, atol=1e-9)
        st = ctrl.state
        o = oracle.states
        assert st.theta_hat == pytest.approx(o[1, 1], rel=1e-12, abs=1e-15)
        for i, ax in enumerate(st.axes, start=1):
            assert ax.alpha == pytest.approx(o[4, i], rel=1e-9, abs=1e-12)
            assert ax.alpha_dot == pytest.approx(o[5, i], rel=1e-9, abs=1e-10)
            assert ax.Phi_s == pytest.approx(o[3, i], rel=1e-12)
            assert ax.phi_p == pytest.approx(o[2, i], rel=1e-12)
            assert ax.gate_lpf == pytest.approx(o[16, i], abs=1e-14)
            assert ax.gate_kp == o[20, i]
            assert ax.gate_adapt == o[18, i]
        # the shared omega_bar of Appendix D is the per-axis one of the axis in contact
        assert st.axes[0].omega_bar == pytest.approx(o[1, 2], rel=1e-12, abs=1e-12)
        assert st.axes[1].omega_bar == 0.0
        n_adapt += st.axes[0].gate_adapt
        n_kp += st.axes[0].gate_kp
        t += dt
    # the run exercised adaptation and the -kp gate
    assert n_adapt > 50
    assert n_kp > 50
    assert ctrl.state.theta_hat != p.theta_hat0
    ax1 = ctrl.state.axes[0]
    assert ax1.t_rise < 5e8 and ax1.t_fall > ax1.t_rise
