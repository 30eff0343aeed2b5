"""Test-wide settings and shared fixtures."""

import os

import numpy as np
import pytest

# Rendering tests (and gymnasium's check_env, which opens every declared render mode, "human"
# included) must run on machines without a screen or a sound card, as CI runners are.
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")


def _worker_kernel_cache(worker: str) -> str:
    """The kernel cache directory of pytest-xdist worker ``worker`` (``gw0``, ``gw1``, …): a
    subdirectory ``xdist-<worker>`` of ``FJM_GYM_CACHE_DIR`` or ``NUMBA_CACHE_DIR`` if one is set,
    else of ``tests/__pycache__`` (git ignores it).

    Workers never share a cache: numba's cache index (``numba.core.caching.IndexDataCacheFile.save``)
    is read, extended and written back without a lock, so two processes saving overloads of one
    kernel at the same moment can leave an index entry pointing at the other overload's code
    (https://github.com/numba/numba/issues/10128 reports such a race for gufuncs, as segfaults).
    The names are stable, so a worker's cache is warm in the next run.

    :param worker: the worker's id, ``PYTEST_XDIST_WORKER``.
    """
    base = (os.environ.get("FJM_GYM_CACHE_DIR") or os.environ.get("NUMBA_CACHE_DIR")
            or os.path.join(os.path.dirname(os.path.abspath(__file__)), "__pycache__"))
    return os.path.join(base, f"xdist-{worker}")


# Before any test module imports fjm_gym (which reads the variable once, at import); subprocesses
# started by the tests inherit it, so they share their worker's cache and stay serial with it.
if os.environ.get("PYTEST_XDIST_WORKER"):
    os.environ["FJM_GYM_CACHE_DIR"] = _worker_kernel_cache(os.environ["PYTEST_XDIST_WORKER"])


@pytest.fixture
def python_step_loop():
    """The Gymnasium loop ``env.step(policy.predict(obs))`` from ``env.reset(seed=seed)``: returns the
    true states (n + 1 rows), the measured states and the torques of ``n_steps`` steps, as arrays to
    compare with a :class:`fjm_agents.closed_loop.Trajectory`. Fails if the loop terminates."""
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
    """Assert that a :class:`fjm_agents.closed_loop.Trajectory` ``traj`` of ``n_steps`` steps from
    ``seed`` did not diverge and has, bit for bit, the states, measurements and torques of
    :func:`python_step_loop` with the same env, policy and seed."""
    def check(traj, env, policy, seed, n_steps):
        states, meas, torques = python_step_loop(env, policy, seed, n_steps)
        assert not traj.diverged
        assert states.tobytes() == traj.x.tobytes()
        assert meas.tobytes() == traj.meas.tobytes()
        assert torques.tobytes() == traj.u.tobytes()
    return check
