"""Train a residual policy with SB3's SAC on FJMResidualTrain-v0, starting from the base
controller, and evaluate it against the base on the same episodes.

    python examples/train_residual_sac.py                # 30 000 agent steps
    python examples/train_residual_sac.py --quick        # 300 agent steps (CI: that it runs)

FJMResidualTrain-v0 is ``fjm-train``'s training configuration: the RBCFC base with a residual on
its virtual control α1, scenario ``randomized``, 2 s episodes starting at a random time of a
base-only run. ``ZeroLastLayerCallback`` zeroes the actor's output layer when training starts, so
the untrained policy's action is 0, the base controller alone: learning starts from the base,
not from a random policy worse than it. Until ``learning_starts`` steps SAC makes no gradient
step, so a run shorter than that evaluates exactly as the base. Needs the ``train`` extra.
"""

import argparse
from pathlib import Path

import numpy as np
import torch
from stable_baselines3 import SAC
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy

from fjm_agents.residual.residual_init import ZeroLastLayerCallback

parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
parser.add_argument("--quick", action="store_true", help="300 steps, 2 evaluation episodes (for CI)")
parser.add_argument("--timesteps", type=int, default=None, help="agent steps (default 30 000; --quick: 300)")
parser.add_argument("--seed", type=int, default=1)
parser.add_argument("--out", default="runs/examples/train_residual_sac", help="output folder")
args = parser.parse_args()
timesteps = args.timesteps or (300 if args.quick else 30_000)
n_eval = 2 if args.quick else 4
torch.set_num_threads(1)  # small networks: one torch thread is faster than two on two cores

env = make_vec_env("fjm_gym:FJMResidualTrain-v0", n_envs=2, seed=args.seed)
eval_env = make_vec_env("fjm_gym:FJMResidualTrain-v0", n_envs=1)


class BaseOnly:
    """The base controller alone: residual 0 (an SB3-style ``predict``)."""

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        return np.zeros((len(obs), 1), np.float32), None


def evaluate(policy) -> float:
    eval_env.seed(12345)  # the same episodes for every policy evaluated
    mean, _ = evaluate_policy(policy, eval_env, n_eval_episodes=n_eval, deterministic=True)
    return float(mean)


base = evaluate(BaseOnly())
model = SAC("MlpPolicy", env, learning_starts=100 if args.quick else 2_000, batch_size=256,
            policy_kwargs=dict(net_arch=[64, 64]), seed=args.seed)
callback = ZeroLastLayerCallback()
model.learn(timesteps, callback=callback)
trained = evaluate(model)
Path(args.out).mkdir(parents=True, exist_ok=True)
model.save(Path(args.out) / "model.zip")
print(f"started from the base (zero last layer): {callback.applied}")
print(f"base controller alone: mean return {base!r} per 2 s episode ({n_eval} episodes)")
print(f"base + SAC residual after {timesteps} steps: mean return {trained!r} (higher is better)")
