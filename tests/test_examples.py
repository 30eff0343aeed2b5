"""The scripts in ``examples/`` run (in their ``--quick`` mode) and produce what they say.

Each runs as a user runs it: ``python examples/<script>.py --quick`` in a fresh working directory,
in a subprocess. The RL Zoo command is the one written in ``examples/zoo/fjm_residual.yml``
(and in ``docs/examples.md``), shortened to a few hundred steps.
"""

from __future__ import annotations

import ast
import csv
import importlib.util
import math
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parent.parent
EXAMPLES = REPO / "examples"
ZOO_FILE = EXAMPLES / "zoo" / "fjm_residual.yml"
#: The scripts and the test that runs each (a new script without a test fails test_every_example_is_run).
SCRIPTS = ("evaluate_classic.py", "train_residual_sac.py", "cleanrl_sync_vector.py", "record_video.py",
           "robustness_sweep.py")
#: Seconds a script may take (minutes with cold kernel caches on a busy 2-core machine).
TIMEOUT = 1800
NUMBER = r"(-?[0-9.]+(?:e[-+]?[0-9]+)?|nan|-?inf)"


def run(args: list[str], cwd: Path) -> str:
    """Run a command, fail with its output unless it exits 0; return its stdout."""
    env = dict(os.environ, MPLBACKEND="Agg", SDL_VIDEODRIVER="dummy", SDL_AUDIODRIVER="dummy")
    done = subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True, timeout=TIMEOUT)
    assert done.returncode == 0, f"{shlex.join(args)} exited {done.returncode}:\n{done.stdout[-3000:]}\n{done.stderr[-5000:]}"
    return done.stdout


def run_example(name: str, cwd: Path, *extra: str) -> str:
    return run([sys.executable, str(EXAMPLES / name), "--quick", *extra], cwd)


def test_every_example_is_run():
    assert sorted(p.name for p in EXAMPLES.glob("*.py")) == sorted(SCRIPTS)


def test_evaluate_classic_equals_the_batch_simulator(tmp_path):
    """SB3's ``evaluate_policy`` return of each controller is the sum of FJM-v0's rewards of the
    batch simulator's trajectory of the same episode: −min(e1², π²) per step, rounded to float32
    as SB3's DummyVecEnv stores rewards, summed in order in float64 as evaluate_policy does. The
    trajectories are bit for bit equal, so the returns are equal exactly."""
    from fjm_agents.runners.batch import Episode, run_batch

    out = run_example("evaluate_classic.py", tmp_path)
    printed = dict(re.findall(rf"^(RBCFC|CBC|AFCFC): mean return {NUMBER} ", out, re.M))
    assert set(printed) == {"RBCFC", "CBC", "AFCFC"}, out
    steps = int(re.search(r"episode\(s\) of (\d+) steps", out).group(1))
    assert steps == 5_000
    for name, value in printed.items():
        traj = run_batch([Episode(name.lower(), seed=0)], n_steps=steps, record_every=1).trajectories[0]
        e1 = traj["x"][1:, 0] - traj["y_d"][1:]  # after each step
        rewards = (-np.minimum(e1 * e1, math.pi ** 2)).astype(np.float32)
        expected = 0.0
        for r in rewards:
            expected += float(r)
        assert float(value) == expected, (name, value, expected)
        assert expected < 0


def _returns(out: str) -> dict[str, float]:
    base = float(re.search(rf"base controller alone: mean return {NUMBER}", out).group(1))
    trained = float(re.search(rf"SAC residual after \d+ steps: mean return {NUMBER}", out).group(1))
    return {"base": base, "trained": trained}


def test_train_residual_sac(tmp_path):
    from stable_baselines3 import SAC

    out = run_example("train_residual_sac.py", tmp_path, "--out", "run")
    assert "started from the base (zero last layer): True" in out, out
    returns = _returns(out)
    assert all(math.isfinite(v) and v < 0 for v in returns.values()), returns
    model = SAC.load(tmp_path / "run" / "model.zip")
    assert model.num_timesteps == 300


def test_train_residual_sac_starts_at_the_base(tmp_path):
    """Shorter than ``learning_starts`` (100 in --quick), SAC makes no gradient step: the zeroed
    policy is still the base controller and evaluates to the base's return exactly. A random
    output layer (no ZeroLastLayerCallback) would not."""
    out = run_example("train_residual_sac.py", tmp_path, "--timesteps", "50", "--out", "run")
    returns = _returns(out)
    assert returns["trained"] == returns["base"], out


def test_cleanrl_loop_handles_gymnasium_1_autoreset(tmp_path):
    """--quick: 2 envs, 130 vector steps, 50-step episodes. Each sub-env ends episodes at steps
    49 and 100 (truncated, exactly 50 steps each: the reset step after an end is not counted),
    and its reset steps 50 and 101 are not stored: 2 × 130 − 4 = 256 transitions."""
    out = run_example("cleanrl_sync_vector.py", tmp_path)
    ends = re.findall(rf"^step (\d+): env (\d) episode of (\d+) steps, return {NUMBER}, (\w+)$", out, re.M)
    assert sorted((int(s), int(e)) for s, e, *_ in ends) == [(49, 0), (49, 1), (100, 0), (100, 1)], out
    for _, _, length, ret, how in ends:
        assert int(length) == 50 and how == "truncated" and math.isfinite(float(ret)) and float(ret) < 0
    assert "stored 256 transitions of 260 sub-env steps (4 reset steps skipped)" in out, out


def test_record_video_follows_simulated_time(tmp_path):
    """A 1 s episode at render_fps 30: a 1 s video of about 30 frames, not 10 000. The wrapper
    records floor(T·fps) + 1 = 31 frames; moviepy 2.2 writes one fewer (its clip duration is the
    float sum 31 × (1/30), just below 31/30), so 30 or 31 frames are right."""
    imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg")
    out = run_example("record_video.py", tmp_path, "--out", "video")
    assert "1.0 s simulated" in out, out
    videos = list((tmp_path / "video").glob("*.mp4"))
    assert [v.name for v in videos] == ["rbcfc-episode-0.mp4"]
    frames, seconds = imageio_ffmpeg.count_frames_and_secs(str(videos[0]))
    assert frames in (30, 31) and abs(seconds - 1.0) <= 1 / 30 + 1e-9, (frames, seconds)


def test_robustness_sweep_equals_fjm_sweep(tmp_path):
    """The example's episodes (written by hand with run_batch) are those of ``fjm-sweep``: its
    metrics equal the committed docs/sweep/sweep.csv's (itself checked against the code by
    tests/test_committed_results.py) for the same load ratio, controller and seed."""
    out = run_example("robustness_sweep.py", tmp_path, "--out", "sweep")
    assert "9 episodes" in out, out
    png = (tmp_path / "sweep" / "steady_max_vs_load_mass.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    with open(tmp_path / "sweep" / "sweep.csv") as f:
        rows = list(csv.DictReader(f))
    with open(REPO / "docs" / "sweep" / "sweep.csv") as f:
        committed = {(r["controller"], float(r["load_mass_ratio"]), int(r["seed"])): r for r in csv.DictReader(f)}
    assert len(rows) == 9
    for row in rows:
        ref = committed[(row["controller"], float(row["load_mass_ratio"]), int(row["seed"]))]
        assert (row["diverged"] == "True") == (ref["diverged"] == "1"), (row, ref)
        for metric in ("steady_max", "mse"):
            assert row[metric] == ref[metric], (metric, row, ref)  # the same float's repr: bit for bit
    # the paper's light-load limit (README: the RBCFC diverges below ~0.85x), the others bounded
    assert {(r["controller"], r["load_mass_ratio"]) for r in rows if r["diverged"] == "True"} == {("rbcfc", "0.5")}


def zoo_command() -> list[str]:
    """The command written in the Zoo file's header (``#   python -m rl_zoo3.train ...``)."""
    lines = [line[1:].strip() for line in ZOO_FILE.read_text().splitlines() if "python -m rl_zoo3.train" in line]
    assert len(lines) == 1, lines
    return shlex.split(lines[0])


def test_zoo_command_is_documented():
    line = next(line[1:].strip() for line in ZOO_FILE.read_text().splitlines() if "python -m rl_zoo3.train" in line)
    assert line in (REPO / "docs" / "examples.md").read_text(), "docs/examples.md must show the Zoo file's command"
    for part in ("--num-threads 1", "--eval-env-kwargs", "--gym-packages fjm_gym", "-conf examples/zoo/fjm_residual.yml"):
        assert part in line


def test_zoo_eval_env_kwargs_repeat_the_files_env_kwargs():
    """The Zoo drops the file's env_kwargs for its evaluation env: the command must repeat them."""
    import yaml

    hyperparams = yaml.safe_load(ZOO_FILE.read_text())["FJMResidualTrain-v0"]
    command = zoo_command()
    start = command.index("--eval-env-kwargs") + 1
    given = {}
    for arg in command[start:]:
        if arg.startswith("-"):
            break
        key, value = arg.split(":", 1)
        given[key] = ast.literal_eval(value)  # the Zoo's StoreDict eval()s them; these are literals
    assert given == hyperparams["env_kwargs"]
    assert hyperparams["callback"] == [{"fjm_agents.residual.residual_init.ZeroLastLayerCallback": {"verbose": 1}}]


def test_zoo_trains_from_the_base_with_the_training_configuration(tmp_path):
    """The documented command, with 300 steps (below learning_starts = 2000: no gradient step)
    and two evaluations of one episode: the callback zeroes the actor, the evaluation episodes
    are FJMResidualTrain-v0's 2 s (2000 agent steps, not FJMResidual-v0's 10 000), and the saved
    policy still acts 0, the base controller."""
    # Not importorskip: importing rl_zoo3 patches Gymnasium's TimeLimit for the whole process (its
    # gym_patches add "TimeLimit.truncated" to every info), which would change the later tests' envs.
    if importlib.util.find_spec("rl_zoo3") is None:
        pytest.skip("rl_zoo3 is not installed (the examples extra)")
    from stable_baselines3 import SAC

    import fjm_gym

    command = [sys.executable if a == "python" else a for a in zoo_command()]
    out = run(command + ["-n", "300", "--eval-freq", "150", "--eval-episodes", "1", "-f", str(tmp_path)], REPO)
    assert "ZeroLastLayerCallback: actor output layer set to zero" in out, out
    folder = tmp_path / "sac" / "FJMResidualTrain-v0_1"
    with np.load(folder / "evaluations.npz") as ev:
        assert ev["timesteps"].tolist() == [150, 300]
        assert ev["ep_lengths"].tolist() == [[fjm_gym.TRAIN_EPISODE_STEPS]] * 2
        assert np.isfinite(ev["results"]).all()
    model = SAC.load(folder / "FJMResidualTrain-v0.zip")
    obs = np.random.default_rng(0).uniform(-3, 3, (16, model.observation_space.shape[0])).astype(np.float32)
    action, _ = model.predict(obs, deterministic=True)
    assert (action == 0).all()
