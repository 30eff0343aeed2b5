"""LADRC (fjm_agents.controllers.ladrc): its observer as designed, its loop on the paper's plant, and the house it
was added to: one module and one registration, and every tool knows it."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from scipy.special import comb

import fjm_gym  # noqa: F401  (registers FJM-v0)
from fjm_agents import LADRC, POLICIES, make_policy
from fjm_agents.runners.closed_loop import simulate
from fjm_agents.blocks.observers import chain_matrices, eso_gain
from fjm_agents.controllers.registry import controller_names, spec_of
from fjm_agents.controllers.sampling import sampling_limit


def test_the_observers_error_has_all_five_poles_at_the_bandwidth():
    # Φ (I − L C) of the current estimator: characteristic polynomial (λ − e^{−ω_o dt})⁵. Its
    # coefficients, not its eigenvalues: a five-fold eigenvalue is computed only to ~eps^(1/5).
    dt, omega = 1e-4, 300.0
    phi, _ = chain_matrices(dt, order=5)
    gain = eso_gain(dt, omega, order=5)
    c = np.zeros((1, 5))
    c[0, 0] = 1.0
    error = phi @ (np.eye(5) - np.outer(gain, c[0]))
    lam = math.exp(-omega * dt)
    expected = [comb(5, k) * (-lam) ** k for k in range(6)]
    np.testing.assert_allclose(np.poly(error), expected, rtol=0, atol=1e-10)  # coefficients of order 1..10


def test_the_gains_are_the_bandwidth_parametrisation():
    env = gym.make("FJM-v0")
    policy = LADRC(env, omega_c=30.0, omega_o=1200.0)
    c = policy.constants[0]
    p = env.unwrapped.nominal_params
    assert (c["k1"], c["k2"], c["k3"], c["k4"]) == (30.0 ** 4, 4 * 30.0 ** 3, 6 * 30.0 ** 2, 4 * 30.0)
    assert c["b0"] == p.K / (p.I * p.J) and policy.gains == {"omega_c": 30.0, "omega_o": 1200.0, "b0": c["b0"]}
    # by default ten times the joint's flexible mode √(K/I + K/J)
    assert LADRC(env, omega_c=10.0).gains["omega_o"] == 10.0 * math.sqrt(p.K / p.I + p.K / p.J)
    with pytest.raises(ValueError, match="omega_o must exceed omega_c"):
        LADRC(env, omega_c=50.0, omega_o=40.0, sampling_check="ignore")
    with pytest.raises(ValueError, match="omega_c must be a finite number > 0"):
        LADRC(env, omega_c=-1.0)


def test_it_tracks_the_paper_case_and_its_simulate_is_the_gymnasium_loop(assert_simulate_equals_loop):
    env = gym.make("FJM-v0")
    policy = LADRC(env)
    traj = simulate(policy, env, seed=0, n_steps=50_000)
    assert not traj.diverged
    after = traj.t > 2.4  # after the paper's MSE window: the transient is over
    amplitude = np.max(np.abs(traj.ref[after, 0]))
    rms = np.sqrt(np.mean(traj.e1[after] ** 2))
    assert rms < 0.02 * amplitude  # a tracking loop
    # the bandwidth parametrisation's one knob: twice the loop's bandwidth, less tracking error
    faster = simulate(LADRC(env, omega_c=40.0), env, seed=0, n_steps=50_000)
    assert not faster.diverged and np.sqrt(np.mean(faster.e1[after] ** 2)) < 0.5 * rms
    # its estimates of q and q̇ follow the true ones (the observer is five times the loop's bandwidth)
    steps = after[:-1]  # the signals of step j are those at t_j
    np.testing.assert_allclose(traj.signals["x1_hat"][steps], traj.x[:-1][steps, 0], atol=1e-3)
    assert_simulate_equals_loop(simulate(policy, env, seed=3, n_steps=300), env, policy, seed=3, n_steps=300)


def test_it_reads_the_link_angle_only_and_runs_on_encoders():
    env = gym.make("FJM-v0", measure="encoders")
    policy = LADRC(env)  # no observer needed: it is one
    obs, _ = env.reset(seed=0)
    assert obs.shape == (7,) and policy.predict(obs)[0].shape == (1,)
    traj = simulate(policy, env, seed=0, n_steps=30_000)
    assert not traj.diverged
    assert np.sqrt(np.mean(traj.e1[traj.t > 2.4] ** 2)) < 0.05


def test_its_sampling_limit_is_found_and_the_default_is_within_it():
    limit = sampling_limit(LADRC(gym.make("FJM-v0")))
    assert 1e-4 < limit < 1.0


def test_one_module_and_one_registration_make_every_tool_know_it():
    import fjm_agents.commands.compile as compile_command
    import fjm_agents.residual.residual_env as residual_env
    import fjm_agents.commands.sweep as sweep
    import fjm_agents.commands.tune as tune

    spec = spec_of("ladrc")
    assert spec.policy is LADRC and POLICIES["ladrc"] is LADRC and isinstance(make_policy("ladrc"), LADRC)
    assert "ladrc" in controller_names() and "ladrc" not in controller_names(paper=True)
    assert "ladrc" in residual_env.BASES and "ladrc" in sweep._parser().get_default("controllers").split(",")
    assert "FJMResidual-v0 on ladrc" in [t.name for t in compile_command.tasks(["residual"])]
    assert tune.SEARCH_SPACES["ladrc"] == {"omega_c": (2.0, 200.0), "omega_o": (10.0, 5000.0)}
    residual = gym.make("fjm_gym:FJMResidual-v0", base="ladrc", residual="torque")
    obs, _ = residual.reset(seed=0)
    for _ in range(5):
        obs, reward, terminated, truncated, info = residual.step(np.zeros(1, np.float32))
    assert not terminated and np.all(np.isfinite(obs))
