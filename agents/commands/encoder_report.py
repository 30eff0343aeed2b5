"""Evidence for output feedback on encoders: full-state vs encoder-only RBCFC, and a resolution sweep.

    python -m fjm_agents.commands.encoder_report --out docs/hardware/encoders

Runs the batch simulator (:mod:`fjm_agents.runners.batch`, 10 s episodes at 10 kHz, the paper's gains)
and writes into ``--out``:

* ``tables.md``: (a) the RBCFC with the full state (the paper) against the RBCFC on encoder
  angles with each observer (:mod:`fjm_agents.blocks.observers`, default options) at 17/13 and 14/11
  bits (link/motor), on the paper scenario and on every held-out case
  (:data:`fjm_agents.common.heldout.HELDOUT_CASES`); (b) a sweep over the encoder resolution and the
  angle noise on the paper scenario; (c) the training-distribution grid the observers' default
  options were chosen on (:data:`fjm_agents.blocks.observers.DEFAULT_BANDWIDTH`,
  :data:`~fjm_agents.blocks.observers.DEFAULT_INTENSITY`); (d) how much of table (a)'s Kalman rows is
  the gain's last digits: the same episode with the link filter's intensity changed by
  k·10⁻¹² of itself (:data:`SENSITIVITY_STEPS`); and the design targets (:data:`GOALS`,
  :data:`STRETCH`), met or not.
* ``results.csv``: every episode's row (configuration, controller options, metrics).

Metrics (:data:`fjm_agents.runners.closed_loop.METRICS`): RMS e1 after 2.4 s (the end of the paper's MSE
window), max |e1| from 5 s, RMS torque after 2.4 s, peak |torque| (the start-up's).
"""

from __future__ import annotations

import argparse
import csv
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fjm_agents.common._cli import integer, output_folder

__all__ = ["VARIANTS", "encoder_config", "comparison_episodes", "sweep_episodes", "tuning_episodes",
           "sensitivity_episodes", "main"]

#: Controller variants of table (a): label -> (RBCFC keywords, encoder bits (link, motor) or None).
VARIANTS: dict[str, tuple[dict[str, Any], tuple[int, int] | None]] = {
    "full state (paper)": ({}, None),
    "ESO, 17/13 bits": ({"observer": "eso"}, (17, 13)),
    "Kalman, 17/13 bits": ({"observer": "kalman"}, (17, 13)),
    "ESO, 14/11 bits": ({"observer": "eso"}, (14, 11)),
    "Kalman, 14/11 bits": ({"observer": "kalman"}, (14, 11)),
}
#: Sweep (b): encoder resolutions (link bits, motor bits) and angle noise σ (rad).
SWEEP_BITS = ((20, 16), (18, 14), (17, 13), (16, 12), (15, 11), (14, 11), (14, 10), (12, 10))
SWEEP_NOISE = (0.0, 1e-5, 1e-4)
#: Grid (c), on the training distribution: the link observer's option (the motor's at its default).
TUNING_GRID = {"eso": (300.0, 320.0, 350.0, 380.0, 600.0), "kalman": (10.0, 12.0, 15.0, 20.0, 30.0)}
TUNING_SEEDS = (1, 2, 3, 4)
#: Table (d): the link Kalman filter's intensity times 1 + k·1e-12 for k in 1..SENSITIVITY_STEPS (a
#: change of its gain in the 12th digit, far below what the design is known to: the closed loop on
#: quantised angles settles into one of many limit cycles, chosen by such digits).
SENSITIVITY_STEPS = 16
SENSITIVITY_STEP = 1e-12
#: The output feedback's design targets on the paper scenario with the paper's gains: bits -> (RMS e1,
#: steady max, RMS torque) limits (rad, rad, N·m); None: not a goal (docs/hardware.md).
GOALS = {(17, 13): (1.3e-4, 3e-4, 2.0), (14, 11): (4e-4, None, 5.0)}
#: The stretch target, the same way.
STRETCH = {(17, 13): (1.0e-4, None, 5.0)}


def encoder_config(bits: tuple[int, int] | None, noise: float | None = None) -> dict[str, Any]:
    """FJM-v0 keywords of encoders of ``bits = (link, motor)`` bits (None: the full state);
    ``noise`` σ (rad) on the angles, None: the scenario's."""
    cfg: dict[str, Any] = {}
    if bits is not None:
        cfg.update(measure="encoders", link_encoder_counts=2 ** bits[0], motor_encoder_counts=2 ** bits[1])
    if noise is not None:
        cfg["noise_std"] = (noise, 0.0, noise, 0.0)
    return cfg


def comparison_episodes() -> list:
    """Table (a): every variant on the paper scenario and every held-out case (their seeds)."""
    from fjm_agents.runners.batch import Episode
    from fjm_agents.common.heldout import HELDOUT_CASES, case_env_kwargs

    episodes = []
    for case, (_, _, seeds) in HELDOUT_CASES.items():
        kwargs = case_env_kwargs(case)
        scenario = kwargs.pop("scenario")
        for label, (controller_kwargs, bits) in VARIANTS.items():
            for seed in seeds:
                episodes.append(Episode(controller="rbcfc", seed=seed, scenario=scenario,
                                        config={**kwargs, **encoder_config(bits)}, controller_kwargs=controller_kwargs,
                                        labels={"table": "a", "case": case, "variant": label}))
    return episodes


def sweep_episodes() -> list:
    """Sweep (b): each observer over :data:`SWEEP_BITS` × :data:`SWEEP_NOISE` on the paper scenario."""
    from fjm_agents.runners.batch import Episode

    return [Episode(controller="rbcfc", seed=0, scenario="paper", config=encoder_config(bits, noise),
                    controller_kwargs={"observer": observer},
                    labels={"table": "b", "observer": observer, "bits": f"{bits[0]}/{bits[1]}", "noise": noise})
            for observer in ("eso", "kalman") for bits in SWEEP_BITS for noise in SWEEP_NOISE]


def tuning_episodes() -> list:
    """Grid (c): the link observer's option on the training distribution, 17/13 bits."""
    from fjm_agents.runners.batch import Episode
    from fjm_agents.common.heldout import TRAIN_ENV
    from fjm_agents.blocks.observers import DEFAULT_BANDWIDTH, DEFAULT_INTENSITY

    kwargs = dict(TRAIN_ENV)
    scenario = kwargs.pop("scenario")
    episodes = []
    for observer, values in TUNING_GRID.items():
        for value in values:
            option = ({"observer_bandwidth": (value, DEFAULT_BANDWIDTH[1])} if observer == "eso"
                      else {"observer_intensity": (value, DEFAULT_INTENSITY[1])})
            for seed in TUNING_SEEDS:
                episodes.append(Episode(controller="rbcfc", seed=seed, scenario=scenario,
                                        config={**kwargs, **encoder_config((17, 13))},
                                        controller_kwargs={"observer": observer, **option},
                                        labels={"table": "c", "observer": observer, "link_option": value}))
    return episodes


def sensitivity_episodes() -> list:
    """Table (d): the Kalman rows of table (a) on the paper scenario with the link filter's
    intensity changed by ``k·SENSITIVITY_STEP`` of itself, ``k = 1 … SENSITIVITY_STEPS``."""
    from fjm_agents.runners.batch import Episode
    from fjm_agents.blocks.observers import DEFAULT_INTENSITY

    return [Episode(controller="rbcfc", seed=0, scenario="paper", config=encoder_config(bits),
                    controller_kwargs={"observer": "kalman", "observer_intensity": (
                        DEFAULT_INTENSITY[0] * (1.0 + k * SENSITIVITY_STEP), DEFAULT_INTENSITY[1])},
                    labels={"table": "d", "bits": f"{bits[0]}/{bits[1]}", "step": k})
            for bits in ((17, 13), (14, 11)) for k in range(1, SENSITIVITY_STEPS + 1)]


def _rms(values: Sequence[float]) -> float:
    return float(np.sqrt(np.mean(np.square(values))))


def _fmt(value: float) -> str:
    return "—" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{value:.3g}"


def _metrics_cells(rows: list[dict[str, Any]]) -> list[str]:
    """RMS e1, steady max, RMS torque, peak torque over ``rows`` (RMS over seeds, max of maxima)."""
    if any(r["diverged"] for r in rows):
        return ["diverged"] * 4
    return [_fmt(_rms([r["rms_after"] for r in rows])), _fmt(max(r["steady_max"] for r in rows)),
            _fmt(_rms([r["rms_u_after"] for r in rows])), _fmt(max(r["max_abs_u"] for r in rows))]


_HEAD = "| RMS e1 after 2.4 s (rad) | max abs e1 from 5 s (rad) | RMS torque after 2.4 s (N·m) | peak abs torque (N·m) |"


def _table_a(rows: list[dict[str, Any]]) -> list[str]:
    out = ["| case | controller " + _HEAD, "|---|---|---|---|---|---|"]
    for case in dict.fromkeys(r["case"] for r in rows):
        for variant in VARIANTS:
            sel = [r for r in rows if r["case"] == case and r["variant"] == variant]
            out.append(f"| {case} | RBCFC, {variant} | " + " | ".join(_metrics_cells(sel)) + " |")
    return out


def _table_b(rows: list[dict[str, Any]]) -> list[str]:
    out = ["| observer | bits (link/motor) | angle noise σ (rad) " + _HEAD, "|---|---|---|---|---|---|---|"]
    for r in rows:
        out.append(f"| {r['observer']} | {r['bits']} | {r['noise']:g} | " + " | ".join(_metrics_cells([r])) + " |")
    return out


def _table_c(rows: list[dict[str, Any]]) -> list[str]:
    out = ["| observer | link option | RMS e1 after 2.4 s (rad) | max abs e1 from 5 s (rad) "
           "| RMS torque after 2.4 s (N·m) | peak abs torque (N·m) |", "|---|---|---|---|---|---|"]
    for observer in TUNING_GRID:
        for value in TUNING_GRID[observer]:
            sel = [r for r in rows if r["observer"] == observer and r["link_option"] == value]
            unit = "rad/s" if observer == "eso" else "(rad/s²)²/s"
            out.append(f"| {observer} | {value:g} {unit} | " + " | ".join(_metrics_cells(sel)) + " |")
    return out


def _table_d(rows: list[dict[str, Any]]) -> list[str]:
    out = ["| bits (link/motor) | episodes | RMS e1 after 2.4 s (rad): min, median, max "
           "| max abs e1 from 5 s (rad): min, median, max | RMS torque after 2.4 s (N·m): min, median, max "
           "| RMS torque ≤ goal |", "|---|---|---|---|---|---|"]
    for bits in dict.fromkeys(r["bits"] for r in rows):
        sel = [r for r in rows if r["bits"] == bits]
        cells = [", ".join(_fmt(float(v)) for v in np.percentile([r[key] for r in sel], (0, 50, 100)))
                 for key in ("rms_after", "steady_max", "rms_u_after")]
        u_lim = GOALS[tuple(map(int, bits.split("/")))][2]
        met = sum(not r["diverged"] and r["rms_u_after"] <= u_lim for r in sel)
        out.append(f"| {bits} | {len(sel)} | " + " | ".join(cells) + f" | {met} of {len(sel)} (≤ {u_lim:g} N·m) |")
    return out


def _goal_lines(rows: list[dict[str, Any]]) -> list[str]:
    out = []
    for name, goals in (("goal", GOALS), ("stretch goal", STRETCH)):
        for bits, (e_lim, max_lim, u_lim) in goals.items():
            for observer in ("ESO", "Kalman"):
                sel = [r for r in rows if r["case"] == "paper" and r["variant"] == f"{observer}, {bits[0]}/{bits[1]} bits"]
                if not sel:
                    continue
                r = sel[0]
                ok = (not r["diverged"] and r["rms_after"] <= e_lim and r["rms_u_after"] <= u_lim
                      and (max_lim is None or r["steady_max"] <= max_lim))
                lim = f"RMS e1 ≤ {e_lim:g} rad" + (f", steady max ≤ {max_lim:g} rad" if max_lim else "") + \
                      f", RMS torque ≤ {u_lim:g} N·m"
                out.append(f"- {bits[0]}/{bits[1]} bits, {observer}, {name} ({lim}): "
                           f"{'met' if ok else 'NOT met'} (RMS e1 {_fmt(r['rms_after'])} rad, steady max "
                           f"{_fmt(r['steady_max'])} rad, RMS torque {_fmt(r['rms_u_after'])} N·m)")
    return out


def _write_csv(rows: list[dict[str, Any]], path: Path) -> None:
    keys = list(dict.fromkeys(k for r in rows for k in r))
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=keys)
        writer.writeheader()
        writer.writerows(rows)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m fjm_agents.commands.encoder_report", description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=output_folder, default="docs/hardware/encoders",
                        help="output folder (default docs/hardware/encoders)")
    parser.add_argument("--workers", type=integer(1), default=None, help="threads (default: all cores)")
    parser.add_argument("--skip-tuning", action="store_true", help="leave out grid (c) (the slowest part)")
    args = parser.parse_args(argv)
    from fjm_agents.runners.batch import run_batch
    from fjm_agents.blocks.observers import DEFAULT_BANDWIDTH, DEFAULT_INTENSITY

    episodes = (comparison_episodes() + sweep_episodes() + ([] if args.skip_tuning else tuning_episodes())
                + sensitivity_episodes())
    result = run_batch(episodes, 100_000, workers=args.workers)
    rows = result.rows()
    for row, ep in zip(rows, result.episodes):
        row["controller_kwargs"] = repr(dict(ep.controller_kwargs))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    _write_csv(rows, out / "results.csv")
    by = {t: [r for r in rows if r["table"] == t] for t in "abcd"}
    cmd = "python -m fjm_agents.commands.encoder_report --out " + args.out + (" --skip-tuning" if args.skip_tuning else "")
    lines = [
        "# Encoders and observers: results", "",
        f"Made by `{cmd}` ({len(episodes)} episodes of 10 s at 10 kHz). "
        "RBCFC with the paper's gains; observers with their default options (ESO bandwidth "
        f"{DEFAULT_BANDWIDTH[0]:g}/{DEFAULT_BANDWIDTH[1]:g} rad/s, Kalman intensity "
        f"{DEFAULT_INTENSITY[0]:g}/{DEFAULT_INTENSITY[1]:g} (rad/s²)²/s, link/motor; Kalman R = Δ²/12 + σ² of each "
        "encoder). RMS over the seeds of a case, maxima over them.", "",
        "## Goals on the paper scenario", "", *_goal_lines(by["a"]), "",
        "## (a) Full state vs encoder angles, paper scenario and held-out cases", "", *_table_a(by["a"]), "",
        "## (b) Encoder resolution and angle noise, paper scenario", "", *_table_b(by["b"]), "",
    ]
    if by["c"]:
        lines += ["## (c) The link observer's option on the training distribution (17/13 bits, seeds "
                  f"{', '.join(map(str, TUNING_SEEDS))})", "", *_table_c(by["c"]), ""]
    lines += ["## (d) The Kalman rows' last digits: the link filter's intensity times 1 + k·"
              f"{SENSITIVITY_STEP:g}, k = 1 … {SENSITIVITY_STEPS} (paper scenario)", "", *_table_d(by["d"]), ""]
    (out / "tables.md").write_text("\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
