"""The saturation-aware RBCFC (limited command filters, compensation, anti-windup) under the
``saturation`` scenario's torque limits, against the goals of a torque-limited joint."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

import gymnasium as gym

import fjm_gym  # noqa: F401  (registers FJM-v0)
from fjm_agents.runners.closed_loop import simulate
from fjm_agents.controllers.rbcfc import LIMIT_NAMES, RBCFC, default_limits
from fjm_agents.commands.saturation_report import saturation_metrics
from fjm_gym.params import PAPER_PARAMS

U_MAXES = (2.0, 5.0, 10.0)


@pytest.mark.parametrize("u_max", U_MAXES)
def test_plain_rbcfc_diverges_and_aware_meets_the_goals(u_max):
    """The paper's RBCFC asks for kN·m at start-up and diverges under these limits; the
    saturation-aware one, with limits derived from u_max and the plant, is bounded, settles within
    0.01 rad by 0.5 s, keeps the steady error of the unlimited controller (≤ 3e-4 rad) and is at
    the torque limit less than 1 % of the time."""
    env = gym.make("FJM-v0", scenario="saturation", u_max=u_max)
    assert simulate(RBCFC(env), env, seed=0, n_steps=100_000).diverged
    aware = RBCFC(env, saturation="aware")
    m = saturation_metrics(simulate(aware, env, seed=0, n_steps=100_000), u_max)
    assert m["bounded"]
    assert m["steady_max_e1"] <= 3e-4
    assert m["settle_s"] <= 0.5
    assert m["saturated_fraction"] < 0.01


def scaled(limits, **factors):
    return {k: v * factors.get(k, 1.0) for k, v in limits.items()}


NEIGHBOURS = [{name: f} for name in ("link_accel_limit", "deflection_limit", "motor_accel_limit")
              for f in (0.7, 1.4)] + [{"link_accel_limit": 0.7, "deflection_limit": 0.7, "motor_accel_limit": 0.7}]


@pytest.mark.parametrize("u_max", U_MAXES)
def test_a_neighbourhood_of_the_default_limits_converges(u_max):
    """Convergence must not hang on the exact default: each derived limit ×0.7 and ×1.4 alone, and
    all three ×0.7 together, still converge to the steady error of the defaults (6 s runs, steady
    window 5–6 s). (Beyond the torque budget in several limits at once, e.g. all ×1.4 at 10 N·m,
    the loop falls into a bounded limit cycle: docs/hardware.md, "Torque limits".)"""
    env = gym.make("FJM-v0", scenario="saturation", u_max=u_max)
    base = default_limits(u_max, PAPER_PARAMS)
    for factors in NEIGHBOURS:
        policy = RBCFC(env, saturation="aware", **scaled(base, **factors))
        m = saturation_metrics(simulate(policy, env, seed=0, n_steps=60_000), u_max)
        assert m["bounded"] and m["steady_max_e1"] <= 3e-4, (factors, m)


def test_default_limits_follow_from_the_torque_limit_and_the_plant():
    p = PAPER_PARAMS
    lim = default_limits(5.0, p)
    assert lim["link_accel_limit"] == pytest.approx((5.0 - p.M * p.g * p.L) / p.I)
    assert lim["deflection_limit"] == pytest.approx(5.0 / p.K)
    assert lim["motor_accel_limit"] == pytest.approx(5.0 / p.J)
    assert lim["link_speed_limit"] == math.inf and lim["motor_speed_limit"] == math.inf
    env = gym.make("FJM-v0", scenario="saturation", u_max=5.0)
    assert RBCFC(env, saturation="aware").limits == lim
    assert RBCFC(env).limits is None


def test_aware_is_copied_and_rebuilt_as_the_same_controller():
    env = gym.make("FJM-v0", scenario="saturation", u_max=2.0)
    policy = RBCFC(env, saturation="aware", deflection_limit=0.3)
    again = RBCFC(env, **{k: v for k, v in policy.gains.items()})
    np.testing.assert_array_equal(again.constants, policy.constants)
    np.testing.assert_array_equal(copy.deepcopy(policy).constants, policy.constants)
    assert policy.gains["xi4_rate"] == "lyapunov" and RBCFC(env).gains["xi4_rate"] == "printed"


@pytest.mark.parametrize("kwargs, match", [
    ({"saturation": "on"}, "saturation"),
    ({"deflection_limit": 0.3}, "deflection_limit.*saturation='aware'"),
    ({"saturation": "aware", "motor_accel_limit": -1.0}, "motor_accel_limit"),
    ({"saturation": "aware", "link_accel_limit": "1"}, "link_accel_limit"),
    ({"saturation": "aware", "u_max": 1.0}, "u_max"),
])
def test_bad_options_name_themselves(kwargs, match):
    env = gym.make("FJM-v0", scenario="saturation")
    with pytest.raises(ValueError, match=match):
        RBCFC(env, **kwargs)


def test_limit_names_are_the_constructor_options():
    env = gym.make("FJM-v0", scenario="saturation")
    assert set(RBCFC(env, saturation="aware").limits) == set(LIMIT_NAMES)


def test_predict_in_the_gymnasium_loop_is_the_compiled_loop_bit_for_bit():
    """``env.step(policy.predict(obs))`` and :func:`simulate` run the same saturation-aware
    controller through the start-up, where the torque and the filters saturate."""
    env = gym.make("FJM-v0", scenario="saturation", u_max=2.0)
    n = 3_000
    trajectory = simulate(RBCFC(env, saturation="aware"), env, seed=0, n_steps=n)
    policy = RBCFC(env, saturation="aware")
    obs, _ = env.reset(seed=0)
    torques = []
    for _ in range(n):
        obs, _, terminated, truncated, info = env.step(policy.predict(obs)[0])
        torques.append(info["torque"])
    np.testing.assert_array_equal(np.array(torques), trajectory.u)
    assert np.any(np.abs(trajectory.u) == 2.0)  # the limit was reached
