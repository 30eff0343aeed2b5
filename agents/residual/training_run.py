"""A training run's directory, written so that no kill, crash or resume loses or mixes up work.

Used by ``fjm-train`` (:mod:`fjm_agents.commands.train`). Layout of the run folder ``out/``::

    args.json                  the arguments in effect (rewritten at the start of every session)
    checkpoints/step-000000006000/
        model.zip              the SB3 model
        replay_buffer.pkl      its replay buffer (off-policy algorithms)
        state.json             step, size and SHA-256 of both files, number of transitions in the
                               buffer, evaluation history, best score, arguments and their changes
    evaluations.npz            SB3 EvalCallback's format: timesteps, results, ep_lengths
    best_model.zip             the best-scoring evaluated policy; its step and score are inside it
                               (``fjm_train.json``), so the score can never disagree with the file
    final_model.zip            written when the run reaches its step count
    tb/                        TensorBoard logs

A checkpoint is one unit: it is written into ``checkpoints/.step-….tmp`` and renamed when complete
(a rename is atomic), so a kill at any point leaves the previous checkpoints as they were; the
newest ``KEEP_CHECKPOINTS`` are kept. Checkpoints are taken between an environment step and the
next one, after that step's gradient update, where the model, its step counter and the replay
buffer agree exactly (SB3's ``on_step`` comes before the step's transition is stored).
Temporary files start with ``.`` and end in ``.tmp``; a new session removes any that a killed one
left. Everything that is replaced (``args.json``, ``evaluations.npz``, ``best_model.zip``,
``final_model.zip``) is written to a temporary file and renamed.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import signal
import sys
import time
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fjm_gym._extras import require

BaseCallback = require("train", "stable_baselines3.common.callbacks").BaseCallback

__all__ = [
    "CHECKPOINT_DIR", "KEEP_CHECKPOINTS", "RECORD_NAME", "Checkpoint", "EvaluationHistory", "RunCallback",
    "find_checkpoint", "list_checkpoints", "read_record", "remove_stale_temporaries", "save_checkpoint",
    "save_model", "stored_transitions", "write_json",
]

CHECKPOINT_DIR = "checkpoints"
#: Complete checkpoints kept: the newest and one before it, to fall back on if the newest is damaged.
KEEP_CHECKPOINTS = 2
#: Name of the JSON entry (step, score, arguments) that ``save_model`` adds inside an SB3 zip;
#: SB3's loader ignores entries it does not know.
RECORD_NAME = "fjm_train.json"
STATE_FORMAT = 1
_STEP_DIR = re.compile(r"^step-(\d+)$")


def _tmp(path: Path) -> Path:
    return path.with_name(f".{path.name}.tmp")


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _replace(tmp: Path, path: Path) -> None:
    """Make ``tmp`` durable, then atomically give it the name ``path``."""
    _fsync(tmp)
    os.replace(tmp, path)
    _fsync(path.parent)


def write_json(path: Path, data: Any) -> None:
    """Write JSON atomically (temporary file, then rename)."""
    tmp = _tmp(path)
    tmp.write_text(json.dumps(data, indent=2) + "\n")
    _replace(tmp, path)


def _digest(path: Path) -> dict[str, Any]:
    sha = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            sha.update(chunk)
    return {"bytes": path.stat().st_size, "sha256": sha.hexdigest()}


def save_model(model, path: Path, record: dict[str, Any]) -> None:
    """``model.save(path)`` atomically, with ``record`` (step, score, ...) stored inside the zip."""
    tmp = _tmp(path)
    model.save(tmp)  # the name ends in .tmp, so SB3 does not append .zip
    with zipfile.ZipFile(tmp, "a") as archive:
        archive.writestr(RECORD_NAME, json.dumps(record, indent=2))
    _replace(tmp, path)


def read_record(path: Path) -> dict[str, Any] | None:
    """The record ``save_model`` stored in an SB3 zip, or None (no such entry, or not a readable zip)."""
    try:
        with zipfile.ZipFile(path) as archive:
            return json.loads(archive.read(RECORD_NAME))
    except (OSError, KeyError, ValueError, zipfile.BadZipFile):
        return None


def stored_transitions(buffer) -> int:
    """Transitions held by an SB3 replay buffer (each row holds one per env)."""
    return (buffer.buffer_size if buffer.full else buffer.pos) * buffer.n_envs


def buffer_capacity(buffer) -> int:
    return buffer.buffer_size * buffer.n_envs


@dataclass
class Checkpoint:
    """One complete checkpoint directory and its ``state.json``."""

    path: Path
    state: dict[str, Any]

    @property
    def step(self) -> int:
        return int(self.state["step"])

    @property
    def model_path(self) -> Path:
        return self.path / "model.zip"

    @property
    def buffer_path(self) -> Path | None:
        return self.path / "replay_buffer.pkl" if "replay_buffer.pkl" in self.state["files"] else None


def list_checkpoints(out: Path) -> list[tuple[int, Path]]:
    """``(step, directory)`` of every checkpoint directory under ``out``, newest first (complete or not)."""
    root = Path(out) / CHECKPOINT_DIR
    if not root.is_dir():
        return []
    found = [(int(m.group(1)), p) for p in root.iterdir() if p.is_dir() and (m := _STEP_DIR.match(p.name))]
    return sorted(found, reverse=True)


def _verify(step: int, path: Path) -> tuple[dict[str, Any] | None, str | None]:
    """The checkpoint's state if every file it lists is present and intact, else why not."""
    try:
        state = json.loads((path / "state.json").read_text())
    except FileNotFoundError:
        return None, "state.json is missing"
    except ValueError as exc:
        return None, f"state.json is unreadable ({exc})"
    if state.get("format") != STATE_FORMAT:
        return None, f"state.json has format {state.get('format')!r}, this train.py reads format {STATE_FORMAT}"
    if state.get("step") != step:
        return None, f"state.json is for step {state.get('step')!r}, the directory for step {step}"
    for name, expected in state.get("files", {}).items():
        file = path / name
        if not file.is_file():
            return None, f"{name} is missing"
        actual = _digest(file)
        if actual != expected:
            return None, (f"{name} is damaged ({actual['bytes']} bytes, SHA-256 {actual['sha256'][:12]}…; "
                          f"written: {expected['bytes']} bytes, {expected['sha256'][:12]}…)")
    if "model.zip" not in state.get("files", {}):
        return None, "state.json lists no model.zip"
    return state, None


def find_checkpoint(out: Path) -> tuple[Checkpoint | None, list[str]]:
    """The newest intact checkpoint under ``out`` and a note for each newer one that is not.

    :param out: the run folder.
    :returns: ``(checkpoint or None, notes)``; each note says which checkpoint is unusable, why,
        and which steps of training are therefore lost.
    """
    notes: list[str] = []
    damaged: list[tuple[int, Path, str]] = []
    for step, path in list_checkpoints(out):
        state, problem = _verify(step, path)
        if state is None:
            damaged.append((step, path, problem))
            continue
        ckpt = Checkpoint(path, state)
        for bad_step, bad_path, why in damaged:
            notes.append(f"checkpoint {bad_path} is unusable: {why}; resuming from step {ckpt.step} instead, "
                         f"so the {bad_step - ckpt.step} agent steps after it are lost and will be trained again")
        return ckpt, notes
    for bad_step, bad_path, why in damaged:
        notes.append(f"checkpoint {bad_path} (step {bad_step}) is unusable: {why}")
    return None, notes


def save_checkpoint(model, out: Path, state: dict[str, Any]) -> Checkpoint:
    """Write ``model`` (and its replay buffer) as one checkpoint directory, atomically.

    :param model: the SB3 model, at a point where its step counter and buffer agree.
    :param out: the run folder.
    :param state: what else to record (arguments, evaluation history, best score).
    :returns: the new checkpoint; older ones beyond ``KEEP_CHECKPOINTS`` are then removed.
    """
    step = int(model.num_timesteps)
    root = Path(out) / CHECKPOINT_DIR
    root.mkdir(parents=True, exist_ok=True)
    final = root / f"step-{step:012d}"
    if final.exists():
        existing, problem = _verify(step, final)
        if existing is not None:  # already saved at this very step (a stop right after a periodic save)
            return Checkpoint(final, existing)
        shutil.rmtree(final)
    tmp = root / f".{final.name}.tmp"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    model.save(tmp / "model.zip")
    files = ["model.zip"]
    buffer_state = None
    buffer = getattr(model, "replay_buffer", None)
    if buffer is not None:
        model.save_replay_buffer(tmp / "replay_buffer.pkl")
        files.append("replay_buffer.pkl")
        buffer_state = {"transitions": stored_transitions(buffer), "capacity": buffer_capacity(buffer),
                        "pos": int(buffer.pos), "full": bool(buffer.full), "n_envs": int(buffer.n_envs)}
    full_state = {"format": STATE_FORMAT, "step": step, **state, "replay_buffer": buffer_state,
                  "files": {name: _digest(tmp / name) for name in files},
                  "written": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    (tmp / "state.json").write_text(json.dumps(full_state, indent=2) + "\n")
    for name in [*files, "state.json"]:
        _fsync(tmp / name)
    os.rename(tmp, final)  # the checkpoint appears complete or not at all
    _fsync(root)
    for _, old in list_checkpoints(out)[KEEP_CHECKPOINTS:]:
        shutil.rmtree(old, ignore_errors=True)
    return Checkpoint(final, full_state)


def remove_stale_temporaries(out: Path) -> list[Path]:
    """Delete the temporary files and directories (``.*.tmp``) that a killed session left; return them."""
    removed = []
    for folder in (Path(out), Path(out) / CHECKPOINT_DIR):
        if not folder.is_dir():
            continue
        for path in folder.iterdir():
            if path.name.startswith(".") and path.name.endswith(".tmp"):
                shutil.rmtree(path) if path.is_dir() and not path.is_symlink() else path.unlink()
                removed.append(path)
    return removed


@dataclass
class EvaluationHistory:
    """Every validation evaluation of a run: agent step, episode returns, episode lengths."""

    timesteps: list[int] = field(default_factory=list)
    results: list[list[float]] = field(default_factory=list)
    ep_lengths: list[list[int]] = field(default_factory=list)

    @property
    def last_step(self) -> int | None:
        return self.timesteps[-1] if self.timesteps else None

    def append(self, step: int, returns, lengths) -> None:
        self.timesteps.append(int(step))
        self.results.append([float(r) for r in returns])
        self.ep_lengths.append([int(n) for n in lengths])

    def to_state(self) -> dict[str, list]:
        return {"timesteps": list(self.timesteps), "results": [list(r) for r in self.results],
                "ep_lengths": [list(n) for n in self.ep_lengths]}

    @classmethod
    def from_state(cls, state: dict[str, list]) -> EvaluationHistory:
        return cls([int(t) for t in state["timesteps"]], [list(map(float, r)) for r in state["results"]],
                   [list(map(int, n)) for n in state["ep_lengths"]])

    @classmethod
    def load_npz(cls, path: Path) -> EvaluationHistory | None:
        try:
            with np.load(path) as data:
                return cls([int(t) for t in data["timesteps"]], data["results"].tolist(), data["ep_lengths"].tolist())
        except (OSError, KeyError, ValueError):
            return None

    def save_npz(self, path: Path) -> None:
        """Write in SB3 EvalCallback's ``evaluations.npz`` format, atomically."""
        tmp = _tmp(path)
        with open(tmp, "wb") as f:  # a file object: np.savez would append .npz to a name
            np.savez(f, timesteps=np.array(self.timesteps, dtype=np.int64),
                     results=np.array(self.results, dtype=np.float64).reshape(len(self.timesteps), -1),
                     ep_lengths=np.array(self.ep_lengths, dtype=np.int64).reshape(len(self.timesteps), -1))
        _replace(tmp, path)


class RunCallback(BaseCallback):
    """Evaluations, best model, checkpoints and a clean stop on SIGINT/SIGTERM for ``model.learn``.

    * The untrained policy is evaluated first (when the history is empty) and is the first
      best-model candidate; then every ``eval_every`` agent steps (at the first step at or after
      each multiple, as SB3's EvalCallback does), on the same validation episodes every time.
    * A checkpoint every ``checkpoint_every`` agent steps and at the end, always at a consistent
      point (the start of a rollout, or the end of training).
    * The first SIGINT or SIGTERM asks for a stop: at the next consistent point a checkpoint is
      written and training ends (``stopped_by`` is then the signal); a second one stops at once
      without saving (``KeyboardInterrupt``).

    :param out: the run folder.
    :param eval_env: the validation VecEnv, seeded with ``eval_seed`` before every evaluation.
    :param history: evaluations so far (restored from the checkpoint on resume).
    :param best: ``{"step", "mean_reward"}`` of ``best_model.zip``, or None.
    :param state: recorded in every checkpoint (arguments, their changes).
    :param untrained_label: printed with the first evaluation of a fresh run.
    """

    def __init__(self, out: Path, eval_env, eval_seed: int, n_eval_episodes: int, eval_every: int,
                 checkpoint_every: int, history: EvaluationHistory, best: dict[str, Any] | None,
                 state: dict[str, Any], untrained_label: str = "the untrained policy") -> None:
        super().__init__(verbose=0)
        self.out = Path(out)
        self.eval_env, self.eval_seed, self.n_eval_episodes = eval_env, eval_seed, n_eval_episodes
        self.eval_every, self.checkpoint_every = eval_every, checkpoint_every
        self.history, self.best, self.state = history, best, state
        self.untrained_label = untrained_label
        self.last_checkpoint: Checkpoint | None = None
        self.stop_requested: int | None = None  # signal number
        self.stopped_by: int | None = None
        self.session_start_step = 0
        self.t0 = time.perf_counter()
        self._previous_handlers: dict[int, Any] = {}

    # -- signals ---------------------------------------------------------------------------------
    def _request_stop(self, signum, frame) -> None:
        if self.stop_requested is not None:
            self.restore_signals()
            raise KeyboardInterrupt
        self.stop_requested = signum
        print(f"\n{signal.Signals(signum).name}: saving a checkpoint at the next consistent point, then stopping "
              f"(send it again to stop at once without saving)", file=sys.stderr, flush=True)

    def restore_signals(self) -> None:
        for signum, handler in self._previous_handlers.items():
            signal.signal(signum, handler)
        self._previous_handlers = {}

    # -- SB3 hooks -------------------------------------------------------------------------------
    def _on_training_start(self) -> None:
        self.session_start_step = self.num_timesteps
        self.last_checkpoint_step = self._last_rate_step = self.num_timesteps
        self.t0 = time.perf_counter()
        for signum in (signal.SIGINT, signal.SIGTERM):
            self._previous_handlers[signum] = signal.signal(signum, self._request_stop)
        if self.history.last_step is None:
            self._evaluate()

    def _on_step(self) -> bool:
        if self.stopped_by is not None:  # the checkpoint is written: end without storing this step
            return False
        if self._due(self.history.last_step, self.eval_every):
            self._evaluate()
        if self._due(self._last_rate_step, 1000):
            self._last_rate_step = self.num_timesteps
            self.logger.record("time/agent_steps_per_s", self.session_rate())
        return True

    def _on_rollout_start(self) -> None:
        # Here the last step's transition is stored and its gradient step done: a consistent point.
        if self.stop_requested is not None:
            self._checkpoint()
            self.stopped_by = self.stop_requested
        elif self._due(self.last_checkpoint_step, self.checkpoint_every):
            self._checkpoint()

    def _on_training_end(self) -> None:
        if self.stopped_by is None:
            self._checkpoint()
        self.logger.record("time/agent_steps_per_s", self.session_rate())
        self.logger.dump(self.num_timesteps)
        self.restore_signals()

    # -- work ------------------------------------------------------------------------------------
    def session_rate(self) -> float:
        """Agent steps per second of this session only (a resumed run's earlier steps excluded)."""
        return (self.num_timesteps - self.session_start_step) / max(time.perf_counter() - self.t0, 1e-9)

    def _due(self, last: int | None, every: int) -> bool:
        return last is None or self.num_timesteps // every > last // every

    def _evaluate(self) -> None:
        from stable_baselines3.common.evaluation import evaluate_policy

        step = self.num_timesteps
        self.eval_env.seed(self.eval_seed)
        returns, lengths = evaluate_policy(self.model, self.eval_env, n_eval_episodes=self.n_eval_episodes,
                                           deterministic=True, return_episode_rewards=True)
        self.history.append(step, returns, lengths)
        self.history.save_npz(self.out / "evaluations.npz")
        mean = float(np.mean(self.history.results[-1]))  # in float64, as evaluations.npz holds it
        self.logger.record("eval/mean_reward", mean)
        self.logger.record("eval/mean_ep_length", float(np.mean(lengths)))
        self.logger.dump(step)
        first = len(self.history.timesteps) == 1
        if self.best is None or mean > self.best["mean_reward"]:
            self.best = {"step": step, "mean_reward": mean}
            save_model(self.model, self.out / "best_model.zip",
                       {**self.best, "returns": self.history.results[-1], "args": self.state.get("args")})
            verdict = "new best"
        else:
            verdict = f"best {self.best['mean_reward']:.1f} at step {self.best['step']}"
        what = f"the untrained policy (= {self.untrained_label})" if first and step == 0 else f"step {step}"
        if first and step == 0:
            write_json(self.out / "base_return.json", {"validation_return": mean})
        print(f"validation return of {what}: {mean:.1f} ({verdict})", flush=True)

    def _checkpoint(self) -> None:
        self.last_checkpoint = save_checkpoint(self.model, self.out, {
            **self.state, "evaluations": self.history.to_state(), "best": self.best})
        self.last_checkpoint_step = self.num_timesteps
