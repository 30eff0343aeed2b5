"""A train.py run on the *validation* episodes of the training distribution (never the held-out suite).

The validation seeds (:data:`fjm_agents.common.heldout.VALIDATION_SEEDS`) of the training scenario
(:data:`fjm_agents.common.heldout.TRAIN_ENV`), each also with 1 mrad / 1 mrad/s measurement noise (the level
``fjm-tune`` budgets the torque with), 10 s from t = 0 as ``fjm-benchmark`` runs its cases: RMS e1
and RMS torque after 2.4 s (over the agent steps that end after it) of the run's base controller
alone and of the learned policy on top of it, and their ratio. This is what design choices of the
learned controllers were made on; the held-out suite is for reporting only.

    python benchmarks/residual_validation.py runs/residual-ff-tuned-2Nm-seed1                 # its best_model.zip
    python benchmarks/residual_validation.py runs/x --model final_model.zip
    python benchmarks/residual_validation.py runs/x --feedforward 0.003   # no network: α1 += 0.003 s · ÿ_d
    python benchmarks/residual_validation.py runs/x --feedforward 0.003 --heldout   # report only: the held-out suite

``--heldout`` runs the held-out suite's cases instead (per case and their mean, as
``fjm-benchmark``), for reporting a design after it was chosen, e.g. the hand-made feed-forward,
which ``fjm-benchmark`` cannot run; never to choose one.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import fjm_gym  # noqa: E402,F401
from fjm_agents.common.heldout import HELDOUT_CASES, TRAIN_ENV, VALIDATION_SEEDS, case_env_kwargs  # noqa: E402
from fjm_agents.residual.residual_env import FJMResidualEnv  # noqa: E402

TRANSIENT_END = 2.4  # s, as fjm-benchmark
NOISE_STD = 1e-3


def run_env_kwargs(args: dict) -> dict:
    """FJMResidual-v0 keywords that shape what the agent does (not the reward) from a run's args.json."""
    kw = {"base": args["base"], "residual": args["residual"], "action_every": args["action_every"]}
    for key in ("residual_scale", "action_filter", "k1_scale_limit"):
        if args.get(key):
            kw[key] = args[key]
    if args.get("observation", "full") != "full":
        kw["observation"] = args["observation"]
    base_kwargs = json.loads(args.get("base_kwargs") or "{}")
    if base_kwargs:
        kw["base_kwargs"] = base_kwargs
    return kw


def evaluate(env_kwargs: dict, policy, noise_std: float, duration: float = 10.0, case: str | None = None
             ) -> tuple[float, float, int]:
    """Mean over the validation seeds (or the seeds of held-out ``case``) of (RMS e1, RMS torque)
    after the transient, and failures."""
    if case is None:
        seeds, scenario = VALIDATION_SEEDS, dict(TRAIN_ENV, noise_std=noise_std)
    else:
        seeds, scenario = HELDOUT_CASES[case][2], case_env_kwargs(case)
    envs = [FJMResidualEnv(**env_kwargs, **scenario) for _ in seeds]
    obs = np.stack([env.reset(seed=seed)[0] for env, seed in zip(envs, seeds)])
    n = int(round(duration / envs[0].dt))
    sums = np.zeros((len(envs), 3))
    failed = np.zeros(len(envs), dtype=bool)
    for k in range(n):
        actions = policy(obs)
        for i, env in enumerate(envs):
            if failed[i]:
                continue
            obs[i], _, failed[i], _, info = env.step(actions[i])
            if not failed[i] and (k + 1) * env.dt > TRANSIENT_END:
                sums[i] += (info["e1_rms"] ** 2 * env.action_every, info["torque_rms"] ** 2 * env.action_every,
                            env.action_every)
    ok = ~failed
    if not ok.any():
        return math.nan, math.nan, int(failed.sum())
    return (float(np.mean(np.sqrt(sums[ok, 0] / sums[ok, 2]))), float(np.mean(np.sqrt(sums[ok, 1] / sums[ok, 2]))),
            int(failed.sum()))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run", help="a train.py output folder (with args.json)")
    parser.add_argument("--model", default="best_model.zip", help="model file in the run folder (best_model.zip)")
    parser.add_argument("--heldout", action="store_true", help="report only: the held-out suite's cases")
    parser.add_argument("--feedforward", type=float, default=None, metavar="TAU",
                        help="instead of the model: the hand-made α1 residual TAU·ÿ_d (s), needs --residual alpha1")
    opts = parser.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    run = Path(opts.run)
    args = json.loads((run / "args.json").read_text())
    kw = run_env_kwargs(args)
    base_kw = {k: v for k, v in kw.items() if k in ("base", "base_kwargs", "action_every")}
    if opts.feedforward is not None:
        if kw["residual"] != "alpha1":
            parser.error("--feedforward needs a run with --residual alpha1")
        scale = FJMResidualEnv(**kw).residual_scale
        col = 2 if kw.get("observation") == "reference" else 6  # ÿ_d in the observation
        tau = opts.feedforward
        policy = lambda obs: np.clip(tau * obs[:, col:col + 1] / scale, -1, 1).astype(np.float32)  # noqa: E731
        what = f"feed-forward {tau:g} s · ÿ_d"
    else:
        from stable_baselines3 import PPO, SAC, TD3

        model = {"sac": SAC, "td3": TD3, "ppo": PPO}[args["algo"]].load(run / opts.model, device="cpu")
        policy = lambda obs: model.predict(obs, deterministic=True)[0]  # noqa: E731
        what = f"{run / opts.model}"
    zero = lambda obs: np.zeros((len(obs), 1), np.float32)  # noqa: E731
    if opts.heldout:
        print(f"held-out suite (report only), 10 s from t = 0, RMS after {TRANSIENT_END} s; {what}")
        means = []
        for case in HELDOUT_CASES:
            eb, ub, fb = evaluate(base_kw, zero, 0.0, case=case)
            el, ul, fl = evaluate(kw, policy, 0.0, case=case)
            means.append((eb, el, ub, ul))
            print(f"{case:20s} base {eb:.3g} rad, {ub:.3g} N·m | learned {el:.3g} rad, {ul:.3g} N·m, failures {fl} | "
                  f"ratio {el / eb:.3f}")
        eb, el, ub, ul = np.mean(means, axis=0)
        print(f"mean over the cases: base {eb:.3g} rad, {ub:.3g} N·m | learned {el:.3g} rad, {ul:.3g} N·m | "
              f"ratio {el / eb:.3f}, worst case {max(m[1] / m[0] for m in means):.3f}")
        return 0
    print(f"validation seeds {VALIDATION_SEEDS} of {TRAIN_ENV}, 10 s from t = 0, RMS after {TRANSIENT_END} s; {what}")
    ratios = []
    for noise in (0.0, NOISE_STD):
        eb, ub, fb = evaluate(base_kw, zero, noise)
        el, ul, fl = evaluate(kw, policy, noise)
        ratios.append(el / eb)
        print(f"noise {noise:g}: base RMS e1 {eb:.3g} rad, torque {ub:.3g} N·m, failures {fb} | learned RMS e1 {el:.3g} "
              f"rad, torque {ul:.3g} N·m, failures {fl} | RMS e1 ratio {el / eb:.3f}, torque ratio {ul / ub:.3f}")
    print(f"mean RMS e1 ratio over the two: {np.mean(ratios):.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
