"""Unit tests of the controllers' building blocks: RESO (6)–(13), command filter (4),
compensation system (16), and the CBC's analytic virtual-control derivatives (52)."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import fjm_gym  # noqa: F401  (registers FJM-v0)
from fjm_agents import CBC, RBCFC
from fjm_agents.runners.closed_loop import simulate
from fjm_agents.blocks.command_filter import command_filter_matrices, command_filter_step
from fjm_agents.blocks.compensation import compensation_matrices, compensation_step
from fjm_agents.blocks.reso import reso_decay, reso_estimate, reso_step
from fjm_gym.params import PAPER_PARAMS

H = 1e-4  # the env's control period
BETA = 50.0  # Section 5: β1 = β2 = 50


def run_reso(v: np.ndarray, f: np.ndarray, beta: float = BETA, h: float = H) -> np.ndarray:
    """Feed the RESO block the sampled measurement ``v_k`` and known part ``f_k``; return d̂_k."""
    decay = reso_decay(beta, h)
    p = 0.0
    out = np.empty(v.size)
    for k in range(v.size):
        out[k] = reso_estimate(p, beta, v[k])
        p = reso_step(p, beta, decay, v[k], f[k])
    return out


# -- RESO ---------------------------------------------------------------------------------------
def test_reso_error_decays_at_rate_beta():
    # (12) with a constant disturbance (ḋ = 0): d̃̇ = −β d̃, so d̃ decays as e^{−βt}. The block
    # integrates ṗ exactly with the measurement held, so per period the error contracts by
    # exactly e^{−βh} towards a fixed point; the hold makes that fixed point d(βh/(1−e^{−βh}) − 1)
    # ≈ d·βh/2 = 2.5e-3·d instead of 0.
    d, n = 3.0, 2000
    t = np.arange(n) * H
    v = d * t  # v̇ = f + d with f = 0, v(0) = 0
    err = run_reso(v, np.zeros(n)) - d
    q = math.exp(-BETA * H)
    fixed = d * (BETA * H / (1 - q) - 1)
    assert abs(fixed) <= d * BETA * H / 2 * 1.01
    expected = fixed + (err[0] - fixed) * q ** np.arange(n)
    np.testing.assert_allclose(err, expected, rtol=1e-9, atol=1e-12)
    assert abs(err[0]) == pytest.approx(d)  # d̂(0) = p(0) + βv(0) = 0
    assert abs(err[-1] - fixed) < 1e-3 * d  # e^{−βt} at t = 0.2 s: 4.5e-5


@pytest.mark.parametrize("omega", [2 * math.pi, 100.0])  # the paper's 1 Hz, and faster than β
def test_reso_obeys_theorem1_and_eq13_for_a_sinusoid(omega):
    # d = A sin ωt, f = 0. The continuous error (12)–(13), d̃̇ = −β d̃ − ḋ, settles to
    # −Aω(β cos ωt + ω sin ωt)/(β² + ω²), and Theorem 1 bounds it by max|ḋ|/β = Aω/β.
    # The sampled block differs from (13) by its hold: the measurement held over the period
    # lags by h/2, which costs at most (βh/2)·max|v̇| + (h/2)·max|v̈| (v̇ = d here).
    A, n = 6.0, 40_000  # A: the amplitude of the paper's d1 = 0.3 sin(2πt)/I
    t = np.arange(n) * H
    v = -A / omega * np.cos(omega * t)
    err = run_reso(v, np.zeros(n)) - A * np.sin(omega * t)
    settled = t >= 10 / BETA  # e^{−10}: the initial error is gone
    forced = -A * omega * (BETA * np.cos(omega * t) + omega * np.sin(omega * t)) / (BETA**2 + omega**2)
    hold = BETA * H / 2 * A + H / 2 * A * omega
    assert np.max(np.abs(err[settled] - forced[settled])) <= hold
    bound = A * omega / BETA
    assert np.max(np.abs(err[settled])) <= bound + hold
    # the bound is not vacuous: the forced amplitude Aω/√(β²+ω²) is attained
    assert np.max(np.abs(err[settled])) >= A * omega / math.hypot(BETA, omega) - hold


def test_model_assisted_reso_cancels_the_known_part():
    # (8)/(9): with the known part f given, d̂ estimates d alone even when f is 17× larger;
    # the plain RESO (6)/(7) (f not given) estimates f + d instead. Tolerance: the hold error
    # of the previous test, with v̇ = f + d and v̈ = ḟ + ḋ.
    A, omega, F, nu, n = 6.0, 2 * math.pi, 100.0, 30.0, 40_000
    t = np.arange(n) * H
    v = F / nu * np.sin(nu * t) - A / omega * np.cos(omega * t)
    f = F * np.cos(nu * t)
    d = A * np.sin(omega * t)
    settled = t >= 10 / BETA
    forced = -A * omega * (BETA * np.cos(omega * t) + omega * np.sin(omega * t)) / (BETA**2 + omega**2)
    hold = BETA * H / 2 * (F + A) + H / 2 * (F * nu + A * omega)
    err = run_reso(v, f) - d
    assert np.max(np.abs(err[settled] - forced[settled])) <= hold
    plain = run_reso(v, np.zeros(n)) - d  # now d̂ ≈ f + d
    assert np.max(np.abs(plain[settled])) > 0.5 * F


def test_reso_in_closed_loop_obeys_theorem1():
    # RBCFC on the paper scenario: the true d1, d2 (recorded by the env) against the RESO
    # estimates. After t = 1 s (transient e^{−50}), |d̃_i| ≤ max|ḋ_i|/β_i (Theorem 1, max over
    # t ≥ 0.9 s: 5/β covers the memory of the filter) plus the hold error (βh/2)·max|v̇| +
    # (h/2)·max|v̈|, where v̈ = ḟ + ḋ is the rate of v̇ inside a period (the torque is held, so
    # only the state-dependent known part moves: ġ1 and ġ2 below, from eq. (3)).
    env = gym.make("FJM-v0", scenario="paper")
    tr = simulate(RBCFC(env), env, seed=0, n_steps=20_000)
    assert not tr.diverged
    p = PAPER_PARAMS
    t, x = tr.t, tr.x
    mgl = p.M * p.g * p.L
    known_rate = {
        "d1": -p.K / p.I * (x[:, 1] - x[:, 3]) - mgl / p.I * np.cos(x[:, 0]) * x[:, 1],  # d/dt (x3 + g1)
        "d2": p.K / p.J * (x[:, 1] - x[:, 3]),  # d/dt g2
    }
    for i, name, v_index in ((0, "d1", 1), (1, "d2", 3)):
        d = tr.d[:, i]
        d_dot = np.gradient(d, H)
        v_dot = np.gradient(x[:, v_index], H)
        memory = t >= 0.9
        hold = BETA * H / 2 * np.max(np.abs(v_dot[memory])) + H / 2 * np.max(np.abs(known_rate[name] + d_dot)[memory])
        err = tr.signals[f"{name}_hat"] - d[:-1]
        settled = t[:-1] >= 1.0
        assert np.max(np.abs(err[settled])) <= np.max(np.abs(d_dot[memory])) / BETA + hold, name
        assert np.max(np.abs(err[settled])) < 0.2 * np.max(np.abs(d[memory]))  # it does estimate d


def test_reso_decay_rejects_bad_beta():
    with pytest.raises(ValueError, match="beta"):
        reso_decay(0.0, H)
    with pytest.raises(ValueError, match="beta"):
        reso_decay(float("nan"), H)


# -- command filter -----------------------------------------------------------------------------
def filter_errors(omega_n: float, zeta: float = 0.8, amplitude: float = 1.0, rate: float = 2.0, seconds: float = 3.0):
    """Max |z − α| and |z_d − α̇| of the SCF driven by α = A sin(Ωt), after its transient."""
    m = command_filter_matrices(omega_n, zeta, H)
    n = int(round(seconds / H))
    t = np.arange(n) * H
    alpha = amplitude * np.sin(rate * t)
    alpha_dot = amplitude * rate * np.cos(rate * t)
    z = zd = 0.0
    ez = np.empty(n)
    ezd = np.empty(n)
    for k in range(n):
        ez[k], ezd[k] = z - alpha[k], zd - alpha_dot[k]
        z, zd = command_filter_step(z, zd, alpha[k], m)
    settled = t >= 0.5 + 10 / (zeta * omega_n)
    return np.max(np.abs(ez[settled])), np.max(np.abs(ezd[settled]))


def test_command_filter_error_shrinks_as_omega_n_grows():
    # For Ω ≪ ω_n the SCF (4) lags its input by 2ζ/ω_n seconds, and the held (ZOH) input adds
    # h/2: |z − α| → AΩ(2ζ/ω_n + h/2), and |z_d − α̇| → AΩ²(2ζ/ω_n + h/2). Neglected terms are
    # of relative order (Ω/ω_n)² ≤ 4e-4, so 2 % (z) and 10 % (z_d, which also carries the
    # ripple of the staircase input) are generous and still fail for a wrong ω_n or ζ.
    A, rate, zeta = 1.0, 2.0, 0.8
    errors = {wn: filter_errors(wn, zeta, A, rate) for wn in (100.0, 300.0, 1000.0, 3000.0)}
    ez = [errors[wn][0] for wn in errors]
    assert all(a > b for a, b in zip(ez, ez[1:]))
    for wn, (e_z, e_zd) in errors.items():
        lag = 2 * zeta / wn + H / 2
        assert e_z == pytest.approx(A * rate * lag, rel=0.02), wn
        if wn <= 1000.0:  # at ω_n h = 0.3 the staircase ripple dominates z_d
            assert e_zd == pytest.approx(A * rate**2 * lag, rel=0.10), wn


def test_command_filter_matrices_reject_bad_arguments():
    for kwargs in ({"omega_n": 0.0}, {"zeta": -1.0}, {"dt": float("inf")}):
        args = {"omega_n": 1100.0, "zeta": 0.8, "dt": H, **kwargs}
        with pytest.raises(ValueError, match=next(iter(kwargs))):
            command_filter_matrices(**args)


# -- compensation system ------------------------------------------------------------------------
def rbcfc_compensation():
    p = PAPER_PARAMS
    rates = (7.0, 25.0 / p.I, 8.0, 8.0)  # (16) with the Section 5 gains: k1, k2/I, k3, k4
    return rates, p.K / p.I, compensation_matrices(rates, p.K / p.I, H)


def test_compensation_stays_exactly_zero_when_filters_are_exact():
    # ξ(0) = 0 and z_i = α_i: (16) has the solution ξ ≡ 0, and the exact-ZOH update keeps every
    # component exactly 0.0 (a multiply-add of zeros), not merely small.
    _, _, m = rbcfc_compensation()
    xi = np.zeros(4)
    for _ in range(10_000):
        compensation_step(xi, 0.0, 0.0, 0.0, m)
    assert np.all(xi == 0.0)
    compensation_step(xi, 1e-3, 0.0, 0.0, m)
    assert np.all(xi[:1] != 0.0) and xi[1] == 0.0  # a filter error on z1 drives ξ1 only


def test_compensation_matches_eq16():
    # (16) written out independently, integrated by an accurate ODE solver over 20 periods with
    # the filter errors held: the block's exact ZOH update agrees to the solver's tolerance.
    (c1, c2, c3, c4), kappa, m = rbcfc_compensation()
    f1, f2, f3 = 0.3, -0.2, 0.5

    def rhs(_, xi):
        return [-c1 * xi[0] + xi[1] + f1, -c2 * xi[1] + kappa * (xi[2] + f2), -c3 * xi[2] + xi[3] + f3, -c4 * xi[3]]

    xi = np.array([0.1, -0.05, 0.02, 0.01])
    ref = solve_ivp(rhs, (0.0, 20 * H), xi, method="DOP853", rtol=1e-12, atol=1e-14).y[:, -1]
    for _ in range(20):
        compensation_step(xi, f1, f2, f3, m)
    np.testing.assert_allclose(xi, ref, rtol=1e-9, atol=1e-12)


# -- CBC derivatives ----------------------------------------------------------------------------
def cbc_difference_errors(dt: float, seconds: float = 0.6, start: float = 0.1) -> dict[int, tuple[float, float]]:
    """CBC on the paper scenario without disturbance (nominal model = plant): central
    differences of the recorded α_i against the analytic α̇_i; (max error, max |α̇_i|) for t ≥ start."""
    env = gym.make("FJM-v0", scenario="paper", disturbance="none", dt=dt)
    tr = simulate(CBC(env), env, seed=0, n_steps=int(round(seconds / dt)))
    assert not tr.diverged
    t = tr.t[1:-2]
    window = t >= start
    out = {}
    for i in (1, 2, 3):
        alpha = tr.signals[f"alpha{i}"]
        numeric = (alpha[2:] - alpha[:-2]) / (2 * dt)
        analytic = tr.signals[f"alpha{i}_dot"][1:-1]
        out[i] = (float(np.max(np.abs(numeric - analytic)[window])), float(np.max(np.abs(analytic[window]))))
    return out


def test_cbc_analytic_derivatives_match_central_differences():
    # Without disturbance the nominal model is the plant, so the chain-rule α̇_i are the exact
    # time derivatives of the recorded α_i(t). A central difference differs from them by
    # O(h²) (the roundoff ε·|α|/h ~ 1e-11 is negligible): the error must be small and shrink
    # about 4× when h halves (we accept > 3×). A wrong term in α̇_i would leave an error
    # that does not vanish with h. The first 0.1 s (torques of 10³ N·m) is left out: there
    # the O(h²) term is large, not wrong.
    coarse = cbc_difference_errors(1e-4)
    fine = cbc_difference_errors(5e-5)
    for i in (1, 2, 3):
        err, scale = coarse[i]
        assert err <= 1e-3 * scale, (i, err, scale)
        assert fine[i][0] < err / 3, (i, fine[i][0], err)


def test_regenerating_cbc_laws_changes_nothing():
    pytest.importorskip("sympy")
    from fjm_agents.controllers.codegen.cbc import TARGET, render

    assert render() == TARGET.read_text(), "agents/controllers/cbc_laws.py differs from `python -m fjm_agents.controllers.codegen.cbc`"
