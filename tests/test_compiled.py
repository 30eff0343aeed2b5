"""The batch simulator against the plain Gymnasium loop ``env.step(policy.predict(obs))``.

Equality is bit for bit, not to a tolerance: the batch kernel runs the same compiled kernels on
the same arguments in the same order (the only sharing is of values that are recomputed from
identical inputs), and a tolerance would not even be safe here — the torque is rounded to a
float32 action, so a difference in the last bit of a controller output can flip a rounding and
grow to 1e-3 N·m. The metrics are computed online (a running sum) where
:func:`fjm_agents.runners.metrics.tracking_metrics` uses numpy's pairwise sum; they agree to rounding.
"""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest

import fjm_gym  # noqa: F401  (registers FJM-v0)
from fjm_agents import make_policy
from fjm_agents.runners.batch import METRICS, Episode, episode_grid, run_batch
from fjm_agents.runners.closed_loop import simulate
from fjm_agents.runners.metrics import tracking_metrics
from fjm_agents.controllers.sampling import ModelMismatchWarning


def gym_loop(ep: Episode, n: int) -> dict[str, np.ndarray]:
    """The reference: the env stepped from Python by the policy's ``predict``."""
    env = gym.make("FJM-v0", scenario=ep.scenario, **ep.config)
    policy = make_policy(ep.controller, env, **ep.controller_kwargs)
    obs, info = env.reset(seed=ep.seed)
    x, yd, d, u = [info["state"]], [info["reference"][0]], [(info["d1"], info["d2"])], []
    for _ in range(n):
        action, _ = policy.predict(obs)
        obs, _, terminated, truncated, info = env.step(action)
        u.append(info["torque"])
        if terminated:  # diverged: the env keeps the last finite state; the batch stops there
            break
        x.append(info["state"])
        yd.append(info["reference"][0])
        d.append((info["d1"], info["d2"]))
    return {"x": np.array(x), "y_d": np.array(yd), "d": np.array(d), "u": np.array(u), "diverged": terminated}


CASES = [
    Episode("rbcfc", 3, "paper"),  # the noise-free fast path (sin x1 shared with the plant)
    Episode("cbc", 3, "paper"),
    Episode("afcfc", 3, "paper"),
    Episode("rbcfc", 5, "paper-noise"),  # measurement noise crossing a 1024-row noise block
    Episode("cbc", 6, "randomized"),  # randomised tables: the episode's own time-only terms
    Episode("rbcfc", 1, "saturation"),  # clipped torques
    Episode("afcfc", 2, "paper", config={"substeps": 2}),  # two RK4 sub-steps per control period
    Episode("rbcfc", 2, "paper", config={"d2_reading": "physical"}),
    # a lighter true load than the nominal model: the RBCFC leaves the state bounds at step 242
    Episode("rbcfc", 0, "paper", config={"params": {"M": 0.125, "I": 0.025}, "nominal_params": {}}),
    # the runner leaves the RBCFC's plotted signals unwritten: what the saturation-aware filters and
    # an observer's RBCFC read of this step's α_i, torques and estimates must not come from them
    Episode("rbcfc", 1, "saturation", controller_kwargs={"saturation": "aware"}),
    Episode("rbcfc", 4, "hardware", controller_kwargs={"observer": "kalman", "saturation": "aware"}),
]


@pytest.mark.parametrize("ep", CASES, ids=lambda e: f"{e.controller}-{e.scenario}-{sorted(e.config)}")
def test_batch_trajectory_equals_gymnasium_loop_bit_for_bit(ep):
    n = 1500
    ref = gym_loop(ep, n)
    with warnings.catch_warnings():  # the lighter load is beyond the RBCFC's gains, as its check says
        warnings.simplefilter("ignore", ModelMismatchWarning)
        res = run_batch([ep], n_steps=n, record_every=1, workers=1)
    tr = res.trajectories[0]
    m = len(ref["x"])
    np.testing.assert_array_equal(tr["x"][:m], ref["x"])
    np.testing.assert_array_equal(tr["y_d"][:m], ref["y_d"])
    np.testing.assert_array_equal(tr["d"][:m], ref["d"])
    np.testing.assert_array_equal(tr["u"][:m - 1], ref["u"][:m - 1])
    assert res.metrics["diverged"][0] == ref["diverged"]
    assert res.metrics["steps"][0] == m - 1
    if ref["diverged"]:
        assert m - 1 < n and np.all(np.isnan(tr["x"][m:]))  # nothing recorded after the divergence
    assert res.metrics["max_abs_u"][0] == np.abs(ref["u"][:m - 1]).max()


def test_decimated_recording_is_every_kth_point():
    ep = Episode("rbcfc", 0, "paper-noise")
    full = run_batch([ep], n_steps=1000, record_every=1, workers=1).trajectories[0]
    dec = run_batch([ep], n_steps=1000, record_every=50, workers=1).trajectories[0]
    for key in ("t", "x", "y_d", "d", "u"):
        np.testing.assert_array_equal(dec[key], full[key][::50])


@pytest.mark.parametrize("controller, scenario", [("rbcfc", "paper"), ("cbc", "paper-noise"), ("afcfc", "randomized")])
def test_online_metrics_equal_tracking_metrics(controller, scenario):
    """60 000 steps reach every window (MSE 0.4–2.4 s, steady from 5 s). The running sums of up
    to n = 60 000 positive terms differ from numpy's pairwise sums by at most (n − 1)·eps ≈ 7e-12
    relative; t_s, the maxima and the flags are exact."""
    n = 60_000
    env = gym.make("FJM-v0", scenario=scenario)
    tr = simulate(make_policy(controller, env), env, seed=11, n_steps=n)
    expected = tracking_metrics(tr.t, tr.e1)
    got = run_batch([Episode(controller, 11, scenario)], n_steps=n, workers=1).metrics
    assert got["t_s"][0] == expected["t_s"]
    assert got["steady_max"][0] == expected["steady_max"]
    np.testing.assert_allclose(got["mse"][0], expected["mse"], rtol=1e-11)
    np.testing.assert_allclose(got["rms_steady"][0], expected["rms_steady"], rtol=1e-11)
    e1 = tr.e1[tr.t > 2.4]
    np.testing.assert_allclose(got["rms_after"][0], np.sqrt(np.mean(e1 ** 2)), rtol=1e-11)
    assert got["max_abs_u"][0] == np.abs(tr.u).max()
    assert not got["diverged"][0] and got["steps"][0] == n


def test_threads_give_the_same_numbers_as_one_thread():
    """The worker threads share the time-only tables and the controllers; nothing else."""
    configs = ({}, {"noise_std": 0.05}, {"disturbance": "none"})
    eps = episode_grid(controllers=("rbcfc", "cbc"), seeds=(0, 1), configs=configs)
    one = run_batch(eps, n_steps=3000, workers=1)
    two = run_batch(eps, n_steps=3000, workers=2)
    for name in METRICS:
        np.testing.assert_array_equal(one.metrics[name], two.metrics[name])
    rows = two.rows()
    assert len(rows) == len(eps) and rows[5]["config"] == eps[5].labels["config"]
    assert set(METRICS) <= set(rows[0]) and rows[0]["controller"] == "rbcfc"


def test_windows_not_reached_are_nan():
    m = run_batch([Episode()], n_steps=100, workers=1).metrics  # 10 ms: before every window
    for name in ("mse", "steady_max", "rms_steady", "rms_after"):
        assert np.isnan(m[name][0])


@pytest.mark.parametrize("make, error, match", [
    (lambda: Episode(controller="pid"), ValueError, "controller"),
    (lambda: Episode(seed=1.5), TypeError, "seed"),
    (lambda: Episode(config=[("noise_std", 0.1)]), TypeError, "config"),
    (lambda: run_batch([Episode()], n_steps=0), ValueError, "n_steps"),
    (lambda: run_batch([Episode()], n_steps=10, record_every=-1), ValueError, "record_every"),
    (lambda: run_batch([Episode()], n_steps=10, workers=0), ValueError, "workers"),
    (lambda: run_batch([{"controller": "rbcfc"}], n_steps=10), TypeError, "Episode"),
    (lambda: run_batch([Episode(config={"dt": -1.0})], n_steps=10), ValueError, "dt"),
])
def test_bad_input(make, error, match):
    with pytest.raises(error, match=match):
        make()
