"""Train a residual policy on FJMResidual-v0 with stable-baselines3 (CleanRL-style script).

    python train.py --seed 1 --out runs/residual-seed1

The untrained policy is exactly the base controller (the actor's last layer starts at zero).
TensorBoard logs, periodic evaluation on validation seeds (best model kept), atomic checkpoints,
save on Ctrl-C, and ``--resume`` to continue a run where it stopped.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

import fjm_gym  # noqa: F401  (registers the envs)
from agents.heldout import TRAIN_ENV, VALIDATION_SEEDS


@dataclass
class Args:
    algo: str = "sac"  # RL algorithm: sac, td3 or ppo
    timesteps: int = 150_000  # total agent steps to train (across all envs)
    seed: int = 1  # seed of the networks, the envs and the replay sampling
    scenario: str = TRAIN_ENV["scenario"]  # FJM-v0 scenario trained on
    base: str = "rbcfc"  # base controller: rbcfc, cbc, afcfc or none (learning from scratch)
    residual: str = "alpha1"  # where the residual enters: alpha1 (velocity) or torque
    action_every: int = 10  # control steps per agent step (10 = 1 kHz)
    episode_seconds: float = 2.0  # length of a training episode (s)
    start: str = "snapshot"  # episode start: snapshot (random time of a base-only run) or zero
    n_envs: int = 2  # parallel training envs (DummyVecEnv)
    chatter_weight: float = 3.0  # reward penalty on (a - a_prev)^2 (FJMResidual-v0's default)
    noise_std: float = 0.0  # measurement noise (rad, rad/s) on all four states during training
    effort_weight: float = 0.01  # reward penalty on a^2 (FJMResidual-v0's default)
    learning_rate: float = 3e-4  # optimiser step size
    learning_starts: int = 2_000  # SAC/TD3: random-free warm-up steps before the first gradient step
    gamma: float = 0.99  # discount per agent step (0.99: a horizon of ~0.1 s at 1 kHz)
    net: int = 64  # width of the two hidden layers of actor and critic
    eval_every: int = 20_000  # agent steps between validation evaluations
    checkpoint_every: int = 20_000  # agent steps between checkpoints
    out: str = "runs/residual"  # output folder: checkpoints, best model, TensorBoard logs
    resume: bool = False  # continue from out/checkpoint.zip (and its replay buffer)
    device: str = "cpu"  # torch device
    threads: int = 1  # torch CPU threads


def parse_args(argv: list[str] | None = None) -> Args:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    helps = _field_help()
    for f in dataclasses.fields(Args):
        kind = type(f.default)
        if kind is bool:
            parser.add_argument(f"--{f.name.replace('_', '-')}", action="store_true", help=helps[f.name])
        else:
            parser.add_argument(f"--{f.name.replace('_', '-')}", type=kind, default=f.default,
                                help=f"{helps[f.name]} (default: {f.default})")
    args = Args(**vars(parser.parse_args(argv)))
    if args.algo not in ("sac", "td3", "ppo"):
        parser.error(f"--algo must be one of sac, td3, ppo; got {args.algo!r}")
    if args.base not in ("rbcfc", "cbc", "afcfc", "none"):
        parser.error(f"--base must be one of rbcfc, cbc, afcfc, none; got {args.base!r}")
    if args.base == "none":
        args.residual = "torque"  # from scratch there is no α1 to correct
        args.start = "zero"  # and no base-only run to take snapshots from
    if args.timesteps < 1 or args.n_envs < 1:
        parser.error("--timesteps and --n-envs must be >= 1")
    return args


def _field_help() -> dict[str, str]:
    """The comment after each field of Args is its --help line (one source of truth)."""
    import inspect

    helps = {}
    for line in inspect.getsource(Args).splitlines():
        if ":" in line and "#" in line:
            name = line.split(":")[0].strip()
            helps[name] = line.split("#", 1)[1].strip()
    return helps


def make_env(args: Args, seed: int):
    def thunk():
        env = gym.make(
            "FJMResidual-v0", scenario=args.scenario, base=args.base, residual=args.residual,
            action_every=args.action_every, start=args.start, chatter_weight=args.chatter_weight,
            effort_weight=args.effort_weight, noise_std=args.noise_std,
            max_episode_steps=int(round(args.episode_seconds / (1e-4 * args.action_every))),
        )
        env.reset(seed=seed)
        env.action_space.seed(seed)
        return env

    return thunk


def zero_last_actor_layer(model) -> None:
    """Make the untrained deterministic policy output exactly 0, i.e. the base controller."""
    policy = model.policy
    if hasattr(policy, "actor") and hasattr(policy.actor, "mu"):  # SAC: mu is Linear; TD3: Sequential(..., Tanh)
        mu = policy.actor.mu
        layers = [m for m in (mu.modules() if isinstance(mu, torch.nn.Sequential) else [mu]) if isinstance(m, torch.nn.Linear)]
        last = layers[-1]
        targets = [last]
        if hasattr(policy, "actor_target"):
            tmu = policy.actor_target.mu
            targets += [[m for m in tmu.modules() if isinstance(m, torch.nn.Linear)][-1]]
    else:  # PPO / A2C
        targets = [policy.action_net]
    with torch.no_grad():
        for layer in targets:
            layer.weight.zero_()
            layer.bias.zero_()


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
    zero_last_actor_layer(model)
    return model


def atomic_save(model, path: Path) -> None:
    """Write to a temporary file then rename, so a crash never leaves a half-written checkpoint."""
    tmp = path.with_suffix(".tmp.zip")
    model.save(tmp)
    os.replace(tmp, path)
    if hasattr(model, "replay_buffer") and model.replay_buffer is not None:
        buf = path.with_name("replay_buffer.pkl")
        tmp_buf = path.with_name("replay_buffer.tmp.pkl")
        model.save_replay_buffer(tmp_buf)
        os.replace(tmp_buf, buf)


def main(argv: list[str] | None = None) -> int:
    from stable_baselines3 import PPO, SAC, TD3
    from stable_baselines3.common.callbacks import BaseCallback, CallbackList, EvalCallback
    from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor

    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    ckpt = out / "checkpoint.zip"
    (out / "args.json").write_text(json.dumps(dataclasses.asdict(args), indent=2))

    env = VecMonitor(DummyVecEnv([make_env(args, args.seed * 1000 + i) for i in range(args.n_envs)]))
    eval_env = VecMonitor(DummyVecEnv([make_env(args, s) for s in VALIDATION_SEEDS]))
    algo = {"sac": SAC, "td3": TD3, "ppo": PPO}[args.algo]
    if args.resume:
        if not ckpt.exists():
            print(f"--resume: no checkpoint at {ckpt}", file=sys.stderr)
            return 2
        model = algo.load(ckpt, env=env, device=args.device)
        buf = out / "replay_buffer.pkl"
        if hasattr(model, "load_replay_buffer") and buf.exists():
            model.load_replay_buffer(buf)
        print(f"resuming from step {model.num_timesteps}")
    else:
        model = build_model(args, env, str(out / "tb"))
    remaining = args.timesteps - model.num_timesteps
    if remaining <= 0:
        print(f"already trained {model.num_timesteps} >= {args.timesteps} steps")
        return 0

    class Checkpoint(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps % args.checkpoint_every < args.n_envs:
                atomic_save(self.model, ckpt)
            return True

    class Throughput(BaseCallback):
        def _on_training_start(self) -> None:
            self.t0, self.n0 = time.perf_counter(), self.num_timesteps

        def _on_step(self) -> bool:
            if self.num_timesteps % 5_000 < args.n_envs:
                rate = (self.num_timesteps - self.n0) / (time.perf_counter() - self.t0)
                self.logger.record("time/agent_steps_per_s", rate)
            return True

    class SeededEval(EvalCallback):
        """Evaluate on the same validation episodes every time, so "best" compares like with like."""

        def _on_step(self) -> bool:
            if self.eval_freq > 0 and self.n_calls % self.eval_freq == 0:
                self.eval_env.seed(VALIDATION_SEEDS[0])
            return super()._on_step()

    if not args.resume:
        from stable_baselines3.common.evaluation import evaluate_policy

        eval_env.seed(VALIDATION_SEEDS[0])
        base_return, _ = evaluate_policy(model, eval_env, n_eval_episodes=len(VALIDATION_SEEDS), deterministic=True)
        print(f"validation return of the untrained policy (= the {args.base} base alone): {base_return:.1f}")
        (out / "base_return.json").write_text(json.dumps({"validation_return": float(base_return)}))
    evaluation = SeededEval(eval_env, n_eval_episodes=len(VALIDATION_SEEDS), eval_freq=max(args.eval_every // args.n_envs, 1),
                              best_model_save_path=str(out), log_path=str(out), deterministic=True, verbose=0)
    t0 = time.perf_counter()
    try:
        model.learn(remaining, callback=CallbackList([Checkpoint(), Throughput(), evaluation]), progress_bar=True,
                    reset_num_timesteps=not args.resume, tb_log_name=args.algo)
    except KeyboardInterrupt:
        print(f"\ninterrupted at step {model.num_timesteps}: saving {ckpt}")
    finally:
        atomic_save(model, ckpt)
    elapsed = time.perf_counter() - t0
    model.save(out / "final_model.zip")
    print(f"trained to step {model.num_timesteps} in {elapsed:.0f} s "
          f"({(model.num_timesteps) / max(elapsed, 1e-9):.0f} agent steps/s); best model: {out / 'best_model.zip'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
