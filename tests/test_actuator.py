"""The actuator model of FJM-v0 (fjm_gym.actuator): torque limit, slew-rate limit, first-order lag."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import quad

from fjm_gym.actuator import actuate, new_actuator, reset_actuator
from fjm_gym.scenarios import FJMConfig, make_config

DT = 1e-4


def run(actions, u_max=5.0, rate=None, lag=None, dt=DT):
    """The mean torques of the periods and the torques at the samples (0 first)."""
    act = new_actuator(rate, lag, dt)[0]  # the actuator's record
    means, samples = [], [act["u"]]
    for a in actions:
        a_applied, u = actuate(float(a), u_max, act, dt)
        means.append(u)
        samples.append(act["u"])
    return np.array(means), np.array(samples)


def test_defaults_are_the_torque_limit_alone_bit_for_bit():
    """Neither slew limit nor lag: the torque is clip(a, ±1)·u_max, as before the actuator model."""
    rng = np.random.default_rng(3)
    actions = rng.uniform(-2.0, 2.0, 500)
    means, samples = run(actions)
    expected = np.clip(actions, -1.0, 1.0) * 5.0
    np.testing.assert_array_equal(means, expected)
    np.testing.assert_array_equal(samples[1:], expected)
    config = FJMConfig()
    assert config.torque_rate_limit is None and config.torque_lag is None


def test_act_layout():
    act = new_actuator(100.0, 1e-3, DT)
    assert act.shape == (1,) and act[0]["u"] == 0.0
    act[0]["u"] = 3.0
    reset_actuator(act[0])
    assert act[0]["u"] == 0.0


def test_slew_limit_is_exact():
    """A step of 5 N·m with R = 1000 N·m/s: the torque rises by exactly R·dt per period (0.1 N·m)
    for 50 periods, the period mean is the ramp's midpoint, then the torque is the command."""
    rate = 1000.0
    means, samples = run(np.ones(80), rate=rate)
    k = np.arange(51)
    np.testing.assert_allclose(samples[:51], rate * DT * k, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(means[:50], rate * DT * (k[:50] + 0.5), rtol=1e-12)
    assert np.all(samples[51:] == 5.0) and np.all(means[50:] == 5.0)
    assert np.all(np.abs(np.diff(samples)) <= rate * DT * (1 + 1e-12))


def test_slew_limit_reaching_the_command_inside_a_period():
    """From 0 towards 0.25 N·m at R·dt = 0.1 N·m per period: two full ramps, then the command is
    reached after half of the third period; its mean is the exact integral of that path."""
    means, samples = run(np.full(4, 0.05), rate=1000.0)
    assert samples[3] == pytest.approx(0.25, abs=1e-15)
    # third period: 0.05 ms of ramp from 0.2 to 0.25, then 0.05 ms at 0.25
    assert means[2] == pytest.approx((0.5 * (0.2 + 0.25) + 0.25) / 2, rel=1e-12)


def test_lag_step_response_is_one_minus_exp_at_the_sample_times():
    tau = 1e-3
    means, samples = run(np.ones(100), lag=tau)
    t = np.arange(101) * DT
    np.testing.assert_allclose(samples, 5.0 * (1 - np.exp(-t / tau)), rtol=1e-12, atol=1e-15)
    # the plant gets the exact mean of the period: (1/dt)∫ 5(1 − e^(−t/τ)) dt over each period
    exact = [quad(lambda s: 5.0 * (1 - math.exp(-s / tau)), t[k], t[k + 1])[0] / DT for k in range(100)]
    np.testing.assert_allclose(means, exact, rtol=1e-10)


def test_lag_with_slew_limit_matches_the_continuous_model():
    """u̇ = clip((c − u)/τ, ±R) integrated finely: samples and period means agree with the exact
    piecewise solution (slewing while |c − u| > Rτ, then the exponential approach)."""
    tau, rate = 5e-4, 2000.0
    actions = np.concatenate([np.ones(40), -np.ones(60), np.full(40, 0.2)])
    means, samples = run(actions, rate=rate, lag=tau)
    n_fine = 1000
    h = DT / n_fine
    u, ref_samples, ref_means = 0.0, [0.0], []
    for a in actions:
        c = 5.0 * a
        acc = 0.0
        for _ in range(n_fine):  # RK2 (midpoint) of a piecewise-smooth ODE, step 1e-7 s
            k1 = min(max((c - u) / tau, -rate), rate)
            um = u + 0.5 * h * k1
            k2 = min(max((c - um) / tau, -rate), rate)
            acc += h * um  # midpoint rule for the mean
            u += h * k2
        ref_samples.append(u)
        ref_means.append(acc / DT)
    # the fine integration's own error: O(h²·R/τ) per unit time, far below 1e-6 N·m
    np.testing.assert_allclose(samples, ref_samples, atol=1e-6)
    np.testing.assert_allclose(means, ref_means, atol=1e-6)
    assert np.all(np.abs(np.diff(samples)) <= rate * DT * (1 + 1e-12))


@pytest.mark.parametrize("name", ["torque_rate_limit", "torque_lag"])
@pytest.mark.parametrize("bad, error", [(0.0, ValueError), (-1.0, ValueError), (math.inf, ValueError),
                                        (math.nan, ValueError), ("1", TypeError), (True, TypeError)])
def test_bad_options_name_themselves(name, bad, error):
    with pytest.raises(error, match=name):
        FJMConfig(**{name: bad})
    with pytest.raises(error, match=name):
        make_config("saturation", **{name: bad})


def test_options_are_stored_as_floats():
    config = make_config("paper", torque_rate_limit=1000, torque_lag=2e-4)
    assert config.torque_rate_limit == 1000.0 and isinstance(config.torque_rate_limit, float)
    assert config.torque_lag == 2e-4


def test_options_reach_the_env_and_the_hardware_scenario():
    import gymnasium as gym

    import fjm_gym  # noqa: F401  (registers FJM-v0)

    env = gym.make("FJM-v0", scenario="saturation", torque_rate_limit=1e4, torque_lag=1e-4)
    assert (env.unwrapped.config.torque_rate_limit, env.unwrapped.config.torque_lag) == (1e4, 1e-4)
    hardware = make_config("hardware")
    assert (hardware.u_max, hardware.torque_rate_limit, hardware.torque_lag) == (5.0, 2e4, 1e-4)
    with pytest.raises(ValueError, match="torque_lag"):
        gym.make("FJM-v0", torque_lag=-1.0)


# -- the actuator in the one step: FJM-v0, simulate, the vector envs ---------------------------
# "saturation" (u_max = 5 N·m) with the "hardware" scenario's drive: slew 2e4 N·m/s (R·dt = 2 N·m
# per period at dt = 1e-4 s) and lag 1e-4 s; full-state measurement, so the paper's RBCFC with
# saturation="aware" runs it without an observer.
DRIVE = {"torque_rate_limit": 2.0e4, "torque_lag": 1.0e-4}


def test_env_torque_obeys_the_slew_limit_under_bang_bang_actions():
    """The plant's torque u(t) is R-Lipschitz, so the means of two consecutive periods differ by
    at most (1/dt)∫|u(t + dt) − u(t)| dt ≤ R·dt; the computed means carry a few roundings of
    numbers of size ≤ u_max (a handful of ulps). Bang-bang actions make the limit bind."""
    import gymnasium as gym

    import fjm_gym  # noqa: F401  (registers FJM-v0)

    rate = 1.0e4
    env = gym.make("FJM-v0", scenario="saturation", torque_rate_limit=rate)
    env.reset(seed=0)
    actions = np.where((np.arange(600) // 7) % 2 == 0, 1.0, -1.0).astype(np.float32)  # ±1, switched every 7 steps
    torques = [0.0]  # the reset's: the motor starts without torque
    for a in actions:
        _, _, terminated, _, info = env.step(np.array([a]))
        assert not terminated
        torques.append(info["torque"])
    steps = np.abs(np.diff(torques))
    rounding = 8 * np.finfo(float).eps * 5.0
    assert steps.max() <= rate * DT + rounding
    assert steps.max() >= rate * DT * (1 - 1e-9), "the slew limit never bound"
    assert np.max(np.abs(torques)) <= 5.0


def test_env_torque_after_an_action_step_is_the_exact_zoh_lag_response():
    """With a lag τ alone and the action 1 from rest, the torque is u_max(1 − e^(−t/τ)); period k
    receives its exact mean u_max(1 − (τ/dt)·e^(−k·dt/τ)(1 − e^(−dt/τ))), and the actuator's state
    at the period's end is u_max(1 − e^(−(k+1)·dt/τ)). The plant receives exactly that torque: a
    plant without lag driven by the actions mean/u_max follows the same states (up to the last
    bit of the torque, u/u_max·u_max)."""
    from fjm_gym.env import FJMEnv

    tau, n = 3e-4, 40
    env = FJMEnv("saturation", torque_lag=tau)
    plain = FJMEnv("saturation")
    env.reset(seed=0)
    plain.reset(seed=0)
    k = np.arange(n)
    means = 5.0 * (1.0 - (tau / DT) * np.exp(-k * DT / tau) * -np.expm1(-DT / tau))
    for j in range(n):
        _, _, _, _, info = env.step(np.ones(1, dtype=np.float32))
        assert info["torque"] == pytest.approx(means[j], rel=1e-12, abs=1e-14)
        assert env.kernel_inputs()["act"][0]["u"] == pytest.approx(5.0 * -math.expm1(-(j + 1) * DT / tau), rel=1e-12)
        _, _, _, _, plain_info = plain.step(np.array([info["torque"] / 5.0]))
        np.testing.assert_allclose(info["state"], plain_info["state"], rtol=1e-12, atol=1e-15)


def test_env_diverged_step_leaves_the_actuator_as_it_was():
    """A step that leaves state_bound restores the state and the actuator's torque (a rejected step).
    With the action 1 from rest the motor speed passes 5 rad/s in the fifth step, while the torque
    is still rising (about 4.7 → 4.9 N·m)."""
    from fjm_gym.env import FJMEnv

    env = FJMEnv("saturation", state_bound=(100.0, 1e4, 100.0, 5.0), **DRIVE)
    env.reset(seed=0)
    for _ in range(1000):
        before = env.kernel_inputs()["act"].copy()
        _, _, terminated, _, _ = env.step(np.ones(1, dtype=np.float32))
        if terminated:
            break
    assert terminated, "the motor speed bound was never left"
    np.testing.assert_array_equal(env.kernel_inputs()["act"], before)
    assert 0.0 < before[0]["u"] < 5.0


@pytest.mark.parametrize("noise_std", [0.0, 0.01])
def test_simulate_equals_the_gymnasium_loop_with_slew_limit_and_lag(noise_std, assert_simulate_equals_loop):
    """simulate() and env.step(policy.predict(obs)) with both actuator options on: the same states,
    measurements and (period-mean) torques, bit for bit."""
    import gymnasium as gym

    import fjm_gym  # noqa: F401  (registers FJM-v0)
    from fjm_agents import RBCFC
    from fjm_agents.runners.closed_loop import simulate

    env = gym.make("FJM-v0", scenario="saturation", noise_std=noise_std, **DRIVE)
    policy = RBCFC(env, saturation="aware")
    traj = simulate(policy, env, seed=0, n_steps=2000)
    assert_simulate_equals_loop(traj, env, policy, 0, 2000)
    assert np.abs(np.diff(traj.u)).max() <= DRIVE["torque_rate_limit"] * DT * (1 + 1e-12)


def test_run_batch_metrics_equal_simulate_with_slew_limit_and_lag():
    """run_batch's episodes get the actuator of their configuration, fresh (at rest) per episode."""
    import gymnasium as gym

    import fjm_gym  # noqa: F401  (registers FJM-v0)
    from fjm_agents import RBCFC
    from fjm_agents.runners.batch import Episode, run_batch
    from fjm_agents.runners.closed_loop import simulate

    config = {**DRIVE, "u_max": 5.0}
    episodes = [Episode("rbcfc", seed, config=config, controller_kwargs={"saturation": "aware"}) for seed in (0, 0)]
    result = run_batch(episodes, n_steps=2000, record_every=1, workers=1)
    env = gym.make("FJM-v0", **config)
    traj = simulate(RBCFC(env, saturation="aware"), env, seed=0, n_steps=2000)
    for i in range(2):  # the second episode on the same thread's env starts from rest again
        np.testing.assert_array_equal(result.trajectories[i]["x"], traj.x)
        np.testing.assert_array_equal(result.trajectories[i]["u"][:-1], traj.u)


def test_vector_env_copies_equal_single_envs_with_slew_limit_and_lag():
    """Copy i of the vector env is FJM-v0 with the same seed, actuator included, through
    truncations, divergences and autoresets (each copy's actuator back at rest)."""
    from test_vector_env import assert_same_episodes, make_pair

    vec, ref = make_pair(3, 60, scenario="saturation", state_bound=(100.0, 1e4, 100.0, 3.0), **DRIVE)
    assert assert_same_episodes(vec, ref, 7, 200, 1.0) > 0


def test_residual_vector_env_copies_equal_single_envs_with_slew_limit_and_lag():
    from test_residual_vector_env import make_pair
    from test_vector_env import assert_same_episodes

    vec, ref = make_pair("FJMResidual-v0", 2, 30, scenario="saturation", base_kwargs={"saturation": "aware"}, **DRIVE)
    assert assert_same_episodes(vec, ref, 3, 70, 1.0) > 0


@pytest.mark.parametrize("how", ["deepcopy", "pickle"])
def test_copies_carry_the_actuator_state(how):
    """A copy made mid-ramp continues exactly like the original (the actuator's torque is part of
    the episode's state)."""
    import copy
    import pickle

    from fjm_agents.residual.residual_env import FJMResidualEnv
    from fjm_gym.env import FJMEnv
    from fjm_gym.vector_env import FJMVectorEnv

    copier = copy.deepcopy if how == "deepcopy" else (lambda obj: pickle.loads(pickle.dumps(obj)))
    for env, shape in ((FJMEnv("saturation", **DRIVE), (1,)), (FJMVectorEnv(2, scenario="saturation", **DRIVE), (2, 1)),
                       (FJMResidualEnv(scenario="saturation", base_kwargs={"saturation": "aware"}, **DRIVE), (1,))):
        env.reset(seed=1)
        env.step(np.ones(shape, dtype=np.float32))  # the torque is ramping: the actuator's state is not at rest
        twin = copier(env)
        for sign in (-1.0, 1.0, -1.0):
            a, b = env.step(np.full(shape, sign, dtype=np.float32)), twin.step(np.full(shape, sign, dtype=np.float32))
            np.testing.assert_array_equal(a[0], b[0])
            np.testing.assert_array_equal(a[4]["torque"], b[4]["torque"])
