"""Robustness sweep: tracking metrics over a grid (or a random sample) of plant and disturbance
parameters × controllers × seeds, by the batch simulator (:mod:`fjm_agents.runners.batch`).

    fjm-sweep --load-mass 0.5,0.75,1,1.5,2 --controllers rbcfc,cbc,afcfc --seeds 4 --out runs/sweep
    python -m fjm_agents.commands.sweep --sample 200 --load-mass 0.5:2 --stiffness 0.8:1.2 --noise 0:0.1 --out runs/mc
    fjm-sweep --measure encoders --link-counts 16384,131072 --motor-counts 8192 --controllers rbcfc \
              --controller-kwargs '{"observer": "kalman"}' --out runs/encoders

Parameters (each a comma-separated list of values, or ``low:high`` for a uniform range when
``--sample N`` draws N random points instead of the grid):

* ``--load-mass``: ratio of the true link mass M and inertia I to the paper's (a heavier or
  lighter load of the same shape, the paper's stated future work);
* ``--stiffness``: ratio of the true joint stiffness K to the paper's;
* ``--dist-scale``: multiplies both disturbances (the spec's ``scale``);
* ``--dist-freq``: frequency (Hz) of the disturbance's sinusoids (eq. (51): 1 Hz);
* ``--noise``: standard deviation of the measurement noise on the four states;
* ``--torque-rate``: the actuator's torque slew-rate limit (N·m/s; inf: none);
* ``--torque-lag``: the actuator's first-order lag (s; 0: none) (:mod:`fjm_gym.actuator`);
* ``--link-counts``, ``--motor-counts``: counts per revolution of the link and motor encoders
  (whole numbers >= 2; 0: not quantised) (:mod:`fjm_gym.sensors`).

A parameter not given keeps the scenario's value (``hardware``: its encoders and actuator).
``--measure full|encoders`` sets what is measured (default: the scenario's), and
``--controller-kwargs`` a JSON object of keyword options given to every controller of
``--controllers``, e.g. ``'{"observer": "kalman", "saturation": "aware"}'`` for the RBCFC on
encoders and a torque limit (:class:`fjm_agents.controllers.rbcfc.RBCFC`). Before any episode runs, every
controller is built for every sensor setting of the sweep, so an option a controller rejects (a
misspelt name, a bad value, a full-state controller on ``measure="encoders"``) is reported as an
error naming it.

A sweep of more than 10 000 episodes (``MAX_EPISODES``) is refused, with its size, unless
``--yes`` or a larger ``--max-episodes`` is given, and so is a sweep whose memory (its episodes,
their rows and the batch simulator's tables, :func:`fjm_agents.runners.batch.batch_memory`) exceeds the
memory bound (:mod:`fjm_agents.common.memory`: this machine's memory), whatever ``--yes`` says; an empty
entry in a list (``1,,2``, ``--controllers ,``) is an error. Every flag is checked before any work.

The controllers keep the nominal (paper's) model: only the true plant changes. Episodes run on
all local cores (threads over the compiled kernel), or as Ray tasks on an existing cluster with
``--ray-address`` (the ray extra, ``pip install -e ".[ray]"`` in the clone; every node needs fjm-gym installed).

Writes into ``--out``: ``sweep.csv`` (one row per episode: the parameters, controller, seed and
the metrics of :data:`fjm_agents.runners.batch.METRICS`), ``steady_max_vs_<parameter>.png`` and
``mse_vs_<parameter>.png`` for each swept parameter (the load-mass one always).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import sys
import time
import warnings
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fjm_agents.common._cli import integer, number, output_folder, require_extras
from fjm_agents.controllers.registry import controller_names
from fjm_gym._extras import MissingExtraError, require

__all__ = ["PARAMETERS", "parse_values", "sweep_points", "build_episodes", "check_controllers", "run_sweep", "write_csv",
           "plot_sweep", "main"]

#: Swept parameter -> (command-line option, the paper's value).
PARAMETERS: dict[str, tuple[str, float]] = {
    "load_mass_ratio": ("--load-mass", 1.0),
    "stiffness_ratio": ("--stiffness", 1.0),
    "disturbance_scale": ("--dist-scale", 1.0),
    "disturbance_frequency": ("--dist-freq", 1.0),
    "noise_std": ("--noise", 0.0),
    "torque_rate_limit": ("--torque-rate", math.inf),  # N·m/s; inf: off (FJMConfig.torque_rate_limit None)
    "torque_lag": ("--torque-lag", 0.0),  # s; 0: off (FJMConfig.torque_lag None)
    "link_encoder_counts": ("--link-counts", 0.0),  # counts/rev; 0: not quantised (FJMConfig.link_encoder_counts None)
    "motor_encoder_counts": ("--motor-counts", 0.0),  # the same for FJMConfig.motor_encoder_counts
}
#: Parameters that are FJMConfig fields of the same name, set as swept.
_CONFIG_FIELDS = ("noise_std", "torque_rate_limit", "torque_lag", "link_encoder_counts", "motor_encoder_counts")
#: The sweep's value of those whose FJMConfig value None means "off" (a CSV cell holds a number).
_OFF = {"torque_rate_limit": math.inf, "torque_lag": 0.0, "link_encoder_counts": 0, "motor_encoder_counts": 0}
_COUNTS = ("link_encoder_counts", "motor_encoder_counts")
#: Sweeps of more episodes are refused unless ``--yes`` or a larger ``--max-episodes`` is given
#: (10 000 episodes of 10 s are 10⁹ control steps, minutes on a workstation; a typo in a grid
#: multiplies that quickly).
MAX_EPISODES = 10_000
#: Longest episode (s) a sweep runs: 10⁷ control steps at 10 kHz.
MAX_DURATION = 1000.0
BASE_SCENARIOS = ("paper", "paper-noise", "saturation", "hardware")  # those without per-reset randomisation



def _check_type(name: str, value: Any, types: type | tuple[type, ...], what: str) -> None:
    """A TypeError naming the argument ``name`` unless ``value`` is one of ``types``."""
    if not isinstance(value, types):
        raise TypeError(f"{name} must be {what}, got {type(value).__name__} {value!r}")


def _check_count(name: str, value: Any, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"{name} must be an integer >= {low}, got {type(value).__name__} {value!r}")
    if value < low:
        raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
    return int(value)


def _names(name: str, value: Any) -> list[str]:
    """A sequence of strings (a lone string is refused: it is not a list of its letters)."""
    if isinstance(value, str) or not isinstance(value, Iterable):
        raise TypeError(f"{name} must be a list of names, got {type(value).__name__} {value!r}")
    value = list(value)
    for item in value:
        _check_type(name, item, str, "a list of names")
    return value


def _check_rows(rows: Any) -> None:
    if isinstance(rows, (str, bytes, Mapping)) or not isinstance(rows, Sequence) or \
            not all(isinstance(r, Mapping) for r in rows):
        raise TypeError(f"rows must be a list of dicts (run_sweep's rows), got {type(rows).__name__}")


def _check_episodes(episodes: Any) -> list:
    from fjm_agents.runners.batch import Episode

    if isinstance(episodes, (str, bytes, Mapping)) or not isinstance(episodes, Iterable):
        raise TypeError(f"episodes must be a list of Episode objects (build_episodes makes them), "
                        f"got {type(episodes).__name__}")
    episodes = list(episodes)
    for ep in episodes:
        _check_type("episodes", ep, Episode, "a list of Episode objects (build_episodes makes them)")
    return episodes


def parse_values(text: str, name: str) -> list[float] | tuple[float, float]:
    """``"a,b,c"`` -> ``[a, b, c]``; ``"lo:hi"`` -> ``(lo, hi)`` (a range, for ``--sample``)."""
    _check_type("text", text, str, "a string such as '0.5,1,2' or '0.5:2'")
    _check_type("name", name, str, "the option's name, a string")
    try:
        if ":" in text:
            lo, hi = (float(v) for v in text.split(":"))
            if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
                raise ValueError
            return (lo, hi)
        parts = [v.strip() for v in text.split(",")]
        if not all(parts):  # "1,,2" or "1," is a typo, not the list [1, 2]
            raise ValueError
        values = [float(v) for v in parts]
        if not all(math.isfinite(v) for v in values):
            raise ValueError
        return values
    except ValueError:
        raise ValueError(f"{name} must be a comma-separated list of numbers or 'low:high', got {text!r}") from None


def sweep_points(values: dict[str, list[float] | tuple[float, float]], sample: int = 0,
                 seed: int = 0) -> list[dict[str, float]]:
    """The parameter points: the full grid of the lists, or ``sample`` random points (a range is
    drawn uniformly, a list uniformly among its values).

    :param values: parameter name (:data:`PARAMETERS`) -> list of values or ``(low, high)``.
    :param sample: 0 for the grid, else the number of random points.
    :param seed: seed of the random points.
    """
    names = list(PARAMETERS)
    _check_type("values", values, Mapping, "a dict of parameter name -> list of values or (low, high)")
    sample = _check_count("sample", sample, 0)
    seed = _check_count("seed", seed, 0)
    unknown = set(values) - set(names)
    if unknown:
        raise ValueError(f"unknown sweep parameter(s) {sorted(unknown)}; allowed: {names}")
    for n, v in values.items():
        ok = isinstance(v, (list, tuple)) and len(v) > 0 and all(
            isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, bool) for x in v)
        if not ok or (isinstance(v, tuple) and len(v) != 2):
            raise TypeError(f"values[{n!r}] must be a non-empty list of numbers or a (low, high) tuple, got {v!r}")
    full = {n: values.get(n, [PARAMETERS[n][1]]) for n in names}
    if sample:
        rng = np.random.default_rng(seed)
        points = []
        for _ in range(sample):
            point = {}
            for n in names:
                v = full[n]
                point[n] = float(rng.uniform(*v)) if isinstance(v, tuple) else float(v[rng.integers(len(v))])
            points.append(point)
        return points
    ranges = [n for n in names if isinstance(full[n], tuple)]
    if ranges:
        raise ValueError(f"ranges 'low:high' need --sample N; give lists for {ranges}")
    grids = np.meshgrid(*[np.asarray(full[n], dtype=float) for n in names], indexing="ij")
    return [dict(zip(names, (float(g.flat[i]) for g in grids))) for i in range(grids[0].size)]


def _check_point(point: dict[str, float]) -> None:
    if not isinstance(point, Mapping) or set(point) != set(PARAMETERS):
        raise TypeError(f"points must be dicts with the keys {list(PARAMETERS)} (sweep_points makes them), got {point!r}")
    for name in ("load_mass_ratio", "stiffness_ratio"):
        if not point[name] > 0:
            raise ValueError(f"{PARAMETERS[name][0]} values must be > 0, got {point[name]}")
    if point["disturbance_frequency"] < 0 or point["noise_std"] < 0:
        raise ValueError(f"{PARAMETERS['disturbance_frequency'][0]} and {PARAMETERS['noise_std'][0]} must be >= 0")
    if not (point["torque_rate_limit"] > 0 and point["torque_lag"] >= 0):
        raise ValueError(f"{PARAMETERS['torque_rate_limit'][0]} values must be > 0 and {PARAMETERS['torque_lag'][0]} "
                         f"values >= 0, got {point['torque_rate_limit']}, {point['torque_lag']}")
    for name in _COUNTS:
        counts = point[name]
        if not (counts == 0 or (counts >= 2 and counts == int(counts))):
            hint = " (a range 'lo:hi' draws fractions: give a list)" if counts != int(counts) else ""
            raise ValueError(f"{PARAMETERS[name][0]} values must be whole numbers of counts per revolution >= 2 "
                             f"(e.g. 131072 for 17 bits) or 0 (not quantised), got {counts:g}{hint}")


def build_episodes(points: Sequence[dict[str, float]], controllers: Sequence[str], seeds: Sequence[int],
                   scenario: str = "paper", swept: Sequence[str] = (), measure: str | None = None,
                   controller_kwargs: Mapping[str, Any] | None = None) -> list:
    """One :class:`fjm_agents.runners.batch.Episode` per point × controller × seed.

    :param points: from :func:`sweep_points`.
    :param controllers: registered controllers' names (:func:`fjm_agents.controllers.registry.controller_names`).
    :param seeds: reset seeds.
    :param scenario: the FJM-v0 scenario swept around (:data:`BASE_SCENARIOS`).
    :param swept: the parameters that are swept; the others keep the scenario's value (its noise,
        its disturbance, its encoders, its actuator), and the rows are labelled with it.
    :param measure: FJMConfig's ``measure`` (``"full"`` or ``"encoders"``; None: the scenario's).
    :param controller_kwargs: keyword options of every controller (None: its defaults).
    """
    from fjm_agents.runners.batch import Episode
    from fjm_gym.disturbances import DISTURBANCE_PRESETS
    from fjm_gym.scenarios import make_config
    from fjm_gym.sensors import check_measure

    if isinstance(points, Mapping) or not isinstance(points, Sequence):
        raise TypeError(f"points must be a list of parameter dicts (sweep_points makes them), got {type(points).__name__}")
    controllers = _names("controllers", controllers)
    if isinstance(seeds, (str, bytes)) or not isinstance(seeds, Iterable):
        raise TypeError(f"seeds must be a list (or range) of integer seeds, got {type(seeds).__name__} {seeds!r}")
    seeds = list(seeds)
    for seed in seeds:
        _check_count("seeds", seed, 0)
    _check_type("scenario", scenario, str, f"one of {BASE_SCENARIOS}")
    swept = _names("swept", swept)
    unknown = set(swept) - set(PARAMETERS)
    if unknown:
        raise ValueError(f"swept must name parameters among {list(PARAMETERS)}, got {sorted(unknown)}")
    if scenario not in BASE_SCENARIOS:
        raise ValueError(f"scenario must be one of {BASE_SCENARIOS} (no per-reset randomisation), got {scenario!r}")
    if measure is not None:
        check_measure(measure)
    if controller_kwargs is not None and not isinstance(controller_kwargs, Mapping):
        raise TypeError(f"controller_kwargs must be a dict of controller options, got {type(controller_kwargs).__name__}")
    for c in controllers:
        if c not in controller_names():
            raise ValueError(f"controllers must be among {controller_names()}, got {c!r}")
    base = make_config(scenario)
    dist = base.disturbance
    dist = dict(DISTURBANCE_PRESETS[dist]) if isinstance(dist, str) else dict(dist)
    episodes = []
    for point in points:
        _check_point(point)
        p = base.params
        config: dict[str, Any] = {
            "params": p.replace(M=p.M * point["load_mass_ratio"], I=p.I * point["load_mass_ratio"],
                                K=p.K * point["stiffness_ratio"]),
            "nominal_params": base.nominal,
        }
        spec = {"w1": [dict(t) for t in dist.get("w1", [])], "w2": [dict(t) for t in dist.get("w2", [])],
                "scale": dist.get("scale", 1.0) * point["disturbance_scale"]}
        if "disturbance_frequency" in swept:
            for term in spec["w1"] + spec["w2"]:
                if term["kind"] in ("sine", "cosine"):
                    term["frequency"] = point["disturbance_frequency"]
        config["disturbance"] = spec
        if measure is not None:
            config["measure"] = measure
        labels = dict(point)
        for name in _CONFIG_FIELDS:
            if name in swept:
                value = int(point[name]) if name in _COUNTS else point[name]
                config[name] = None if name in _OFF and value == _OFF[name] else value
                labels[name] = value
            elif name == "noise_std":
                labels[name] = float(max(base.noise_std))
            else:
                value = getattr(base, name)
                labels[name] = _OFF[name] if value is None else value
        for controller in controllers:
            for seed in seeds:
                episodes.append(Episode(controller=controller, seed=int(seed), scenario=scenario, config=config,
                                        controller_kwargs=dict(controller_kwargs or {}), labels=labels))
    return episodes


def check_controllers(episodes: Sequence) -> None:
    """Build the controllers of ``episodes`` for every sensor setting among them, before the
    sweep runs: an option a controller rejects (an unknown name, a bad value, a full-state
    controller on ``measure="encoders"``, a Kalman observer on exact readings) raises here, as a
    ValueError naming the controller, instead of from a worker thread or a Ray task.

    A controller is built from its env's nominal model, ``dt``, ``u_max`` and sensors, and a sweep
    changes only the sensors (the encoder counts, the noise), so one episode per controller and
    sensor setting is run for one control step (:func:`fjm_agents.runners.batch.run_batch`, whose
    controller cache the sweep then reuses).
    """
    from fjm_agents.runners.batch import run_batch
    from fjm_agents.controllers.sampling import ModelMismatchWarning

    episodes = _check_episodes(episodes)
    firsts: dict[tuple, Any] = {}
    for ep in episodes:
        sensors = tuple(ep.config.get(name) for name in ("measure", *_COUNTS, "noise_std"))
        firsts.setdefault((ep.controller, *sensors), ep)
    for controller in dict.fromkeys(key[0] for key in firsts):
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", ModelMismatchWarning)  # the sweep's own run_batch reports it
                run_batch([ep for key, ep in firsts.items() if key[0] == controller], 1)
        except (ValueError, TypeError) as exc:
            raise ValueError(f"{controller}: {exc}") from None


def _parse_controller_kwargs(text: str | None) -> dict[str, Any]:
    """``--controller-kwargs``: a JSON object (None: no options)."""
    if text is None:
        return {}
    try:
        value = json.loads(text)
    except ValueError:
        value = None
    if not isinstance(value, dict):
        raise ValueError(f"--controller-kwargs must be a JSON object of controller options, e.g. "
                         f"'{{\"observer\": \"kalman\"}}', got {text!r}")
    return value


def _run_chunk(episodes: list, n_steps: int) -> dict[str, np.ndarray]:
    """A Ray task: a chunk of episodes on one core of its node."""
    from fjm_agents.runners.batch import run_batch

    return run_batch(episodes, n_steps, workers=1).metrics


def _connect_ray(address: str):
    """Ray (the ray extra), connected to the cluster at ``address``."""
    ray = require("ray", "ray")
    ray.init(address=address, ignore_reinit_error=True)
    return ray


def _run_on_ray(episodes: list, n_steps: int, address: str, chunk: int, bar: Any) -> dict[str, np.ndarray]:
    try:
        ray = _connect_ray(address)
    except MissingExtraError as exc:
        raise SystemExit(f"fjm-sweep --ray-address: {exc}") from None
    task = ray.remote(num_cpus=1)(_run_chunk)
    chunks = [episodes[i:i + chunk] for i in range(0, len(episodes), chunk)]
    refs = [task.remote(c, n_steps) for c in chunks]
    size = {ref: len(c) for ref, c in zip(refs, chunks)}
    results = {}
    pending = list(refs)
    while pending:
        done, pending = ray.wait(pending, num_returns=1)
        for ref in done:
            results[ref] = ray.get(ref)
            bar.update(size[ref])
    parts = [results[ref] for ref in refs]
    return {name: np.concatenate([p[name] for p in parts]) for name in parts[0]}


def run_sweep(episodes: list, n_steps: int, workers: int | None = None, ray_address: str | None = None,
              chunk: int = 50) -> tuple[list[dict[str, Any]], float]:
    """Run the episodes with a progress bar; returns one row per episode and the wall time (s).

    :param episodes: from :func:`build_episodes`.
    :param n_steps: control steps per episode.
    :param workers: local threads (None: all cores).
    :param ray_address: an existing Ray cluster's address (None: run locally).
    :param chunk: episodes per Ray task.
    """
    from tqdm.auto import tqdm

    from fjm_agents.runners.batch import BatchResult, run_batch

    episodes = _check_episodes(episodes)
    if ray_address is not None:
        _check_type("ray_address", ray_address, str, "None or a Ray cluster's address ('auto', 'ray://…')")
        chunk = _check_count("chunk", chunk, 1)
        _check_count("n_steps", n_steps, 1)
    start = time.perf_counter()
    with tqdm(total=len(episodes), unit="episode", desc="sweep") as bar:
        if ray_address:
            metrics = _run_on_ray(episodes, n_steps, ray_address, chunk, bar)
            result = BatchResult(episodes=episodes, metrics=metrics, trajectories=None, wall_time=0.0)
        else:
            result = run_batch(episodes, n_steps, workers=workers, progress=bar.update)
    wall = time.perf_counter() - start
    rows = []
    for i, row in enumerate(result.rows()):
        rows.append({"episode": i, **row})
    return rows, wall


CSV_COLUMNS = ("episode", "controller", "seed", *PARAMETERS, "t_s", "mse", "steady_max", "rms_steady", "rms_after",
               "max_abs_u", "diverged", "steps")


def write_csv(rows: list[dict[str, Any]], path: Path) -> None:
    """``sweep.csv``: the columns :data:`CSV_COLUMNS`, one row per episode."""
    _check_rows(rows)
    _check_type("path", path, (str, os.PathLike), "a file path")
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=CSV_COLUMNS, extrasaction="ignore")
        writer.writeheader()
        for row in rows:
            writer.writerow({k: (int(v) if isinstance(v, (bool, np.bool_)) else v) for k, v in row.items()})


def plot_sweep(rows: list[dict[str, Any]], parameter: str, metric: str, path: Path, grid: bool) -> None:
    """``metric`` against ``parameter`` for each controller: the median over the other parameters
    and the seeds with its min–max band (a grid), or every episode (a random sample). Diverged
    episodes have no metric: they are counted in the legend and marked × along the top edge."""
    _check_rows(rows)
    if parameter not in PARAMETERS:
        raise ValueError(f"parameter must be one of {list(PARAMETERS)}, got {parameter!r}")
    if metric not in ("steady_max", "mse"):
        raise ValueError(f"metric must be 'steady_max' or 'mse', got {metric!r}")
    _check_type("path", path, (str, os.PathLike), "a file path")
    require("plots", "matplotlib").use("Agg")
    plt = require("plots", "matplotlib.pyplot")

    label = {"steady_max": "steady max |e1| (rad), t ≥ 5 s", "mse": "e1 MSE 0.4–2.4 s (rad²)"}[metric]
    fig, ax = plt.subplots(figsize=(7.4, 4.2))
    for controller in dict.fromkeys(r["controller"] for r in rows):
        mine = [r for r in rows if r["controller"] == controller]
        ok = [r for r in mine if not r["diverged"] and np.isfinite(r[metric])]
        diverged = [r[parameter] for r in mine if r["diverged"]]
        name = controller.upper() + (f" ({len(diverged)} diverged)" if diverged else "")
        color = None
        if ok:
            xs = np.array([r[parameter] for r in ok])
            ys = np.array([r[metric] for r in ok])
            if grid:
                ux = np.unique(xs)
                med = np.array([np.median(ys[xs == u]) for u in ux])
                line, = ax.plot(ux, med, "o-", label=name)
                lo = np.array([ys[xs == u].min() for u in ux])
                hi = np.array([ys[xs == u].max() for u in ux])
                ax.fill_between(ux, lo, hi, color=line.get_color(), alpha=0.2, linewidth=0)
            else:
                line, = ax.plot(xs, ys, ".", alpha=0.6, label=name)
            color = line.get_color()
        else:
            color = ax.plot([], [], "o-", label=name)[0].get_color()
        if diverged:
            ax.plot(diverged, np.full(len(diverged), 0.97), "x", color=color, transform=ax.get_xaxis_transform(),
                    clip_on=False)
    ax.set_yscale("log")
    ax.set_xlabel(parameter.replace("_", " "))
    ax.set_ylabel(label)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="small")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


#: Bytes per point of a sweep in Python (its dict, its episodes' config and labels), beside its
#: episodes (:func:`fjm_agents.runners.batch.batch_memory` with ``built=True``).
_POINT_BYTES = 4096


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="fjm-sweep", description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    for name, (option, default) in PARAMETERS.items():
        parser.add_argument(option, dest=name, default=None,
                            help=f"values of {name.replace('_', ' ')}: a list 'a,b,…' or a range 'lo:hi' "
                                 f"(with --sample); default: the scenario's (paper: {default:g})"
                                 + (f"; {_OFF[name]:g}: none" if name in _OFF else ""))
    parser.add_argument("--controllers", default=",".join(controller_names()),
                        help=f"comma-separated, among {', '.join(controller_names())} (default: all)")
    parser.add_argument("--seeds", type=integer(1), default=1, help="seeds 0 … N−1 per point and controller (default 1)")
    parser.add_argument("--sample", type=integer(0), default=0, help="N random points instead of the grid")
    parser.add_argument("--sample-seed", type=integer(0), default=None,
                        help="seed of the random points of --sample (>= 0; default 0)")
    parser.add_argument("--duration", type=number(0, MAX_DURATION, low_open=True), default=10.0,
                        help=f"seconds per episode, at most {MAX_DURATION:g} (default 10)")
    parser.add_argument("--scenario", default="paper", choices=BASE_SCENARIOS, help="the FJM-v0 scenario swept around")
    parser.add_argument("--measure", default=None, choices=("full", "encoders"),
                        help="what is measured: the four states, or the link and motor angles only (the RBCFC then "
                             "needs an observer: --controller-kwargs '{\"observer\": \"kalman\"}'); default: the "
                             "scenario's")
    parser.add_argument("--controller-kwargs", default=None, metavar="JSON",
                        help="keyword options of every controller of --controllers, a JSON object, e.g. "
                             "'{\"observer\": \"eso\", \"observer_bandwidth\": [350, 200]}' or "
                             "'{\"saturation\": \"aware\"}' (RBCFC) or '{\"preset\": \"tuned-2Nm\"}'")
    parser.add_argument("--out", type=output_folder, default="runs/sweep",
                        help="output directory, created if missing (default runs/sweep)")
    parser.add_argument("--workers", type=integer(1), default=None, help="local threads (default: all cores)")
    parser.add_argument("--ray-address", default=None, help="address of an existing Ray cluster ('auto', 'ray://…')")
    parser.add_argument("--ray-chunk", type=integer(1), default=None,
                        help="episodes per Ray task, with --ray-address (default 50)")
    parser.add_argument("--max-episodes", type=integer(1), default=MAX_EPISODES,
                        help=f"refuse a sweep of more episodes than this (default {MAX_EPISODES})")
    parser.add_argument("--yes", action="store_true",
                        help="run a sweep of any size (no --max-episodes limit; the memory bound still holds)")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    from fjm_agents.runners.batch import batch_memory, default_workers
    from fjm_agents.common.memory import check_memory
    from fjm_gym.scenarios import make_config

    parser = _parser()
    args = parser.parse_args(argv)
    # an option that would do nothing in this run is refused, not ignored
    for given, needs, why in ((args.ray_chunk is not None, args.ray_address, "--ray-chunk: episodes per Ray task, "
                               "only with --ray-address"),
                              (args.workers is not None, not args.ray_address, "--workers: local threads; with "
                               "--ray-address the cluster runs the episodes"),
                              (args.sample_seed is not None, args.sample, "--sample-seed: the seed of --sample's "
                               "random points, only with --sample N")):
        if given and not needs:
            parser.error(why)
    try:
        values = {n: parse_values(getattr(args, n), PARAMETERS[n][0])
                  for n in PARAMETERS if getattr(args, n) is not None}
        controllers = [c.strip() for c in args.controllers.split(",")]
        if not all(c in controller_names() for c in controllers):
            raise ValueError(f"--controllers must be a comma-separated list of {controller_names()}, "
                             f"got {args.controllers!r}")
        n_points = args.sample or math.prod(len(v) for v in values.values() if isinstance(v, list))
        n_episodes = n_points * len(controllers) * args.seeds
        if n_episodes > args.max_episodes and not args.yes:
            raise ValueError(f"this sweep has {n_points} points × {len(controllers)} controllers × {args.seeds} seeds = "
                             f"{n_episodes} episodes, more than --max-episodes {args.max_episodes}; pass --yes or a "
                             f"larger --max-episodes to run it")
        dt = make_config(args.scenario).dt
        n_steps = max(1, int(round(args.duration / dt)))
        workers = args.workers or default_workers()
        check_memory(batch_memory(n_episodes, n_steps, 0, workers, built=True) + n_points * _POINT_BYTES,
                     f"this sweep of {n_points} points × {len(controllers)} controllers × {args.seeds} seeds = "
                     f"{n_episodes} episodes of {n_steps} steps (--duration {args.duration:g})",
                     "give fewer points, controllers or --seeds, or a shorter --duration")
        points = sweep_points(values, args.sample, 0 if args.sample_seed is None else args.sample_seed)
        swept = [n for n in PARAMETERS if n in values]
        episodes = build_episodes(points, controllers, range(args.seeds), args.scenario, swept, args.measure,
                                  _parse_controller_kwargs(args.controller_kwargs))
        # before any work: the plots are drawn last, and the cluster is where the episodes run
        require_extras(parser, [("plots", "matplotlib")] + ([("ray", "ray")] if args.ray_address else []))
        check_controllers(episodes)
    except ValueError as exc:
        parser.error(str(exc))
    if args.ray_address:
        try:
            _connect_ray(args.ray_address)
        except Exception as exc:  # whatever Ray raises for an address it cannot reach
            parser.error(f"--ray-address {args.ray_address!r}: cannot connect to a Ray cluster there: "
                         f"{str(exc).splitlines()[0] if str(exc) else type(exc).__name__}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print(f"fjm-sweep: {len(points)} points × {len(controllers)} controllers × {args.seeds} seeds = "
          f"{len(episodes)} episodes of {n_steps} steps ({n_steps * dt:g} s)")
    rows, wall = run_sweep(episodes, n_steps, args.workers, args.ray_address, args.ray_chunk or 50)
    write_csv(rows, out / "sweep.csv")
    plotted = [n for n in PARAMETERS if n in values and len({r[n] for r in rows}) > 1] or ["load_mass_ratio"]
    for parameter in plotted:
        for metric in ("steady_max", "mse"):
            plot_sweep(rows, parameter, metric, out / f"{metric}_vs_{parameter}.png", grid=not args.sample)
    steps = sum(r["steps"] for r in rows)
    print(f"fjm-sweep: {len(rows)} episodes, {steps:.3g} steps in {wall:.1f} s ({steps / wall / 1e6:.2f} M steps/s); "
          f"{sum(bool(r['diverged']) for r in rows)} diverged; wrote {out / 'sweep.csv'} and {len(plotted) * 2} plots")
    for controller in controllers:
        mine = [r["steady_max"] for r in rows if r["controller"] == controller and np.isfinite(r["steady_max"])]
        if mine:
            print(f"  {controller:6s} steady max |e1| (t >= 5 s): median {np.median(mine):.3g} rad, "
                  f"worst {np.max(mine):.3g} rad over {len(mine)} episodes")
    return 0


if __name__ == "__main__":
    sys.exit(main())
