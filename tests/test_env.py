"""FJM-v0 as a Gymnasium environment: API checkers, reproducibility, soak, info, episode ends,
reset options, rendering, and equality with the compiled closed loop."""

from __future__ import annotations

import math
import re
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gymnasium_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import fjm_gym
from fjm_gym.disturbances import compile_disturbance
from fjm_gym.dynamics import lumped_disturbances, w2_inertia
from fjm_gym.references import compile_reference, evaluate_reference

SCENARIOS = list(fjm_gym.SCENARIOS)
DEFAULT_X0 = np.array([0.5, 0.0, 0.0, 0.0])


def _warnings_not_accepted(records, accepted: dict[str, str]) -> list[str]:
    """Messages of recorded warnings that match none of the ``accepted`` patterns."""
    return [str(r.message) for r in records if not any(re.search(p, str(r.message)) for p in accepted)]


# -- API checkers ------------------------------------------------------------------------------

#: Warnings accepted from gymnasium's check_env on ``env.unwrapped`` (pattern -> why): none.
#: (It used to be usual to accept "float64 observation" or "unbounded Box" remarks; FJM-v0 has
#: finite bounds, and float64 is what gymnasium recommends for a physical state.)
GYMNASIUM_ACCEPTED: dict[str, str] = {}

#: Warnings accepted from gymnasium's check_env on the *wrapped* ``gym.make`` env.
GYMNASIUM_WRAPPED_ACCEPTED = {
    # The checker's own advice when it is given a wrapped env (it then checks through
    # TimeLimit/OrderEnforcing/PassiveEnvChecker, which is also what users see).
    "is different from the unwrapped version": "check_env recommends env.unwrapped; we check both",
}

#: Warnings accepted from stable-baselines3's check_env: none (its remarks are about
#: unnormalised or asymmetric action spaces, image observations, Dict/Tuple spaces and
#: observation spaces without finite bounds; FJM-v0 has none of these).
SB3_ACCEPTED: dict[str, str] = {}


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_gymnasium_check_env(scenario):
    env = gym.make("FJM-v0", scenario=scenario)
    with warnings.catch_warnings(record=True) as records:
        warnings.simplefilter("always")
        gymnasium_check_env(env.unwrapped)  # also opens every render mode through env.spec
    assert _warnings_not_accepted(records, GYMNASIUM_ACCEPTED) == []
    with warnings.catch_warnings(record=True) as records:
        warnings.simplefilter("always")
        gymnasium_check_env(gym.make("FJM-v0", scenario=scenario))
    assert _warnings_not_accepted(records, GYMNASIUM_WRAPPED_ACCEPTED) == []


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_sb3_check_env(scenario):
    with warnings.catch_warnings(record=True) as records:
        warnings.simplefilter("always")
        sb3_check_env(gym.make("FJM-v0", scenario=scenario))
        sb3_check_env(gym.make("FJM-v0", scenario=scenario).unwrapped)
    assert _warnings_not_accepted(records, SB3_ACCEPTED) == []


def test_spaces_as_documented():
    env = gym.make("FJM-v0")
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    space = env.observation_space
    assert space.dtype == np.float64 and space.shape == (9,)
    assert np.all(np.isfinite(space.high)) and np.array_equal(space.low, -space.high)
    np.testing.assert_array_equal(space.high, [100, 1e4, 100, 1e5, 1e2, 1e3, 1e4, 1e5, 1e6])
    assert env.spec.max_episode_steps == 100_000 and env.unwrapped.dt == 1e-4  # 10 s


# -- reproducibility -----------------------------------------------------------------------------

def _rollout(scenario: str, seed: int, n_steps: int = 1500, episodes: int = 2) -> dict[str, list]:
    """Everything ``episodes`` episodes return (arrays as bytes, so -0.0 ≠ 0.0): the first reset
    with ``seed``, the next ones without, so the RNG stream carried across resets is covered too.

    Returns ``records`` (all of it, step by step), ``obs`` and ``states`` (true states) alone.
    """
    env = gym.make("FJM-v0", scenario=scenario)
    # Small random torques (±20 N·m): the plant moves a lot but stays inside its bounds.
    actions = np.random.default_rng(1234).uniform(-1e-3, 1e-3, (n_steps, 1)).astype(np.float32)
    out: dict[str, list] = {"records": [], "obs": [], "states": []}
    for episode in range(episodes):
        obs, info = env.reset(seed=seed if episode == 0 else None)
        out["records"].append(info["params"])
        for i in range(n_steps + 1):
            if i > 0:
                obs, reward, terminated, truncated, info = env.step(actions[i - 1])
                assert not (terminated or truncated)
                out["records"].append((reward, terminated, truncated, info["time"], info["reference"].tobytes(),
                                       info["torque"], info["d1"], info["d2"], info["diverged"]))
            out["obs"].append(obs.tobytes())
            out["states"].append(info["state"].tobytes())
    return out


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_same_seed_same_rollout_bit_for_bit(scenario):
    assert _rollout(scenario, seed=7) == _rollout(scenario, seed=7)


@pytest.mark.parametrize("scenario", ["paper-noise", "load-mass", "randomized"])
def test_different_seeds_differ_where_something_is_random(scenario):
    a, b = _rollout(scenario, seed=7), _rollout(scenario, seed=8)
    differ = [x != y for x, y in zip(a["obs"], b["obs"])]
    assert sum(differ) > 0.99 * len(differ)
    # paper-noise: only the measurements differ (the noise does not act on the plant);
    # load-mass and randomized: the plant itself differs.
    assert (a["states"] != b["states"]) == (scenario != "paper-noise")


@pytest.mark.parametrize("scenario", ["paper", "saturation"])
def test_different_seeds_identical_where_nothing_is_random(scenario):
    assert _rollout(scenario, seed=7) == _rollout(scenario, seed=8)


def test_simulate_equals_the_python_step_loop_bit_for_bit(assert_simulate_equals_loop):
    """fjm_agents.runners.closed_loop.simulate runs the same kernels as env.step; its states must equal a
    Python loop of RBCFC.predict/env.step exactly, with and without measurement noise."""
    from fjm_agents import RBCFC
    from fjm_agents.runners.closed_loop import simulate

    for scenario in ("paper", "paper-noise"):
        env = gym.make("FJM-v0", scenario=scenario)
        policy = RBCFC(env)
        traj = simulate(policy, env, seed=0, n_steps=3000)
        assert_simulate_equals_loop(traj, env, policy, 0, 3000)


# -- soak --------------------------------------------------------------------------------------

@pytest.mark.parametrize("scenario", SCENARIOS)
def test_random_action_soak(scenario):
    """10⁵ random-action steps: finite observations inside the space, rewards inside their
    documented bounds, and episode ends (divergence and time limit) handled by resetting."""
    n = 100_000
    env = gym.make("FJM-v0", scenario=scenario, max_episode_steps=3000)
    rng = np.random.default_rng(0)
    # Blocks of full-range actions (beyond [-1, 1] too, to exercise the clipping: the plant
    # diverges within a few hundred steps unless the torque is saturated) alternate with blocks
    # of small ones (episodes then reach the time limit).
    actions = rng.uniform(-1.5, 1.5, (n, 1))
    actions *= np.where((np.arange(n) // 3000) % 2 == 0, 1.0, 1e-3)[:, None]
    actions = actions.astype(np.float32)
    observations = np.empty((n, env.observation_space.shape[0]))  # 9, or 7 with encoders (hardware)
    rewards = np.empty(n)
    lower = -math.pi**2 - env.unwrapped.config.effort_weight
    terminations = truncations = 0
    obs, _ = env.reset(seed=0)
    for i in range(n):
        obs, rewards[i], terminated, truncated, _ = env.step(actions[i])
        observations[i] = obs
        if terminated or truncated:
            terminations += terminated
            truncations += truncated
            obs, _ = env.reset()
            assert env.observation_space.contains(obs)
    assert np.all(np.isfinite(observations)) and np.all(np.isfinite(rewards))
    high = env.observation_space.high
    assert np.all(np.abs(observations) <= high)
    assert np.all((lower <= rewards) & (rewards <= 0.0))
    assert truncations > 0
    if scenario not in ("saturation", "hardware"):  # ±5 N·m cannot drive the state out of its bounds in 0.3 s
        assert terminations > 0


# -- info, divergence ----------------------------------------------------------------------------

@pytest.mark.parametrize("scenario", ["paper", "randomized"])
def test_info_contents(scenario):
    env = gym.make("FJM-v0", scenario=scenario)
    base = env.unwrapped
    for episode in range(2):  # randomized: the second episode has new parameters, disturbance, reference
        obs, info = env.reset(seed=3 if episode == 0 else None)
        assert set(info) == {"time", "state", "reference", "torque", "d1", "d2", "diverged", "params"}
        assert info["params"] == base.true_params
        # Recompiled from this episode's specs, not read from the env's internals.
        p = base.true_params.as_array()
        w2_in = w2_inertia(base.config.d2_reading, p)
        dist_terms, dist_scale = compile_disturbance(base.disturbance_spec)
        ref_terms = compile_reference(base.reference_spec)
        actions = [1e-3, -1.5, 2.0, -1e-3, 0.0]  # two are clipped to ±1; they cancel, so the state stays bounded
        for step, a in enumerate(actions * 20, start=1):
            obs, reward, terminated, _, info = env.step(np.array([a], dtype=np.float32))
            assert set(info) == {"time", "state", "reference", "torque", "d1", "d2", "diverged"}
            assert info["time"] == step * 1e-4
            assert info["torque"] == float(np.clip(np.float32(a), -1, 1)) * base.u_max
            np.testing.assert_array_equal(info["state"], base.state)
            np.testing.assert_array_equal(obs[:4], info["state"])  # no noise in these scenarios
            # The kernel evaluates the new observation at t_k + dt with t_k = k·dt, which can
            # differ from (k + 1)·dt = info["time"] in the last bit; bit-for-bit means at that time.
            t_obs = (step - 1) * base.dt + base.dt
            assert t_obs == pytest.approx(info["time"], rel=1e-15)
            ref = np.empty(5)
            evaluate_reference(t_obs, ref_terms, ref)
            np.testing.assert_array_equal(info["reference"], ref)
            np.testing.assert_array_equal(obs[4:], ref)
            d1, d2 = lumped_disturbances(t_obs, info["state"], p, w2_in, dist_terms, dist_scale)
            assert (info["d1"], info["d2"]) == (d1, d2)
            e1 = info["state"][0] - ref[0]
            assert reward == -min(e1 * e1, math.pi**2)
            assert info["diverged"] is False and terminated is False


def test_info_d1_d2_are_eq_51_at_the_new_state():
    """The paper scenario's d1, d2 written out from eq. (51) and eq. (3), printed reading
    (d2 = w2/I). Rounding differs from the kernel's order of operations: a few ulps."""
    env = gym.make("FJM-v0")
    env.reset(seed=0)
    for _ in range(50):
        _, _, _, _, info = env.step(np.array([0.01], dtype=np.float32))
        t, (q, qd, th, thd) = info["time"], info["state"]
        w1 = 0.005 * math.cos(qd) + 0.3 * math.sin(2 * math.pi * t)
        w2 = 0.1 * thd + 0.3 * math.cos(2 * math.pi * t)
        assert info["d1"] == pytest.approx(w1 / 0.05, rel=1e-12, abs=1e-12)
        assert info["d2"] == pytest.approx(w2 / 0.05, rel=1e-12, abs=1e-12)


def _assert_diverged_step(env, result, x_before, effort_weight):
    obs, reward, terminated, truncated, info = result
    assert terminated is True and truncated is False and info["diverged"] is True
    assert np.all(np.isfinite(obs)) and env.observation_space.contains(obs)
    assert reward == -math.pi**2 - effort_weight  # the documented lower bound
    np.testing.assert_array_equal(info["state"], x_before)  # the last finite state is kept


def test_divergence_past_the_state_bound():
    # θ̇ may not exceed 10 rad/s; a full torque (2e4 N·m on J = 5e-4 kg·m²) adds 4000 rad/s in one step.
    env = gym.make("FJM-v0", state_bound=(100.0, 1e4, 100.0, 10.0), effort_weight=0.5)
    env.reset(seed=0)
    _assert_diverged_step(env, env.step(np.array([1.0], dtype=np.float32)), DEFAULT_X0, 0.5)


def test_divergence_to_a_non_finite_state():
    # A constant w1 of 1e308 N·m makes q̈ = 1e308 / I overflow to inf, then NaN, inside RK4.
    env = gym.make("FJM-v0", disturbance={"w1": [{"kind": "constant", "value": 1e308}]})
    env.reset(seed=0)
    _assert_diverged_step(env, env.step(np.array([0.0], dtype=np.float32)), DEFAULT_X0, 0.0)


# -- reset options ---------------------------------------------------------------------------------

def test_reset_option_x0_sets_the_initial_state_of_that_episode():
    env = gym.make("FJM-v0")
    x0 = [0.1, 0.2, -0.3, 0.4]
    obs, info = env.reset(seed=0, options={"x0": x0})
    np.testing.assert_array_equal(info["state"], x0)
    np.testing.assert_array_equal(obs[:4], x0)
    _, info = env.reset()  # options hold for one episode
    np.testing.assert_array_equal(info["state"], DEFAULT_X0)


def test_reset_option_x0_spread_randomises_reproducibly():
    env = gym.make("FJM-v0")

    def x0(seed, spread):
        return env.reset(seed=seed, options={"x0_spread": spread})[1]["state"]

    a, b, c = x0(5, 0.1), x0(5, 0.1), x0(6, 0.1)
    np.testing.assert_array_equal(a, b)
    assert np.all(a != c) and np.all(a != DEFAULT_X0)
    assert np.all(np.abs(a - DEFAULT_X0) <= 0.1)
    only_q = x0(5, [0.2, 0.0, 0.0, 0.0])
    assert only_q[0] != 0.5 and np.array_equal(only_q[1:], DEFAULT_X0[1:])


def test_reset_unknown_option_is_an_error():
    env = gym.make("FJM-v0")
    with pytest.raises(ValueError, match=r"unknown reset option.*'x_0'.*allowed.*x0"):
        env.reset(seed=0, options={"x_0": [0, 0, 0, 0]})
    with pytest.raises(ValueError, match="outside state_bound"):
        env.reset(seed=0, options={"x0": [200.0, 0, 0, 0]})
    with pytest.raises(ValueError, match=r"options\['x0'\]"):
        env.reset(seed=0, options={"x0": [0.0, 0.0]})


# -- rendering -----------------------------------------------------------------------------------

def test_rgb_array_frame_changes_when_the_link_moves():
    env = gym.make("FJM-v0", render_mode="rgb_array")
    env.reset(seed=0)
    frame0 = env.render()
    assert frame0.shape == (400, 400, 3) and frame0.dtype == np.uint8
    np.testing.assert_array_equal(env.render(), frame0)  # same state, same frame
    for _ in range(2000):  # 0.2 s: the spring swings the link from q = 0.5 rad towards θ
        env.step(np.array([0.0], dtype=np.float32))
    assert abs(env.unwrapped.state[0] - 0.5) > 0.1  # 0.1 rad is 16 px at the link's tip
    assert np.any(env.render() != frame0)
    env.close()


def test_human_render_mode_runs_headless():
    env = gym.make("FJM-v0", render_mode="human")  # SDL's dummy video driver (conftest.py)
    env.reset(seed=0)
    env.step(np.array([0.0], dtype=np.float32))
    assert env.render() is None
    env.close()


def test_import_does_not_import_pygame():
    code = ("import sys, numpy as np, gymnasium as gym, fjm_gym; env = gym.make('FJM-v0'); env.reset(seed=0); "
            "env.step(np.zeros(1, np.float32)); print('pygame' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
