"""Copies (``copy.deepcopy``, ``copy.copy``, ``pickle``, ``cloudpickle``) of every env and policy
continue exactly like the original: mid-episode, after a reset with a seed, through the wrappers
of ``gym.make``, and after rendering.

A copy that is honest is a second, independent run of the same deterministic program from the same
state, RNG included: there is no tolerance anywhere in this file (``np.array_equal``).
"""

from __future__ import annotations

import copy
import pickle

import cloudpickle
import gymnasium as gym
import numpy as np
import pytest

import fjm_gym  # noqa: F401  (registers the envs)
from fjm_agents import AFCFC, CBC, RBCFC
from fjm_gym.env import FJMEnv
from fjm_agents.residual.residual_env import FJMResidualEnv
from fjm_gym.vector_env import FJMVectorEnv

COPIERS = {
    "deepcopy": copy.deepcopy,
    "pickle": lambda obj: pickle.loads(pickle.dumps(obj)),
    "cloudpickle": lambda obj: cloudpickle.loads(cloudpickle.dumps(obj)),
}
#: ``copy.copy`` is meaningful for the project's own objects (they copy their state); a
#: gymnasium wrapper's shallow copy shares the wrapped env by design, so it is not listed there.
ALL_COPIERS = {**COPIERS, "copy": copy.copy}


def _actions(n: int, seed: int = 0, scale: float = 1e-3) -> np.ndarray:
    """Small open-loop torques (±20 N·m at u_max = 2e4): the plant stays far from its bounds."""
    return (scale * np.random.default_rng(seed).uniform(-1, 1, size=(n, 1))).astype(np.float32)


def _same(a, b, where: str) -> None:
    """Exact equality of two step/reset results (tuples, dicts, arrays, numbers, FJMParams)."""
    if isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for key in a:
            _same(a[key], b[key], f"{where}[{key!r}]")
    elif isinstance(a, (tuple, list)):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            _same(x, y, f"{where}[{i}]")
    elif isinstance(a, np.ndarray) and a.dtype != object:
        assert a.dtype == b.dtype and np.array_equal(a, b), where
    elif isinstance(a, np.ndarray):
        assert a.shape == b.shape and all(x == y for x, y in zip(a.ravel(), b.ravel())), where
    else:
        assert a == b, where


def _run(env, actions) -> list:
    """Step ``env`` through ``actions``, resetting (no seed) when an episode ends."""
    results = []
    for a in actions:
        result = env.step(a)
        results.append(result)
        terminated, truncated = result[2], result[3]
        if np.all(terminated | truncated) if isinstance(terminated, np.ndarray) else (terminated or truncated):
            if not isinstance(terminated, np.ndarray):
                results.append(env.reset())
    return results


def _rng_state(env):
    return env.unwrapped.np_random.bit_generator.state


# -- FJM-v0 --------------------------------------------------------------------------------------
@pytest.mark.parametrize("how", list(COPIERS))
@pytest.mark.parametrize("scenario", ["paper-noise", "randomized"])
def test_env_copy_continues_mid_episode_bit_for_bit(how, scenario):
    # 1500 steps: past the first 1024-row noise block, so the copy must carry the position in the
    # current block, and the RNG for the next block (at step 2048); the time limit (2500) must be
    # carried by TimeLimit's copy, and the episode after it comes from the carried RNG.
    env = gym.make("FJM-v0", scenario=scenario, max_episode_steps=2500)
    env.reset(seed=7)
    _run(env, _actions(1500))
    twin = COPIERS[how](env)
    assert twin.unwrapped is not env.unwrapped
    assert _rng_state(twin) == _rng_state(env)
    rest = _actions(1500, seed=1)
    ours, theirs = _run(env, rest), _run(twin, rest)
    assert any(isinstance(r, tuple) and len(r) == 2 for r in ours), "the time limit ended no episode"
    _same(ours, theirs, f"{how} of {scenario} after 1500 steps")


@pytest.mark.parametrize("how", list(COPIERS))
def test_env_copy_reset_with_a_seed_gives_the_original_episode(how):
    env = gym.make("FJM-v0", scenario="paper-noise")
    env.reset(seed=0)
    _run(env, _actions(300))
    twin = COPIERS[how](env)
    ours, theirs = env.reset(seed=5), twin.reset(seed=5)
    _same(ours, theirs, "reset(seed=5)")
    _same(_run(env, _actions(1200)), _run(twin, _actions(1200)), "episode after reset(seed=5)")
    obs5, info5 = twin.reset(seed=5)
    obs99, _ = twin.reset(seed=99)
    assert not np.array_equal(obs5, obs99), "seeds 5 and 99 gave the same noisy observation"
    assert np.all(obs5[:4] != info5["state"]), "a paper-noise copy observes without noise"


@pytest.mark.parametrize("how", list(ALL_COPIERS))
def test_copy_of_a_fresh_env_reports_the_true_reset_state(how):
    # Copied before its first reset: the reset's info must still be the true x(0) and d1, d2 at it.
    env = FJMEnv("paper")
    twin = ALL_COPIERS[how](env)
    ours, theirs = env.reset(seed=1), twin.reset(seed=1)
    _same(ours, theirs, "reset after copy")
    assert np.array_equal(theirs[1]["state"], [0.5, 0.0, 0.0, 0.0])
    assert theirs[1]["d1"] != 0.0 and theirs[1]["d2"] != 0.0
    _same(_run(env, _actions(50)), _run(twin, _actions(50)), "steps after reset")


def test_shallow_copy_of_the_gym_make_wrapper_shares_the_env_as_documented():
    # Gymnasium's wrappers have no __copy__: copy.copy of what gym.make returns is a new TimeLimit
    # around the same inner wrappers and env (FJMEnv's docstring, docs/core.md). No code of ours runs
    # in that copy, so it cannot warn; this pins the behaviour the docs describe, and copy.deepcopy
    # of the same wrapper is independent.
    env = gym.make("FJM-v0", scenario="paper-noise")
    env.reset(seed=2)
    shallow, deep = copy.copy(env), copy.deepcopy(env)
    assert isinstance(shallow, gym.wrappers.TimeLimit) and shallow is not env
    assert shallow.unwrapped is env.unwrapped and shallow.env is env.env
    assert deep.unwrapped is not env.unwrapped
    before = env.unwrapped.state
    shallow.step(_actions(1)[0])
    assert not np.array_equal(env.unwrapped.state, before), "the shallow copy's step moved the original's plant"
    twin = copy.deepcopy(deep)
    _same(_run(deep, _actions(50, seed=3)), _run(twin, _actions(50, seed=3)), "deepcopy of the wrapper")


def test_shallow_copy_of_the_env_is_independent():
    env = FJMEnv("paper-noise")
    env.reset(seed=2)
    _run(env, _actions(100))
    twin = copy.copy(env)
    before = env.state
    twin_results = _run(twin, _actions(200, seed=3))
    assert np.array_equal(env.state, before), "stepping the copy moved the original"
    _same(_run(env, _actions(200, seed=3)), twin_results, "copy.copy continuation")


# -- vector env -----------------------------------------------------------------------------------
@pytest.mark.parametrize("how", list(ALL_COPIERS))
def test_vector_env_copy_continues_bit_for_bit(how):
    # Every copy has crossed a noise block and is truncated 100 steps after the copy is made:
    # the autoresets draw from the copies' carried RNGs.
    env = FJMVectorEnv(3, scenario="paper-noise", max_episode_steps=1600)
    env.reset(seed=11)
    for a in _actions(1500).reshape(-1, 1, 1).repeat(3, axis=1):
        env.step(a)
    twin = ALL_COPIERS[how](env)
    rest = _actions(1000, seed=4).reshape(-1, 1, 1).repeat(3, axis=1)
    ours = [env.step(a) for a in rest]
    theirs = [twin.step(a) for a in rest]
    assert any(r[3].any() for r in ours), "no copy was truncated"
    _same(ours, theirs, f"vector env {how}")
    _same(env.reset(seed=5), twin.reset(seed=5), "vector reset(seed=5)")


def test_make_vec_copy_resets_like_the_original():
    env = gym.make_vec("FJM-v0", num_envs=2, vectorization_mode="vector_entry_point", scenario="paper-noise")
    twin = copy.deepcopy(env)
    _same(env.reset(seed=5), twin.reset(seed=5), "make_vec reset")
    a = np.zeros((2, 1), dtype=np.float32)
    _same([env.step(a) for _ in range(1100)], [twin.step(a) for _ in range(1100)], "make_vec steps")


# -- FJMResidual-v0 -------------------------------------------------------------------------------
@pytest.mark.parametrize("how", list(COPIERS))
@pytest.mark.parametrize("base", ["rbcfc", "afcfc"])
def test_residual_env_copy_continues_bit_for_bit(how, base):
    # 150 agent steps = 1500 control steps: the noise table has grown past its first block, the
    # base controller's observer and filters are mid-transient. Both must be carried.
    env = gym.make("FJMResidual-v0", scenario="paper-noise", base=base)
    env.reset(seed=3)
    _run(env, _actions(150, scale=0.5))
    twin = COPIERS[how](env)
    rest = _actions(300, seed=8, scale=0.5)
    _same(_run(env, rest), _run(twin, rest), f"residual {base} {how}")
    _same(env.reset(seed=9), twin.reset(seed=9), "residual reset(seed=9)")
    _same(_run(env, rest), _run(twin, rest), "residual episode after reset(seed=9)")


def test_residual_env_shallow_copy_is_independent():
    env = FJMResidualEnv(scenario="paper-noise")
    env.reset(seed=3)
    _run(env, _actions(50, scale=0.5))
    twin = copy.copy(env)
    twin_results = _run(twin, _actions(100, seed=2, scale=0.5))
    _same(_run(env, _actions(100, seed=2, scale=0.5)), twin_results, "residual copy.copy")


# -- policies -------------------------------------------------------------------------------------
@pytest.mark.parametrize("how", list(ALL_COPIERS))
@pytest.mark.parametrize("policy_class", [RBCFC, CBC, AFCFC])
def test_policy_copy_gives_the_same_next_actions(how, policy_class):
    env = gym.make("FJM-v0", scenario="paper-noise")
    policy = policy_class(env)
    obs, _ = env.reset(seed=4)
    for _ in range(1500):
        obs, *_ = env.step(policy.predict(obs)[0])
    twin_env, twin = COPIERS["deepcopy"](env), ALL_COPIERS[how](policy)
    assert twin is not policy and twin.state is not policy.state
    twin_obs = obs.copy()
    for _ in range(500):
        action, twin_action = policy.predict(obs)[0], twin.predict(twin_obs)[0]
        assert np.array_equal(action, twin_action)
        obs, *_ = env.step(action)
        twin_obs, *_ = twin_env.step(twin_action)
    assert np.array_equal(policy.state, twin.state)


# -- rendering ------------------------------------------------------------------------------------
@pytest.mark.parametrize("how", list(COPIERS))
@pytest.mark.parametrize("render_mode", ["rgb_array", "human"])
def test_env_that_has_rendered_copies_and_both_render(how, render_mode):
    env = gym.make("FJM-v0", render_mode=render_mode)
    n = 20 if render_mode == "rgb_array" else 4  # "human" waits for the frame rate at every step
    env.reset(seed=0)
    _run(env, _actions(n))
    first = env.render()
    twin = COPIERS[how](env)
    assert twin.unwrapped._renderer is not env.unwrapped._renderer
    _same(twin.render(), first, "frame of the copy")
    _same(_run(env, _actions(n, seed=1)), _run(twin, _actions(n, seed=1)), "steps after render")
    twin.close()  # closing the copy leaves the original able to render
    _same(env.render(), twin.render(), "frames after closing the copy")
    env.close()
    twin.close()
