"""Controller pieces against hand-computed values of their equations (Section 4.2, Appendix D.1)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal

from rig.control.controller import AdaptiveSlidingModeController
from rig.control.equations import (
    NEVER,
    Phi_dot,
    alpha_ddot,
    control_law,
    equivalent_control,
    gate_L,
    gate_lpf,
    heav,
    k_phi_target,
    lpf_decay,
    minus_kp,
    sat,
    sliding_variable,
)
from rig.control.params import ControllerParams

DT = 1.0 / 128  # exact in binary, so gate delays compare exactly


def test_sat_and_heaviside():
    assert [sat(v) for v in (-3.0, -1.0, -0.25, 0.0, 0.7, 1.0, 2.0)] == [
        -1.0, -1.0, -0.25, 0.0, 0.7, 1.0, 1.0,
    ]  # fmt: skip
    assert (heav(0.0), heav(1e-12), heav(-1.0)) == (0, 1, 0)


def test_gate_L_is_appendix_d_form():
    """L = 1 iff x_r_dot + mu x_r >= 0 (the Appendix D form, docs/design.md §6)."""
    mu = 9.65
    assert gate_L(-0.1, 0.97, mu) == 1  # 0.97 - 0.965 > 0
    assert gate_L(-0.1, 0.96, mu) == 0  # the text's x_r + mu x_r_dot form would give 1 here
    assert gate_L(0.2, 0.0, mu) == 1
    assert gate_L(-0.2, 0.0, mu) == 0
    assert gate_L(0.0, 0.0, mu) == 1  # >= 0


@pytest.mark.parametrize("zeta, wn", [(0.8, 31.0), (0.3, 20.0)])
def test_lpf_gate_is_second_order_step_response(zeta, wn):
    tau = np.linspace(0, 0.5, 51)
    _, y = signal.step(signal.lti([wn**2], [1, 2 * zeta * wn, wn**2]), T=tau)
    t_r = 3.0
    rise = [gate_lpf(t_r + s, 1, t_r, NEVER, zeta, wn) for s in tau]
    fall = [gate_lpf(t_r + s, 0, 0.0, t_r, zeta, wn) for s in tau]
    np.testing.assert_allclose(rise, y, atol=1e-9)
    np.testing.assert_allclose(fall, 1 - y, atol=1e-9)
    assert gate_lpf(1.0, 0, NEVER, NEVER, zeta, wn) == 0.0  # no transition yet: equals L
    assert gate_lpf(1.0, 1, NEVER, NEVER, zeta, wn) == 1.0
    # closed form: exp(-zeta wn tau)(cos(wd tau) + zeta/sqrt(1-zeta^2) sin(wd tau))
    r = math.sqrt(1 - zeta**2)
    s = 0.1
    expect = math.exp(-zeta * wn * s) * (math.cos(wn * r * s) + zeta / r * math.sin(wn * r * s))
    assert lpf_decay(s, zeta, wn) == pytest.approx(expect, rel=1e-14)


def _one_axis(**kw) -> AdaptiveSlidingModeController:
    p = ControllerParams(
        n_axes=1, projection=False, t1=0.25, t2=0.0625, F_d=-10.0, theta_hat0=1e-6, **kw
    )
    return AdaptiveSlidingModeController(p)


def _ref(on: bool):
    """A reference row with L = 1 (x_r = 0.1 m, at rest) or L = 0 (x_r = -0.5 m)."""
    return [[0.1 if on else -0.5, 0.0, 0.0]]


def test_kp_gate_delays_t1_t2_and_integrator_reset():
    c = _one_axis()
    lam, F_d = 25.0, -10.0
    c.reset(0.0, [-0.5], [0.0], _ref(False))
    x, xd = 2e-7, 1e-5  # a point slightly inside the wall
    t_rise = 16 * DT
    kp_on_at = None
    for k in range(200):
        t = k * DT
        on = t >= t_rise
        c.step(t, DT, [x], [xd], [0.0], _ref(on))
        ax = c.state.axes[0]
        if on and k * DT - t_rise < 0.25:
            assert ax.gate_kp == 0 and ax.minus_kp == 0.0
        if ax.gate_kp and kp_on_at is None:
            kp_on_at = t
            # reset on entering force control: F~(t_g) = -x/theta_hat - F_d, integral = F~ dt
            Fe = -x / 1e-6 - F_d
            assert ax.F_error_at_gate == pytest.approx(Fe)
            assert ax.F_error_dot_at_gate == pytest.approx(-xd / 1e-6)
            assert ax.int_F_error == pytest.approx(Fe * DT)
            assert ax.minus_kp == pytest.approx(lam**2 * Fe * DT)
    assert kp_on_at == pytest.approx(t_rise + 0.25)
    # L falls: the gate stays on for t2 then falls
    t_fall = 200 * DT
    off_at = None
    for k in range(200, 240):
        t = k * DT
        c.step(t, DT, [x], [xd], [0.0], _ref(False))
        if not c.state.axes[0].gate_kp and off_at is None:
            off_at = t
    assert off_at == pytest.approx(t_fall + 0.0625)
    assert c.state.axes[0].t_rise == t_rise and c.state.axes[0].t_fall == t_fall


def test_adaptation_reset_and_sign():
    gamma, lam, F_d, rho = 1e-9, 25.0, -10.0, 20.0
    c = _one_axis(gamma=gamma, rho=rho)
    c.reset(0.0, [0.0], [0.0], _ref(True))
    th0 = c.state.theta_hat
    F = -1.0  # in contact, pushing less than F_d: k_hat is too large, theta_hat must grow
    c.step(0.0, DT, [1e-7], [0.0], [F], _ref(True))
    ax = c.state.axes[0]
    assert ax.gate_adapt == 1
    omega = lam**2 * F_d * DT  # reset to 0 on the gate change, then one Euler step
    assert ax.omega_bar == pytest.approx(omega)
    th_dot = -gamma * omega * (F - F_d)
    assert th_dot > 0
    assert c.state.theta_hat_dot == pytest.approx(th_dot)
    assert c.state.theta_hat == pytest.approx(th0 + th_dot * DT)
    # second cycle: Omega_bar_dot = lambda^2 F_d - rho Omega_bar
    c.step(DT, DT, [1e-7], [0.0], [F], _ref(True))
    omega2 = omega + (lam**2 * F_d - rho * omega) * DT
    assert c.state.axes[0].omega_bar == pytest.approx(omega2)
    # leaving contact (F > F_d/100): gate off, Omega_bar reset, no adaptation
    th = c.state.theta_hat
    c.step(2 * DT, DT, [-1e-3], [0.0], [0.0], _ref(True))
    ax = c.state.axes[0]
    assert ax.gate_adapt == 0 and ax.omega_bar == 0.0
    assert c.state.theta_hat == th
    # the gate needs |F| > |F_d|/100
    c.step(3 * DT, DT, [0.0], [0.0], [F_d / 100 * 0.99], _ref(True))
    assert c.state.axes[0].gate_adapt == 0


def test_phi_branch_on_sign_of_phi_dot():
    V, u_eq, F, cpl, eta, U, W, lam = 1.1, 2.0, -5.0, 0.3, 2.0, 0.5, 0.2, 25.0
    base = eta + U + cpl + W * abs(F)
    # Phi_dot >= 0 branch of (4.12): Phi_dot + lambda Phi = V(V-1)|u_eq| + V^2 (eta + ...)
    Phi = 0.1
    expect = V * (V - 1) * abs(u_eq) + V**2 * base - lam * Phi
    assert expect > 0
    assert Phi_dot(Phi, u_eq, F, cpl, eta, U, W, V, lam) == pytest.approx(expect)
    # Phi_dot < 0 branch: Phi_dot + lambda Phi / V^2 = (1 - 1/V)|u_eq| + (eta + ...)
    Phi = 0.5
    expect = (1 - 1 / V) * abs(u_eq) + base - lam * Phi / V**2
    assert expect < 0
    assert Phi_dot(Phi, u_eq, F, cpl, eta, U, W, V, lam) == pytest.approx(expect)


def test_k_phi_alpha_and_control_law_hand_values():
    lam, F_d, V = 25.0, -10.0, 1.1
    # (4.13): eta + U + coupling + W|F| + (V-1)|u|
    assert k_phi_target(-5.0, -3.0, 0.4, 2.0, 0.5, 0.2, V) == pytest.approx(2 + 0.5 + 0.4 + 1 + 0.3)
    # (4.17)
    assert sliding_variable(1e-3, 2e-3, 4e-4, 1e-3, 1e-5, lam) == pytest.approx(
        (2e-3 - 1e-3) + 2 * lam * (1e-3 - 4e-4) + lam**2 * 1e-5
    )
    # (4.18), gated
    assert minus_kp(3.0, 4.0, 1.0, 1.5, 0.01, 1, lam) == pytest.approx(2.5 + 2 * lam * 2 + 6.25)
    assert minus_kp(3.0, 4.0, 1.0, 1.5, 0.01, 0, lam) == 0.0
    # (4.10)
    u_eq = equivalent_control(1.5, 1e-3, -2e-3, lam)
    assert u_eq == pytest.approx(1.5 + 2 * lam * 2e-3 - lam**2 * 1e-3)
    s, Phi = 0.02, 0.1
    assert control_law(u_eq, s, Phi, lam, V) == pytest.approx(u_eq - lam * Phi / V * 0.2)
    assert control_law(u_eq, 1.0, Phi, lam, V) == pytest.approx(u_eq - lam * Phi / V)
    # (4.14) with the gate off: alpha decays as a critically damped second-order system
    assert alpha_ddot(
        0.1, -0.2, 0.0, 1e-7, 1e-9, -300.0, 0.3, 0.1, 0.5, s, Phi, 3e-7, 2.0, lam, F_d, V
    ) == pytest.approx(-2 * lam * -0.2 - lam**2 * 0.1)
    # with the gate on, every term of (4.14)
    th, thd, om, phi, mkp, g = 1e-7, 1e-9, -300.0, 3e-7, 2.0, 0.6
    forcing = (
        lam**2 * F_d * th
        + thd * om
        + (0.5 + 2 * lam * 0.1 + lam**2 * 0.3)
        - lam * Phi / V * sat(s / Phi)
        - (phi / th) * sat(mkp * th / phi)
    )
    got = alpha_ddot(0.1, -0.2, g, th, thd, om, 0.3, 0.1, 0.5, s, Phi, phi, mkp, lam, F_d, V)
    assert got == pytest.approx(forcing * g - 2 * lam * -0.2 - lam**2 * 0.1)


def test_reset_gives_initial_u_of_the_main_program():
    c = AdaptiveSlidingModeController(ControllerParams())
    x, xd = np.array([-0.06, -0.2]), np.array([0.01, 0.3])
    ref = np.array([[-0.07, 0.0, 0.17], [-0.21, 0.11, 0.0]])
    u = c.reset(0.0, x, xd, ref)
    lam = 25.0
    expect = ref[:, 2] - 2 * lam * (xd - ref[:, 1]) - lam**2 * (x - ref[:, 0])
    np.testing.assert_allclose(u, expect)
    st = c.state
    assert st.theta_hat == 1e-3
    assert [a.Phi_s for a in st.axes] == [0.1, 0.1] and [a.phi_p for a in st.axes] == [2.5e-3] * 2
    assert [a.F_error_at_gate for a in st.axes] == [3.0, 3.0]  # states[7,i] := -F_d
    assert [a.t_rise for a in st.axes] == [NEVER, NEVER]


def test_projection_keeps_theta_hat_in_bounds():
    p = ControllerParams(n_axes=1, gamma=1.0, theta_hat0=1e-4, F_d=-10)
    c = AdaptiveSlidingModeController(p)
    c.reset(0.0, [0.0], [0.0], _ref(True))
    for k in range(50):  # F = -0.5 > F_d: theta_hat grows fast
        c.step(k * DT, DT, [1e-6], [0.0], [-0.5], _ref(True))
    assert c.state.theta_hat == pytest.approx(1e-3)  # 1/k_min
    free = AdaptiveSlidingModeController(p.model_copy(update={"projection": False}))
    free.reset(0.0, [0.0], [0.0], _ref(True))
    for k in range(50):
        free.step(k * DT, DT, [1e-6], [0.0], [-0.5], _ref(True))
    assert free.state.theta_hat > 1e-3


@pytest.mark.parametrize("mode", ["sum", "select", "off"])
def test_two_axes_in_contact_sum_select_off(mode):
    p = ControllerParams(gamma=1e-9, F_d=-10, projection=False, adaptation=mode)
    c = AdaptiveSlidingModeController(p)
    ref = np.array([[0.1, 0.0, 0.0], [0.1, 0.0, 0.0]])
    c.reset(0.0, [0.0, 0.0], [0.0, 0.0], ref)
    c.step(0.0, DT, [1e-6, 0.0], [0.0, 0.0], [-2.0, 0.0], ref)  # axis 1 enters contact
    c.step(DT, DT, [1e-6, 1e-6], [0.0, 0.0], [-2.0, -5.0], ref)  # then axis 2
    st = c.state
    terms = [a.theta_hat_dot_term for a in st.axes]
    assert all(tm > 0 for tm in terms)
    expect = {"sum": sum(terms), "select": terms[1], "off": 0.0}[mode]
    assert st.theta_hat_dot == pytest.approx(expect)
    assert st.selected_axis == 1


def test_continuous_derivatives_are_the_discrete_step_in_the_limit():
    """The Euler step with a tiny dt reproduces ``derivatives`` (one definition, two uses)."""
    p = ControllerParams(F_d=-10, gamma=1e-9, projection=False, theta_hat0=1e-6, phi_p0=2.5e-6)
    c = AdaptiveSlidingModeController(p)
    rng = np.random.default_rng(3)

    def ref(t):
        return np.array([[0.1 + 0.01 * t, 0.01, 0.0], [-0.2 + 0.05 * math.sin(t), 0.05, 0.0]])

    x = np.array([2e-6, -0.2])
    xd = np.array([1e-4, 0.05])
    F = np.array([-2.0, 0.0])
    c.reset(0.0, x, xd, ref(0.0))
    t = 0.0
    for _ in range(150):  # let the gates settle (L on for axis 1 and -kp gate on after t1)
        x_j = x + 1e-6 * rng.standard_normal(2)
        c.step(t, 2e-3, x_j, xd, F, ref(t))
        t += 2e-3
    assert c.state.axes[0].gate_kp == 1 and c.state.axes[0].gate_adapt == 1
    h = 1e-9
    for _ in range(10):  # tiny steps bring the one-cycle lags (alpha_ddot, phi, u) to ~0
        # (phi <- (V-1)|u| <- alpha_ddot <- k phi is a loop of gain ~0.1 the lag breaks)
        c.step(t, h, x, xd, F, ref(t))
        t += h
    z0 = c.continuous_state()
    u_c, zd = c.derivatives(t, z0.tolist(), x.tolist(), xd.tolist(), F.tolist(), ref(t).tolist())
    u_d = c.step(t, h, x, xd, F, ref(t))
    z1 = c.continuous_state()
    fd = (z1 - z0) / h
    zd = np.array(zd)
    np.testing.assert_allclose(u_d, u_c, rtol=1e-5, atol=1e-9)  # lag of one h remains
    for i in range(2):
        k = 7 * i
        for j in (1, 2, 4, 5, 6):  # alpha_dot, Phi_s, int_x_error, int_F_error, omega_bar
            assert fd[k + j] == pytest.approx(zd[k + j], rel=1e-4, abs=1e-6), (i, j)
        assert (z1[k] - z0[k]) / h == pytest.approx(z0[k + 1], rel=1e-4, abs=1e-9)  # alpha
    assert fd[-1] == pytest.approx(zd[-1], rel=1e-4)  # theta_hat
    # phi: the discrete step takes the quasi-static value phi* of (4.13), where the ODE's
    # phi_dot = target - phi/theta_hat vanishes
    for i in range(2):
        k = 7 * i
        assert abs(zd[k + 3]) < 1e-4 * abs(z0[k + 3] / z0[-1])


def test_update_gates_applies_jumps():
    p = ControllerParams(n_axes=1, F_d=-10, projection=False, theta_hat0=1e-6, t1=0.25)
    c = AdaptiveSlidingModeController(p)
    c.reset(0.0, [0.0], [0.0], _ref(False))
    c.update_gates(1e-9, [0.0], [0.0], [0.0], _ref(False))
    z = c.update_gates(1.0, [0.0], [0.0], [0.0], _ref(True))  # L rises
    assert c.state.axes[0].L_prev == 1 and c.next_gate_time() == pytest.approx(1.25)
    z[5] = 3.0  # some integral of F~ accumulated
    z = c.update_gates(1.25 + 1e-9, [2e-6], [1e-4], [-20.0], _ref(True), z)
    ax = c.state.axes[0]
    assert ax.gate_kp == 1 and ax.gate_adapt == 1
    assert z[5] == 0.0 and ax.int_F_error == 0.0
    assert ax.F_error_at_gate == pytest.approx(-2e-6 / 1e-6 + 10)
    assert ax.F_error_dot_at_gate == pytest.approx(-1e-4 / 1e-6)
    z[6] = -100.0
    z = c.update_gates(2.0, [-1e-3], [0.0], [0.0], _ref(True), z)  # contact lost
    assert c.state.axes[0].gate_adapt == 0 and z[6] == 0.0


def test_internals_are_flat_and_named():
    c = AdaptiveSlidingModeController(ControllerParams())
    c.reset(0.0, [0, 0], [0, 0], np.zeros((2, 3)))
    c.step(0.0, 4e-3, [0, 0], [0, 0], [0, 0], np.zeros((2, 3)))
    d = c.internals()
    for key in (
        "alpha1", "alpha2", "s1", "minus_kp1", "Phi_s1", "k_phi_p1", "gate_L1", "gate_lpf1",
        "gate_adapt1", "gate_kp1", "theta_hat", "k_hat", "u1", "u2",
    ):  # fmt: skip
        assert key in d and isinstance(d[key], float)
    assert d["k_hat"] == pytest.approx(1e3)


def test_internals_reader_gives_the_internals_without_the_dict():
    """The loop's per-cycle record reads the internals through internals_reader: the same
    values, in the order asked, across reset (a new state object) and contact."""
    c = AdaptiveSlidingModeController(ControllerParams())
    names = [k for k in c.internals() if k != "t"][::-1]
    read = c.internals_reader(names)
    c.reset(0.0, [0, 0], [0, 0], np.zeros((2, 3)))
    for k in range(300):
        F = (-2.0 if k > 100 else 0.0, 0.0)
        c.step(k * 4e-3, 4e-3, [0.001 * k, 0], [0.1, 0], F, np.zeros((2, 3)))
        d = c.internals()
        assert read().tolist() == [d[n] for n in names]
    assert c.internals()["gate_L1"] == 1.0
    with pytest.raises(KeyError, match="alpha3"):
        c.internals_reader(["alpha3"])
    with pytest.raises(KeyError, match="nope1"):
        c.internals_reader(["nope1"])
