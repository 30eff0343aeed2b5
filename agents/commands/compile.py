"""``fjm-compile``: compile the kernels a set of features needs, ahead of their first use.

numba compiles each kernel at its first call and caches it on disk (:mod:`fjm_gym._cache`), so a
new machine, a new version or an edited source makes the next first call wait. This command makes
those first calls now, each on a tiny run (a step, a reset, two control steps), with a progress
bar, so that the work you start next begins at once::

    fjm-compile                                   # everything, for every registered controller
    fjm-compile --features fjm                    # FJM-v0 and its vector env only
    fjm-compile --features controllers residual --controllers rbcfc
    python -m fjm_agents.commands.compile --list           # the tasks, without running them

It compiles into the cache the process would use (``FJM_GYM_CACHE_DIR`` if set). A task whose
kernels are cached already takes a fraction of a second.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from fjm_agents.controllers.registry import controller_names

__all__ = ["FEATURES", "Task", "tasks", "compile_tasks", "main"]

#: What can be compiled ahead: FJM-v0 (and its vector env), the controllers (predict, simulate,
#: run_batch), FJMResidual-v0 on each controller (and its vector env), the vector envs on all cores.
FEATURES = ("fjm", "controllers", "residual", "parallel")


@dataclass(frozen=True)
class Task:
    """One tiny run that compiles what a feature needs: ``run()`` does it, ``name`` says what."""

    name: str
    run: Callable[[], None]


def _fjm() -> None:
    import gymnasium as gym

    env = gym.make("fjm_gym:FJM-v0")
    env.reset(seed=0)
    env.step(np.zeros(1, np.float32))


def _fjm_vector(parallel: bool) -> Callable[[], None]:
    def run() -> None:
        from fjm_gym.vector_env import FJMVectorEnv

        env = FJMVectorEnv(num_envs=2, parallel=parallel)
        env.reset(seed=0)
        env.step(np.zeros((2, 1), np.float32))
    return run


def _controller(kind: str) -> Callable[[], None]:
    def run() -> None:
        import gymnasium as gym

        from fjm_agents.controllers import make_policy
        from fjm_agents.runners.batch import Episode, run_batch
        from fjm_agents.runners.closed_loop import simulate

        env = gym.make("fjm_gym:FJM-v0")
        policy = make_policy(kind, env)  # its sampling check runs its predict kernel
        obs, _ = env.reset(seed=0)
        policy.predict(obs)
        simulate(policy, env, seed=0, n_steps=2)
        run_batch([Episode(controller=kind)], n_steps=2, workers=1)
    return run


def _residual(kind: str, vector: bool, parallel: bool = False) -> Callable[[], None]:
    def run() -> None:
        import gymnasium as gym

        if vector:
            from fjm_agents.residual.residual_vector_env import FJMResidualVectorEnv

            env = FJMResidualVectorEnv(num_envs=2, parallel=parallel, base=kind)
            env.reset(seed=0)
            env.step(np.zeros((2, 1), np.float32))
        else:
            env = gym.make("fjm_gym:FJMResidual-v0", base=kind)
            env.reset(seed=0)
            env.step(np.zeros(1, np.float32))
    return run


def tasks(features: Sequence[str] = FEATURES, controllers: Sequence[str] | None = None) -> list[Task]:
    """The tiny runs that compile ``features`` (a subset of :data:`FEATURES`) for ``controllers``
    (registered names, :func:`fjm_agents.controllers.registry.controller_names`; None: all), in the order a first use would compile them."""
    controllers = controller_names() if controllers is None else controllers
    for name, values, allowed in (("features", features, FEATURES), ("controllers", controllers, controller_names())):
        unknown = [v for v in values if v not in allowed]
        if unknown:
            raise ValueError(f"{name} must be among {list(allowed)}, got {unknown}")
    found = []
    if "fjm" in features:
        found += [Task("FJM-v0", _fjm), Task("FJM-v0 vector env", _fjm_vector(False))]
    if "controllers" in features:
        found += [Task(f"{kind}: predict, simulate, run_batch", _controller(kind)) for kind in controllers]
    if "residual" in features:
        for kind in controllers:
            found += [Task(f"FJMResidual-v0 on {kind}", _residual(kind, False)),
                      Task(f"FJMResidual-v0 vector env on {kind}", _residual(kind, True))]
    if "parallel" in features:
        found.append(Task("FJM-v0 vector env, all cores", _fjm_vector(True)))
        found += [Task(f"FJMResidual-v0 vector env on {kind}, all cores", _residual(kind, True, True))
                  for kind in controllers]
    return found


def compile_tasks(todo: Sequence[Task], progress: bool = True) -> tuple[float, int]:
    """Run ``todo`` one after another with a progress bar (tqdm on stderr); returns the seconds
    taken and the number of kernels compiled (0: all were cached)."""
    from tqdm import tqdm

    from fjm_gym._feedback import quiet

    start = time.perf_counter()
    with quiet() as observer:
        before = len(observer.log)
        bar = tqdm(todo, desc="fjm-compile", unit="task", file=sys.stderr, disable=not progress)
        for task in bar:
            bar.set_postfix_str(task.name)
            task.run()
        compiled = sum(1 + within for _, _, within in observer.log[before:])
    return time.perf_counter() - start, compiled


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="fjm-compile", description=__doc__.splitlines()[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter,
                                     epilog="\n".join(__doc__.splitlines()[2:]))
    parser.add_argument("--features", nargs="+", choices=FEATURES, default=list(FEATURES), metavar="FEATURE",
                        help=f"what to compile, among {', '.join(FEATURES)} (default: all)")
    parser.add_argument("--controllers", nargs="+", choices=controller_names(), default=list(controller_names()),
                        metavar="NAME", help=f"for which controllers, among {', '.join(controller_names())} (default: all)")
    parser.add_argument("--list", action="store_true", help="print the tasks and exit")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    return parser


def main(argv: Sequence[str] | None = None) -> None:
    args = _parser().parse_args(argv)
    todo = tasks(args.features, args.controllers)
    if args.list:
        for task in todo:
            print(task.name)
        return
    seconds, compiled = compile_tasks(todo, progress=not args.no_progress)
    what = f"compiled {compiled} kernels" if compiled else "every kernel was cached already"
    print(f"fjm-compile: {len(todo)} tasks in {seconds:.1f} s; {what}")


if __name__ == "__main__":
    main()
