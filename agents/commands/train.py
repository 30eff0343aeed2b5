"""Train a residual policy on FJMResidual-v0 with stable-baselines3 (CleanRL-style script).

    fjm-train --seed 1 --out runs/residual-seed1      (or, in a clone: python train.py ...)

The untrained policy is exactly the base controller (the actor's last layer starts at zero); it is
evaluated first and is the first best-model candidate. TensorBoard logs, periodic evaluation on
validation seeds (best model kept), checkpoints of model and replay buffer as one atomic unit,
save and exit 130 on Ctrl-C, and ``--resume`` to continue a run where it stopped (refusing
arguments that differ from the checkpoint's unless ``--allow-change`` names them).
Needs the ``train`` extra; from the root folder of a clone, the CPU build of torch first:
``pip install torch --index-url https://download.pytorch.org/whl/cpu && pip install -e ".[train]"``.
The training envs and the networks must fit in the memory bound (:mod:`fjm_agents.common.memory`):
about 256 KiB per env of ``--n-envs`` and 64 bytes times the square of ``--net``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import shutil
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np

import fjm_gym  # noqa: F401  (registers the envs)
from fjm_agents.common._cli import integer as _integer
from fjm_agents.common._cli import number as _number
from fjm_agents.common._cli import one_of as _one_of
from fjm_agents.common._cli import output_folder as _output_folder
from fjm_agents.common._cli import require_extras
from fjm_agents.common.heldout import TRAIN_ENV, VALIDATION_SEEDS
from fjm_agents.common.memory import check_memory
from fjm_agents.residual import residual_env
from fjm_agents.residual.residual_env import OBSERVATIONS, RESIDUAL_MODES, REWARD_BASELINES
from fjm_gym._extras import MissingExtraError, require
from fjm_gym.scenarios import scenario_names

#: What fjm-train imports from the train extra; ``--help`` and the argument checks need none of it,
#: and a run names every missing module at once before anything is written.
TRAIN_MODULES = ("torch", "stable_baselines3", "tensorboard", "rich")

#: Names of the modules that need the train extra, available here as before (imported when first used).
_LAZY = {**dict.fromkeys(("CHECKPOINT_DIR", "EvaluationHistory", "RunCallback", "find_checkpoint", "read_record",
                          "remove_stale_temporaries", "save_model", "stored_transitions", "write_json"),
                         "fjm_agents.residual.training_run"),
         "zero_last_layer": "fjm_agents.residual.residual_init"}


def __getattr__(name: str):
    if name == "torch":
        return require("train", "torch")
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


@dataclass
class Args:
    algo: str = "sac"  # RL algorithm: sac, td3 or ppo
    timesteps: int = 150_000  # total agent steps to train (across all envs)
    seed: int = 1  # seed of the networks, the envs and the replay sampling
    scenario: str = TRAIN_ENV["scenario"]  # FJM-v0 scenario trained on
    base: str = "rbcfc"  # base controller: a registered one (rbcfc, cbc, afcfc, ladrc, ...) or none (from scratch)
    residual: str = "alpha1"  # where the residual enters: alpha1 (velocity) or torque
    action_every: int = 10  # control steps per agent step (10 = 1 kHz)
    episode_seconds: float = 2.0  # length of a training episode (s)
    start: str = "snapshot"  # episode start: snapshot (random time of a base-only run) or zero
    n_envs: int = 2  # parallel training envs (DummyVecEnv; about 256 KiB each, within the memory bound)
    zero_start_envs: int = 0  # how many of the n_envs training envs start every episode at t = 0 (the start-up) instead of --start
    chatter_weight: float = 3.0  # reward penalty on (a - a_prev)^2 (FJMResidual-v0's default)
    noise_std: float = 0.0  # measurement noise (rad, rad/s) on all four states during training
    effort_weight: float = 0.01  # reward penalty on a^2 (FJMResidual-v0's default)
    divergence_reward: float = 0.0  # reward of a diverging step (0: FJMResidual-v0's default, the per-step lower bound)
    torque_weight: float = 0.0  # reward penalty on log10(1 + RMS torque of the agent step / 1 N·m) (FJMResidual-v0's default 0)
    observation: str = "full"  # full, or reference: the agent sees only the reference and its previous action (a learned feed-forward)
    reward_baseline: str = "none"  # none, or base: reward relative to a shadow run of the base alone (FJMResidual-v0's option)
    clean_envs: int = 0  # how many of the n_envs training envs run without --noise-std (the others, and validation, with it)
    residual_scale: float = 0.0  # action scale of the residual (0: FJMResidual-v0's default for --residual)
    action_filter: float = 0.0  # time constant (s) of a first-order lag on the action (0: held, FJMResidual-v0's default)
    k1_scale_limit: float = 0.0  # with --residual k1-scale: clip (rad/s) of the schedule's change to alpha1 (0: no clip)
    base_kwargs: str = "{}"  # JSON dict of the base controller's keywords, e.g. '{"preset": "tuned-2Nm"}'
    learning_rate: float = 3e-4  # optimiser step size
    learning_starts: int = 2_000  # SAC/TD3: random-free warm-up steps before the first gradient step
    gamma: float = 0.99  # discount per agent step (0.99: a horizon of ~0.1 s at 1 kHz)
    net: int = 64  # width of the two hidden layers of actor and critic (about 64·net² bytes, within the memory bound)
    eval_every: int = 20_000  # agent steps between validation evaluations
    checkpoint_every: int = 20_000  # agent steps between checkpoints
    out: str = "runs/residual"  # output folder: checkpoints, best model, TensorBoard logs
    resume: bool = False  # continue from the newest intact checkpoint in out/checkpoints (model and replay buffer)
    allow_change: str = ""  # with --resume: comma-separated arguments that may differ from the checkpoint's
    overwrite: bool = False  # start afresh in an --out that holds a run (deletes its checkpoints, models, logs)
    device: str = "cpu"  # torch device
    threads: int = 1  # torch CPU threads


#: Memory estimates (bytes) of the training run, checked against the memory bound before it starts:
#: per training env (FJMResidual-v0, its monitor, SB3's per-env buffers; the env alone ≈ 80 KiB),
#: and per square of the hidden width (the hidden-to-hidden float32 weights of actor, critics and
#: targets, with their gradients and Adam moments).
ENV_BYTES = 256 * 1024
NET_BYTES = 64

#: FJM-v0's control period (s); train.py keeps it, so an agent step is action_every of these.
CONTROL_DT = 1e-4
ALGOS = ("sac", "td3", "ppo")
STARTS = ("snapshot", "zero")
#: May differ on --resume without --allow-change: when to stop, how often to evaluate and save, and
#: where the run's folder now is. None of them changes a single number that is learned.
FREE_ON_RESUME = ("timesteps", "eval_every", "checkpoint_every", "out")
#: Can never differ on --resume: the checkpoint's networks and replay buffer are built for them.
FIXED_ON_RESUME = {"algo": "the checkpoint is a model of that algorithm", "net": "the networks have that width",
                   "n_envs": "the replay buffer is laid out for that many envs"}
#: Options of one session, not of the run: never compared with the checkpoint's.
SESSION_OPTIONS = ("resume", "allow_change", "overwrite")


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def _device(text: str) -> str:
    allowed = "cpu, cuda, cuda:N, mps or auto"
    if text == "auto":  # SB3's: cuda when available, else cpu
        return text
    try:
        torch = require("train", "torch")
    except MissingExtraError:  # main() names the missing extra once the arguments are read
        return text
    try:
        device = torch.device(text)
    except (RuntimeError, ValueError):
        raise argparse.ArgumentTypeError(f"must be {allowed}; got {text!r}") from None
    if device.type == "cuda":
        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if count == 0:
            raise argparse.ArgumentTypeError(f"{text!r}: this machine has no CUDA GPU (torch {torch.__version__}); use cpu")
        if device.index is not None and device.index >= count:
            raise argparse.ArgumentTypeError(f"{text!r}: this machine has {count} CUDA GPU(s), cuda:0 to cuda:{count - 1}")
    elif device.type == "mps":
        if not torch.backends.mps.is_available():
            raise argparse.ArgumentTypeError(f"{text!r}: MPS is not available on this machine; use cpu")
    elif device.type != "cpu":
        raise argparse.ArgumentTypeError(f"must be {allowed}; got {text!r}")
    return text


def _json_object(text: str) -> str:
    try:
        value = json.loads(text)
    except ValueError:
        value = None
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"must be a JSON object, e.g. '{{\"preset\": \"tuned-2Nm\"}}'; got {text!r}")
    return json.dumps(value, sort_keys=True)  # one spelling per value, so resume compares meanings


def _argument_names(text: str) -> str:
    names = [n.strip().lstrip("-").replace("-", "_") for n in text.split(",") if n.strip()]
    fields = [f.name for f in dataclasses.fields(Args) if f.name not in SESSION_OPTIONS]
    comparable = [n for n in fields if n not in FIXED_ON_RESUME]
    unknown = [n for n in names if n not in fields]
    if unknown:
        raise argparse.ArgumentTypeError(f"unknown argument(s) {', '.join(unknown)}; allowed: {', '.join(comparable)}")
    fixed = [n for n in names if n in FIXED_ON_RESUME]
    if fixed:
        raise argparse.ArgumentTypeError(
            "; ".join(f"{n} can never change on resume ({FIXED_ON_RESUME[n]})" for n in fixed))
    return ",".join(names)


#: How each argument is read and checked on the command line (bool fields are flags). Every
#: field of Args has an entry (tests/test_train.py checks it): each bad value is an argparse error
#: that names the argument and what is allowed, before anything is written. The bases are read
#: at each check, so that a controller registered after this import counts.
ARG_TYPES = {
    "algo": _one_of(ALGOS), "timesteps": _integer(1), "seed": _integer(0, 2**32 - 1),
    "scenario": _one_of(scenario_names()), "base": _one_of(lambda: residual_env.BASES), "residual": _one_of(RESIDUAL_MODES),
    "action_every": _integer(1), "episode_seconds": _number(0, low_open=True), "start": _one_of(STARTS),
    "n_envs": _integer(1), "zero_start_envs": _integer(0), "chatter_weight": _number(0), "noise_std": _number(0), "effort_weight": _number(0), "divergence_reward": _number(-math.inf, 0), "torque_weight": _number(0), "clean_envs": _integer(0), "reward_baseline": _one_of(REWARD_BASELINES), "observation": _one_of(OBSERVATIONS),
    "residual_scale": _number(0), "action_filter": _number(0), "k1_scale_limit": _number(0), "base_kwargs": _json_object,
    "learning_rate": _number(0, low_open=True), "learning_starts": _integer(0), "gamma": _number(0, 1, low_open=True),
    "net": _integer(1), "eval_every": _integer(1), "checkpoint_every": _integer(1), "out": _output_folder,
    "allow_change": _argument_names, "device": _device, "threads": _integer(1),
}


def _parser(explicit_only: bool = False) -> argparse.ArgumentParser:
    """The command line of Args; with ``explicit_only`` no defaults, to learn which flags were given."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
                                     argument_default=argparse.SUPPRESS if explicit_only else None)
    helps = _field_help()
    for f in dataclasses.fields(Args):
        if type(f.default) is bool:
            parser.add_argument(_flag(f.name), action="store_true", help=helps[f.name],
                                **({} if explicit_only else {"default": f.default}))
        else:
            parser.add_argument(_flag(f.name), type=ARG_TYPES.get(f.name, type(f.default)), metavar=f.name.upper(),
                                help=f"{helps[f.name]} (default: {f.default!r})",
                                **({} if explicit_only else {"default": f.default}))
    return parser


def check_combination(args: Args, explicit, error) -> None:
    """Checks that involve several arguments; derive residual and start for --base none unless given."""
    if args.base == "none":
        for name, needed, why in (("residual", "torque", "there is no α1 to correct"),
                                  ("start", "zero", "there is no base-only run to take snapshots from")):
            if getattr(args, name) != needed:
                if name in explicit:
                    error(f"{_flag(name)} {getattr(args, name)} cannot be used with --base none "
                          f"(from scratch {why}: {_flag(name)} {needed})")
                setattr(args, name, needed)
    if round(args.episode_seconds / (CONTROL_DT * args.action_every)) < 1:
        error(f"--episode-seconds {args.episode_seconds:g} is shorter than one agent step "
              f"(--action-every {args.action_every} control steps of {CONTROL_DT:g} s)")
    if args.clean_envs > args.n_envs:
        error(f"--clean-envs {args.clean_envs} exceeds --n-envs {args.n_envs}")
    if args.zero_start_envs > args.n_envs:
        error(f"--zero-start-envs {args.zero_start_envs} exceeds --n-envs {args.n_envs}")
    if args.allow_change and not args.resume:
        error("--allow-change only applies with --resume")
    if args.resume and args.overwrite:
        error("--resume and --overwrite exclude each other")
    try:
        check_memory(args.n_envs * ENV_BYTES + args.net ** 2 * NET_BYTES, f"--n-envs {args.n_envs} with --net {args.net}",
                     f"each env takes about {ENV_BYTES // 1024} KiB and the networks {NET_BYTES}·net² bytes")
    except ValueError as exc:
        error(str(exc))


def parse_args_given(argv: list[str] | None = None) -> tuple[Args, set[str]]:
    """The arguments and the names of those given on the command line (the others are defaults)."""
    parser = _parser()
    args = Args(**vars(parser.parse_args(argv)))
    explicit = set(vars(_parser(explicit_only=True).parse_args(argv)))
    check_combination(args, explicit, parser.error)
    return args, explicit


def parse_args(argv: list[str] | None = None) -> Args:
    return parse_args_given(argv)[0]


def _field_help() -> dict[str, str]:
    """The comment after each field of Args is its --help line (one source of truth)."""
    import inspect

    helps = {}
    for line in inspect.getsource(Args).splitlines():
        if ":" in line and "#" in line:
            name = line.split(":")[0].strip()
            helps[name] = line.split("#", 1)[1].strip()
    return helps


def env_kwargs(args: Args, start: str | None = None, clean: bool = False) -> dict:
    """The FJMResidual-v0 keywords of a run (training and validation envs alike); ``start``
    overrides ``args.start`` (the training envs of ``--zero-start-envs``), ``clean`` drops the
    measurement noise (those of ``--clean-envs``)."""
    return dict(
        scenario=args.scenario, base=args.base, residual=args.residual,
        action_every=args.action_every, start=start or args.start, chatter_weight=args.chatter_weight,
        effort_weight=args.effort_weight, noise_std=0.0 if clean else args.noise_std, divergence_reward=args.divergence_reward or None, action_filter=args.action_filter,
        **({"k1_scale_limit": args.k1_scale_limit} if args.k1_scale_limit else {}),
        **({"torque_weight": args.torque_weight} if args.torque_weight else {}),
        **({"reward_baseline": args.reward_baseline} if args.reward_baseline != "none" else {}),
        **({"observation": args.observation} if args.observation != "full" else {}),
        residual_scale=args.residual_scale or None, base_kwargs=json.loads(args.base_kwargs) or None,
        max_episode_steps=int(round(args.episode_seconds / (CONTROL_DT * args.action_every))),
    )


def make_env(args: Args, seed: int, start: str | None = None, clean: bool = False):
    def thunk():
        env = gym.make("FJMResidual-v0", **env_kwargs(args, start, clean))
        env.reset(seed=seed)
        env.action_space.seed(seed)
        return env

    return thunk


def build_model(args: Args, env, tb: str):
    from stable_baselines3 import PPO, SAC, TD3
    from stable_baselines3.common.noise import NormalActionNoise

    kwargs = dict(seed=args.seed, verbose=0, tensorboard_log=tb, device=args.device, learning_rate=args.learning_rate)
    net = [args.net, args.net]
    if args.algo == "sac":
        model = SAC("MlpPolicy", env, buffer_size=300_000, batch_size=256, learning_starts=args.learning_starts, gamma=args.gamma,
                    policy_kwargs=dict(net_arch=net), **kwargs)
    elif args.algo == "td3":
        model = TD3("MlpPolicy", env, buffer_size=300_000, batch_size=256, learning_starts=args.learning_starts, gamma=args.gamma,
                    action_noise=NormalActionNoise(np.zeros(1), 0.1 * np.ones(1)), policy_kwargs=dict(net_arch=net), **kwargs)
    else:
        model = PPO("MlpPolicy", env, n_steps=1024, batch_size=256, gamma=args.gamma,
                    policy_kwargs=dict(net_arch=dict(pi=net, vf=net), log_std_init=-2.0), **kwargs)
    from fjm_agents.residual.residual_init import zero_last_layer

    zero_last_layer(model)  # the untrained policy is the base controller
    return model


class RunRefused(Exception):
    """A run that must not start (its folder is left exactly as it was); exit status 2."""


#: What a run writes in its folder besides its checkpoints (training_run.CHECKPOINT_DIR): a new run
#: refuses an --out holding any of them (without --overwrite).
RUN_FILES = ("args.json", "evaluations.npz", "best_model.zip", "final_model.zip", "base_return.json",
             "tb", "checkpoint.zip", "replay_buffer.pkl")


def _warn(message: str) -> None:
    print(f"train.py: warning: {message}", file=sys.stderr, flush=True)


def resume_arguments(saved: dict, args: Args, explicit: set[str]) -> tuple[Args, list[dict]]:
    """The arguments of a resumed run: the checkpoint's, with the given ones that may change.

    :param saved: the checkpoint's arguments.
    :param args: the command line's; only those in ``explicit`` were given, the others are defaults
        and are taken from the checkpoint.
    :returns: ``(arguments in effect, [{"argument", "old", "new"}, ...])``.
    :raises RunRefused: naming every given argument that differs and may not change.
    """
    fields = {f.name: f for f in dataclasses.fields(Args)}
    unknown = sorted(set(saved) - set(fields))
    if unknown:
        raise RunRefused(f"--resume: the checkpoint has arguments this train.py does not know: {', '.join(unknown)}")
    may_change = set(FREE_ON_RESUME) | {n for n in args.allow_change.split(",") if n}
    values, changes, refused = {}, [], []
    for name, f in fields.items():
        if name in SESSION_OPTIONS:
            values[name] = getattr(args, name)
            continue
        old = saved.get(name, f.default)  # an argument added after the checkpoint: it ran with the default
        # --out is where the run was found, whatever folder it was written in.
        new = getattr(args, name) if name in explicit or name == "out" else old
        if new == old:
            values[name] = old
        elif name in FIXED_ON_RESUME:
            refused.append(f"  {_flag(name)}: {old!r} in the checkpoint, {new!r} given (can never change: "
                           f"{FIXED_ON_RESUME[name]})")
        elif name in may_change:
            values[name] = new
            changes.append({"argument": name, "old": old, "new": new})
        else:
            refused.append(f"  {_flag(name)}: {old!r} in the checkpoint, {new!r} given")
    if refused:
        allowed = sorted(set(fields) - set(SESSION_OPTIONS) - set(FIXED_ON_RESUME) - set(FREE_ON_RESUME))
        raise RunRefused("--resume: these arguments differ from the checkpoint's:\n" + "\n".join(refused) +
                         "\nGive the checkpoint's values (or leave them out), or name those that may change with "
                         f"--allow-change (allowed: {', '.join(allowed)}; {', '.join(FREE_ON_RESUME)} may always "
                         f"change; {', '.join(FIXED_ON_RESUME)} never).")
    resumed = Args(**values)
    check_combination(resumed, set(fields), _refuse)
    return resumed, changes


def _refuse(message: str) -> None:
    raise RunRefused(f"--resume: {message}")


def _resume_seed(args: Args, step: int) -> int:
    """A seed for the session resumed at ``step``: a new random stream, not the run's first one again."""
    return int(np.random.SeedSequence([args.seed, step]).generate_state(1)[0])


def _load_checkpoint(ckpt, algo, env, args: Args):
    """The checkpoint's model with its replay buffer, both checked against ``state.json``."""
    from fjm_agents.residual.training_run import stored_transitions

    try:
        model = algo.load(ckpt.model_path, env=env, device=args.device)
    except (ValueError, KeyError, AttributeError, RuntimeError) as exc:
        raise RunRefused(f"--resume: {ckpt.model_path} cannot be loaded as {args.algo} with these arguments: {exc}") from exc
    if model.num_timesteps != ckpt.step:
        raise RunRefused(f"--resume: {ckpt.model_path} is at step {model.num_timesteps}, its state.json at {ckpt.step}")
    recorded = ckpt.state.get("replay_buffer")
    if getattr(model, "replay_buffer", None) is not None:
        if ckpt.buffer_path is None or recorded is None:
            raise RunRefused(f"--resume: {ckpt.path} has no replay buffer; {args.algo} needs one")
        model.load_replay_buffer(ckpt.buffer_path)
        held = stored_transitions(model.replay_buffer)
        if held != recorded["transitions"]:
            raise RunRefused(f"--resume: {ckpt.buffer_path} holds {held} transitions, state.json records "
                             f"{recorded['transitions']}")
        expected = min(ckpt.step, recorded["capacity"])
        if held != expected:  # every agent step stores one transition, up to the capacity
            _warn(f"the replay buffer holds {held} transitions but the checkpoint is at step {ckpt.step}: "
                  f"{expected - held} transitions are lost")
    # Apply the arguments allowed to change (the others equal the checkpoint's by construction).
    model.learning_rate = args.learning_rate
    model._setup_lr_schedule()  # SB3 sets each optimiser's rate from lr_schedule at every update
    model.gamma = args.gamma
    if getattr(model, "rollout_buffer", None) is not None:
        model.rollout_buffer.gamma = args.gamma
    if hasattr(model, "learning_starts"):
        model.learning_starts = args.learning_starts
    model.tensorboard_log = str(Path(args.out) / "tb")
    model.set_random_seed(_resume_seed(args, ckpt.step))
    return model


def _resumed_history(out: Path, ckpt, algo, eval_env, saved: Args, args: Args):
    """Evaluation history and best score of a resumed run; says what is dropped or lost."""
    from stable_baselines3.common.evaluation import evaluate_policy

    from fjm_agents.residual.training_run import EvaluationHistory, read_record

    history = EvaluationHistory.from_state(ckpt.state["evaluations"])
    on_disk = EvaluationHistory.load_npz(out / "evaluations.npz")
    if on_disk is not None and len(on_disk.timesteps) > len(history.timesteps):
        later = on_disk.timesteps[len(history.timesteps):]
        _warn(f"evaluations.npz has evaluations at steps {later} made after the checkpoint (step {ckpt.step}); "
              f"they are dropped, and those steps are trained and evaluated again")
    best = ckpt.state.get("best")
    record = read_record(out / "best_model.zip") if (out / "best_model.zip").exists() else None
    if record is not None:
        if record["step"] > ckpt.step:
            _warn(f"best_model.zip (step {record['step']}, validation return {record['mean_reward']:.1f}) comes from "
                  f"after the checkpoint; it stays the best model so far")
        best = {"step": record["step"], "mean_reward": record["mean_reward"]}
    elif best is not None:
        _warn(f"best_model.zip is missing or unreadable: the best model so far (step {best['step']}, validation return "
              f"{best['mean_reward']:.1f}) is lost; the next evaluation is the first candidate")
        best = None
    if best is not None and env_kwargs(saved) != env_kwargs(args):
        # The validation episodes changed: score the best model on them, so "best" compares like with like.
        eval_env.seed(VALIDATION_SEEDS[0])
        mean, _ = evaluate_policy(algo.load(out / "best_model.zip", device=args.device), eval_env,
                                  n_eval_episodes=len(VALIDATION_SEEDS), deterministic=True)
        _warn(f"the validation environment changed: best_model.zip (step {best['step']}) scores {mean:.1f} on it "
              f"(was {best['mean_reward']:.1f}); the earlier evaluations in evaluations.npz used the old one")
        best = {"step": best["step"], "mean_reward": float(mean)}
    return history, best


def main(argv: list[str] | None = None) -> int:
    """Run ``fjm-train`` (``python train.py``) with command-line arguments ``argv``; returns the exit status."""
    parser = _parser()
    args, explicit = parse_args_given(argv)
    require_extras(parser, [("train", module) for module in TRAIN_MODULES])  # before anything is written
    try:
        return _train(args, explicit)
    except RunRefused as exc:
        print(f"train.py: error: {exc}", file=sys.stderr)
        return 2


def _train(args: Args, explicit: set[str]) -> int:
    import torch
    from stable_baselines3 import PPO, SAC, TD3
    from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor

    from fjm_agents.residual.training_run import (
        CHECKPOINT_DIR, EvaluationHistory, RunCallback, find_checkpoint, remove_stale_temporaries, save_model,
        write_json,
    )

    # 1. Decide, reading only: nothing in --out is written or deleted before the run can start.
    out = Path(args.out)
    ckpt, notes, changes, saved = None, [], [], None
    existing = [name for name in (RUN_FILES[0], CHECKPOINT_DIR, *RUN_FILES[1:]) if (out / name).exists()]
    if args.resume:
        ckpt, notes = find_checkpoint(out)
        if ckpt is None:
            why = "; ".join(notes) if notes else f"no checkpoint in {out / CHECKPOINT_DIR}"
            if (out / "checkpoint.zip").exists():
                why += (f"; {out / 'checkpoint.zip'} was written by an earlier train.py, whose replay buffer cannot be "
                        f"checked against it: start a new run (--overwrite) or use another --out")
            raise RunRefused(f"--resume: {why}")
        args, changes = resume_arguments(ckpt.state["args"], args, explicit)
        saved = dataclasses.replace(Args(), **ckpt.state["args"])
        if ckpt.step >= args.timesteps:
            print(f"already trained {ckpt.step} >= {args.timesteps} steps (checkpoint {ckpt.path})")
            return 0
    elif existing and not args.overwrite:
        raise RunRefused(f"--out {out} already holds a run ({', '.join(existing)}): continue it with --resume, "
                         f"replace it with --overwrite, or choose another --out")
    torch.set_num_threads(args.threads)
    try:
        env = VecMonitor(DummyVecEnv([make_env(args, args.seed * 1000 + i, "zero" if i < args.zero_start_envs else None,
                                               i >= args.n_envs - args.clean_envs) for i in range(args.n_envs)]))
        eval_env = VecMonitor(DummyVecEnv([make_env(args, s) for s in VALIDATION_SEEDS]))
    except (ValueError, TypeError) as exc:
        raise RunRefused(f"FJMResidual-v0 rejects these arguments: {exc}") from exc
    algo = {"sac": SAC, "td3": TD3, "ppo": PPO}[args.algo]
    if ckpt is not None:
        model = _load_checkpoint(ckpt, algo, env, args)
        history, best = _resumed_history(out, ckpt, algo, eval_env, saved, args)
        changes = ckpt.state.get("changes", []) + [{"step": ckpt.step, **c} for c in changes]
    else:
        model = build_model(args, env, str(out / "tb"))
        history, best = EvaluationHistory(), None

    # 2. The run starts: from here on its folder is written.
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RunRefused(f"--out {out} cannot be created: {exc}") from exc
    if not args.resume:
        for name in existing:  # --overwrite
            path = out / name
            shutil.rmtree(path) if path.is_dir() else path.unlink()
    for path in remove_stale_temporaries(out):
        _warn(f"removed {path}, left incomplete by a session that was killed while writing it")
    for note in notes:
        _warn(note)
    if ckpt is not None:
        history.save_npz(out / "evaluations.npz")
        print(f"resuming from step {ckpt.step} ({ckpt.path})" +
              "".join(f"; {c['argument']}: {c['old']!r} -> {c['new']!r}" for c in changes if c["step"] == ckpt.step))
    write_json(out / "args.json", dataclasses.asdict(args))
    run = RunCallback(out, eval_env, VALIDATION_SEEDS[0], len(VALIDATION_SEEDS), args.eval_every, args.checkpoint_every,
                      history, best, {"args": dataclasses.asdict(args), "changes": changes},
                      untrained_label=f"the {args.base} base alone" if args.base != "none" else "zero torque")
    try:
        model.learn(args.timesteps - model.num_timesteps, callback=run, progress_bar=True,
                    reset_num_timesteps=ckpt is None, tb_log_name=args.algo)
    except KeyboardInterrupt:
        last = run.last_checkpoint or ckpt
        print(f"\ninterrupted again at step {model.num_timesteps}: stopped without saving; the last checkpoint is "
              f"{last.path if last else 'none'}", file=sys.stderr)
        return 128 + signal.SIGINT
    except BaseException:
        last = run.last_checkpoint or ckpt
        print(f"train.py: training failed at step {model.num_timesteps}; nothing after the last checkpoint "
              f"({last.path if last else 'none'}) is saved", file=sys.stderr)
        raise
    finally:
        run.restore_signals()
        if getattr(model, "_logger", None) is not None:
            model.logger.close()  # flushes TensorBoard's event file, however short the run
    elapsed = time.perf_counter() - run.t0
    best_text = (f"best model: {out / 'best_model.zip'} (step {run.best['step']}, validation return "
                 f"{run.best['mean_reward']:.1f})" if run.best and (out / "best_model.zip").exists() else "no best model")
    if run.stopped_by is not None:
        print(f"interrupted at step {run.last_checkpoint.step}: saved checkpoint {run.last_checkpoint.path}; {best_text}")
        return 128 + run.stopped_by
    save_model(model, out / "final_model.zip", {"step": int(model.num_timesteps), "args": dataclasses.asdict(args)})
    print(f"trained to step {model.num_timesteps} in {elapsed:.0f} s ({run.session_rate():.0f} agent steps/s in this "
          f"session); {best_text}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
