"""Test-wide settings and shared fixtures."""

import os

import numpy as np
import pytest

# Rendering tests (and gymnasium's check_env, which opens every declared render mode, "human"
# included) must run on machines without a screen or a sound card, as CI runners are.
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")


# The workers of pytest-xdist and the processes the tests start share the kernel cache a user's
# processes would use (FJM_GYM_CACHE_DIR if set, else beside the sources): its saves are locked
# and its data files uniquely named (fjm_gym._cache.SharedIndexDataCacheFile), so a kernel one
# worker compiled serves the other, as `fjm-compile` serves them all.


@pytest.fixture
def python_step_loop():
    """The Gymnasium loop ``env.step(policy.predict(obs))`` from ``env.reset(seed=seed)``: returns the
    true states (n + 1 rows), the measured states and the torques of ``n_steps`` steps, as arrays to
    compare with a :class:`fjm_agents.runners.closed_loop.Trajectory`. Fails if the loop terminates."""
    def run(env, policy, seed, n_steps):
        obs, info = env.reset(seed=seed)
        policy.reset()
        states, meas, torques = [info["state"]], [], []
        for _ in range(n_steps):
            action, _ = policy.predict(obs)
            meas.append(obs[:4])
            obs, _, terminated, _, info = env.step(action)
            assert not terminated
            states.append(info["state"])
            torques.append(info["torque"])
        return np.array(states), np.array(meas), np.array(torques)
    return run


@pytest.fixture
def assert_simulate_equals_loop(python_step_loop):
    """Assert that a :class:`fjm_agents.runners.closed_loop.Trajectory` ``traj`` of ``n_steps`` steps from
    ``seed`` did not diverge and has, bit for bit, the states, measurements and torques of
    :func:`python_step_loop` with the same env, policy and seed."""
    def check(traj, env, policy, seed, n_steps):
        states, meas, torques = python_step_loop(env, policy, seed, n_steps)
        assert not traj.diverged
        assert states.tobytes() == traj.x.tobytes()
        assert meas.tobytes() == traj.meas.tobytes()
        assert torques.tobytes() == traj.u.tobytes()
    return check
