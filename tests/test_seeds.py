"""Every seed entry point takes what FJM-v0's ``reset(seed=...)`` takes, and nothing else.

A single env: None or an int >= 0 (a NumPy integer is the same int). A vector env: that for each
copy, as an int ``s`` (copy ``i`` gets ``s + i``) or one seed per copy in a list, a tuple or a 1-D
integer array. Anything else is a ``TypeError`` or ``ValueError`` naming ``seed``, raised before
anything is reset: bytes are not a list of seeds (``b"ab"`` once ran as [97, 98]), nor is a dict
(its keys once ran as seeds).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import fjm_gym  # noqa: F401  (registers the envs)
from fjm_agents import RBCFC
from fjm_agents.runners.closed_loop import simulate
from fjm_agents.residual.residual_env import FJMResidualEnv
from fjm_agents.residual.residual_vector_env import FJMResidualVectorEnv
from fjm_gym.env import FJMEnv, check_seed
from fjm_gym.vector_env import FJMVectorEnv, copy_seeds

#: Not a seed of a single env: the error type and what the message must say.
BAD_SINGLE = [
    (1.5, TypeError, r"seed must be None or an int >= 0, got 1\.5 \(float\)"),
    (-1, ValueError, r"seed must be None or an int >= 0, got -1"),
    (True, TypeError, r"seed must be None or an int >= 0, got True \(bool\)"),  # Gymnasium would seed with 1
    (b"ab", TypeError, r"seed must be None or an int >= 0, got b'ab' \(bytes\)"),
    ("3", TypeError, r"got '3' \(str\)"),
    ([1], TypeError, r"got \[1\] \(list\)"),
    (np.float64(2.0), TypeError, r"\(float64\)"),
]

#: Not a seed of a vector env of 2 copies.
BAD_VECTOR = [
    (b"ab", TypeError, r"seed must be None, an int >= 0 \(copy i gets seed \+ i\) or a list, tuple or 1-D integer "
                       r"array of 2 seeds \(each None or an int >= 0\), got b'ab' \(bytes\)"),
    ({1: 2, 3: 4}, TypeError, r"got \{1: 2, 3: 4\} \(dict\)"),
    (1.5, TypeError, r"got 1\.5 \(float\)"),
    (True, TypeError, r"got True \(bool\)"),
    ("12", TypeError, r"got '12' \(str\)"),
    ({3, 4}, TypeError, r"\(set\)"),
    (range(2), TypeError, r"\(range\)"),
    (np.array([1.0, 2.0]), TypeError, r"got an array of shape \(2,\) and dtype float64"),
    (np.array([[1, 2]]), TypeError, r"got an array of shape \(1, 2\)"),
    (-1, ValueError, r"seed must be None or an int >= 0, got -1"),
    ([1, -2], ValueError, r"seed\[1\] must be None or an int >= 0, got -2"),
    ([1, 2.0], TypeError, r"seed\[1\] must be None or an int >= 0, got 2\.0 \(float\)"),
    ([1, True], TypeError, r"seed\[1\] must be None or an int >= 0, got True \(bool\)"),
    ([1], ValueError, r"got 1 seeds"),
    ((1, 2, 3), ValueError, r"got 3 seeds"),
]


@pytest.mark.parametrize("seed, error, match", BAD_SINGLE, ids=[repr(s) for s, _, _ in BAD_SINGLE])
def test_check_seed_refuses_what_is_not_a_seed(seed, error, match):
    with pytest.raises(error, match=match):
        check_seed(seed)


@pytest.mark.parametrize("seed, error, match", BAD_VECTOR, ids=[repr(s) for s, _, _ in BAD_VECTOR])
def test_copy_seeds_refuses_what_is_not_seeds(seed, error, match):
    with pytest.raises(error, match=match):
        copy_seeds(seed, 2)


def test_copy_seeds_takes_ints_lists_tuples_and_integer_arrays():
    assert copy_seeds(None, 2) == [None, None]
    assert copy_seeds(5, 3) == [5, 6, 7]
    assert copy_seeds(np.int64(5), 2) == [5, 6]
    assert copy_seeds([4, None], 2) == [4, None]
    assert copy_seeds((4, np.uint8(9)), 2) == [4, 9]
    seeds = copy_seeds(np.array([3, 8]), 2)
    assert seeds == [3, 8] and all(type(s) is int for s in seeds)


SINGLE_ENVS = {
    "FJMEnv": lambda: FJMEnv("paper-noise"),
    "gym.make FJM-v0": lambda: gym.make("FJM-v0", scenario="paper-noise"),
    "FJMResidualEnv": lambda: FJMResidualEnv(scenario="paper-noise"),
    "gym.make FJMResidual-v0": lambda: gym.make("FJMResidual-v0", scenario="paper-noise"),
}


@pytest.mark.parametrize("make", list(SINGLE_ENVS.values()), ids=list(SINGLE_ENVS))
def test_single_env_reset_checks_the_seed_first(make):
    env = make()
    first, _ = env.reset(seed=3)
    for seed, error, match in BAD_SINGLE:
        with pytest.raises(error, match=match):
            env.reset(seed=seed)
    # a refused seed reset nothing: the RNG goes on where seed 3 left it, as a twin's does
    twin = make()
    twin.reset(seed=3)
    np.testing.assert_array_equal(env.reset()[0], twin.reset()[0])
    # a NumPy integer is the int it holds (Gymnasium alone refuses it)
    np.testing.assert_array_equal(env.reset(seed=np.int64(3))[0], first)


VECTOR_ENVS = {
    "FJMVectorEnv": lambda: FJMVectorEnv(2, scenario="paper-noise"),
    "make_vec FJM-v0": lambda: gym.make_vec("FJM-v0", num_envs=2, vectorization_mode="vector_entry_point",
                                            scenario="paper-noise"),
    "FJMResidualVectorEnv": lambda: FJMResidualVectorEnv(2, scenario="paper-noise"),
}


@pytest.mark.parametrize("make", list(VECTOR_ENVS.values()), ids=list(VECTOR_ENVS))
def test_vector_env_reset_checks_every_seed_first(make):
    env = make()
    first, _ = env.reset(seed=[3, 4])
    for seed, error, match in BAD_VECTOR:
        with pytest.raises(error, match=match):
            env.reset(seed=seed)
    twin = make()
    twin.reset(seed=[3, 4])
    np.testing.assert_array_equal(env.reset()[0], twin.reset()[0])  # nothing was reset by a refused seed
    for same in (3, np.int64(3), (3, 4), np.array([3, 4]), [np.int32(3), 4]):
        np.testing.assert_array_equal(env.reset(seed=same)[0], first)


def test_simulate_checks_the_seed():
    env = gym.make("FJM-v0")
    policy = RBCFC(env)
    for seed, error, match in BAD_SINGLE:
        with pytest.raises(error, match=match):
            simulate(policy, env, seed=seed, n_steps=2)
    assert np.array_equal(simulate(policy, env, seed=np.int64(2), n_steps=5).x,
                          simulate(policy, env, seed=2, n_steps=5).x)
