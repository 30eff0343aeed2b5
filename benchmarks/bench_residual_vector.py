"""Agent steps per second of FJMResidual-v0's native vector env, and what one control step costs.

    python benchmarks/bench_residual_vector.py [--envs 64] [--steps 200] [--repeats 7]

``FJMResidualVectorEnv`` (``gym.make_vec("FJMResidual-v0", vectorization_mode="vector_entry_point")``,
``action_every`` 10: an agent step is 10 control steps at 10 kHz) with ``--envs`` copies, on one core
(``parallel=False``) and on all cores (``parallel=True``, numba ``prange`` over the copies), zero and
uniform random residuals in [-1, 1]. Two timings of each: ``step()`` as a learner calls it, and the
compiled agent step alone (``FJMResidualVectorEnv._agent_steps``, without ``step``'s Python part:
the action checks, the info dict, the autoresets), also as nanoseconds per control step of one copy,
by the wall clock and by the process's CPU time. Each run starts from the same reset; the variants
alternate ``--repeats`` times and the medians are printed, with the load average. ``parallel=True``
is far slower when other work keeps the cores busy (GNU OpenMP spin-waits): compare it on an idle
machine only.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import gymnasium as gym
import numpy as np

import fjm_gym  # noqa: F401  (registers the envs)
from fjm_agents.controllers.records import RESIDUAL_VECTOR_INFO_DTYPE


def _step_rate(envs, actions) -> tuple[float, float]:
    """Agent steps per second of ``envs.step`` over the rows of ``actions``, by the wall clock
    and by this process's CPU time."""
    envs.reset(seed=0)
    wall, cpu = time.perf_counter(), time.process_time()
    for a in actions:
        envs.step(a)
    steps = actions.shape[0] * actions.shape[1]
    return steps / (time.perf_counter() - wall), steps / (time.process_time() - cpu)


def _kernel_rate(envs, actions) -> tuple[float, float]:
    """Agent steps per second of the compiled agent step alone (no copy is reset in between),
    by the wall clock and by CPU time."""
    envs.reset(seed=0)
    n = envs.num_envs
    skip = np.zeros(n, dtype=bool)
    obs = np.empty(envs.observation_space.shape, dtype=np.float32)
    rew, info = np.empty(n), np.empty(n, RESIDUAL_VECTOR_INFO_DTYPE)
    terminated, truncated = np.empty(n, dtype=bool), np.empty(n, dtype=bool)
    rows = [np.ascontiguousarray(a[:, 0], dtype=np.float64) for a in actions]
    wall, cpu = time.perf_counter(), time.process_time()
    for a in rows:
        envs._agent_steps(a, skip, obs, rew, info, terminated, truncated)
    steps = actions.shape[0] * n
    return steps / (time.perf_counter() - wall), steps / (time.process_time() - cpu)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", type=int, default=64, help="copies")
    parser.add_argument("--steps", type=int, default=200, help="vector steps per timed run")
    parser.add_argument("--repeats", type=int, default=7, help="alternating runs of each variant (medians printed)")
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    actions = {"zero": np.zeros((args.steps, args.envs, 1), np.float32),
               "random": rng.uniform(-1, 1, (args.steps, args.envs, 1)).astype(np.float32)}
    envs = {parallel: gym.make_vec("FJMResidual-v0", num_envs=args.envs, vectorization_mode="vector_entry_point",
                                   parallel=parallel) for parallel in (False, True)}
    every = envs[False].action_every
    for env in envs.values():  # compile (or load) and warm up
        _step_rate(env, actions["random"][:20])
        _kernel_rate(env, actions["random"][:20])
    variants = [(parallel, name, what) for parallel in envs for name in actions for what in ("step()", "kernel")]
    rates: dict[tuple, list[tuple[float, float]]] = {v: [] for v in variants}
    print(f"load average before: {os.getloadavg()}", flush=True)
    for _ in range(args.repeats):
        for parallel, name, what in variants:
            timer = _step_rate if what == "step()" else _kernel_rate
            rates[parallel, name, what].append(timer(envs[parallel], actions[name]))
    print(f"load average after:  {os.getloadavg()}")
    print(f"FJMResidual-v0 vector env, {args.envs} copies, action_every {every}, {args.steps} vector steps per run, "
          f"median of {args.repeats} (min-max); by the wall clock, and by this process's CPU time (which other jobs "
          f"do not inflate; with parallel=True the sum over its threads, spin-waiting included)")
    for parallel, name, what in variants:
        wall = [w for w, _ in rates[parallel, name, what]]
        cpu = statistics.median(c for _, c in rates[parallel, name, what])
        median = statistics.median(wall)
        print(f"  parallel={parallel!s:5} {name:6s} residual, {what:6s}: {median / 1e3:6.0f} k agent steps/s "
              f"({1e9 / (median * every):5.0f} ns per control step; {min(wall) / 1e3:.0f}-{max(wall) / 1e3:.0f} k); "
              f"CPU: {cpu / 1e3:5.0f} k/s ({1e9 / (cpu * every):5.0f} ns)")
    for env in envs.values():
        env.close()


if __name__ == "__main__":
    main()
