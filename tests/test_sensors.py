"""FJM-v0's measurement model (fjm_gym.sensors): encoders, quantisation, the observation layout."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import fjm_gym  # noqa: F401  (registers FJM-v0)
from fjm_gym.env import REFERENCE_BOUND
from fjm_gym.scenarios import make_config
from fjm_gym.sensors import measurement_variance, observation_size, quantise

N_STEPS = 300


def _rollout(seed=3, **kwargs):
    """Observations and true states of N_STEPS random-action steps (the same actions for a seed)."""
    env = gym.make("FJM-v0", **kwargs)
    obs, info = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    observations, states = [obs], [info["state"]]
    for _ in range(N_STEPS):
        obs, _, term, _, info = env.step(rng.uniform(-1, 1, size=1).astype(np.float32) * 1e-2)
        assert not term
        observations.append(obs)
        states.append(info["state"])
    return np.array(observations), np.array(states), env


@pytest.mark.parametrize("measure", ["full", "encoders"])
def test_quantised_angles_are_whole_counts_and_within_half_a_count(measure):
    n_link, n_motor = 2**10, 2**7  # coarse, so that every step moves across counts
    obs, states, env = _rollout(measure=measure, link_encoder_counts=n_link, motor_encoder_counts=n_motor,
                                x0=(0.5, 3.0, 0.2, -40.0))
    iq, ith = (0, 1) if measure == "encoders" else (0, 2)
    for col, true_col, n in ((iq, 0, n_link), (ith, 2, n_motor)):
        step = 2 * math.pi / n
        counts = np.round(obs[:, col] / step)
        np.testing.assert_array_equal(obs[:, col], counts * step)  # bit for bit on the grid
        err = obs[:, col] - states[:, true_col]
        assert np.all(np.abs(err) <= step / 2 * (1 + 1e-12))
        assert len(np.unique(counts)) > 5  # the angle did move across counts
    assert env.observation_space.contains(obs[-1])


def test_encoder_observation_layout_is_the_measured_angles_and_the_reference():
    full, states_f, _ = _rollout(noise_std=(1e-3, 0.0, 2e-3, 0.0))
    enc, states_e, env = _rollout(noise_std=(1e-3, 0.0, 2e-3, 0.0), measure="encoders")
    assert enc.shape == (N_STEPS + 1, 7) and full.shape == (N_STEPS + 1, 9)
    # Same seed, same actions: the same plant and the same noise on the angles.
    np.testing.assert_array_equal(states_e, states_f)
    np.testing.assert_array_equal(enc[:, 0], full[:, 0])
    np.testing.assert_array_equal(enc[:, 1], full[:, 2])
    np.testing.assert_array_equal(enc[:, 2:7], full[:, 4:9])
    assert np.all(enc[:, 0] != states_e[:, 0])  # the noise is on
    space = env.observation_space
    assert space.shape == (7,) and space.dtype == np.float64
    bound = make_config("paper").state_bound
    np.testing.assert_array_equal(space.high, [bound[0], bound[2], *REFERENCE_BOUND])
    np.testing.assert_array_equal(space.low, -space.high)
    assert all(space.contains(o) for o in enc)


def test_without_quantisation_and_noise_the_encoders_read_the_true_angles():
    enc, states, _ = _rollout(measure="encoders")
    np.testing.assert_array_equal(enc[:, 0], states[:, 0])
    np.testing.assert_array_equal(enc[:, 1], states[:, 2])


def test_defaults_are_the_papers_full_state():
    cfg = make_config("paper")
    assert (cfg.measure, cfg.link_encoder_counts, cfg.motor_encoder_counts) == ("full", None, None)
    hw = make_config("hardware")
    assert (hw.measure, hw.link_encoder_counts, hw.motor_encoder_counts) == ("encoders", 2**17, 2**13)
    assert gym.make("FJM-v0", scenario="hardware").observation_space.shape == (observation_size("encoders"),)


def test_quantisation_error_variance_is_a_twelfth_of_the_step_squared():
    """R = Δ²/12 (the Kalman observer's measurement variance) for angles spread over many counts."""
    step = 2 * math.pi / 2**13
    rng = np.random.default_rng(0)
    x = rng.uniform(-2.0, 2.0, 200_000)
    err = np.array([quantise(v, step) for v in x]) - x
    assert np.abs(err).max() <= step / 2
    var = err.var()
    # sampling sd of the variance of a uniform error: Δ²·sqrt(1/180 − 0)/sqrt(n)·... ≈ 0.9·Δ²/12/sqrt(n)
    assert abs(var - step**2 / 12) < 5 * 0.9 * (step**2 / 12) / math.sqrt(x.size)
    assert measurement_variance(2**13, 0.0) == pytest.approx(step**2 / 12, rel=1e-15)
    assert measurement_variance(2**13, 1e-3) == pytest.approx(step**2 / 12 + 1e-6, rel=1e-15)
    assert measurement_variance(None, 0.0) == 0.0
    assert quantise(0.3, 0.0) == 0.3


@pytest.mark.parametrize("kwargs,exc,name", [
    ({"measure": "velocity"}, ValueError, "measure"),
    ({"measure": None}, ValueError, "measure"),
    ({"link_encoder_counts": 1}, ValueError, "link_encoder_counts"),
    ({"link_encoder_counts": 0}, ValueError, "link_encoder_counts"),
    ({"motor_encoder_counts": -8}, ValueError, "motor_encoder_counts"),
    ({"motor_encoder_counts": 8192.0}, TypeError, "motor_encoder_counts"),
    ({"link_encoder_counts": True}, TypeError, "link_encoder_counts"),
    ({"link_encoder_counts": "17 bits"}, TypeError, "link_encoder_counts"),
])
def test_bad_sensor_options_name_the_option(kwargs, exc, name):
    with pytest.raises(exc, match=name):
        gym.make("FJM-v0", **kwargs)


def test_full_state_controllers_refuse_encoder_envs_and_name_the_option():
    from fjm_agents.controllers.afcfc import AFCFC
    from fjm_agents.controllers.cbc import CBC
    from fjm_agents.controllers.rbcfc import RBCFC

    env = gym.make("FJM-v0", scenario="hardware")
    with pytest.raises(ValueError, match="measure='encoders'.*observer"):
        RBCFC(env)
    for cls in (CBC, AFCFC):
        with pytest.raises(ValueError, match="measure='encoders'"):
            cls(env)
        with pytest.raises(ValueError, match="observer"):
            cls(gym.make("FJM-v0"), observer="eso")
    with pytest.raises(ValueError, match="observer"):
        RBCFC(env, observer="luenberger")
    with pytest.raises(ValueError, match="observer_bandwidth"):
        RBCFC(env, observer="eso", observer_bandwidth=-1.0)
    with pytest.raises(ValueError, match="observer_intensity"):
        RBCFC(env, observer="kalman", observer_intensity=(1.0, 0.0))
    with pytest.raises(ValueError, match="measurement_variance"):
        RBCFC(gym.make("FJM-v0", measure="encoders"), observer="kalman")  # exact angles: no R
    with pytest.raises(ValueError, match="observer_input"):
        RBCFC(env, observer="eso", observer_input="true")


def test_residual_env_on_encoders_observes_estimates_never_nan():
    env = gym.make("FJMResidual-v0", measure="encoders", link_encoder_counts=2**17, motor_encoder_counts=2**13,
                   base_kwargs={"observer": "eso"})
    obs, _ = env.reset(seed=0)
    for _ in range(20):
        assert np.all(np.isfinite(obs))
        obs, *_ = env.step(env.action_space.sample() * 0)
    assert np.all(np.isfinite(obs))
    with pytest.raises(ValueError, match="observer"):
        gym.make("FJMResidual-v0", measure="encoders")
