"""FJMResidual-v0, train.py and the shipped residual policy."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import fjm_gym  # noqa: F401
from fjm_agents import RBCFC
from fjm_agents.runners.closed_loop import simulate
from fjm_agents.residual.training_run import list_checkpoints
from fjm_agents.residual.residual_env import FJMResidualEnv

from fjm_agents.commands import train  # the program of fjm-train and of the repository's train.py

ROOT = Path(__file__).resolve().parent.parent


def _rollout(env: FJMResidualEnv, seed: int, n: int, action=0.0):
    env.reset(seed=seed)
    states = [env._x.copy()]
    for _ in range(n):
        env.step(np.array([action], dtype=np.float32))
        states.append(env._x.copy())
    return np.array(states)


@pytest.mark.parametrize("scenario", ["paper", "paper-noise", "randomized"])
@pytest.mark.parametrize("residual", ["alpha1", "torque"])
def test_zero_action_reproduces_the_base_controller_bit_for_bit(scenario, residual):
    # The residual enters as +0.0 and every other operation is the FJM-v0 loop's, in the same
    # order, with the same noise rows: any difference at all is a bug (no tolerance).
    env = FJMResidualEnv(scenario=scenario, residual=residual)
    states = _rollout(env, seed=5, n=600)  # 6000 control steps: the noise table grows twice
    fjm = gym.make("FJM-v0", scenario=scenario)
    base = simulate(RBCFC(fjm), fjm, seed=5, n_steps=6000)
    np.testing.assert_array_equal(states, base.x[::10])


def test_snapshot_start_continues_the_base_run():
    env = FJMResidualEnv(scenario="paper", start="snapshot", start_time_max=0.5)
    obs, info = env.reset(seed=3)
    k0 = int(round(info["time"] / 1e-4))
    assert 0 <= k0 <= 5000 and k0 % 10 == 0
    states = [env._x.copy()]
    for _ in range(20):
        env.step(np.zeros(1, np.float32))
        states.append(env._x.copy())
    fjm = gym.make("FJM-v0")
    base = simulate(RBCFC(fjm), fjm, seed=3, n_steps=k0 + 200)
    np.testing.assert_array_equal(np.array(states), base.x[k0::10])


def test_a_residual_changes_the_trajectory_in_the_documented_direction():
    # A positive α1 residual asks for a larger link speed: after 0.2 s q is larger than without.
    env = FJMResidualEnv(scenario="paper")
    zero = _rollout(env, seed=0, n=200)
    plus = _rollout(env, seed=0, n=200, action=1.0)
    assert plus[-1, 0] > zero[-1, 0]


def test_observation_reward_and_info_are_finite_and_documented():
    env = gym.make("FJMResidual-v0")
    obs, _ = env.reset(seed=0)
    assert obs.shape == (14,) and obs.dtype == np.float32
    low, high = env.unwrapped.reward_range
    for _ in range(50):
        obs, r, term, trunc, info = env.step(env.action_space.sample())
        assert env.observation_space.contains(obs)
        assert low <= r <= high
        assert {"time", "e1_rms", "e1_max", "torque", "torque_rms", "residual", "diverged"} <= set(info)


def test_env_checkers_pass():
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gym.make("FJMResidual-v0")
    check_env(env.unwrapped, skip_render_check=True)
    sb3_check_env(FJMResidualEnv())


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"base": "pid"}, "base must be one of"),
        ({"residual": "alpha2"}, "residual must be one of"),
        ({"base": "none"}, "base='none' has no α1"),
        ({"action_every": 0}, "action_every"),
        ({"start": "middle"}, "start must be"),
        ({"residual_scale": -1.0}, "residual_scale"),
    ],
)
def test_bad_arguments_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        FJMResidualEnv(**kwargs)


def test_nan_action_raises():
    env = FJMResidualEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action must be finite"):
        env.step(np.array([np.nan], dtype=np.float32))


@pytest.mark.parametrize("algo", ["sac", "td3", "ppo"])
def test_untrained_policy_is_the_base_and_training_runs(algo, tmp_path):
    args = train.parse_args(["--algo", algo, "--timesteps", "300", "--learning-starts", "100",
                             "--out", str(tmp_path), "--eval-every", "200", "--checkpoint-every", "200"])
    from stable_baselines3.common.vec_env import DummyVecEnv

    vec = DummyVecEnv([train.make_env(args, 0)])
    model = train.build_model(args, vec, str(tmp_path / "tb"))
    obs = np.stack([FJMResidualEnv(scenario="randomized").reset(seed=s)[0] for s in range(8)])
    action, _ = model.predict(obs, deterministic=True)
    np.testing.assert_array_equal(action, np.zeros((8, 1), dtype=np.float32))
    # A few hundred steps of real training: the weights move and the files are written.
    assert train.main(["--algo", algo, "--timesteps", "300", "--learning-starts", "100", "--out", str(tmp_path / "run"),
                       "--eval-every", "200", "--checkpoint-every", "200", "--episode-seconds", "0.1"]) == 0
    assert train.find_checkpoint(tmp_path / "run")[0] is not None
    assert (tmp_path / "run" / "final_model.zip").exists()


def test_interrupt_and_resume_continue_from_the_saved_step(tmp_path):
    out = tmp_path / "run"
    cmd = [sys.executable, str(ROOT / "train.py"), "--timesteps", "100000", "--learning-starts", "50",
           "--out", str(out), "--checkpoint-every", "100", "--eval-every", "100000", "--episode-seconds", "0.1"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    deadline = time.time() + 120
    while not list_checkpoints(out) and time.time() < deadline and proc.poll() is None:
        time.sleep(0.2)
    time.sleep(1.0)
    proc.send_signal(signal.SIGINT)
    text = proc.communicate(timeout=120)[0].decode()
    assert "interrupted at step" in text, text[-2000:]
    from stable_baselines3 import SAC

    saved = SAC.load(train.find_checkpoint(out)[0].model_path, device="cpu").num_timesteps
    assert saved > 0
    target = saved + 150
    resumed = subprocess.run(cmd[:3] + [str(target)] + cmd[4:] + ["--resume"], cwd=ROOT, capture_output=True,
                             text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stdout[-2000:] + resumed.stderr[-2000:]
    assert f"resuming from step {saved}" in resumed.stdout
    assert SAC.load(train.find_checkpoint(out)[0].model_path, device="cpu").num_timesteps >= target


def test_shipped_policy_loads_and_runs_an_episode():
    from fjm_agents.commands.benchmark import POLICY_DIR, load_shipped

    manifest = json.loads((POLICY_DIR / "manifest.json").read_text())
    assert any(p["kind"] == "residual" for p in manifest["policies"])
    for entry in manifest["policies"]:
        assert (POLICY_DIR / entry["file"]).exists()
        assert "command" in entry and "seed" in entry
    name, model, entry = load_shipped("residual")[0]
    env = gym.make("FJMResidual-v0", base=entry["base"], residual=entry["residual"], max_episode_steps=500)
    obs, _ = env.reset(seed=0)
    done = False
    steps = 0
    while not done:
        action, _ = model.predict(obs, deterministic=True)
        obs, r, term, trunc, info = env.step(action)
        done = term or trunc
        steps += 1
    assert steps == 500 and not info["diverged"]


# -- action shaping: first-order action filter and learned k1 scheduling -------------------------------


def test_action_filter_step_response_is_the_exact_first_order_lag():
    # Without a base the torque is the filtered residual itself, so the torque applied at the
    # last control step of agent step m after a step of the action to a is
    # f = a·scale·(1 − exp(−10·m·dt/τ)); a second step to b continues the same exponential from
    # there. The ZOH discretisation is exact; the applied torque is rounded as a float32 action
    # (relative 6e-8), far below the 1.7 % by which, e.g., a forward-Euler lag would differ here.
    tau, scale, dt = 0.003, 0.5, 1e-4
    env = FJMResidualEnv(scenario="paper", base="none", residual="torque", residual_scale=scale, action_filter=tau)
    env.reset(seed=0)
    for m in range(1, 21):
        obs, _, _, _, info = env.step(np.array([0.75], dtype=np.float32))
        f = 0.75 * scale * (1 - np.exp(-10 * m * dt / tau))
        assert info["torque"] == pytest.approx(f, rel=1e-7)
        assert obs[13] == pytest.approx(f / scale, rel=1e-6)  # float32 observation of the applied action
    f20 = f
    for m in range(1, 6):
        _, _, _, _, info = env.step(np.array([-0.375], dtype=np.float32))
        f = -0.375 * scale + (f20 + 0.375 * scale) * np.exp(-10 * m * dt / tau)
        assert info["torque"] == pytest.approx(f, rel=1e-7)
    # A held action (the default) is a step: the full residual from the first control step.
    # (0.75 and −0.375 are exact in float32, so the formula sees the action the env sees.)
    held = FJMResidualEnv(scenario="paper", base="none", residual="torque", residual_scale=scale)
    held.reset(seed=0)
    assert held.step(np.array([0.75], dtype=np.float32))[4]["torque"] == pytest.approx(0.75 * scale, rel=1e-7)


@pytest.mark.parametrize("residual, action_filter", [("alpha1", 0.005), ("k1-scale", 0.0), ("k1-scale", 0.005)])
def test_shaped_zero_action_reproduces_the_base_controller_bit_for_bit(residual, action_filter):
    # A zero action keeps the filter at 0 and the k1 factor at exp(0) = 1, so the shaped kernel
    # adds ±0.0 to α1: the base's trajectory, exactly.
    env = FJMResidualEnv(scenario="randomized", residual=residual, action_filter=action_filter)
    states = _rollout(env, seed=5, n=300)
    fjm = gym.make("FJM-v0", scenario="randomized")
    base = simulate(RBCFC(fjm), fjm, seed=5, n_steps=3000)
    np.testing.assert_array_equal(states, base.x[::10])


@pytest.mark.parametrize("action, factor", [(1.0, 2.0), (-1.0, 0.5), (5.0, 2.0), (-5.0, 0.5), (0.5, 2.0 ** 0.5)])
def test_k1_scale_schedules_k1_within_its_bounds(action, factor):
    # The action (clipped to [-1, 1]) sets k1 to exp(a·ln 2)·k1 ∈ [k1/2, 2·k1] in the α1 law, and
    # nothing else: the same run as a base whose α1-law k1 is replaced by factor·k1 (its
    # compensation system keeps the nominal k1 in both). Different rounding order only.
    env = FJMResidualEnv(scenario="paper", residual="k1-scale")
    scheduled = _rollout(env, seed=0, n=300, action=action)
    ref = FJMResidualEnv(scenario="paper")
    ref.reset(seed=0)
    ref._c["k1"] = factor * ref.base_policy.gains["k1"]
    expected = _rollout_keep_constants(ref, n=300)
    np.testing.assert_allclose(scheduled, expected, rtol=1e-9, atol=1e-12)
    base = _rollout(FJMResidualEnv(scenario="paper"), seed=0, n=300)
    assert np.max(np.abs(scheduled - base)) > 1e-6  # the schedule does change the run


def _rollout_keep_constants(env: FJMResidualEnv, n: int):
    """:func:`_rollout` after a reset already done (so edited controller constants stay)."""
    states = [env._x.copy()]
    for _ in range(n):
        env.step(np.zeros(1, np.float32))
        states.append(env._x.copy())
    return np.array(states)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"action_filter": -0.001}, "action_filter must be"),
        ({"action_filter": float("nan")}, "action_filter must be"),
        ({"residual": "k1-scale", "base": "cbc"}, "k1-scale.*needs a base"),
        ({"residual": "k1-scale", "base": "none"}, "has no α1|needs a base"),
    ],
)
def test_bad_shaping_arguments_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        FJMResidualEnv(**kwargs)


@pytest.mark.parametrize("kwargs", [{"action_filter": True}, {"action_filter": "0.01"},
                                    {"residual": "k1-scale", "k1_scale_limit": "0.01"}, {"divergence_reward": True},
                                    {"divergence_reward": "-100"}])
def test_shaping_arguments_of_the_wrong_type_raise_type_error(kwargs):
    with pytest.raises(TypeError, match=f"{next(iter(k for k in kwargs if k != 'residual'))} must be"):
        FJMResidualEnv(**kwargs)


@pytest.mark.parametrize("divergence_reward", [None, -5000.0])
def test_divergence_reward_is_paid_on_the_diverging_step(divergence_reward):
    # k1 × 50 from t = 0 makes the RBCFC's start-up diverge within a few agent steps.
    import math

    env = FJMResidualEnv(scenario="paper", residual="k1-scale", residual_scale=math.log(50.0),
                         divergence_reward=divergence_reward)
    env.reset(seed=0)
    for _ in range(100):
        obs, reward, terminated, _, info = env.step(np.ones(1, np.float32))
        if terminated:
            break
    assert terminated and info["diverged"] and np.isfinite(obs).all()
    floor = -math.log10(1 + math.pi / env.error_floor) - env.effort_weight - 4 * env.chatter_weight
    assert reward == (floor if divergence_reward is None else divergence_reward) == env.reward_range[0]


@pytest.mark.parametrize("value", [-1.0, float("-inf")])
def test_divergence_reward_above_the_step_floor_or_not_a_number_raises(value):
    with pytest.raises(ValueError, match="divergence_reward must be"):
        FJMResidualEnv(divergence_reward=value)


def test_k1_scale_limit_clips_the_schedule_over_the_start_up():
    # Over the paper scenario's start-up e1 ≈ 0.5 rad ≫ limit/((m − 1)·k1) = 1.4e-3 rad, so the
    # scheduled change −(m − 1)·k1·e1 sits at the clip −limit: exactly the held α1 residual −limit.
    limit = 0.01
    clipped = _rollout(FJMResidualEnv(scenario="paper", residual="k1-scale", k1_scale_limit=limit), seed=0, n=20,
                       action=1.0)
    held = _rollout(FJMResidualEnv(scenario="paper", residual="alpha1", residual_scale=limit), seed=0, n=20,
                    action=-1.0)
    np.testing.assert_array_equal(clipped, held)
    unclipped = _rollout(FJMResidualEnv(scenario="paper", residual="k1-scale"), seed=0, n=20, action=1.0)
    assert np.max(np.abs(unclipped - held)) > 1e-3  # without the clip the schedule acts on the 0.5 rad error


@pytest.mark.parametrize("kwargs", [{"residual": "k1-scale", "k1_scale_limit": 0.0},
                                    {"residual": "k1-scale", "k1_scale_limit": float("nan")},
                                    {"residual": "alpha1", "k1_scale_limit": 0.01}])
def test_bad_k1_scale_limit_raises(kwargs):
    with pytest.raises(ValueError, match="k1_scale_limit"):
        FJMResidualEnv(**kwargs)


def test_reward_relative_to_the_base_is_zero_for_the_base_and_the_difference_otherwise():
    # The shadow base-only run shares plant, reference, disturbance and noise rows with the
    # episode: with a zero action the two are the same computation, so every reward is exactly 0;
    # with an action the reward is the plain reward minus the base's plain reward of that step.
    kw = dict(scenario="randomized", noise_std=1e-3, start="snapshot", start_time_max=0.5, torque_weight=1.0)
    rel = FJMResidualEnv(reward_baseline="base", **kw)
    rel.reset(seed=4)
    assert all(rel.step(np.zeros(1, np.float32))[1] == 0.0 for _ in range(300))
    plain, base = FJMResidualEnv(**kw), FJMResidualEnv(**kw)
    for env in (rel, plain, base):
        env.reset(seed=4)
    for k in range(300):
        a = np.array([np.sin(0.05 * k)], dtype=np.float32)
        r_rel = rel.step(a)[1]
        r_plain = plain.step(a)[1]
        r_base = base.step(np.zeros(1, np.float32))[1]
        # r_base holds the base's error and torque terms only (its action, hence penalty, is 0)
        assert r_rel == pytest.approx(r_plain - r_base, abs=1e-12)
    assert rel.reward_range[1] > 0


def test_bad_reward_baseline_raises():
    with pytest.raises(ValueError, match="reward_baseline must be one of"):
        FJMResidualEnv(reward_baseline="shadow")
    with pytest.raises(ValueError, match="reward_baseline='base' needs a base"):
        FJMResidualEnv(base="none", residual="torque", reward_baseline="base")


def test_reference_observation_is_the_reference_and_the_previous_action():
    env = FJMResidualEnv(scenario="randomized", observation="reference")
    full = FJMResidualEnv(scenario="randomized")
    obs, _ = env.reset(seed=2)
    obs_full, _ = full.reset(seed=2)
    assert env.observation_space.shape == (6,) and env.observation_space.contains(obs)
    for _ in range(30):
        a = np.array([0.625], dtype=np.float32)
        obs, _, _, _, info = env.step(a)
        obs_full, _, _, _, _ = full.step(a)
        r = env._out["ref"][0]  # the reference y_d … y_d⁽⁴⁾ of the env's own true values
        np.testing.assert_array_equal(obs, np.float32([r[0], r[1], r[2], r[3] / 10, r[4] / 100, 0.625]))
        np.testing.assert_array_equal(obs[:3], obs_full[4:7])  # the same y_d, ẏ_d, ÿ_d as the full observation
    with pytest.raises(ValueError, match="observation must be one of"):
        FJMResidualEnv(observation="state")
