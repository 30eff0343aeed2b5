"""The magnitude/rate-limited second-order command filter against its theory."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from fjm_agents.blocks.command_filter import command_filter_matrices, command_filter_step
from fjm_agents.blocks.limited_command_filter import (
    LCF_SIZE,
    limited_command_filter_matrices,
    limited_command_filter_step,
    magnitude_overshoot_bound,
)

OMEGA_N, ZETA, DT = 1100.0, 0.8, 1e-4  # the paper's filter at 10 kHz


def run(alpha, lo, hi, rate, dt=DT, omega_n=OMEGA_N, zeta=ZETA, z0=0.0, zd0=0.0):
    m = limited_command_filter_matrices(omega_n, zeta, dt)
    z, zd = z0, zd0
    out = np.empty((len(alpha) + 1, 2))
    out[0] = z, zd
    for k, a in enumerate(alpha):
        z, zd = limited_command_filter_step(z, zd, a, lo, hi, rate, m)
        out[k + 1] = z, zd
    return out


def test_matrices_extend_the_linear_filter():
    m = limited_command_filter_matrices(OMEGA_N, ZETA, DT)
    assert m.shape == (LCF_SIZE,)
    np.testing.assert_array_equal(m[:6], command_filter_matrices(OMEGA_N, ZETA, DT))
    assert m[6] == OMEGA_N / (2 * ZETA)
    a = 2 * ZETA * OMEGA_N
    e = math.exp(-a * DT)  # the rate-limited mode: z_d is a first-order lag of rate a
    assert m[7] == pytest.approx(e, rel=1e-14)
    assert m[8] == pytest.approx((1 - e) / a, rel=1e-12)
    assert m[9] == pytest.approx(DT - (1 - e) / a, rel=1e-9)


@pytest.mark.parametrize("lo, hi, rate", [(-math.inf, math.inf, math.inf), (-50.0, 50.0, 1e4)])
def test_inside_the_linear_range_it_is_the_paper_filter_bit_for_bit(lo, hi, rate):
    """No limit acts (a smooth input of amplitude 1, rate 2 rad/s, far from 50 and 1e4): the same
    numbers as the unlimited filter (4)."""
    m = limited_command_filter_matrices(OMEGA_N, ZETA, DT)
    m_lin = command_filter_matrices(OMEGA_N, ZETA, DT)
    t = np.arange(20_000) * DT
    alpha = np.sin(2 * t) + 0.3 * np.cos(7 * t)
    z, zd, zl, zdl = 0.4, 0.0, 0.4, 0.0
    for a in alpha:
        z, zd = limited_command_filter_step(z, zd, a, lo, hi, rate, m)
        zl, zdl = command_filter_step(zl, zdl, a, m_lin)
        assert z == zl and zd == zdl


@pytest.mark.parametrize("step", [10.0, -10.0])
def test_limits_are_honoured_on_a_large_step(step):
    """A step far beyond the magnitude limit: |z_d| ≤ R at every sample, z ends at the limit and
    passes it by no more than the linear overshoot from the rate limit (plus one sample of travel
    at rate R before the mode switch is seen)."""
    lo, hi, rate = -1.0, 1.0, 20.0
    out = run(np.full(20_000, step), lo, hi, rate)
    assert np.all(np.abs(out[:, 1]) <= rate)
    limit = hi if step > 0 else lo
    overshoot = magnitude_overshoot_bound(OMEGA_N, ZETA, rate) + rate * DT
    assert np.max(np.abs(out[:, 0])) <= 1.0 + overshoot
    assert out[-1, 0] == pytest.approx(limit, abs=1e-12)
    assert out[-1, 1] == pytest.approx(0.0, abs=1e-9)


def test_rate_limited_ramp_has_slope_r():
    """While the rate command is saturated, z_d approaches R as the lag 1 − exp(−2ζω_n t) and z
    ramps with slope R: after 20 time constants, one sample moves z by R·dt to rounding."""
    rate = 5.0
    out = run(np.full(2_000, 100.0), -math.inf, math.inf, rate)
    a = 2 * ZETA * OMEGA_N
    k = np.arange(1, 50)
    np.testing.assert_allclose(out[k, 1], rate * (1 - np.exp(-a * k * DT)), rtol=1e-12)
    slope = np.diff(out[1000:1100, 0]) / DT
    np.testing.assert_allclose(slope, rate, rtol=1e-9)


@pytest.mark.parametrize("target", [0.3, -0.7])
def test_steady_state_tracks_a_constant_within_the_limits(target):
    out = run(np.full(5_000, target), -1.0, 1.0, 3.0, z0=0.0)
    assert out[-1, 0] == pytest.approx(target, abs=1e-12)
    assert out[-1, 1] == pytest.approx(0.0, abs=1e-10)


def test_state_dependent_limits_move_with_lo_and_hi():
    """The limits are arguments of every step (RBCFC's motor-angle filter moves them with the link
    angle): the output follows the window's edge when the input is beyond it."""
    m = limited_command_filter_matrices(OMEGA_N, ZETA, DT)
    z, zd = 0.0, 0.0
    for k in range(20_000):
        centre = 0.5 * math.sin(k * DT)
        z, zd = limited_command_filter_step(z, zd, 10.0, centre - 0.1, centre + 0.1, math.inf, m)
    # z follows centre + 0.1 with the filter's lag 2ζ/ω_n (slope of the edge ≤ 0.5 rad/s)
    assert z == pytest.approx(0.5 * math.sin(20_000 * DT) + 0.1, abs=0.5 * 2 * ZETA / OMEGA_N + 1e-6)


def continuous(lo, hi, rate, alpha, t_end):
    def f(_t, s):
        rho = min(max(OMEGA_N / (2 * ZETA) * (min(max(alpha, lo), hi) - s[0]), -rate), rate)
        return [s[1], 2 * ZETA * OMEGA_N * (rho - s[1])]

    return solve_ivp(f, (0.0, t_end), [0.0, 0.0], method="DOP853", rtol=1e-11, atol=1e-13, max_step=2e-5,
                     dense_output=True)


def test_discretisation_converges_to_the_continuous_filter():
    """The held-mode discretisation is exact in each mode and decides the mode at the samples
    only, so it departs from the continuous limited filter only through a mode switch seen up to
    one sample late: the error stays below one sample of travel at the rate limit, R·dt, and
    shrinks with dt."""
    lo, hi, rate, t_end = -1.0, 1.0, 20.0, 0.1
    sol = continuous(lo, hi, rate, 10.0, t_end)
    errors = []
    for dt in (1e-4, 5e-5, 2.5e-5):
        n = int(round(t_end / dt))
        out = run(np.full(n, 10.0), lo, hi, rate, dt=dt)
        t = np.arange(n + 1) * dt
        errors.append(np.max(np.abs(out[:, 0] - sol.sol(t)[0])))
        assert errors[-1] < rate * dt
    assert errors[0] > errors[1] > errors[2]


def test_overshoot_bound_is_zero_when_critically_damped_and_positive_below():
    assert magnitude_overshoot_bound(OMEGA_N, 1.0, 10.0) == 0.0
    b = magnitude_overshoot_bound(OMEGA_N, ZETA, 10.0)
    assert 0.0 < b < 2 * ZETA * 10.0 / OMEGA_N  # smaller than the width of the linear band


def test_matrices_reject_bad_arguments():
    for args in ({"omega_n": 0.0}, {"zeta": -1.0}, {"dt": math.nan}):
        with pytest.raises(ValueError, match=next(iter(args))):
            limited_command_filter_matrices(**{"omega_n": OMEGA_N, "zeta": ZETA, "dt": DT, **args})
