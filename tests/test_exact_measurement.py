"""The exact sensor's shortcut (fjm_gym.step_kernel.reads_true_state): a sensor without noise,
quantisation or encoders reads the true state by a copy, without measure_state's clip. The copy
equals measure_state's reading only for states within ``±state_bound``; these tests check that the
states measured are those, also where an episode diverges (the state beyond the bound is never kept)."""

from __future__ import annotations

import numpy as np
import pytest

from fjm_agents import RBCFC
from fjm_agents.runners.closed_loop import simulate
from fjm_gym._jit import njit
from fjm_gym.env import FJMEnv
from fjm_gym.records import MEASUREMENT, TRUE_VALUES
from fjm_gym.sensors import measure_state, new_sensor
from fjm_gym.step_kernel import measure, reads_true_state

#: The RBCFC drives q̇ beyond 0.5 rad/s within a few dozen steps of the paper scenario: its episode diverges.
TIGHT_BOUND = (100.0, 0.5, 100.0, 1.0e5)


@njit
def _measure_both(sensor, bound, out, noise, meas, by_model):
    exact = measure(sensor[0], bound, out[0], noise, 0, meas[0])
    measure_state(sensor[0], bound, out[0].x, noise, 0, by_model)
    return exact


@pytest.mark.parametrize("options", [dict(measure="full", link_encoder_counts=None, motor_encoder_counts=None,
                                          noise_std=(0.0,) * 4),
                                     dict(measure="full", link_encoder_counts=2**10, motor_encoder_counts=None,
                                          noise_std=(0.0,) * 4),
                                     dict(measure="encoders", link_encoder_counts=None, motor_encoder_counts=None,
                                          noise_std=(0.0,) * 4),
                                     dict(measure="full", link_encoder_counts=None, motor_encoder_counts=None,
                                          noise_std=(1e-3,) * 4)])
def test_measure_equals_the_sensor_model_within_the_bounds(options):
    sensor = new_sensor(**options)
    exact_sensor = (options["noise_std"][0] == 0.0 and options["measure"] == "full"
                    and options["link_encoder_counts"] is None)
    rng = np.random.default_rng(1)
    bound = np.array(TIGHT_BOUND)
    noise = rng.standard_normal((1, 4))
    out, meas = np.zeros(1, TRUE_VALUES), np.zeros(1, MEASUREMENT)
    by_model = np.empty(4)
    # states within the bounds, on them, and ±0 (whose sign a copy keeps)
    states = [rng.uniform(-1.0, 1.0, 4) * bound for _ in range(200)]
    states += [bound.copy(), -bound, np.array([-0.0, 0.0, -0.0, 0.0])]
    for x in states:
        out[0]["x"] = x
        exact = _measure_both(sensor, bound, out, noise, meas, by_model)
        assert exact == exact_sensor == reads_true_state(sensor[0])
        assert meas[0]["x"].tobytes() == by_model.tobytes()
        if exact:
            assert meas[0]["x"].tobytes() == x.tobytes()


def test_a_diverging_episode_measures_only_states_within_the_bounds():
    env = FJMEnv(state_bound=TIGHT_BOUND)
    policy = RBCFC(env)
    obs, info = env.reset(seed=3)
    states, observations = [info["state"]], [obs]
    terminated = False
    for _ in range(1000):
        action, _ = policy.predict(obs)
        obs, _, terminated, truncated, info = env.step(action)
        states.append(info["state"])
        observations.append(obs)
        if terminated or truncated:
            break
    assert terminated and info["diverged"]
    states, observations = np.array(states), np.array(observations)
    assert np.all(np.abs(states) <= np.array(TIGHT_BOUND))
    # the exact sensor's observation is the true state kept (the last finite one after the divergence)
    assert observations[:, :4].tobytes() == states.tobytes()
    assert states[-1].tobytes() == states[-2].tobytes()
    trajectory = simulate(RBCFC(FJMEnv(state_bound=TIGHT_BOUND)), FJMEnv(state_bound=TIGHT_BOUND), seed=3)
    assert trajectory.diverged
    assert trajectory.meas.tobytes() == trajectory.x[:-1].tobytes()
