"""Closed-loop tests of the reference policies: Table 1 of the paper, robustness across the
FJM-v0 scenarios, the stable-baselines3 ``predict`` interface, and the compiled loop's equality
with the Gymnasium loop."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import fjm_gym  # noqa: F401  (registers FJM-v0)
from fjm_agents import AFCFC, CBC, RBCFC, make_policy
from fjm_agents.runners.closed_loop import simulate
from fjm_agents.runners.metrics import TABLE1, tracking_metrics
from fjm_agents.commands.reproduce import opposite_w1
from fjm_agents.controllers.sampling import ModelMismatchWarning
from fjm_agents.controllers.signals import SIGNALS
from fjm_gym.disturbances import PAPER_DISTURBANCE
from fjm_gym.params import PAPER_PARAMS

CONTROLLERS = {"rbcfc": RBCFC, "cbc": CBC, "afcfc": AFCFC}


def episode(name: str, scenario: str = "paper", seed: int = 0, n_steps: int = 100_000, policy_kwargs=None, **env_kwargs):
    env = gym.make("FJM-v0", scenario=scenario, **env_kwargs)
    return simulate(CONTROLLERS[name](env, **(policy_kwargs or {})), env, seed=seed, n_steps=n_steps)


def metrics_of(name: str, **kwargs) -> dict[str, float]:
    """Table 1's indices of one 10 s episode (which must not diverge)."""
    tr = episode(name, **kwargs)
    assert not tr.diverged, (name, kwargs)
    return tracking_metrics(tr.t, tr.e1)


@pytest.fixture(scope="module")
def table1_ours():
    """Table 1's indices of our three controllers, 10 s on the paper scenario (d2 = w2/I)."""
    return {name: metrics_of(name) for name in CONTROLLERS}


@pytest.fixture(scope="module")
def table1_opposite_w1():
    """The same with w1 entering (1) with the opposite sign (see test_cbc_mse_row)."""
    return {name: metrics_of(name, disturbance=opposite_w1(PAPER_DISTURBANCE)) for name in CONTROLLERS}


# -- Table 1 ------------------------------------------------------------------------------------
# Why 25 %: the paper prints 3 digits and simulates in continuous time (Simulink); our 10 kHz
# zero-order-hold loop moves these indices by at most ~2 % between dt = 1e-4 and 1e-5 s (measured).
# What the paper does not state moves them more: the steady stage of |e1∞ max| (ours: t ≥ 5 s;
# a maximum of a quasi-periodic error depends on its window) and the solver's output times
# behind the MSE (sampling our error every 10 ms instead of 0.1 ms moves it by ~2 %).
def test_rbcfc_row_within_25_percent(table1_ours):
    _, mse, steady = TABLE1["rbcfc"]
    assert table1_ours["rbcfc"]["mse"] == pytest.approx(mse, rel=0.25)
    assert table1_ours["rbcfc"]["steady_max"] == pytest.approx(steady, rel=0.25)


def test_cbc_steady_row_within_25_percent(table1_ours):
    assert table1_ours["cbc"]["steady_max"] == pytest.approx(TABLE1["cbc"][2], rel=0.25)


def test_cbc_mse_row(table1_ours, table1_opposite_w1):
    # With (1) and (51) as printed, the faithful CBC gives an MSE 1.69× Table 1's (the
    # reproduction's tolerance is 50 %). The analytic α̇_i are right (test_blocks), dt does not matter (< 0.1 %
    # from 1e-4 to 1e-5 s), nor does the d2 reading (< 0.1 %). What does: the MSE window
    # 0.4–2.4 s mixes the decaying start-up error with the forced 1 Hz oscillation due to w1,
    # and whether they add or cancel depends on the sign of w1. With w1 entering (1) with the
    # opposite sign (I q̈ + K(q − θ) + MgL sin q + w1 = 0, i.e. d1 = −w1/I) the CBC's MSE
    # is Table 1's to 3 digits and the RBCFC's within 0.3 %, while the steady rows (a sign
    # flip of a sinusoid) barely move. We keep the printed sign as the default (faithful to
    # the text) and assert: the printed sign within a factor 2 (the range the sign alone
    # spans, 1.0×–1.7×), the opposite sign within the 50 % tolerance, and that the opposite sign
    # explains the gap (it is the closer of the two).
    paper = TABLE1["cbc"][1]
    printed, flipped = table1_ours["cbc"]["mse"], table1_opposite_w1["cbc"]["mse"]
    assert paper / 2 <= printed <= 2 * paper
    assert flipped == pytest.approx(paper, rel=0.5)
    assert abs(math.log(flipped / paper)) < abs(math.log(printed / paper))
    assert table1_opposite_w1["rbcfc"]["mse"] == pytest.approx(TABLE1["rbcfc"][1], rel=0.25)
    assert table1_opposite_w1["cbc"]["steady_max"] == pytest.approx(table1_ours["cbc"]["steady_max"], rel=0.05)


def test_afcfc_row_of_the_same_order(table1_ours):
    # Our AFCFC is a reconstruction (NOTES.md §13: ref. [30]'s parameters are not available),
    # so only the order of magnitude is claimed: within a factor 10. (It comes out 3–5× better
    # than Table 1's, and the fuzzy/adaptive parameters barely move it: docs/paper.md, "AFCFC: a reconstruction".)
    _, mse, steady = TABLE1["afcfc"]
    assert mse / 10 <= table1_ours["afcfc"]["mse"] <= mse * 10
    assert steady / 10 <= table1_ours["afcfc"]["steady_max"] <= steady * 10


@pytest.mark.parametrize("index", ["mse", "steady_max"])
def test_ranking_rbcfc_afcfc_cbc(table1_ours, index):
    m = {name: table1_ours[name][index] for name in CONTROLLERS}
    assert m["rbcfc"] < m["afcfc"] < m["cbc"]


def test_settling_times_are_defined(table1_ours):
    # t_s has no stated definition (NOTES.md §9): we only check that every controller enters
    # our band (2 % of |e1(0)|) within the MSE window's end, as in Table 1 (0.68–0.93 s).
    for name, m in table1_ours.items():
        assert 0.0 < m["t_s"] < 2.4, name


def test_d2_reading_physical(table1_ours):
    # NOTES.md §2: with d2 = w2/J (100× the printed w2/I) the RBCFC and CBC rows change by less
    # than 2 % (their motor loops have gain k4/J = 16 000 1/s; we allow 5 % for the window
    # maximum) while the AFCFC of (53), whose motor loop has rate k4 = 8 1/s, diverges.
    for name in ("rbcfc", "cbc"):
        a, b = table1_ours[name], metrics_of(name, d2_reading="physical")
        assert b["mse"] == pytest.approx(a["mse"], rel=0.05), name
        assert b["steady_max"] == pytest.approx(a["steady_max"], rel=0.05), name
    tr = episode("afcfc", d2_reading="physical", n_steps=10_000)
    assert tr.diverged and tr.t[-1] < 0.1


# -- robustness across scenarios ----------------------------------------------------------------
def assert_tracks(tr, limit: float, after: float = 1.0) -> None:
    assert not tr.diverged
    assert np.all(np.isfinite(tr.x)) and np.all(np.isfinite(tr.u))
    assert np.max(np.abs(tr.e1[tr.t >= after])) < limit


@pytest.mark.parametrize("seed", [0, 1])
def test_rbcfc_bounded_with_measurement_noise(seed):
    # σ = 0.1 white noise at 10 kHz enters through k1 e1: the outer loop (bandwidth k1 = 7 rad/s)
    # passes a standard deviation of about σ·√(k1 h/2) = 1.9e-3 rad, so |e1| < 0.02 rad is
    # ~10 standard deviations (measured: 6e-3–8e-3).
    assert_tracks(episode("rbcfc", scenario="paper-noise", seed=seed), 0.02)


@pytest.mark.parametrize("scenario, seeds", [("load-mass", (0, 1, 2)), ("randomized", (0, 1, 2))])
def test_rbcfc_bounded_on_mismatch_scenarios(scenario, seeds):
    # The RESOs lump the model mismatch (payload ×1–2, ±5 % parameters) and the random
    # disturbances (≤ 3 Hz) into d̂1, d̂2, so tracking stays of the paper's order: 2e-3 rad is
    # 7× Table 1's steady max (measured ≤ 6e-4 after 1 s).
    for seed in seeds:
        assert_tracks(episode("rbcfc", scenario=scenario, seed=seed), 2e-3)


def test_rbcfc_diverges_for_a_lighter_link():
    # A known limitation (docs/paper.md, "Robustness of the RBCFC"), which is why load-mass draws payloads ≥ 1×: with
    # the paper's gains, linearising the continuous-time closed loop (plant, 2 RESOs, 3 SCFs,
    # (16)) gives a pair of eigenvalues near ±522j rad/s that crosses into the right half-plane
    # once the true link mass and inertia are below 0.837× the nominal ones (at 10 kHz the
    # margin shrinks to ~0.87×). At 0.7× it is not a sampling artefact: at dt = 2e-5 s it
    # diverges as fast. CBC and AFCFC, without the model-assisted observer, stay bounded there.
    light = PAPER_PARAMS.replace(M=0.7 * PAPER_PARAMS.M, I=0.7 * PAPER_PARAMS.I)
    for dt in (1e-4, 2e-5):
        with pytest.warns(ModelMismatchWarning, match="M 0.25 \\(nominal\\) vs 0.175 \\(true\\)"):  # predicted
            tr = episode("rbcfc", params=light, nominal_params=PAPER_PARAMS, dt=dt, n_steps=int(0.5 / dt))
        assert tr.diverged and tr.t[-1] < 0.2, dt
    for name in ("cbc", "afcfc"):
        assert not episode(name, params=light, nominal_params=PAPER_PARAMS, n_steps=20_000).diverged


def test_rbcfc_cannot_recover_from_a_saturated_start():
    # The saturation scenario (|u| ≤ 5 N·m) from x(0) = [0.5, 0, 0, 0]: the RBCFC's start-up asks
    # for ~2000 N·m (filters and observers start at zero, NOTES.md §15); clipped, its stiff
    # inner loop (k4/J = 16 000 1/s) has no anti-windup and the motor runs away (the torque
    # sits at ±5 N·m, the episode diverges after ~2 s). Started on the reference with the
    # filters at α (Lemma 1), the same limit is harmless. CBC and AFCFC ride out the start.
    tr = episode("rbcfc", scenario="saturation")
    assert tr.diverged
    assert np.mean(np.abs(tr.u) >= 5.0 * (1 - 1e-6)) > 0.9
    on_reference = episode("rbcfc", scenario="saturation", x0=(0.0, 0.75, 0.0, 0.75),
                           policy_kwargs={"scf_init": "lemma1"})
    assert_tracks(on_reference, 2e-3)
    for name in ("cbc", "afcfc"):
        tr = episode(name, scenario="saturation")
        assert not tr.diverged and np.all(np.isfinite(tr.x)), name


# -- the SB3 interface --------------------------------------------------------------------------
def test_evaluate_policy_runs():
    from stable_baselines3.common.evaluation import evaluate_policy

    env = gym.make("FJM-v0", max_episode_steps=20_000)
    mean, std = evaluate_policy(RBCFC(env), env, n_eval_episodes=1, deterministic=True, warn=False)
    # evaluate_policy's loop (DummyVecEnv, predict on (1, 9) batches) gives the compiled
    # episode's rewards: r_k = −e1(t_k)² (effort weight 0), summed over 20 000 steps.
    tr = simulate(RBCFC(env), env, seed=None, n_steps=20_000)
    assert std == 0.0
    assert mean == pytest.approx(-np.sum(np.minimum(tr.e1[1:] ** 2, np.pi**2)), rel=1e-9)


def test_predict_single_and_batch_shapes():
    env = gym.make("FJM-v0")
    obs, _ = env.reset(seed=0)
    policy = RBCFC(env)
    action, state = policy.predict(obs)
    assert action.shape == (1,) and action.dtype == np.float32 and state is None
    assert env.action_space.contains(action)
    batch = np.stack([obs, obs, obs])
    actions, _ = RBCFC(env).predict(batch)
    assert actions.shape == (3, 1) and actions.dtype == np.float32
    np.testing.assert_array_equal(actions[:, 0], action[0])  # same obs, fresh states: same action
    assert set(policy.signals) == set(SIGNALS)
    assert policy.signals["torque"] == pytest.approx(float(action[0]) * env.unwrapped.u_max)


def test_predict_episode_start_resets_one_row():
    env = gym.make("FJM-v0")
    obs, _ = env.reset(seed=0)
    policy = RBCFC(env)
    batch = np.stack([obs, obs])
    for _ in range(50):
        policy.predict(batch)
    continued = policy.state[0].copy()
    actions, _ = policy.predict(batch, episode_start=np.array([False, True]))
    fresh, _ = RBCFC(env).predict(obs)
    assert actions[1, 0] == fresh[0]  # row 1 restarted from the initial state
    reference = RBCFC(env)
    reference.predict(np.stack([obs]))
    for _ in range(50):
        reference.predict(np.stack([obs]))
    assert actions[0, 0] == reference.last_action  # row 0 continued (51 steps)
    assert not np.array_equal(policy.state[0], continued)
    with pytest.raises(ValueError, match="episode_start"):
        policy.predict(batch, episode_start=[True])


@pytest.mark.parametrize("bad", [np.zeros(8), np.zeros((2, 10)), np.zeros((1, 2, 9)), np.full(9, np.nan)])
def test_predict_rejects_bad_observations(bad):
    with pytest.raises(ValueError, match="observation"):
        RBCFC(gym.make("FJM-v0")).predict(bad)


def test_signals_before_predict_is_an_error():
    with pytest.raises(RuntimeError, match="predict"):
        _ = CBC(gym.make("FJM-v0")).signals


@pytest.mark.parametrize("make, match", [
    (lambda env: RBCFC(env, k1=-1.0), "k1"),
    (lambda env: RBCFC(env, scf_init="middle"), "scf_init"),
    (lambda env: RBCFC(env, xi4_rate="fast"), "xi4_rate"),
    (lambda env: CBC(env, k4=0.0), "k4"),
    (lambda env: AFCFC(env, n_mf=0), "n_mf"),
    (lambda env: AFCFC(env, l1=float("nan")), "l1"),
    (lambda env: make_policy("pid", env), "controller"),
])
def test_bad_controller_arguments(make, match):
    with pytest.raises(ValueError, match=match):
        make(gym.make("FJM-v0"))


def test_controller_needs_an_fjm_env():
    with pytest.raises(TypeError, match="FJM"):
        RBCFC(gym.make("CartPole-v1"))


# -- compiled loop == Gymnasium loop ------------------------------------------------------------
@pytest.mark.parametrize("name, scenario", [("rbcfc", "paper"), ("cbc", "paper"), ("afcfc", "paper"),
                                            ("rbcfc", "paper-noise"), ("cbc", "randomized")])
def test_python_loop_equals_simulate_bit_for_bit(name, scenario):
    n = 3000
    env = gym.make("FJM-v0", scenario=scenario)
    tr = simulate(CONTROLLERS[name](env), env, seed=7, n_steps=n)
    env = gym.make("FJM-v0", scenario=scenario)
    policy = CONTROLLERS[name](env)
    obs, info = env.reset(seed=7)
    states, actions, torques = [info["state"]], [], []
    for _ in range(n):
        action, _ = policy.predict(obs)
        obs, _, terminated, truncated, info = env.step(action)
        assert not (terminated or truncated)
        states.append(info["state"])
        actions.append(action[0])
        torques.append(info["torque"])
    np.testing.assert_array_equal(np.array(states), tr.x)
    np.testing.assert_array_equal(np.array(actions, dtype=np.float64), tr.signals["action"])
    np.testing.assert_array_equal(np.array(torques), tr.u)
