"""FJMVectorEnv against N independent FJM-v0 envs in Gymnasium's SyncVectorEnv, and its autoreset.

Equality is bit for bit: every copy runs the env's own step kernels on the same arguments, and
its resets draw with FJM-v0's own draw from an RNG seeded as FJM-v0's (tests/test_reset_draw.py).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv

import fjm_gym  # noqa: F401  (registers FJM-v0)
from fjm_gym.vector_env import DRAW_AHEAD, FJMVectorEnv


def make_pair(n: int, max_steps: int, **kwargs):
    vec = gym.make_vec("FJM-v0", num_envs=n, vectorization_mode="vector_entry_point", max_episode_steps=max_steps,
                       **kwargs)
    ref = SyncVectorEnv([lambda: gym.make("FJM-v0", max_episode_steps=max_steps, **kwargs) for _ in range(n)],
                        autoreset_mode=AutoresetMode.NEXT_STEP)
    return vec, ref


def assert_same_step(a, b, t):
    for name, x, y in zip(("obs", "reward", "terminated", "truncated"), a[:4], b[:4]):
        np.testing.assert_array_equal(x, y, err_msg=f"{name} at step {t}")
        assert x.dtype == y.dtype, (name, x.dtype, y.dtype)
    assert_same_info(a[4], b[4], t)


def assert_same_info(a, b, t):
    assert set(a) == set(b), (t, set(a) ^ set(b))
    for key in b:
        if key == "params":
            assert [None if p is None else p.as_array().tolist() for p in a[key]] == \
                   [None if p is None else p.as_array().tolist() for p in b[key]], t
        else:
            np.testing.assert_array_equal(a[key], b[key], err_msg=f"info[{key!r}] at step {t}")
            assert a[key].dtype == b[key].dtype, (key, a[key].dtype, b[key].dtype)


@pytest.mark.parametrize("kwargs, max_steps, n_steps, amplitude", [
    ({}, 40, 130, 0.02),  # truncations and autoresets
    ({"scenario": "paper-noise"}, 1100, 1200, 0.02),  # noise blocks of 1024 rows used up mid-episode
    ({"scenario": "paper-noise"}, 20, 100, 0.02),  # four autoresets per copy, each drawing its noise block
    ({"scenario": "randomized"}, 60, 130, 0.02),  # per-copy random tables and parameters
    ({"state_bound": (100.0, 1e4, 100.0, 30.0)}, 200, 150, 0.002),  # divergences (terminated)
    ({"substeps": 2, "effort_weight": 0.1, "scenario": "saturation"}, 50, 80, 2.0),  # clipped actions
], ids=["paper", "noise", "noise-resets", "randomized", "diverging", "substeps"])
def test_vector_env_equals_sync_vector_env(kwargs, max_steps, n_steps, amplitude):
    vec, ref = make_pair(3, max_steps, **kwargs)
    assert assert_same_episodes(vec, ref, 7, n_steps, amplitude) > 0  # each case is meant to end episodes


def assert_same_episodes(vec, ref, seed: int, n_steps: int, amplitude: float) -> int:
    """Reset both vector envs with ``seed``, step both with the same uniform random actions of
    ``±amplitude``, and assert that every reset and step returns the same; returns the number of
    episode ends (terminations and truncations, each followed by an autoreset)."""
    n = vec.num_envs
    a, b = vec.reset(seed=seed), ref.reset(seed=seed)
    np.testing.assert_array_equal(a[0], b[0])
    assert a[0].dtype == b[0].dtype
    assert_same_info(a[1], b[1], "reset")
    rng = np.random.default_rng(0)
    ends = 0
    for t in range(n_steps):
        actions = (amplitude * rng.uniform(-1, 1, (n, 1))).astype(np.float32)
        a, b = vec.step(actions), ref.step(actions)
        assert_same_step(a, b, t)
        ends += int(a[2].sum() + a[3].sum())
    return ends


def test_autoreset_next_step_semantics():
    """After copy 1 is truncated, the next step ignores its action (a NaN here) and resets it."""
    env = FJMVectorEnv(3, max_episode_steps=5)
    assert env.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP
    obs0, info0 = env.reset(seed=[1, 2, 3])
    zero = np.zeros((3, 1), dtype=np.float32)
    for t in range(4):
        _, _, terminated, truncated, _ = env.step(zero)
        assert not truncated.any() and not terminated.any()
    obs, rew, terminated, truncated, info = env.step(zero)  # the 5th step: all truncated
    assert truncated.all() and not terminated.any()
    np.testing.assert_array_equal(info["time"], 5 * env.config.dt)
    actions = np.array([[0.0], [np.nan], [0.0]], dtype=np.float32)
    obs, rew, terminated, truncated, info = env.step(actions)  # the reset step
    np.testing.assert_array_equal(obs, obs0)  # the paper's fixed x0 (the RNG continues)
    np.testing.assert_array_equal(rew, 0.0)
    assert not terminated.any() and not truncated.any()
    np.testing.assert_array_equal(info["time"], 0.0)
    assert info["_params"].all() and all(p == env.true_params[0] for p in info["params"])
    obs, rew, *_ , info = env.step(zero)  # and a normal step again
    np.testing.assert_array_equal(info["time"], env.config.dt)
    assert "params" not in info and np.all(rew < 0)


def test_autoreset_after_divergence_only_resets_that_copy():
    env = FJMVectorEnv(2, state_bound=(100.0, 1e4, 100.0, 20.0))
    obs0, _ = env.reset(seed=0)
    actions = np.array([[0.0], [1.0]], dtype=np.float32)  # 2e4 N·m on copy 1: θ̇ leaves ±20 at once
    _, rew, terminated, truncated, info = env.step(actions)
    assert terminated.tolist() == [False, True] and not truncated.any()
    assert info["diverged"].tolist() == [False, True]
    np.testing.assert_array_equal(info["state"][1], obs0[1, :4])  # the last finite state is kept
    assert rew[1] == -np.pi ** 2 - env.config.effort_weight
    _, rew, terminated, _, info = env.step(actions)
    assert info["_params"].tolist() == [False, True] and info["params"][0] is None
    assert info["time"][0] == 2 * env.config.dt and info["time"][1] == 0.0 and rew[1] == 0.0


def test_seeds_and_reset_options():
    env = FJMVectorEnv(2, scenario="randomized")
    obs, _ = env.reset(seed=10)
    for i in range(2):
        single, _ = gym.make("FJM-v0", scenario="randomized").reset(seed=10 + i)
        np.testing.assert_array_equal(obs[i], single)
    obs_list, _ = env.reset(seed=[11, 10])
    np.testing.assert_array_equal(obs_list[1], obs[0])
    obs, _ = env.reset(seed=0, options={"x0": [0.1, 0.0, 0.0, 0.0], "x0_spread": 0.0})  # passed to every copy
    np.testing.assert_array_equal(obs[:, 0], 0.1)
    mask = np.array([True, False])
    before = env.step(np.zeros(2))[0]
    obs, info = env.reset(options={"reset_mask": mask, "x0": [0.2, 0.0, 0.0, 0.0], "x0_spread": 0.0})
    assert obs[0, 0] == 0.2 and info["_state"].tolist() == [True, False]
    np.testing.assert_array_equal(obs[1], before[1])  # as SyncVectorEnv: the others' last observation
    after = env.step(np.zeros(2))[0]
    assert after[1, 0] != before[1, 0]  # copy 1 went on from where it was


def test_parallel_equals_serial():
    kwargs = dict(scenario="paper-noise", max_episode_steps=30)
    a, b = FJMVectorEnv(4, parallel=True, **kwargs), FJMVectorEnv(4, **kwargs)
    a.reset(seed=3), b.reset(seed=3)
    rng = np.random.default_rng(1)
    for t in range(70):
        actions = 0.05 * rng.uniform(-1, 1, (4, 1))
        assert_same_step(a.step(actions), b.step(actions), t)


def test_spaces_and_info_layout():
    env = FJMVectorEnv(4)
    assert env.observation_space.shape == (4, 9) and env.action_space.shape == (4, 1)
    assert env.single_observation_space == gym.make("FJM-v0").observation_space
    env.reset(seed=0)
    obs, rew, terminated, truncated, info = env.step(env.action_space.sample())
    assert obs.shape == (4, 9) and rew.shape == terminated.shape == truncated.shape == (4,)
    assert info["state"].shape == (4, 4) and info["reference"].shape == (4, 5)
    for key in ("time", "torque", "d1", "d2", "diverged"):
        assert info[key].shape == (4,) and info[f"_{key}"].all()
    assert obs in env.observation_space


@pytest.mark.parametrize("make, error, match", [
    (lambda: FJMVectorEnv(0), ValueError, "num_envs"),
    (lambda: FJMVectorEnv(2, max_episode_steps=0), ValueError, "max_episode_steps"),
    (lambda: FJMVectorEnv(2, parallel="yes"), TypeError, "parallel"),
    (lambda: FJMVectorEnv(2, render_mode="human"), ValueError, "render_mode"),
    (lambda: FJMVectorEnv(2, dt=0.0), ValueError, "dt"),
    (lambda: FJMVectorEnv(2).step(np.zeros(2)), RuntimeError, "reset"),
])
def test_bad_construction(make, error, match):
    with pytest.raises(error, match=match):
        make()


@pytest.mark.parametrize("actions, match", [
    (np.zeros((3, 1)), "shape"),
    (np.array([[0.0], [np.inf]]), "finite"),
])
def test_bad_actions(actions, match):
    env = FJMVectorEnv(2)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=match):
        env.step(actions)
    with pytest.raises(ValueError, match="seed"):
        env.reset(seed=[1, 2, 3])


@pytest.mark.parametrize("parallel", [False, True], ids=["serial", "parallel"])
def test_compiled_resets_with_random_params_equal_sync_vector_env(parallel):
    """Drawn load mass, parameters and x(0) at every reset, in the compiled autoresets: more
    resets per copy (one every 3 steps) than one buffer of drawn numbers holds (DRAW_AHEAD / 10),
    so the buffer is refilled from each copy's stream in between; on one core and on all."""
    kwargs = dict(scenario="load-mass", param_spread=0.05, x0_spread=(0.1, 0.0, 0.05, 0.0))
    vec = FJMVectorEnv(3, max_episode_steps=2, parallel=parallel, **kwargs)
    _, ref = make_pair(3, 2, **kwargs)
    assert assert_same_episodes(vec, ref, 5, 3 * 30, 0.5) >= 3 * (DRAW_AHEAD // 10 + 1)


def test_info_is_views_of_one_record_array():
    """The info's per-copy entries are fields of one record array per step (no copies); a
    later step does not overwrite what an earlier one returned."""
    env = FJMVectorEnv(2, max_episode_steps=3)
    env.reset(seed=0)
    first = env.step(np.zeros(2))
    kept = {key: np.array(value) for key, value in first[4].items()}
    for _ in range(4):
        env.step(np.full(2, 0.5))
    for key, value in kept.items():
        np.testing.assert_array_equal(first[4][key], value, err_msg=key)
    assert first[4]["state"].base is first[4]["time"].base
