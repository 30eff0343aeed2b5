"""FJMResidualVectorEnv against N FJMResidual-v0 envs in Gymnasium's SyncVectorEnv, bit for bit.

Every copy runs the env's own compiled agent step on its own rows and the env's reward and
observation formulas, and its resets are done by an FJMResidualEnv of its own (same RNGs, same
draws), so the equality is exact, also across autoresets.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from test_vector_env import assert_same_episodes, assert_same_step

import fjm_gym  # noqa: F401  (registers the envs)
from fjm_agents.residual.residual_vector_env import FJMResidualVectorEnv


def make_pair(env_id: str, n: int, max_steps: int, **kwargs):
    vec = gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point", max_episode_steps=max_steps,
                       **kwargs)
    ref = SyncVectorEnv([lambda: gym.make(env_id, max_episode_steps=max_steps, **kwargs) for _ in range(n)],
                        autoreset_mode=AutoresetMode.NEXT_STEP)
    return vec, ref


@pytest.mark.parametrize("env_id, kwargs, max_steps, n_steps, amplitude", [
    ("FJMResidual-v0", {}, 30, 70, 1.0),  # truncations and autoresets
    ("FJMResidual-v0", {"scenario": "paper-noise", "effort_weight": 0.1}, 250, 260, 0.5),  # the noise ring refills
    ("FJMResidualTrain-v0", {"start_time_max": 0.05}, 20, 45, 1.0),  # randomized tables, snapshot starts
    ("FJMResidualTrain-v0", {"start_time_max": 0.05, "reward_baseline": "base", "torque_weight": 0.5}, 20, 45, 1.0),
    ("FJMResidual-v0", {"residual": "torque", "torque_weight": 0.5, "action_filter": 5e-4, "base": "cbc"}, 25, 55, 1.0),
    ("FJMResidual-v0", {"residual": "k1-scale", "k1_scale_limit": 0.5, "observation": "reference", "base": "afcfc",
                        "action_every": 7}, 25, 55, 1.0),
    ("FJMResidual-v0", {"residual": "torque", "base": "none", "residual_scale": 5.0, "divergence_reward": -100.0,
                        "state_bound": (100.0, 1e4, 100.0, 30.0)}, 40, 40, 1.0),  # divergences (terminated)
], ids=["default", "noise", "train", "train-relative-to-base", "torque-filter-cbc", "k1-scale-reference-afcfc",
        "diverging"])
def test_residual_vector_env_equals_sync_vector_env(env_id, kwargs, max_steps, n_steps, amplitude):
    vec, ref = make_pair(env_id, 3, max_steps, **kwargs)
    assert vec.reset(seed=0)[0].dtype == np.float32
    assert assert_same_episodes(vec, ref, 5, n_steps, amplitude) > 0  # each case is meant to end episodes


def test_parallel_equals_serial_and_reset_options():
    kwargs = dict(scenario="paper-noise", max_episode_steps=12)
    a, b = FJMResidualVectorEnv(3, parallel=True, **kwargs), FJMResidualVectorEnv(3, **kwargs)
    options = {"start_time": 0.01, "x0": [0.4, 0.0, 0.0, 0.0]}
    ra, rb = a.reset(seed=1, options=options), b.reset(seed=1, options=options)
    np.testing.assert_array_equal(ra[0], rb[0])
    np.testing.assert_array_equal(ra[1]["time"], 0.01)  # the start time reached by the base alone
    rng = np.random.default_rng(2)
    for t in range(30):
        actions = rng.uniform(-1, 1, (3, 1)).astype(np.float32)
        assert_same_step(a.step(actions), b.step(actions), t)
    mask = np.array([False, True, False])
    before = b.step(np.zeros((3, 1), np.float32))[0]
    obs, info = b.reset(options={"reset_mask": mask})
    assert info["_time"].tolist() == [False, True, False] and info["time"][1] == 0.0
    np.testing.assert_array_equal(obs[[0, 2]], before[[0, 2]])  # the others keep their last observation


@pytest.mark.parametrize("parallel", [False, True], ids=["serial", "parallel"])
def test_reward_relative_to_the_base_equals_the_single_env(parallel):
    """reward_baseline="base": each copy's shadow base-only run is advanced with it and reset with
    it, so copy i is a single FJMResidualEnv bit for bit, through the shadow's divergence (then the
    plain reward) and autoresets after terminations and truncations."""
    # Without noise the base alone passes |q̇| = 5.3 rad/s 7 agent steps into the paper's episode
    # (its peak is 5.50 rad/s); residuals of 0.8 to 1 on α1 keep the plant below it (5.1 to 5.2).
    # Copies 0 and 1 act so (their shadows diverge, their episodes run on to the time limit), copy 2
    # acts 0 (it is the base: reward 0, then it diverges).
    kwargs = dict(scenario="paper", residual_scale=0.2, state_bound=(100.0, 5.3, 100.0, 1e4), torque_weight=0.3,
                  reward_baseline="base")
    vec = FJMResidualVectorEnv(3, max_episode_steps=25, parallel=parallel, **kwargs)
    ref = SyncVectorEnv([lambda: gym.make("FJMResidual-v0", max_episode_steps=25, **kwargs) for _ in range(3)],
                        autoreset_mode=AutoresetMode.NEXT_STEP)
    a, b = vec.reset(seed=7), ref.reset(seed=7)
    np.testing.assert_array_equal(a[0], b[0])
    rng = np.random.default_rng(1)
    shadow_deaths = terminations = truncations = 0
    for t in range(60):
        actions = np.array([[rng.uniform(0.8, 1.0)], [rng.uniform(0.8, 1.0)], [0.0]], dtype=np.float32)
        alive = vec._arrays["shadow"]["alive"].copy()
        a, b = vec.step(actions), ref.step(actions)
        assert_same_step(a, b, t)
        shadow_deaths += int(np.sum(alive[:2] > vec._arrays["shadow"]["alive"][:2]))
        terminations += int(a[2].sum())
        truncations += int(a[3].sum())
        assert not a[2][:2].any(), t
        if not a[2][2]:
            assert a[1][2] == 0.0, t  # the base against itself (or copy 2's reset step)
    # copies 0 and 1: two whole episodes of 25 steps and a reset step each, their shadows diverging in
    # each; copy 2 terminated in its first episode and later ones
    assert shadow_deaths >= 4 and terminations >= 2 and truncations >= 4, (shadow_deaths, terminations, truncations)


def test_records_match_the_env():
    """The vector env's records mirror FJMResidual-v0's observation and step info."""
    from fjm_agents.controllers.records import RESIDUAL_OBSERVATION_SIZE, RESIDUAL_VECTOR_INFO_DTYPE
    from fjm_agents.residual.residual_env import OBSERVATION_NAMES

    assert RESIDUAL_OBSERVATION_SIZE == len(OBSERVATION_NAMES)
    env = gym.make("FJMResidual-v0")
    env.reset(seed=0)
    info = env.step(np.zeros(1, np.float32))[4]
    assert RESIDUAL_VECTOR_INFO_DTYPE.names == tuple(info)  # the same keys, in the same order


def test_episode_and_constants_records_nest_the_layers_records():
    """One episode record holds the base controller's state and the plant layer's records by name,
    the constants record the base's constants and the sensor; every field documented; the vector
    env's copy after a reset is the single env's episode record, byte for byte."""
    from fjm_agents.controllers import records
    from fjm_gym.records import ACTUATOR, MEASUREMENT, PLANT, SENSOR, TRUE_VALUES

    from fjm_agents.controllers.registry import spec_of

    r = spec_of("rbcfc").records  # the default base's
    for table in (r.residual_constants_fields, r.residual_episode_fields, records.RESIDUAL_VECTOR_INFO_FIELDS):
        for name, dtype, shape, unit, meaning in table:
            assert meaning.strip(), name
    episode, consts = r.residual_episode, r.residual_constants
    assert episode.names == tuple(row[0] for row in r.residual_episode_fields)
    assert episode.isalignedstruct and consts.isalignedstruct
    assert [episode[name] for name in ("s", "plant", "act", "out", "meas")] == [
        r.state, PLANT, ACTUATOR, TRUE_VALUES, MEASUREMENT]
    assert consts["c"] == r.constants and consts["sensor"] == SENSOR
    vec = FJMResidualVectorEnv(2, scenario="paper-noise")
    vec.reset(seed=4)
    single = gym.make("FJMResidual-v0", scenario="paper-noise").unwrapped
    single.reset(seed=5)  # copy 1's seed
    assert vec._arrays["copy"][1:2].tobytes() == single._ep.tobytes()

    def leaves(a, path=()):  # (field path, values) of every leaf field (padding bytes are not compared)
        if a.dtype.names is None:
            return [(path, a)]
        return [leaf for name in a.dtype.names for leaf in leaves(a[name], path + (name,))]

    for (path, ours), (_, theirs) in zip(leaves(vec._consts), leaves(single._consts), strict=True):
        if path != ("max_steps",):  # the single env's constants, with the vector env's time limit
            np.testing.assert_array_equal(ours, theirs, err_msg=str(path))
    assert vec._consts["max_steps"][0] == 10000 and single._consts["max_steps"][0] == -1


@pytest.mark.parametrize("make, error, match", [
    (lambda: FJMResidualVectorEnv(0), ValueError, "num_envs"),
    (lambda: FJMResidualVectorEnv(2, max_episode_steps=0), ValueError, "max_episode_steps"),
    (lambda: FJMResidualVectorEnv(2, parallel=1), TypeError, "parallel"),
    (lambda: FJMResidualVectorEnv(2, render_mode="human"), ValueError, "render_mode"),
    (lambda: FJMResidualVectorEnv(2, reward_baseline="shadow"), ValueError, "reward_baseline"),  # FJMResidualEnv's
    (lambda: FJMResidualVectorEnv(2, env=gym.make("FJM-v0")), ValueError, "env="),
    (lambda: FJMResidualVectorEnv(2, base="pid"), ValueError, "base must be one of"),  # FJMResidualEnv's own check
    (lambda: FJMResidualVectorEnv(2).step(np.zeros(2)), RuntimeError, "reset"),
])
def test_bad_construction(make, error, match):
    with pytest.raises(error, match=match):
        make()


def test_bad_actions_change_nothing():
    env = FJMResidualVectorEnv(2)
    env.reset(seed=0)
    for actions, error, match in ((np.array([[0.0], [np.nan]]), ValueError, "copy 1"),
                                  (np.zeros((3, 1)), ValueError, "shape"),
                                  ([["a"], ["b"]], TypeError, "real number")):
        with pytest.raises(error, match=match):
            env.step(actions)
    twin = FJMResidualVectorEnv(2)
    twin.reset(seed=0)
    assert_same_step(env.step(np.zeros(2)), twin.step(np.zeros(2)), "after refused steps")


def test_gymnasium_vector_checks_and_render():
    from gymnasium.utils.env_checker import data_equivalence

    env = gym.make_vec("FJMResidual-v0", num_envs=2, vectorization_mode="vector_entry_point", render_mode="rgb_array")
    assert isinstance(env, FJMResidualVectorEnv)
    obs, _ = env.reset(seed=3)
    assert obs in env.observation_space
    obs, rew, terminated, truncated, info = env.step(env.action_space.sample())
    assert obs in env.observation_space and rew.shape == terminated.shape == truncated.shape == (2,)
    again = gym.make_vec("FJMResidual-v0", num_envs=2, vectorization_mode="vector_entry_point")
    assert data_equivalence(again.reset(seed=3)[0], env.reset(seed=3)[0])
    pytest.importorskip("pygame")
    frame = env.render()
    assert frame.shape == (400, 400, 3) and frame.dtype == np.uint8
    single = gym.make("FJMResidual-v0", render_mode="rgb_array")
    single.reset(seed=3)
    np.testing.assert_array_equal(frame, single.render())  # copy 0 is drawn


# -- SB3VecEnv: the native vector envs as stable-baselines3 VecEnvs --------------------------------
def _assert_same_sb3_step(a, b, t):
    for name, x, y in zip(("obs", "rewards", "dones"), a[:3], b[:3]):
        np.testing.assert_array_equal(x, y, err_msg=f"{name} at step {t}")
        assert x.dtype == y.dtype, (name, t, x.dtype, y.dtype)
    for i, (x, y) in enumerate(zip(a[3], b[3])):
        assert set(x) == set(y), (t, i, set(x) ^ set(y))
        for key in y:
            np.testing.assert_array_equal(x[key], y[key], err_msg=f"infos[{i}][{key!r}] at step {t}")


@pytest.mark.parametrize("env_id, kwargs, max_steps", [
    ("FJM-v0", {"state_bound": (100.0, 1e4, 100.0, 30.0)}, 25),  # divergences and truncations
    ("FJMResidual-v0", {"residual": "torque", "base": "none", "residual_scale": 5.0,
                        "state_bound": (100.0, 1e4, 100.0, 30.0)}, 8),
], ids=["FJM-v0", "FJMResidual-v0"])
def test_sb3_vec_env_equals_dummy_vec_env(env_id, kwargs, max_steps):
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.vec_env import DummyVecEnv

    from fjm_agents.residual.sb3_vec_env import SB3VecEnv

    n = 3
    native = SB3VecEnv(gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point",
                                    max_episode_steps=max_steps, **kwargs))
    dummy = DummyVecEnv([lambda: gym.make(env_id, max_episode_steps=max_steps, **kwargs) for _ in range(n)])
    assert native.seed(4) == dummy.seed(4) == [4, 5, 6]
    np.testing.assert_array_equal(native.reset(), dummy.reset())
    rng = np.random.default_rng(1)
    ends = truncations = 0
    for t in range(60):
        actions = (0.002 if env_id == "FJM-v0" else 1.0) * rng.uniform(-1, 1, (n, 1)).astype(np.float32)
        a, b = native.step(actions), dummy.step(actions)
        _assert_same_sb3_step(a, b, t)
        ends += int(a[2].sum())
        truncations += sum(info["TimeLimit.truncated"] for info in a[3])
        for x, y in zip(native.reset_infos, dummy.reset_infos):
            assert set(x) == set(y) and x.get("time") == y.get("time")
    assert ends > truncations > 0  # both kinds of episode end, and so the resets, were compared
    assert native.get_attr("render_mode") == [None] * n and native.env_is_wrapped(gym.Wrapper) == [False] * n
    with pytest.raises(NotImplementedError, match="one vector env"):
        native.env_method("reset")
    with pytest.raises(NotImplementedError, match="one vector env"):
        native.set_attr("render_mode", "rgb_array")


def test_ppo_on_sb3_vec_env_learns_as_on_dummy_vec_env():
    """PPO's rollouts and its trained weights are the same on the native vector env as on a
    DummyVecEnv of the single envs with the same seeds (episodes end and reset within them)."""
    pytest.importorskip("stable_baselines3")
    torch = pytest.importorskip("torch")
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    from fjm_agents.residual.sb3_vec_env import SB3VecEnv

    n, max_steps = 4, 15

    def train(venv):
        model = PPO("MlpPolicy", venv, n_steps=32, batch_size=64, n_epochs=2, seed=0, device="cpu")
        model.learn(total_timesteps=2 * n * 32)
        return model

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        native = train(SB3VecEnv(gym.make_vec("FJMResidual-v0", num_envs=n, vectorization_mode="vector_entry_point",
                                              max_episode_steps=max_steps)))
        dummy = train(DummyVecEnv([lambda: gym.make("FJMResidual-v0", max_episode_steps=max_steps)
                                   for _ in range(n)]))
    finally:
        torch.set_num_threads(threads)
    for name in ("observations", "actions", "rewards", "episode_starts", "values", "log_probs"):
        np.testing.assert_array_equal(getattr(native.rollout_buffer, name), getattr(dummy.rollout_buffer, name),
                                      err_msg=name)
    assert native.rollout_buffer.episode_starts.sum() > 0  # episodes ended inside the rollouts
    for (key, x), y in zip(native.policy.state_dict().items(), dummy.policy.state_dict().values()):
        assert torch.equal(x, y), key
