"""train.py: checkpoints that survive kills, resumes that refuse what they cannot honour, the best
model and its evaluation history, exit codes and argument errors.

Runs are tiny (8-unit networks, 50 ms episodes, a few hundred agent steps) so that the file takes
well under a minute or two; what they check does not depend on the run's length.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shlex
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from fjm_agents.commands import train  # the program of fjm-train and of the repository's train.py
from fjm_agents.residual.training_run import find_checkpoint, list_checkpoints, read_record

ROOT = Path(__file__).resolve().parent.parent

TINY = ["--net", "8", "--episode-seconds", "0.05", "--learning-starts", "100", "--eval-every", "200",
        "--checkpoint-every", "200"]


def _run(out: Path, *extra: str) -> int:
    return train.main([*TINY, "--out", str(out), *extra])


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _subprocess(code: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", textwrap.dedent(code)], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)


@pytest.fixture(scope="module")
def run400(tmp_path_factory) -> Path:
    """A finished 400-step SAC run: evaluations at 0, 200, 400; checkpoints at 200 and 400."""
    out = tmp_path_factory.mktemp("run400") / "run"
    assert _run(out, "--timesteps", "400") == 0
    return out


@pytest.fixture
def run(run400, tmp_path) -> Path:
    """A private copy of the 400-step run to resume or damage."""
    import shutil

    copy = tmp_path / "run"
    shutil.copytree(run400, copy)
    args = json.loads((copy / "args.json").read_text())
    assert args["out"] == str(run400)
    return copy


# -- arguments -----------------------------------------------------------------------------------

def test_every_argument_has_a_checked_type():
    # A new Args field needs an entry saying what it allows (bool fields are flags).
    unchecked = [f.name for f in dataclasses.fields(train.Args)
                 if type(f.default) is not bool and f.name not in train.ARG_TYPES]
    assert unchecked == []


@pytest.mark.parametrize("argv, flag, allowed", [
    (["--eval-every", "0"], "--eval-every", ">= 1"),
    (["--checkpoint-every", "0"], "--checkpoint-every", ">= 1"),
    (["--action-every", "0"], "--action-every", ">= 1"),
    (["--timesteps", "-5"], "--timesteps", ">= 1"),
    (["--n-envs", "0"], "--n-envs", ">= 1"),
    (["--threads", "0"], "--threads", ">= 1"),
    (["--net", "0"], "--net", ">= 1"),
    (["--learning-starts", "-1"], "--learning-starts", ">= 0"),
    (["--gamma", "2"], "--gamma", "(0, 1]"),
    (["--gamma", "0"], "--gamma", "(0, 1]"),
    (["--gamma", "nan"], "--gamma", "(0, 1]"),
    (["--learning-rate", "0"], "--learning-rate", "> 0"),
    (["--learning-rate", "inf"], "--learning-rate", "> 0"),
    (["--episode-seconds", "-1"], "--episode-seconds", "> 0"),
    (["--chatter-weight", "-1"], "--chatter-weight", ">= 0"),
    (["--effort-weight", "-0.5"], "--effort-weight", ">= 0"),
    (["--noise-std", "-1"], "--noise-std", ">= 0"),
    (["--seed", "-1"], "--seed", "[0, 4294967295]"),
    (["--seed", "1.5"], "--seed", "integer"),
    (["--algo", "dqn"], "--algo", "sac, td3, ppo"),
    (["--scenario", "moon"], "--scenario", "paper, paper-noise"),
    (["--base", "pid"], "--base", "rbcfc, cbc, afcfc, ladrc, none"),
    (["--residual", "gain"], "--residual", "alpha1, torque"),
    (["--start", "middle"], "--start", "snapshot, zero"),
    (["--device", "tpu"], "--device", "cpu, cuda"),
    (["--base-kwargs", "[1]"], "--base-kwargs", "JSON object"),
    (["--allow-change", "colour", "--resume"], "--allow-change", "allowed: "),
    (["--allow-change", "net", "--resume"], "--allow-change", "never change"),
    (["--base", "none", "--residual", "alpha1"], "--residual", "--residual torque"),
    (["--base", "none", "--start", "snapshot"], "--start", "--start zero"),
    (["--episode-seconds", "0.0005"], "--episode-seconds", "one agent step"),
])
def test_bad_argument_is_an_argparse_error_naming_it(argv, flag, allowed, tmp_path, capsys):
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as exc:
        train.main([*argv, "--out", str(out)])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert flag in err and allowed in err, err
    assert not out.exists()  # nothing written


def test_cuda_without_a_gpu_is_refused(tmp_path, capsys):
    import torch

    if torch.cuda.is_available():
        pytest.skip("this machine has a GPU")
    with pytest.raises(SystemExit) as exc:
        train.main(["--device", "cuda", "--out", str(tmp_path / "out")])
    assert exc.value.code == 2 and "--device" in capsys.readouterr().err


def test_out_that_is_a_file_or_under_a_file_is_refused(tmp_path, capsys):
    file = tmp_path / "file"
    file.write_text("not a folder")
    for out in (file, file / "run"):
        with pytest.raises(SystemExit) as exc:
            train.main(["--out", str(out)])
        assert exc.value.code == 2 and "--out" in capsys.readouterr().err
    assert file.read_text() == "not a folder"


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write anywhere")
def test_unwritable_out_is_refused(tmp_path, capsys):
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o500)
    with pytest.raises(SystemExit) as exc:
        train.main(["--out", str(locked / "run")])
    assert exc.value.code == 2 and "not writable" in capsys.readouterr().err


def test_shipped_manifest_records_every_argument_with_the_commands_values():
    # Each shipped policy records every argument train.py has, with the values its command gives:
    # the command reproduces it. A new Args field must be added to the manifest.
    manifest = json.loads((ROOT / "agents" / "policies" / "manifest.json").read_text())
    for entry in manifest["policies"]:
        assert set(entry["args"]) >= {f.name for f in dataclasses.fields(train.Args)}, entry["file"]
        words = shlex.split(entry["command"].split("&&")[0])
        assert words[:2] == ["python", "train.py"]
        assert dataclasses.asdict(train.parse_args(words[2:])) == entry["args"], entry["file"]


# -- a fresh run ---------------------------------------------------------------------------------

def test_untrained_base_is_evaluated_first_and_is_the_first_best_candidate(run400):
    history = np.load(run400 / "evaluations.npz")
    assert history["timesteps"].tolist() == [0, 200, 400]
    means = history["results"].mean(axis=1)
    base = json.loads((run400 / "base_return.json").read_text())["validation_return"]
    assert base == pytest.approx(means[0], rel=1e-12)
    # The best model is the first evaluation with the highest mean, the base included.
    record = read_record(run400 / "best_model.zip")
    assert record["step"] == history["timesteps"][int(np.argmax(means))]
    assert record["mean_reward"] == pytest.approx(means.max(), rel=1e-12)


def test_base_stays_best_when_training_never_beats_it(tmp_path):
    # learning_starts beyond the run: no gradient step, every evaluation equals the base's, and a
    # tie does not replace it.
    out = tmp_path / "run"
    assert _run(out, "--timesteps", "400", "--learning-starts", "10000") == 0
    means = np.load(out / "evaluations.npz")["results"].mean(axis=1)
    np.testing.assert_array_equal(means, means[0])
    assert read_record(out / "best_model.zip")["step"] == 0


def test_short_run_writes_tensorboard_scalars(run400):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    files = sorted((run400 / "tb").rglob("events.out.tfevents.*"))
    assert files
    steps = []
    for f in files:
        acc = EventAccumulator(str(f))
        acc.Reload()
        if "eval/mean_reward" in acc.Tags()["scalars"]:
            steps += [e.step for e in acc.Scalars("eval/mean_reward")]
    assert sorted(steps) == [0, 200, 400]


def test_checkpoint_is_one_consistent_unit(run400):
    ckpt, notes = find_checkpoint(run400)
    assert notes == [] and ckpt.step == 400
    assert [step for step, _ in list_checkpoints(run400)] == [400, 200]  # the newest two are kept
    from stable_baselines3 import SAC

    model = SAC.load(ckpt.model_path, device="cpu")
    model.load_replay_buffer(ckpt.buffer_path)
    assert model.num_timesteps == 400
    assert model.replay_buffer.pos * model.replay_buffer.n_envs == 400  # every agent step is in it
    assert ckpt.state["replay_buffer"]["transitions"] == 400
    assert not [p for p in run400.rglob("*") if p.name.endswith(".tmp")]


# -- resuming ------------------------------------------------------------------------------------

def test_resume_keeps_evaluation_history_and_best(run, run400, capsys):
    before = read_record(run / "best_model.zip")
    assert _run(run, "--timesteps", "600", "--resume") == 0
    text = capsys.readouterr().out
    assert "resuming from step 400" in text
    history = np.load(run / "evaluations.npz")
    assert history["timesteps"].tolist() == [0, 200, 400, 600]
    means = history["results"].mean(axis=1)
    after = read_record(run / "best_model.zip")
    assert after["mean_reward"] == pytest.approx(means.max(), rel=1e-12) and after["mean_reward"] >= before["mean_reward"]
    args = json.loads((run / "args.json").read_text())
    assert args["timesteps"] == 600 and args["out"] == str(run) and args["resume"] is True
    assert f"best model: {run / 'best_model.zip'}" in text
    ckpt, _ = find_checkpoint(run)
    assert ckpt.step == 600 and ckpt.state["replay_buffer"]["transitions"] == 600
    changes = {c["argument"]: (c["step"], c["old"], c["new"]) for c in ckpt.state["changes"]}
    assert changes == {"timesteps": (400, 400, 600), "out": (400, str(run400), str(run))}


def test_resume_with_other_hyperparameters_is_refused_naming_each(run, capsys):
    before = _snapshot(run)
    code = _run(run, "--timesteps", "600", "--resume", "--learning-rate", "0.5", "--net", "256", "--gamma", "0.5",
                "--base", "cbc", "--chatter-weight", "100")
    err = capsys.readouterr().err
    assert code == 2
    for line in ("--learning-rate: 0.0003 in the checkpoint, 0.5 given", "--net: 8 in the checkpoint, 256 given",
                 "--gamma: 0.99 in the checkpoint, 0.5 given", "--base: 'rbcfc' in the checkpoint, 'cbc' given",
                 "--chatter-weight: 3.0 in the checkpoint, 100.0 given"):
        assert line in err, err
    assert "--allow-change" in err
    assert _snapshot(run) == before  # byte for byte: nothing written, nothing deleted


def test_resume_with_another_algorithm_is_refused(run, capsys):
    before = _snapshot(run)
    assert _run(run, "--timesteps", "600", "--resume", "--algo", "td3") == 2
    err = capsys.readouterr().err
    assert "--algo: 'sac' in the checkpoint, 'td3' given" in err and "can never change" in err
    assert _run(run, "--timesteps", "600", "--resume", "--n-envs", "4") == 2
    assert "--n-envs: 2 in the checkpoint, 4 given" in capsys.readouterr().err
    assert _snapshot(run) == before


def test_allowed_change_is_applied_and_recorded(run, capsys):
    assert _run(run, "--timesteps", "600", "--resume", "--allow-change", "learning_rate,chatter-weight",
                "--learning-rate", "0.001", "--chatter-weight", "1") == 0
    args = json.loads((run / "args.json").read_text())
    assert args["learning_rate"] == 0.001 and args["chatter_weight"] == 1.0
    ckpt, _ = find_checkpoint(run)
    changed = {c["argument"]: (c["old"], c["new"]) for c in ckpt.state["changes"]}
    assert changed["learning_rate"] == (0.0003, 0.001) and changed["chatter_weight"] == (3.0, 1.0)
    from stable_baselines3 import SAC

    model = SAC.load(ckpt.model_path, device="cpu")
    assert model.actor.optimizer.param_groups[0]["lr"] == 0.001  # in effect, not only recorded


def test_failed_resume_never_overwrites_the_checkpoint(run, monkeypatch):
    # Training that fails after the resume started: the checkpoint is not overwritten by a save
    # of a half-done state, and no new one appears.
    from fjm_agents.residual.training_run import RunCallback

    before = _snapshot(run / "checkpoints")
    calls = {"n": 0}
    original = RunCallback._on_step

    def failing(self):
        calls["n"] += 1
        if calls["n"] == 30:
            raise RuntimeError("simulated failure during training")
        return original(self)

    monkeypatch.setattr(RunCallback, "_on_step", failing)
    with pytest.raises(RuntimeError, match="simulated failure"):
        _run(run, "--timesteps", "1000", "--resume", "--checkpoint-every", "10000")
    assert _snapshot(run / "checkpoints") == before


def test_new_run_in_a_folder_holding_a_run_is_refused(run, capsys):
    before = _snapshot(run)
    assert _run(run, "--timesteps", "400") == 2
    assert "--resume" in capsys.readouterr().err and _snapshot(run) == before


def test_damaged_newest_checkpoint_falls_back_and_says_what_is_lost(run, capsys):
    newest = run / "checkpoints" / "step-000000000400" / "replay_buffer.pkl"
    newest.write_bytes(newest.read_bytes()[: newest.stat().st_size // 2])  # a truncated copy
    assert _run(run, "--timesteps", "500", "--resume") == 0
    captured = capsys.readouterr()
    assert "replay_buffer.pkl is damaged" in captured.err
    assert "resuming from step 200 instead, so the 200 agent steps after it are lost" in captured.err
    assert "resuming from step 200" in captured.out
    assert "evaluations at steps [400]" in captured.err  # made after step 200: dropped, done again
    ckpt, _ = find_checkpoint(run)
    assert ckpt.step == 500 and ckpt.state["replay_buffer"]["transitions"] == 500
    assert np.load(run / "evaluations.npz")["timesteps"].tolist() == [0, 200, 400]


def test_kill_during_the_replay_buffer_write_loses_nothing(tmp_path, capsys):
    # SIGKILL in the middle of writing the second checkpoint's replay buffer (half of it on disk).
    out = tmp_path / "run"
    proc = _subprocess(f"""
        import os, signal, sys
        from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
        from fjm_agents.commands import train
        original = OffPolicyAlgorithm.save_replay_buffer
        calls = []
        def dying(self, path):
            calls.append(path)
            original(self, path)
            if len(calls) == 2:
                with open(path, "r+b") as f:
                    f.truncate(os.path.getsize(path) // 2)
                os.kill(os.getpid(), signal.SIGKILL)
        OffPolicyAlgorithm.save_replay_buffer = dying
        sys.exit(train.main({[*TINY, "--timesteps", "1000", "--out", str(out)]!r}))
    """)
    log = proc.communicate(timeout=300)[0]
    assert proc.returncode == -signal.SIGKILL, log[-3000:]
    stray = out / "checkpoints" / ".step-000000000400.tmp"
    assert stray.is_dir(), log[-3000:]  # the interrupted write, under a name no resume takes for data
    assert [step for step, _ in list_checkpoints(out)] == [200], log[-3000:]
    code = _run(out, "--timesteps", "600", "--resume")
    captured = capsys.readouterr()
    assert code == 0, captured
    assert "resuming from step 200" in captured.out, captured
    assert f"removed {stray}" in captured.err, captured
    assert "lost" not in captured.err, captured
    assert not stray.exists()
    ckpt, _ = find_checkpoint(out)
    assert ckpt.step == 600 and ckpt.state["replay_buffer"]["transitions"] == 600  # no transition missing
    assert np.load(out / "evaluations.npz")["timesteps"].tolist() == [0, 200, 400, 600]


def test_sigint_saves_a_consistent_checkpoint_and_exits_130(tmp_path):
    out = tmp_path / "run"
    cmd = [sys.executable, str(ROOT / "train.py"), *TINY, "--timesteps", "100000", "--out", str(out)]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    deadline = time.time() + 120
    while not list_checkpoints(out) and time.time() < deadline and proc.poll() is None:
        time.sleep(0.2)
    time.sleep(0.5)
    proc.send_signal(signal.SIGINT)
    text = proc.communicate(timeout=120)[0]
    assert proc.returncode == 130, text[-3000:]
    ckpt, notes = find_checkpoint(out)
    assert notes == [] and f"interrupted at step {ckpt.step}: saved checkpoint {ckpt.path}" in text
    assert ckpt.state["replay_buffer"]["transitions"] == ckpt.step > 200
    assert not (out / "final_model.zip").exists()
    assert read_record(out / "best_model.zip")["step"] in ckpt.state["evaluations"]["timesteps"]


def test_resume_is_reproducible(run, tmp_path):
    # Two resumes of the same checkpoint give the same model, bit for bit (same seed, same numbers).
    import shutil

    import torch
    from stable_baselines3 import SAC

    twin = tmp_path / "twin"
    shutil.copytree(run, twin)
    params = []
    for out in (run, twin):
        assert _run(out, "--timesteps", "500", "--resume") == 0
        params.append(SAC.load(out / "final_model.zip", device="cpu").policy.state_dict())
    assert params[0].keys() == params[1].keys()
    for key in params[0]:
        assert torch.equal(params[0][key], params[1][key]), key
