"""Classic versus learned control on the held-out suite (``fjm-benchmark``).

Evaluates RBCFC, CBC, AFCFC, RBCFC + the learned residual (every shipped training seed) and a
policy learned from scratch on every case of :data:`agents.heldout.HELDOUT_CASES` (10 s from
t = 0, deterministic policies, the cases' seeds), prints a table (RMS e1 and RMS torque from
2.4 s, steady max |e1| from 5 s, failures; mean ± std over training seeds) and a per-case table,
and writes plots, CSV and markdown into ``--out``.

The classic controllers run through :func:`agents.closed_loop.simulate`; the learned ones
through FJMResidual-v0 (all episodes of one model batched through one ``predict`` per agent
step). A residual policy that outputs zero gives exactly the RBCFC's trajectory; its metrics then
differ from the RBCFC row only by where the windows start (the residual path sums whole agent
steps, 1 ms, the classic path control steps).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import fjm_gym  # noqa: F401
from agents.heldout import HELDOUT_CASES, case_env_kwargs
from agents.metrics import PAPER_DEFINITIONS, tracking_metrics

POLICY_DIR = Path(__file__).resolve().parent / "policies"
TRANSIENT_END = PAPER_DEFINITIONS.mse_window[1]  # s: RMS values after this (Table 1's MSE window ends here)
STEADY_START = PAPER_DEFINITIONS.steady_start  # s: steady max |e1| from here on, as in Table 1


@dataclass
class EpisodeResult:
    rms_e1: float
    steady_max: float
    rms_torque: float
    failed: bool


def _metrics(t: np.ndarray, e1: np.ndarray, u: np.ndarray, tu: np.ndarray, failed: bool) -> EpisodeResult:
    if failed:
        return EpisodeResult(math.nan, math.nan, math.nan, True)
    m = tracking_metrics(t, e1)
    return EpisodeResult(rms_e1=m["rms_after"], steady_max=m["steady_max"],
                         rms_torque=float(np.sqrt(np.mean(u[tu > TRANSIENT_END] ** 2))), failed=False)


def evaluate_classic(name: str, duration: float = 10.0) -> dict[str, list[EpisodeResult]]:
    """Run a reference controller on every held-out case; ``{case: [result per seed]}``."""
    import gymnasium as gym

    from agents import make_policy
    from agents.closed_loop import simulate

    out = {}
    for case, (_, _, seeds) in HELDOUT_CASES.items():
        env = gym.make("FJM-v0", **case_env_kwargs(case))
        policy = make_policy(name, env)
        n = int(round(duration / env.unwrapped.dt))
        res = []
        for seed in seeds:
            tr = simulate(policy, env, seed=seed, n_steps=n)
            res.append(_metrics(tr.t, tr.e1, tr.u, tr.t[:-1], tr.diverged))
        out[case] = res
    return out


def evaluate_residual(model, base: str = "rbcfc", residual: str = "alpha1", duration: float = 10.0,
                      record_case: str | None = "paper") -> tuple[dict[str, list[EpisodeResult]], np.ndarray | None]:
    """Run an SB3 model on FJMResidual-v0 for every held-out case and seed, batched.

    Returns per-case results and, for ``record_case``, the e1 at the end of every agent step.
    """
    from fjm_gym.residual_env import FJMResidualEnv

    episodes = [(case, seed) for case, (_, _, seeds) in HELDOUT_CASES.items() for seed in seeds]
    envs = [FJMResidualEnv(base=base, residual=residual, **case_env_kwargs(case)) for case, _ in episodes]
    obs = np.stack([env.reset(seed=seed)[0] for env, (_, seed) in zip(envs, episodes)])
    n = int(round(duration / envs[0].dt))
    sum_e2 = np.zeros(len(envs))
    sum_u2 = np.zeros(len(envs))
    counts = np.zeros(len(envs))
    steady_max = np.zeros(len(envs))
    failed = np.zeros(len(envs), dtype=bool)
    rec = [i for i, (c, _) in enumerate(episodes) if c == record_case][:1]
    trace = np.full(n, np.nan) if rec else None
    for k in range(n):
        actions, _ = model.predict(obs, deterministic=True)
        t_end = (k + 1) * envs[0].dt
        for i, env in enumerate(envs):
            if failed[i]:
                continue
            o, _, terminated, _, info = env.step(actions[i])
            obs[i] = o
            if trace is not None and i == rec[0]:
                trace[k] = info["e1"]
            if terminated:
                failed[i] = True
                continue
            if t_end > TRANSIENT_END:
                sum_e2[i] += info["e1_rms"] ** 2 * env.action_every
                sum_u2[i] += info["torque_rms"] ** 2 * env.action_every
                counts[i] += env.action_every
            if t_end > STEADY_START:
                steady_max[i] = max(steady_max[i], info["e1_max"])
    out: dict[str, list[EpisodeResult]] = {case: [] for case in HELDOUT_CASES}
    for i, (case, _) in enumerate(episodes):
        if failed[i]:
            out[case].append(EpisodeResult(math.nan, math.nan, math.nan, True))
        else:
            out[case].append(EpisodeResult(float(np.sqrt(sum_e2[i] / counts[i])), float(steady_max[i]),
                                           float(np.sqrt(sum_u2[i] / counts[i])), False))
    return out, trace


def _suite_summary(per_case: dict[str, list[EpisodeResult]]) -> dict[str, float]:
    """Suite means: each case's mean over its seeds, then the mean over cases (failed episodes
    are left out of the means and counted in ``failures``)."""
    keys = ("rms_e1", "steady_max", "rms_torque")
    with _quiet_nan():  # a case whose every seed failed is NaN
        summary = {k: float(np.nanmean([np.nanmean([getattr(r, k) for r in rs]) for rs in per_case.values()]))
                   for k in keys}
    summary["failures"] = int(sum(r.failed for rs in per_case.values() for r in rs))
    return summary


def load_shipped(kind: str = "residual") -> list[tuple[str, object]]:
    """The committed policies of ``kind`` (``residual`` or ``scratch``) with their manifests."""
    from stable_baselines3 import PPO, SAC, TD3

    manifest_path = POLICY_DIR / "manifest.json"
    if not manifest_path.exists():
        return []
    manifest = json.loads(manifest_path.read_text())
    algos = {"sac": SAC, "td3": TD3, "ppo": PPO}
    out = []
    for entry in manifest["policies"]:
        if entry["kind"] == kind:
            out.append((entry["file"], algos[entry["algo"]].load(POLICY_DIR / entry["file"], device="cpu"), entry))
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default="benchmark_results", help="output folder (default: benchmark_results)")
    parser.add_argument("--duration", type=float, default=10.0, help="episode length in s (default: 10)")
    parser.add_argument("--no-learned", action="store_true", help="evaluate the classic controllers only")
    parser.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    args = parser.parse_args(argv)
    if args.duration <= STEADY_START:
        parser.error(f"--duration must exceed {STEADY_START} s (the steady stage starts there)")
    import torch
    from tqdm import tqdm

    torch.set_num_threads(1)
    t0 = time.perf_counter()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows: dict[str, list[dict[str, list[EpisodeResult]]]] = {}
    jobs = [("RBCFC", "classic", "rbcfc"), ("CBC", "classic", "cbc"), ("AFCFC", "classic", "afcfc")]
    if not args.no_learned:
        jobs += [("RBCFC + residual", "residual", m) for m in load_shipped("residual")]
        jobs += [("from scratch", "scratch", m) for m in load_shipped("scratch")]
    traces = {}
    for label, kind, what in tqdm(jobs, desc="held-out suite", unit="policy"):
        if kind == "classic":
            res = evaluate_classic(what, args.duration)
        else:
            _, model, entry = what
            res, trace = evaluate_residual(model, base=entry["base"], residual=entry["residual"], duration=args.duration)
            traces.setdefault(label, trace)
        rows.setdefault(label, []).append(res)

    def fmt(values: list[float]) -> str:
        values = [v for v in values if not math.isnan(v)]
        if not values:
            return "n/a"
        return f"{np.mean(values):.3g}" + (f" ± {np.std(values):.2g}" if len(values) > 1 else "")

    base_rms = _suite_summary(rows["RBCFC"][0])["rms_e1"]
    lines = ["| controller | runs | mean RMS e1 (rad), t ≥ 2.4 s | vs RBCFC | steady max abs e1 (rad), t ≥ 5 s | RMS torque (N·m), t ≥ 2.4 s | failures |",
             "|---|---|---|---|---|---|---|"]
    for label, results in rows.items():
        sums = [_suite_summary(r) for r in results]
        rms = [s["rms_e1"] for s in sums]
        lines.append(f"| {label} | {len(results)} | {fmt(rms)} | {fmt([v / base_rms for v in rms])} | "
                     f"{fmt([s['steady_max'] for s in sums])} | {fmt([s['rms_torque'] for s in sums])} | "
                     f"{sum(s['failures'] for s in sums)} |")
    table = "\n".join(lines)
    case_lines = ["| case | " + " | ".join(rows) + " |", "|---|" + "---|" * len(rows)]
    for case in HELDOUT_CASES:
        cells = []
        for label, results in rows.items():
            vals = [np.mean([r.rms_e1 for r in res[case]]) for res in results]
            cells.append(fmt(vals))
        case_lines.append(f"| {case} | " + " | ".join(cells) + " |")
    case_table = "\n".join(case_lines)
    print("\nHeld-out suite (" + ", ".join(HELDOUT_CASES) + f"), {args.duration:g} s episodes; "
          "mean ± std over training seeds where there are several:\n")
    print(table)
    print("\nRMS e1 (rad, t ≥ 2.4 s) per held-out case:\n")
    print(case_table)
    verdict = _residual_verdict(rows)
    if verdict:
        print("\n" + verdict)
        case_table += "\n\n" + verdict
    (out / "benchmark.md").write_text(table + "\n\n" + case_table + "\n")
    with (out / "benchmark.csv").open("w") as f:
        f.write("controller,run,case,seed_index,rms_e1,steady_max,rms_torque,failed\n")
        for label, results in rows.items():
            for run, res in enumerate(results):
                for case, eps in res.items():
                    for j, r in enumerate(eps):
                        f.write(f"{label},{run},{case},{j},{r.rms_e1},{r.steady_max},{r.rms_torque},{int(r.failed)}\n")
    if not args.no_plots:
        _plots(rows, traces, out)
    print(f"\nwrote {out}/benchmark.md, benchmark.csv{', plots' if not args.no_plots else ''}; "
          f"wall time {time.perf_counter() - t0:.1f} s")
    return 0


def _residual_verdict(rows) -> str:
    """Issue 4's goal, stated: mean RMS e1 vs RBCFC, and every case where a residual is worse."""
    if "RBCFC + residual" not in rows:
        return ""
    base = rows["RBCFC"][0]
    base_mean = _suite_summary(base)["rms_e1"]
    ratios = [_suite_summary(r)["rms_e1"] / base_mean for r in rows["RBCFC + residual"]]
    worse = []
    for run, res in enumerate(rows["RBCFC + residual"]):
        for case, eps in res.items():
            ours = np.mean([r.rms_e1 for r in eps])
            theirs = np.mean([r.rms_e1 for r in base[case]])
            if not ours <= theirs:  # NaN (a failure) counts as worse
                worse.append(f"{case} (training seed #{run + 1}: {ours / theirs:.2f}x)")
    lines = [f"RBCFC + residual vs RBCFC, mean RMS e1 over the suite: {', '.join(f'{r:.2f}' for r in ratios)} "
             f"per training seed (mean {np.mean(ratios):.2f}, i.e. {100 * (1 - np.mean(ratios)):.0f} % lower)."]
    lines.append("Cases where a residual is worse than RBCFC alone: " + ("; ".join(worse) if worse else "none") + ".")
    return "\n".join(lines)


def _plots(rows, traces, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cases = list(HELDOUT_CASES)
    fig, ax = plt.subplots(figsize=(11, 4.5))
    width = 0.8 / len(rows)
    for j, (label, results) in enumerate(rows.items()):
        vals = np.array([[np.mean([r.rms_e1 for r in res[c]]) for c in cases] for res in results])
        with _quiet_nan():  # failed cases are NaN: no bar
            mean = np.nanmean(vals, axis=0)
            err = np.nanstd(vals, axis=0) if len(results) > 1 else None
        ax.bar(np.arange(len(cases)) + (j - (len(rows) - 1) / 2) * width, mean, width, yerr=err, label=label)
    ax.set_xticks(np.arange(len(cases)), cases, rotation=25, ha="right")
    ax.set_ylabel("RMS e1 (rad), t ≥ 2.4 s")
    _save(fig, ax, "Held-out suite: classic vs learned (fjm-benchmark)", out / "heldout_rms_e1.png")
    if not traces:
        return
    import gymnasium as gym

    from agents import RBCFC
    from agents.closed_loop import simulate

    env = gym.make("FJM-v0", **case_env_kwargs("paper"))
    n = len(next(iter(traces.values())))
    every = 10
    base = simulate(RBCFC(env), env, seed=0, n_steps=n * every)
    t = np.arange(1, n + 1) * every * env.unwrapped.dt
    fig, ax = plt.subplots(figsize=(9, 3.8))
    ax.plot(t, np.abs(base.e1[every::every]), lw=0.8, label="RBCFC")
    for label, trace in traces.items():
        ax.plot(t, np.abs(trace), lw=0.8, label=label)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("|e1| (rad)")
    _save(fig, ax, "Paper scenario: |e1| with and without the learned residual (fjm-benchmark)",
          out / "paper_e1_residual.png")


def _save(fig, ax, title: str, path: Path) -> None:
    import matplotlib.pyplot as plt

    ax.set_yscale("log")
    ax.set_title(title)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


@contextlib.contextmanager
def _quiet_nan():
    """Means over arrays with NaN (failed episodes) without numpy's warnings."""
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        yield
