"""Wall time of PPO (stable-baselines3) on FJMResidual-v0 with 64 envs: DummyVecEnv against the native vector env.

    python benchmarks/bench_ppo_vector.py [--timesteps 65536] [--envs 64] [--batch-size 256] [--n-epochs 10]

The same PPO (``MlpPolicy``, SB3's defaults but ``n_steps=64`` so that a rollout of 64 envs is
4096 agent steps, and ``batch_size=256``; ``torch.set_num_threads(1)``, CPU) learns for the same
number of agent steps on

* ``DummyVecEnv`` of ``gym.make("FJMResidual-v0")`` envs (one Python ``step`` per env), and
* :class:`fjm_agents.residual.sb3_vec_env.SB3VecEnv` of the native vector env
  (``gym.make_vec("FJMResidual-v0", vectorization_mode="vector_entry_point")``, one compiled
  call per step of all envs),

from the same seed (the two learn the same weights: ``tests/test_residual_vector_env.py``). The
two runs alternate ``--repeats`` times; printed: the median wall time and CPU time of each (the
CPU time of this process, which other jobs on the machine do not inflate), the part of the
wall time spent in the env's ``step`` (timed around ``VecEnv.step_wait``) and in PPO's gradient
updates (``PPO.train``), and the ratios. With SB3's 10 epochs of minibatches of 256 the updates
take most of the time, which bounds the speed-up; ``--batch-size 1024 --n-epochs 4`` (fewer,
larger minibatches, as PPO with many envs is often run) leaves more of it to the env. Takes
about two minutes with the defaults on this 2-core machine.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import gymnasium as gym
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv

import fjm_gym  # noqa: F401  (registers the envs)
from fjm_agents.residual.sb3_vec_env import SB3VecEnv

KINDS = ("DummyVecEnv", "SB3VecEnv(native)")


def make(kind: str, n: int):
    if kind == "DummyVecEnv":
        return DummyVecEnv([lambda: gym.make("FJMResidual-v0") for _ in range(n)])
    return SB3VecEnv(gym.make_vec("FJMResidual-v0", num_envs=n, vectorization_mode="vector_entry_point"))


def _timed(method, spent: list[float]):
    """``method`` that adds its wall time to ``spent[0]``."""
    def timed(*args, **kwargs):
        start = time.perf_counter()
        result = method(*args, **kwargs)
        spent[0] += time.perf_counter() - start
        return result
    return timed


def train(kind: str, n: int, timesteps: int, batch_size: int, n_epochs: int) -> dict[str, float]:
    """Wall and CPU time of one ``learn``, and the wall time of its env steps and of its updates (s)."""
    venv = make(kind, n)
    env_time, update_time = [0.0], [0.0]
    venv.step_wait = _timed(venv.step_wait, env_time)
    model = PPO("MlpPolicy", venv, n_steps=64, batch_size=batch_size, n_epochs=n_epochs, seed=0, device="cpu")
    model.train = _timed(model.train, update_time)
    wall, cpu = time.perf_counter(), time.process_time()
    model.learn(total_timesteps=timesteps)
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    venv.close()
    return {"wall": wall, "cpu": cpu, "env": env_time[0], "updates": update_time[0]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--timesteps", type=int, default=65_536, help="agent steps of each learn()")
    parser.add_argument("--envs", type=int, default=64, help="envs (copies)")
    parser.add_argument("--batch-size", type=int, default=256, help="PPO's minibatch size")
    parser.add_argument("--n-epochs", type=int, default=10, help="PPO's epochs per rollout")
    parser.add_argument("--repeats", type=int, default=3, help="alternating runs of each (the median is printed)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    hyper = (args.batch_size, args.n_epochs)
    for kind in KINDS:  # warm-up: both envs' compiled kernels compiled or loaded, torch initialised
        train(kind, args.envs, 4 * args.envs * 64, *hyper)
    print(f"load average before: {os.getloadavg()}")
    runs: dict[str, list[dict[str, float]]] = {k: [] for k in KINDS}
    for _ in range(args.repeats):
        for kind in KINDS:
            runs[kind].append(train(kind, args.envs, args.timesteps, *hyper))
    print(f"load average after:  {os.getloadavg()}")
    print(f"PPO MlpPolicy, FJMResidual-v0, {args.envs} envs, n_steps 64, batch_size {args.batch_size}, n_epochs "
          f"{args.n_epochs}, {args.timesteps} agent steps, torch 1 thread; median of {args.repeats}")
    medians = {kind: {key: statistics.median(r[key] for r in runs[kind]) for key in runs[kind][0]} for kind in KINDS}
    for kind in KINDS:
        m = medians[kind]
        print(f"  {kind:18s}: {m['wall']:7.2f} s wall ({args.timesteps / m['wall']:6.0f} agent steps/s), "
              f"{m['cpu']:7.2f} s CPU; of the wall time env steps {m['env']:6.2f} s, updates {m['updates']:6.2f} s")
    for key in ("wall", "cpu"):
        print(f"  speed-up of the {key} time: {medians[KINDS[0]][key] / medians[KINDS[1]][key]:.2f} x "
              f"(runs: {[round(r[key], 2) for r in runs[KINDS[0]]]} vs {[round(r[key], 2) for r in runs[KINDS[1]]]})")


if __name__ == "__main__":
    main()
