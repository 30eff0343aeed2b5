"""The RBCFC's α1 feed-forward ``alpha1_feedforward`` (our extension, not in the paper)."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import fjm_gym  # noqa: F401  (registers FJM-v0)
from fjm_agents import RBCFC, make_policy
from fjm_agents.runners.closed_loop import simulate
from fjm_agents.controllers.sampling import sampling_limit

SLOW_SINE = {"kind": "sine", "amplitude": 0.5, "frequency": 0.5}


def run(n_steps: int = 20_000, scenario: str = "paper", env_kwargs=None, **policy_kwargs):
    env = gym.make("FJM-v0", scenario=scenario, **(env_kwargs or {}))
    policy = RBCFC(env, **policy_kwargs)
    return policy, simulate(policy, env, seed=3, n_steps=n_steps)


def assert_same_trajectory(a, b) -> None:
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.u, b.u)
    for name in a.signals:
        np.testing.assert_array_equal(a.signals[name], b.signals[name], err_msg=name)


@pytest.mark.parametrize("scenario", ["paper", "paper-noise"])
def test_no_feedforward_is_the_paper_law_bit_for_bit(scenario):
    paper, tr = run(scenario=scenario)
    # α1 is exactly −k1 e1 + ẏ_d at every step (the residual 0.0 added as in the kernel)
    n = tr.u.size
    np.testing.assert_array_equal(tr.signals["alpha1"], -paper.gains["k1"] * tr.signals["e1"] + tr.ref[:n, 1] + 0.0)
    for off in (0.0, 0):
        _, other = run(scenario=scenario, alpha1_feedforward=off)
        assert_same_trajectory(other, tr)


def test_feedforward_adds_tau_times_the_reference_acceleration():
    tau = 2e-3
    policy, tr = run(alpha1_feedforward=tau)
    n = tr.u.size
    expected = -policy.gains["k1"] * tr.signals["e1"] + tr.ref[:n, 1] + 0.0 + tau * tr.ref[:n, 2]
    np.testing.assert_array_equal(tr.signals["alpha1"], expected)
    assert np.any(tr.ref[:n, 2] != 0.0)  # the term did act


@pytest.mark.parametrize("preset", [None, "tuned-2Nm"])
def test_filter_delay_is_two_zeta_over_omega_n_bit_for_bit(preset):
    kw = {} if preset is None else {"preset": preset}
    policy, tr = run(alpha1_feedforward="filter-delay", **kw)
    tau = 2.0 * policy.gains["zeta"] / policy.gains["omega_n"]
    assert policy.alpha1_feedforward_tau == tau
    _, explicit = run(alpha1_feedforward=tau, **kw)
    assert_same_trajectory(tr, explicit)


def test_feedforward_through_preset_make_policy_and_repr():
    env = gym.make("FJM-v0")
    a = RBCFC(env, preset="tuned-2Nm", alpha1_feedforward="filter-delay")
    b = make_policy("rbcfc", env, preset="tuned-2Nm", alpha1_feedforward="filter-delay")
    assert a.gains == b.gains and a.gains["alpha1_feedforward"] == "filter-delay"
    assert a.gains["k1"] == RBCFC(env, preset="tuned-2Nm").gains["k1"]
    np.testing.assert_array_equal(a.constants, b.constants)
    assert "alpha1_feedforward=filter-delay" in repr(a)
    assert RBCFC(env).gains["alpha1_feedforward"] is None and RBCFC(env).alpha1_feedforward_tau == 0.0


@pytest.mark.parametrize("bad", [-1e-3, math.nan, math.inf, "filter_delay", "", True, [0.003]])
def test_bad_feedforward_is_refused_naming_the_argument(bad):
    with pytest.raises(ValueError, match=r"alpha1_feedforward must be None, 'filter-delay' or a finite number"):
        RBCFC(alpha1_feedforward=bad)


@pytest.mark.parametrize("preset", [None, "tuned-2Nm"])
def test_sampling_limit_unchanged_by_the_feedforward(preset):
    # linearised at the origin with a zero reference, ÿ_d = 0: the term cannot move the limit
    kw = {} if preset is None else {"preset": preset}
    assert sampling_limit(RBCFC(alpha1_feedforward="filter-delay", **kw)) == sampling_limit(RBCFC(**kw))


def test_feedforward_removes_the_command_filter_lag_on_a_slow_sine():
    """Without a disturbance the tuned-2Nm RBCFC's error on a slow sine is mostly filter lag.

    The first filter delays α1 by τ = 2ζ/ω_n (3.1 ms here), so ė1 ≈ −k1 e1 + ẏ_d(t − τ) − ẏ_d(t)
    ≈ −k1 e1 − τ ÿ_d: for y_d = A sin ωt, e1 has RMS τ A ω² / (√2 √(k1² + ω²)) = 2.7e-4 rad
    (A = 0.5 rad, ω = π rad/s, k1 = 40.7). With α1 += τ ÿ_d the same expansion leaves
    −(τ²/2) y⃛_d, a factor τω/2 = 0.005 of that lag: what remains is the error the feed-forward
    does not address. The lag must therefore be the larger part of the error without it, and
    well over half must go. A wrong sign doubles the lag (≈ 2×); ẏ_d or y⃛_d in place of ÿ_d is
    in quadrature with the lag and cannot cancel it (≥ 1×).
    """
    kw = dict(n_steps=60_000, env_kwargs={"disturbance": "none", "reference": SLOW_SINE}, preset="tuned-2Nm")
    policy, off = run(**kw)
    _, on = run(alpha1_feedforward="filter-delay", **kw)
    assert not (off.diverged or on.diverged)
    steady = off.t > 2.4
    rms_off = float(np.sqrt(np.mean(off.e1[steady] ** 2)))
    rms_on = float(np.sqrt(np.mean(on.e1[steady] ** 2)))
    g = policy.gains
    tau, omega = 2 * g["zeta"] / g["omega_n"], math.pi
    lag = tau * 0.5 * omega**2 / (math.sqrt(2) * math.hypot(g["k1"], omega))
    assert 0.5 * rms_off < lag < 1.5 * rms_off  # the modelled lag is most of the error without the term
    assert rms_on < 0.5 * rms_off, (rms_on, rms_off)
