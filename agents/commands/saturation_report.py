"""Evidence for torque-limited joints: the ``saturation`` scenario at several torque limits.

``python -m fjm_agents.commands.saturation_report --out docs/hardware/saturation`` runs the ``saturation``
scenario of FJM-v0 (full state) at ``u_max`` = 2, 5 and 10 N·m for the paper's RBCFC, the
saturation-aware RBCFC (``RBCFC(env, saturation="aware")``), the CBC and the AFCFC, and writes

- ``results.md`` / ``results.json``: bounded or not, RMS e1 over the run, steady max |e1| (from
  5 s), the time of the last exit from the 0.01 rad band, the fraction of control steps at the
  torque limit, RMS and peak torque;
- ``encoders.md``: the saturation-aware RBCFC with encoders only (17/13-bit link/motor encoders,
  each observer of :mod:`fjm_agents.blocks.observers`) and 5 N·m, on the paper scenario and every case of
  the held-out suite (:mod:`fjm_agents.common.heldout`);
- ``startup.png``: the start-up (0–1 s) of e1 and the torque of the saturation-aware RBCFC at the
  three limits (matplotlib, the ``plots`` extra);
- ``speed.md``: the compiled closed loop's cost per control step, plain vs saturation-aware.

Every table names the command that produced it.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import fjm_gym  # noqa: F401  (registers FJM-v0)
from fjm_agents.controllers.afcfc import AFCFC
from fjm_agents.controllers.cbc import CBC
from fjm_agents.common._cli import integer, output_folder, require_extras
from fjm_agents.runners.closed_loop import MAX_STEPS, Trajectory, simulate
from fjm_agents.common.heldout import HELDOUT_CASES, case_env_kwargs
from fjm_agents.controllers.rbcfc import RBCFC
from fjm_gym._extras import require

__all__ = ["saturation_metrics", "run_saturation_table", "main", "U_MAXES", "SETTLE_BAND", "STEADY_FROM"]

U_MAXES = (2.0, 5.0, 10.0)
SETTLE_BAND = 0.01  # rad
STEADY_FROM = 5.0  # s
COMMAND = "python -m fjm_agents.commands.saturation_report --out docs/hardware/saturation"

CONTROLLERS = {
    "RBCFC (paper)": lambda env: RBCFC(env),
    "RBCFC saturation-aware": lambda env: RBCFC(env, saturation="aware"),
    "CBC": lambda env: CBC(env),
    "AFCFC": lambda env: AFCFC(env),
}


def saturation_metrics(trajectory: Trajectory, u_max: float) -> dict[str, Any]:
    """The table's figures of one run.

    :param trajectory: a run from :func:`fjm_agents.runners.closed_loop.simulate`.
    :param u_max: its torque limit (N·m).
    """
    e = np.abs(trajectory.e1)
    t = trajectory.t
    outside = np.flatnonzero(e > SETTLE_BAND)
    if trajectory.diverged or (len(outside) and outside[-1] == len(e) - 1):
        settle = math.inf
    else:
        settle = float(t[outside[-1] + 1]) if len(outside) else 0.0
    steady = float(e[t >= STEADY_FROM].max()) if not trajectory.diverged and t[-1] >= STEADY_FROM else math.inf
    u = trajectory.u
    return {"bounded": not trajectory.diverged, "diverged_at_s": float(t[-1]) if trajectory.diverged else None,
            "rms_e1": float(np.sqrt(np.mean(trajectory.e1 ** 2))), "steady_max_e1": steady, "settle_s": settle,
            "saturated_fraction": float(np.mean(np.abs(u) >= u_max * (1.0 - 1e-6))) if len(u) else 1.0,
            "rms_torque": float(np.sqrt(np.mean(u ** 2))) if len(u) else math.nan,
            "peak_torque": float(np.max(np.abs(u))) if len(u) else math.nan}


def run_saturation_table(n_steps: int = 100_000) -> tuple[list[dict[str, Any]], dict[float, Trajectory]]:
    """All controllers at all torque limits; returns the rows and the saturation-aware runs."""
    rows, aware = [], {}
    for u_max in U_MAXES:
        env = gym.make("FJM-v0", scenario="saturation", u_max=u_max)
        for name, build in CONTROLLERS.items():
            policy = build(env)
            trajectory = simulate(policy, env, seed=0, n_steps=n_steps)
            rows.append({"controller": name, "u_max": u_max, **saturation_metrics(trajectory, u_max)})
            if name == "RBCFC saturation-aware":
                aware[u_max] = trajectory
    return rows, aware


def run_encoder_table(u_max: float = 5.0, n_steps: int = 100_000) -> list[dict[str, Any]]:
    """Encoders only (the ``hardware`` scenario's encoders) with a torque limit, every held-out case."""
    rows = []
    for case in HELDOUT_CASES:
        kwargs = {**case_env_kwargs(case), "u_max": u_max, "measure": "encoders",
                  "link_encoder_counts": 2 ** 17, "motor_encoder_counts": 2 ** 13}
        env = gym.make("FJM-v0", **kwargs)
        for observer in RBCFC.observers:
            policy = RBCFC(env, saturation="aware", observer=observer)
            trajectory = simulate(policy, env, seed=HELDOUT_CASES[case][2][0], n_steps=n_steps)
            rows.append({"case": case, "observer": observer, "u_max": u_max,
                         **saturation_metrics(trajectory, u_max)})
    return rows


def per_step_cost(n_steps: int = 100_000, repeats: int = 5) -> dict[str, float]:
    """Best-of-``repeats`` wall time per control step (s) of the compiled closed loop on the paper
    scenario (no limit reached), for the plain and the saturation-aware RBCFC."""
    env = gym.make("FJM-v0", scenario="paper")
    out = {}
    for name, policy in (("plain", RBCFC(env)), ("aware", RBCFC(env, saturation="aware"))):
        simulate(policy, env, seed=0, n_steps=1_000)  # compile / load
        best = math.inf
        for _ in range(repeats):
            t0 = time.perf_counter()
            simulate(policy, env, seed=0, n_steps=n_steps)
            best = min(best, time.perf_counter() - t0)
        out[name] = best / n_steps
    return out


def _fmt(v: Any) -> str:
    if isinstance(v, bool):
        return "yes" if v else "**no**"
    if v is None:
        return "–"
    if isinstance(v, float):
        return "∞" if math.isinf(v) else f"{v:.3g}"
    return str(v)


def _table(rows: list[dict[str, Any]], columns: list[tuple[str, str]]) -> str:
    head = "| " + " | ".join(label for _, label in columns) + " |"
    rule = "|" + "|".join("---" for _ in columns) + "|"
    body = ["| " + " | ".join(_fmt(r[key]) for key, _ in columns) + " |" for r in rows]
    return "\n".join([head, rule, *body])


METRIC_COLUMNS = [("bounded", "bounded"), ("rms_e1", "RMS e1 (rad)"), ("steady_max_e1", "steady max |e1| (rad)"),
                  ("settle_s", "settled within 0.01 rad (s)"), ("saturated_fraction", "time at limit"),
                  ("rms_torque", "RMS torque (N·m)"), ("peak_torque", "peak torque (N·m)")]


def write_startup_figure(aware: dict[float, Trajectory], path: Path, until: float = 1.0) -> Path:
    """e1 and the applied torque of the saturation-aware RBCFC over the start-up."""
    require("plots", "matplotlib").use("Agg")
    plt = require("plots", "matplotlib.pyplot")
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(7.5, 5.5), sharex=True)
    for u_max, tr in aware.items():
        w = tr.t <= until
        ax1.plot(tr.t[w], tr.e1[w], label=f"u_max = {u_max:g} N·m")
        wu = tr.t[:-1] <= until
        ax2.plot(tr.t[:-1][wu], tr.u[wu], label=f"u_max = {u_max:g} N·m")
    ax1.axhspan(-SETTLE_BAND, SETTLE_BAND, color="0.85", label="±0.01 rad")
    ax1.set_ylabel("e1 = q − y_d (rad)")
    ax1.legend(loc="upper right")
    ax2.set_ylabel("applied torque u (N·m)")
    ax2.set_xlabel("t (s)")
    fig.suptitle("Saturation-aware RBCFC, start-up under a torque limit (saturation scenario)")
    fig.text(0.01, 0.005, COMMAND, fontsize=7, color="0.4")
    fig.subplots_adjust(left=0.12, right=0.98, bottom=0.11, top=0.92, hspace=0.12)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m fjm_agents.commands.saturation_report", description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=output_folder, default="docs/hardware/saturation", help="output folder")
    parser.add_argument("--steps", type=integer(1, MAX_STEPS), default=100_000,
                        help=f"control steps per run (10 kHz: 100000 = 10 s; at most {MAX_STEPS})")
    parser.add_argument("--no-encoders", action="store_true", help="skip the encoders + torque limit table")
    args = parser.parse_args(argv)
    require_extras(parser, [("plots", "matplotlib")])  # before any work: the figure is drawn after the first table
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows, aware = run_saturation_table(args.steps)
    (out / "results.json").write_text(json.dumps(rows, indent=1))
    (out / "results.md").write_text(
        f"`saturation` scenario (full state, eq. (51) disturbances, x(0) = [0.5, 0, 0, 0]), {args.steps} steps at "
        f"10 kHz; steady max from {STEADY_FROM:g} s; settling = last exit from the ±{SETTLE_BAND} rad band.\n"
        f"Command: `{COMMAND}`\n\n"
        + _table(rows, [("controller", "controller"), ("u_max", "u_max (N·m)"), *METRIC_COLUMNS]) + "\n")
    print((out / "results.md").read_text())
    write_startup_figure(aware, out / "startup.png")
    if not args.no_encoders:
        enc = run_encoder_table(5.0, args.steps)
        (out / "encoders.json").write_text(json.dumps(enc, indent=1))
        (out / "encoders.md").write_text(
            "Saturation-aware RBCFC, encoders only (17-bit link, 13-bit motor), u_max = 5 N·m, every held-out "
            f"case; {args.steps} steps at 10 kHz.\nCommand: `{COMMAND}`\n\n"
            + _table(enc, [("case", "case"), ("observer", "observer"), *METRIC_COLUMNS]) + "\n")
        print((out / "encoders.md").read_text())
    cost = per_step_cost()
    (out / "speed.md").write_text(
        "Compiled closed loop (`simulate`, paper scenario, 100000 steps, best of 5), per control step: "
        f"plain RBCFC {cost['plain'] * 1e9:.0f} ns, saturation-aware {cost['aware'] * 1e9:.0f} ns "
        f"(×{cost['aware'] / cost['plain']:.2f}).\nCommand: `{COMMAND}`\n")
    print((out / "speed.md").read_text())


if __name__ == "__main__":
    main()
