"""Wall-clock steps per second of the native vector envs on one core and on all cores.

    python benchmarks/bench_vector_parallel.py                     # this checkout
    python benchmarks/bench_vector_parallel.py --base /work/main   # and another checkout, side by side

FJM-v0's vector env at 1024 copies with ``parallel=False`` (one core) and ``parallel=True`` (numba
``prange`` over the copies): zero actions; uniform random actions in [-1, 1] (which make copies
diverge and reset: the compiled resets are included, about 6 episode ends per vector step); and
zero actions with the copies at random step indices in [0, 90 000) (as after long episodes that
ended at different times: each copy then reads another row of the shared time-only terms). Then
FJMResidual-v0's native vector env at 64 copies (zero residual), on one core and on all cores. 300 (200) vector steps per
measurement, the median of 3 in each run.

Each checkout runs in a subprocess of its own (``--base``: ``PYTHONPATH`` set to that folder only,
its own numba cache), the two alternately, ``--repeats`` times; the figures are the medians of
the runs. The load average is printed before and after: ``parallel=True`` is much slower when
other work keeps the cores busy (GNU OpenMP's threads spin while they wait), so quote figures of
an idle machine.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

COPIES = 1024
CASES = [f"FJM-v0 {COPIES} copies, parallel={parallel!s:5}, {actions} actions"
         for parallel in (False, True) for actions in ("zero", "random", "zero (spread k)")]
RESIDUAL_CASES = [f"FJMResidual-v0 64 copies, parallel={parallel!s:5}, zero residual" for parallel in (False, True)]


def _rate(envs, actions, repeats: int = 3) -> float:
    """Median steps (copies × vector steps) per second of ``repeats`` runs through ``actions``."""
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for a in actions:
            envs.step(a)
        rates.append(actions.shape[0] * actions.shape[1] / (time.perf_counter() - t0))
    return float(statistics.median(rates))


def _spread_steps(envs, rng) -> None:
    """Move every copy to a random step index (the state stays: an episode at another time).
    Reaches into the env's state, in the layout of the checkout measured."""
    k = rng.integers(0, 90_000, envs.num_envs)
    if hasattr(envs, "_copies"):
        envs._copies["k"] = k
    else:
        envs._k[:] = k


def worker() -> None:
    """Measure every case once in this process; print one JSON line per case."""
    import gymnasium as gym
    import numpy as np

    import fjm_gym  # noqa: F401  (registers the envs)

    rng = np.random.default_rng(0)
    random = rng.uniform(-1, 1, (300, COPIES, 1)).astype(np.float32)
    zero = np.zeros_like(random)
    for parallel in (False, True):
        envs = gym.make_vec("FJM-v0", num_envs=COPIES, vectorization_mode="vector_entry_point", parallel=parallel)
        envs = getattr(envs, "unwrapped", envs)
        envs.reset(seed=0)
        _rate(envs, random[:50], repeats=1)  # compile / load and warm up
        for name, actions in (("zero", zero), ("random", random), ("zero (spread k)", zero)):
            if name == "zero (spread k)":
                envs.reset(seed=0)
                _spread_steps(envs, rng)
            label = f"FJM-v0 {COPIES} copies, parallel={parallel!s:5}, {name} actions"
            print(json.dumps({"label": label, "rate": _rate(envs, actions)}), flush=True)
    residual = np.zeros((200, 64, 1), np.float32)
    for parallel, label in zip((False, True), RESIDUAL_CASES):
        envs = gym.make_vec("FJMResidual-v0", num_envs=64, vectorization_mode="vector_entry_point", parallel=parallel)
        envs.reset(seed=0)
        _rate(envs, residual[:20], repeats=1)
        print(json.dumps({"label": label, "rate": _rate(envs, residual)}), flush=True)


def run_side(root: Path | None) -> dict[str, float]:
    """One run of :func:`worker` in a subprocess, for this checkout (None) or the one at ``root``."""
    env = dict(os.environ)
    if root is not None:
        env["PYTHONPATH"] = str(root)
        env["FJM_GYM_CACHE_DIR"] = str(Path(env.get("FJM_GYM_CACHE_DIR", "/tmp")) / "bench_vector_parallel_base")
    out = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--worker"], env=env, check=True,
                         capture_output=True, text=True).stdout
    return {r["label"]: r["rate"] for r in map(json.loads, out.splitlines())}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--base", type=Path, default=None, help="another checkout to measure side by side")
    parser.add_argument("--repeats", type=int, default=3, help="alternating runs per checkout (medians)")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        worker()
        return
    sides: dict[str, Path | None] = {"this checkout": None}
    if args.base is not None:
        sides[f"base {args.base}"] = args.base.resolve()
    print(f"load average before: {os.getloadavg()}  ({os.cpu_count()} cores: above that the cores are shared)")
    start = time.perf_counter()
    runs: dict[str, list[dict[str, float]]] = {side: [] for side in sides}
    for _ in range(args.repeats):
        for side, root in sides.items():
            runs[side].append(run_side(root))
    print(f"load average after:  {os.getloadavg()}  ({time.perf_counter() - start:.0f} s)")
    print(f"wall clock, medians of {args.repeats} alternating runs (each the median of 3 measurements)")
    print(f"{'case':60s}" + "".join(f" | {side[:24]:>24s}" for side in sides))
    for label in (*CASES, *RESIDUAL_CASES):
        unit, scale = ("k agent steps/s", 1e3) if label in RESIDUAL_CASES else ("M steps/s", 1e6)
        line = f"{label:60s}"
        for side in sides:
            rates = [r[label] for r in runs[side] if label in r]
            line += f" | {statistics.median(rates) / scale:8.2f} {unit:>15s}" if rates else f" | {'—':>24s}"
        print(line)


if __name__ == "__main__":
    main()
