"""Reproduce Section 5 of Pan et al. (2022) in one command: Table 1 and Figures 4–13.

    fjm-reproduce --out docs/paper            # or: python -m fjm_agents.commands.reproduce --out docs/paper

Every run is a closed-loop episode of :func:`fjm_agents.runners.closed_loop.simulate` (compiled, and bit for
bit the ``env.step(policy.predict(obs))`` loop):

* Section 5.2: RBCFC, CBC and AFCFC on scenario ``paper`` (eq. (51), no noise) -> Table 1,
  Figures 10–13;
* Section 5.1: RBCFC on ``paper-noise`` (N(0, 0.1²) on the four measurements) -> Figures 4–9;
* two readings the paper leaves open, each a small table: ``d2 = w2/J`` instead of the printed
  ``w2/I`` (reading note 2), and the sign with which w1 enters (1);
* the AFCFC's sensitivity to the parameters we had to reconstruct (reading note 13).

It writes ``table1.md`` (all tables), ``table1.csv``, ``d2_reading.csv``, ``w1_sign.csv``,
``afcfc_sensitivity.csv``, one PNG per paper figure (:mod:`fjm_agents.commands.plots`) and the recorded
trajectories as ``.npz``, shows a progress bar, and prints the tables and its own wall time.
"""

from __future__ import annotations

import argparse
import copy
import csv
import math
import os
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from fjm_agents.common._cli import integer, number, output_folder, require_extras
from fjm_agents.controllers.registry import controller_names

_T_IMPORT = time.perf_counter()

__all__ = ["Run", "Outcome", "section5_runs", "opposite_w1", "simulate_run", "run_outcome", "run_all", "reproduce", "main"]

#: The paper's controllers (Section 5): those registered with ``paper=True`` (:mod:`fjm_agents.controllers.registry`).
CONTROLLERS = controller_names(paper=True)
FIGURE_NUMBERS = tuple(range(4, 14))
#: The runs whose trajectories are saved (.npz) and plotted.
KEPT = (*(f"paper/{name}" for name in CONTROLLERS), "paper-noise/rbcfc")

#: AFCFC parameters we had to choose (reading note 13) and the values the sensitivity table tries.
AFCFC_SENSITIVITY: tuple[tuple[str, tuple[float, ...]], ...] = (
    ("l1", (0.1, 10.0, 0.01)),
    ("r", (1.0, 1000.0)),
    ("r_bar", (0.01, 1.0)),
    ("theta0", (10.0,)),
    ("n_mf", (3, 7)),
)


@dataclass(frozen=True)
class Run:
    """One closed-loop episode of the reproduction.

    :param key: unique name (``"<group>/<controller>"`` or a sensitivity label).
    :param controller: one of :data:`CONTROLLERS` (``rbcfc``, ``cbc``, ``afcfc``).
    :param scenario: FJM-v0 scenario.
    :param env: keyword overrides of the scenario.
    :param policy: keyword arguments of the controller.
    """

    key: str
    controller: str
    scenario: str = "paper"
    env: dict[str, Any] = field(default_factory=dict)
    policy: dict[str, Any] = field(default_factory=dict)


def opposite_w1(spec: dict[str, Any]) -> dict[str, Any]:
    """``spec`` with every w1 term negated: w1 entering (1) with the opposite sign.

    The paper writes ``I q̈ + K(q − θ) + MgL sin q = w1``; a simulation with ``… + w1 = 0`` (or
    ``d1 = −w1/I``) is this spec. Only signed terms (gain, amplitude, value) can be negated.
    """
    out = copy.deepcopy(spec)
    for term in out["w1"]:
        for key in ("gain", "amplitude", "value"):
            if key in term:
                term[key] = -term[key]
                break
        else:
            raise ValueError(f"cannot negate w1 term of kind {term.get('kind')!r} (friction has a fixed sign)")
    return out


def section5_runs(sensitivity: bool = True) -> list[Run]:
    """The runs of the reproduction, in the order of the tables."""
    from fjm_gym.disturbances import PAPER_DISTURBANCE

    runs = [Run(f"paper/{c}", c) for c in CONTROLLERS]
    runs.append(Run("paper-noise/rbcfc", "rbcfc", scenario="paper-noise"))
    runs += [Run(f"d2-physical/{c}", c, env={"d2_reading": "physical"}) for c in CONTROLLERS]
    runs += [Run(f"w1-opposite/{c}", c, env={"disturbance": opposite_w1(PAPER_DISTURBANCE)}) for c in CONTROLLERS]
    if sensitivity:
        for name, values in AFCFC_SENSITIVITY:
            runs += [Run(f"afcfc-sensitivity/{name}={v:g}", "afcfc", policy={name: v}) for v in values]
    return runs


def simulate_run(run: Run, seed: int, duration: float):
    """One episode of ``run`` (``duration`` seconds from reset ``seed``) -> :class:`Trajectory`."""
    import gymnasium as gym

    import fjm_gym  # noqa: F401  (registers FJM-v0)
    from fjm_agents.controllers import make_policy
    from fjm_agents.runners.closed_loop import simulate

    env = gym.make("FJM-v0", scenario=run.scenario, **run.env)
    policy = make_policy(run.controller, env, **run.policy)
    n_steps = max(1, int(round(duration / env.unwrapped.dt)))
    return simulate(policy, env, seed=seed, n_steps=n_steps)


@dataclass
class Outcome:
    """What the tables need from one run: Table 1's indices (:func:`fjm_agents.runners.metrics.tracking_metrics`
    plus ``diverged`` and ``t_end``), the final θ̂ (AFCFC), and the trajectory if it was kept."""

    metrics: dict[str, Any]
    final_theta_hat: float
    trajectory: Any = None


def run_outcome(run: Run, seed: int, duration: float, keep: bool = False) -> Outcome:
    """Simulate ``run`` and reduce it to an :class:`Outcome` (the trajectory is dropped unless
    ``keep``: a 10 s episode records about 30 MB)."""
    from fjm_agents.runners.metrics import tracking_metrics

    traj = simulate_run(run, seed, duration)
    m: dict[str, Any] = tracking_metrics(traj.t, traj.e1)
    m["diverged"] = bool(traj.diverged)
    m["t_end"] = float(traj.t[-1])
    theta = float(traj.signals["theta_hat"][-1]) if traj.u.size else float("nan")
    return Outcome(m, theta, traj if keep else None)


def run_all(runs: Sequence[Run], seed: int, duration: float, workers: int = 1, keep: Sequence[str] = (),
            progress=None) -> dict[str, Outcome]:
    """Simulate ``runs``; return ``{key: Outcome}`` in the order of ``runs``.

    The compiled loop releases the GIL, so ``workers`` threads run episodes in parallel; each
    episode is independent and deterministic, so the result does not depend on ``workers``.

    :param keep: keys whose trajectories are kept in their outcome.
    :param progress: a tqdm bar (or anything with ``update(1)``), advanced once per run.
    """
    keys = [r.key for r in runs]
    if len(set(keys)) != len(keys):
        raise ValueError(f"run keys must be unique, got {keys}")
    with ThreadPoolExecutor(max_workers=workers) as pool:
        futures = {r.key: pool.submit(run_outcome, r, seed, duration, r.key in keep) for r in runs}
        if progress is not None:
            for fut in futures.values():
                fut.add_done_callback(lambda _: progress.update(1))
        return {key: fut.result() for key, fut in futures.items()}


# -- tables -------------------------------------------------------------------------------------
def _fmt(v: float, kind: str = "e") -> str:
    if v is None or not math.isfinite(v):
        return "n/a"
    return f"{v:.2f}" if kind == "f" else f"{v:.3g}" if kind == "g" else f"{v:.2e}"


def _cell(m: dict[str, Any], key: str, kind: str = "e") -> str:
    return f"diverged (t = {m['t_end']:.3f} s)" if m["diverged"] else _fmt(m[key], kind)


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


Table = tuple[list[str], list[list[str]], list[dict[str, Any]]]  # header, markdown rows, csv records


def table1(results: dict[str, Outcome]) -> Table:
    """Table 1, the paper's values beside ours."""
    from fjm_agents.runners.metrics import TABLE1

    header = ["method", "t_s paper (s)", "t_s ours (s)", "e1 MSE paper (rad²)", "e1 MSE ours (rad²)", "ours/paper",
              "steady max paper (rad)", "steady max ours (rad)", "ours/paper"]
    rows, records = [], []
    for c in CONTROLLERS:
        m = results[f"paper/{c}"].metrics
        ts_p, mse_p, ss_p = TABLE1[c]
        ratio_mse = m["mse"] / mse_p if not m["diverged"] else float("nan")
        ratio_ss = m["steady_max"] / ss_p if not m["diverged"] else float("nan")
        rows.append([c.upper(), _fmt(ts_p, "f"), _cell(m, "t_s", "f"), _fmt(mse_p), _cell(m, "mse"),
                     _fmt(ratio_mse, "f"), _fmt(ss_p), _cell(m, "steady_max"), _fmt(ratio_ss, "f")])
        records.append({"method": c, "t_s_paper": ts_p, "t_s_ours": m["t_s"], "mse_paper": mse_p, "mse_ours": m["mse"],
                        "mse_ratio": ratio_mse, "steady_max_paper": ss_p, "steady_max_ours": m["steady_max"],
                        "steady_max_ratio": ratio_ss, "diverged": m["diverged"]})
    return header, rows, records


def reading_table(results: dict[str, Outcome], group: str, label: str) -> Table:
    """Table 1's two error indices under the default reading and under reading ``group``,
    each with its ratio to the paper's value."""
    from fjm_agents.runners.metrics import TABLE1

    header = ["method", "MSE paper", "MSE default (÷ paper)", f"MSE {label} (÷ paper)", "steady max paper",
              "steady max default (÷ paper)", f"steady max {label} (÷ paper)"]

    def cell(m: dict[str, Any], key: str, paper: float) -> str:
        return _cell(m, key) if m["diverged"] else f"{_fmt(m[key])} ({m[key] / paper:.2f}×)"

    rows, records = [], []
    for c in CONTROLLERS:
        a, b = results[f"paper/{c}"].metrics, results[f"{group}/{c}"].metrics
        _, mse_p, ss_p = TABLE1[c]
        rows.append([c.upper(), _fmt(mse_p), cell(a, "mse", mse_p), cell(b, "mse", mse_p), _fmt(ss_p),
                     cell(a, "steady_max", ss_p), cell(b, "steady_max", ss_p)])
        records.append({"method": c, "mse_paper": mse_p, "mse_default": a["mse"], "mse_variant": b["mse"],
                        "steady_max_paper": ss_p, "steady_max_default": a["steady_max"],
                        "steady_max_variant": b["steady_max"], "variant_diverged": b["diverged"],
                        "variant_t_end": b["t_end"]})
    return header, rows, records


def sensitivity_table(results: dict[str, Outcome]) -> Table:
    """The AFCFC row of Table 1 as each reconstructed parameter changes (one at a time)."""
    from fjm_agents.controllers.afcfc import AFCFC

    defaults = AFCFC().gains
    header = ["AFCFC parameter", "value", "MSE (rad²)", "steady max (rad)", "final θ̂"]
    base = results["paper/afcfc"]
    rows = [["(our default)", ", ".join(f"{k}={defaults[k]:g}" for k, _ in AFCFC_SENSITIVITY),
             _cell(base.metrics, "mse"), _cell(base.metrics, "steady_max"), _fmt(base.final_theta_hat, "g")]]
    records = [{"parameter": "default", "value": float("nan"), "mse": base.metrics["mse"],
                "steady_max": base.metrics["steady_max"], "final_theta_hat": base.final_theta_hat,
                "diverged": base.metrics["diverged"]}]
    for key, res in results.items():
        if not key.startswith("afcfc-sensitivity/"):
            continue
        name, value = key.split("/", 1)[1].split("=")
        m = res.metrics
        rows.append([name, value, _cell(m, "mse"), _cell(m, "steady_max"), _fmt(res.final_theta_hat, "g")])
        records.append({"parameter": name, "value": float(value), "mse": m["mse"], "steady_max": m["steady_max"],
                        "final_theta_hat": res.final_theta_hat, "diverged": m["diverged"]})
    return header, rows, records


def _write_csv(path: Path, records: list[dict[str, Any]]) -> None:
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(records[0]))
        writer.writeheader()
        writer.writerows(records)


def save_npz(traj, path: Path, stride: int) -> None:
    """Save a trajectory every ``stride`` control steps. ``t``, ``x``, ``ref``, ``d`` have one
    more row than ``u``, ``meas`` and the signals, whose row ``j`` is at time ``t[j]``; signals
    that the controller does not compute (identically zero) are left out."""
    arrays = {k: v[::stride] for k, v in traj.to_arrays().items() if k in ("t", "x", "ref", "d", "meas", "u")}
    arrays.update({k: v[::stride] for k, v in traj.signals.items() if np.count_nonzero(v)})
    np.savez(path, controller=np.array(traj.controller), diverged=np.array(traj.diverged), stride=np.array(stride),
             dt=np.array(traj.t[1] - traj.t[0] if traj.t.size > 1 else float("nan")), **arrays)


def _process_wall_time() -> float:
    """Seconds since this process started (Linux), else since this module was imported."""
    try:
        with open("/proc/self/stat") as f:
            start_ticks = float(f.read().rsplit(")", 1)[1].split()[19])
        with open("/proc/uptime") as f:
            uptime = float(f.read().split()[0])
        return uptime - start_ticks / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return time.perf_counter() - _T_IMPORT


#: The control period of every run (s): the scenarios' dt.
_DT = 1e-4


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """The command line, checked: a bad value, a run that would not fit in memory or a missing
    extra is a one-line error (exit status 2) before any work."""
    from fjm_agents.runners.closed_loop import MAX_STEPS, SIMULATE_BYTES_PER_STEP
    from fjm_agents.common.memory import check_memory

    p = argparse.ArgumentParser(prog="fjm-reproduce", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=output_folder, default="paper_results",
                   help="output folder, created if missing (default: paper_results/)")
    p.add_argument("--duration", type=number(0, MAX_STEPS * _DT, low_open=True), default=10.0,
                   help=f"simulated time of every run in s, at most {MAX_STEPS * _DT:g} (default: 10); each run "
                        f"records {SIMULATE_BYTES_PER_STEP} bytes per 0.1 ms step")
    p.add_argument("--seed", type=integer(0), default=0, help="reset seed (draws the Section 5.1 noise; default: 0)")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.add_argument("--no-sensitivity", action="store_true", help="skip the AFCFC sensitivity runs")
    p.add_argument("--npz-stride", type=integer(1), default=10,
                   help="keep every n-th control step in the .npz files (default: 10, i.e. 1 kHz; 1: all)")
    p.add_argument("--max-points", type=integer(4), default=5000, help="at most this many points per plotted line")
    p.add_argument("--workers", type=integer(1), default=min(2, os.cpu_count() or 1), help="parallel episodes (threads)")
    args = p.parse_args(argv)
    n_steps = max(1, int(round(args.duration / _DT)))
    # the kept runs' recordings stay until the end, beside those of the runs in flight
    try:
        check_memory((len(KEPT) + args.workers) * (n_steps + 1) * SIMULATE_BYTES_PER_STEP,
                     f"--duration {args.duration:g} with --workers {args.workers}",
                     f"{len(KEPT)} recordings are kept and one runs per worker, {SIMULATE_BYTES_PER_STEP} bytes per "
                     "step each: give a shorter --duration or fewer --workers")
    except ValueError as exc:
        p.error(str(exc))
    if not args.no_figures:  # before any work: the figures need the plots extra (matplotlib)
        require_extras(p, [("plots", "matplotlib")])
    return args


def reproduce(argv: Sequence[str] | None = None) -> dict[str, Any]:
    """Run the reproduction with command-line arguments ``argv``; return
    ``{"results": {key: Outcome}, "tables": {name: csv records}, "files": [...], "wall_time": s}``."""
    args = parse_args(argv)
    from tqdm import tqdm

    import fjm_agents.runners.closed_loop  # noqa: F401  (imported once here, not concurrently by the worker threads)
    import fjm_gym.env  # noqa: F401
    from fjm_agents.runners.metrics import PAPER_DEFINITIONS

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    runs = section5_runs(sensitivity=not args.no_sensitivity)
    n_tasks = len(runs) + len(KEPT) + (0 if args.no_figures else 1)
    t0 = time.perf_counter()
    with tqdm(total=n_tasks, desc="fjm-reproduce", unit="task", file=sys.stderr, leave=False) as bar, \
            ThreadPoolExecutor(max_workers=args.workers) as pool:
        # The runs behind the figures are submitted first; the figures are drawn (in this
        # thread) while the pool simulates the others: the compiled loop releases the GIL.
        futures = {r.key: pool.submit(run_outcome, r, args.seed, args.duration, r.key in KEPT) for r in runs}
        for fut in futures.values():
            fut.add_done_callback(lambda _: bar.update(1))
        shown = {key: futures[key].result().trajectory for key in KEPT}
        files: list[Path] = []
        for key, traj in shown.items():
            path = out / f"{key.replace('/', '_')}.npz"
            save_npz(traj, path, args.npz_stride)
            files.append(path)
            bar.update(1)
        t1 = time.perf_counter()
        if not args.no_figures:
            from fjm_agents.commands.plots import write_figures

            files += write_figures(shown["paper-noise/rbcfc"], [shown[f"paper/{c}"] for c in CONTROLLERS], out,
                                   max_points=args.max_points)
            bar.update(1)
        t_fig = time.perf_counter() - t1
        results = {key: fut.result() for key, fut in futures.items()}
        t_all = time.perf_counter() - t0

    defs = PAPER_DEFINITIONS.describe()
    h1, r1, c1 = table1(results)
    h2, r2, c2 = reading_table(results, "d2-physical", "d2 = w2/J")
    h3, r3, c3 = reading_table(results, "w1-opposite", "−w1")
    noise = results["paper-noise/rbcfc"].metrics
    command = " ".join(["fjm-reproduce", *(sys.argv[1:] if argv is None else argv)])
    parts = [
        "# Section 5 of Pan et al. (2022), reproduced",
        f"Command: `{command}` (every run: {args.duration:g} s at the env's dt = 1e-4 s, RK4, seed {args.seed}; "
        "compiled closed loop, equal bit for bit to the Gymnasium loop).",
        "## Table 1 (Section 5.2: scenario `paper`, eq. (51), no noise, d2 = w2/I as printed)",
        f"Definitions (the paper gives only the MSE window, reading notes 9–10): {defs}.",
        markdown_table(h1, r1),
        "## Reading of d2 (reading note 2): printed `w2/I` (default) vs physical `w2/J`",
        markdown_table(h2, r2),
        "## Sign of w1: as printed in (1) (default) vs entering with the opposite sign "
        "(`I q̈ + K(q − θ) + MgL sin q + w1 = 0`, i.e. `d1 = −w1/I`)",
        markdown_table(h3, r3),
    ]
    tables = {"table1": c1, "d2_reading": c2, "w1_sign": c3}
    if not args.no_sensitivity:
        h4, r4, c4 = sensitivity_table(results)
        parts += ["## AFCFC sensitivity to its reconstructed parameters (reading note 13; one at a time, scenario `paper`)",
                  markdown_table(h4, r4)]
        tables["afcfc_sensitivity"] = c4
    parts += ["## Section 5.1 (RBCFC, `paper-noise`, seed %d)" % args.seed,
              f"e1 MSE {_cell(noise, 'mse')} rad², steady max |e1| {_cell(noise, 'steady_max')} rad "
              "(the paper prints no numbers for this run; Figures 4–9)."]
    text = "\n\n".join(parts) + "\n"
    (out / "table1.md").write_text(text)
    files.append(out / "table1.md")
    for name, records in tables.items():
        path = out / f"{name}.csv"
        _write_csv(path, records)
        files.append(path)
    print(text)
    wall = _process_wall_time()
    print(f"wrote {len(files)} files to {out}/ ({sum(f.suffix == '.png' for f in files)} figures)")
    print(f"wall time {wall:.2f} s since process start ({len(runs)} episodes on {args.workers} thread(s) and "
          f"{'no figures' if args.no_figures else f'{len(FIGURE_NUMBERS)} figures drawn meanwhile ({t_fig:.2f} s)'}: "
          f"{t_all:.2f} s)")
    return {"results": results, "tables": tables, "files": files, "wall_time": wall}


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point ``fjm-reproduce``."""
    reproduce(argv)
    return 0


if __name__ == "__main__":
    sys.exit(main())
