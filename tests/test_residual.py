"""FJMResidual-v0, train.py and the shipped residual policy (issue 4)."""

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
from agents import RBCFC
from agents.closed_loop import simulate
from fjm_gym.residual_env import FJMResidualEnv

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
import train  # noqa: E402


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
    assert (tmp_path / "run" / "checkpoint.zip").exists()
    assert (tmp_path / "run" / "final_model.zip").exists()


def test_interrupt_and_resume_continue_from_the_saved_step(tmp_path):
    out = tmp_path / "run"
    cmd = [sys.executable, str(ROOT / "train.py"), "--timesteps", "100000", "--learning-starts", "50",
           "--out", str(out), "--checkpoint-every", "100", "--eval-every", "100000", "--episode-seconds", "0.1"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    deadline = time.time() + 120
    while not (out / "checkpoint.zip").exists() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.2)
    time.sleep(1.0)
    proc.send_signal(signal.SIGINT)
    text = proc.communicate(timeout=120)[0].decode()
    assert "interrupted at step" in text, text[-2000:]
    from stable_baselines3 import SAC

    saved = SAC.load(out / "checkpoint.zip", device="cpu").num_timesteps
    assert saved > 0
    target = saved + 150
    resumed = subprocess.run(cmd[:3] + [str(target)] + cmd[4:] + ["--resume"], cwd=ROOT, capture_output=True,
                             text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stdout[-2000:] + resumed.stderr[-2000:]
    assert f"resuming from step {saved}" in resumed.stdout
    assert SAC.load(out / "checkpoint.zip", device="cpu").num_timesteps >= target


def test_shipped_policy_loads_and_runs_an_episode():
    from agents.benchmark import POLICY_DIR, load_shipped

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
