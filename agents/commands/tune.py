"""Gain tuning of the reference controllers on the training distribution (``fjm-tune``).

Tunes a registered controller's gains (RBCFC, CBC, AFCFC, LADRC, ...: :data:`SEARCH_SPACES`, each
controller's ``search_space``) with Optuna on the
batch simulator (:func:`fjm_agents.runners.batch.run_batch`) and writes the best feasible gains as a preset
(:mod:`fjm_agents.controllers.presets`), loadable by name: ``RBCFC(env, preset="tuned-2Nm")``.

**Objective**: the mean RMS e1 after the transient (t > 2.4 s, as ``fjm-benchmark``) over the
*tuning set*: ``--tuning-seeds`` episodes of the ``randomized`` scenario (the training
distribution, :data:`fjm_agents.common.heldout.TRAIN_ENV`), ``--episode-seconds`` long, with seeds from
:data:`TUNING_SEED_START` on, asserted disjoint from the validation seeds and from every seed of
the held-out suite (which is never run here).

**Constraints** (a trial is feasible when every value is <= 0):

1. ``divergences``: episodes that left the state bounds, on the tuning set, its noisy copy
   (below) and the *robustness set* (:data:`ROBUSTNESS_VARIANTS`: every tuning seed with the
   true stiffness ×0.7 and ×1.3, motor inertia ×0.7 and ×1.5, link load ×0.9 and ×2; all well
   outside the training distribution's ±5 % and ×1–1.5; the paper gains themselves fail the
   stiffness ×1.3 and motor inertia ×0.7 variants); on the
   robustness set an episode whose RMS torque after the transient exceeds
   :data:`ROBUST_TORQUE_LIMIT` counts too (a bounded limit cycle at the torque limit is no
   better than a divergence: the paper gains do that with the motor inertia ×0.7);
2. ``rms_torque``: the larger of the tuning set's mean RMS torque after the transient and that
   of its *noisy copy* (the same episodes with :data:`NOISE_STD` measurement noise), over
   ``--budget`` (N·m), minus 1. Without noise the torque is what the plant needs (≈ 0.23 N·m
   on the tuning set, for the paper gains and for tuned gains alike), so a noise-free budget
   binds nothing; what gains change is how much sensor noise they turn into torque (the paper
   gains: 2.7 N·m with 1 mrad noise; gains with fast observers: hundreds). The noisy copy
   enters no objective;
3. ``startup_peak``: the largest ratio, over the tuning episodes, of the start-up peak torque
   (max |u| for t <= 2.4 s) to the paper gains' own peak on the same episode, minus
   ``--peak-ratio`` (default 1: never above the paper gains' peak);
4. ``worse_than_paper``: the largest ratio, over the tuning episodes, of the RMS e1 to the paper
   gains' on the same episode, minus 1 (worse on no tuning episode; ``--allow-worse`` drops it).

The robustness set is run only when a trial meets the other constraints on the tuning set
(otherwise its divergence count is not measured, the trial is infeasible anyway, and its user
attribute ``robustness`` says ``"skipped"``). An episode that diverged counts
:data:`DIVERGED_RMS` in the objective.

**Samplers** (``--sampler``), seeded; a study starts with the paper gains (trial 0), so its best
is never worse than them:

* ``tpe`` (default): Optuna's TPE (multivariate, constrained: it models the constraints and
  steers towards the feasible region), a global search over :data:`SEARCH_SPACES`;
* ``cmaes``: Optuna's CMA-ES, a local search around ``--start-from`` (a preset, typically one
  tuned at a tighter budget, hence feasible here) with steps of ×1.65 in the gains, the named
  choices fixed at the start point's. It takes no constraints, so an infeasible trial's value
  is ``DIVERGED_RMS·(1 + total violation)``: CMA-ES uses only the ranking of the values, and this
  ranks every infeasible trial below every feasible one and the infeasible ones by violation
  (the trial's true objective is kept in its ``objective`` attribute).

TPE first because it needs no start point and handles the constraints itself; CMA-ES for a
looser budget, where the tighter budget's preset is already feasible and the feasible region is
narrow (robustness against a stiffer spring needs a low k2): a local search around it.

**Resuming, several processes**: with ``--storage sqlite:///tune.db --study-name NAME`` the trials
are kept in the database; the same command again continues the study (``--n-trials`` more, the
sampler seeded with ``--seed`` plus the trials already there). Several processes (or machines,
with a server database URL such as ``postgresql://…``) can work on one study at once through the
same ``--storage`` and ``--study-name``; give each its own ``--seed``.
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import platform
import shlex
import sys
import time
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fjm_agents.controllers import POLICIES
from fjm_agents.common._cli import folder_problem, integer, number, require_extras
from fjm_agents.runners.batch import Episode, batch_memory, default_workers, run_batch
from fjm_agents.common.heldout import HELDOUT_CASES, TRAIN_ENV, VALIDATION_SEEDS
from fjm_agents.common.memory import check_memory
from fjm_agents.runners.metrics import PAPER_DEFINITIONS
from fjm_agents.controllers.presets import PRESET_DIR, check_preset_name, preset_gains, save_preset
from fjm_gym._extras import require
from fjm_gym.params import PAPER_PARAMS

try:
    from fjm_agents.controllers.sampling import ModelMismatchWarning as _ModelMismatchWarning
    from fjm_agents.controllers.sampling import SamplingWarning as _SamplingWarning
except ImportError:  # a controller package without the sampling check
    _SamplingWarning = _ModelMismatchWarning = None

__all__ = [
    "SEARCH_SPACES", "ROBUSTNESS_VARIANTS", "TUNING_SEED_START", "MAX_TUNING_SEEDS", "DIVERGED_RMS", "ROBUST_TORQUE_LIMIT",
    "TuningSet", "Evaluation", "Reference", "TuneRefused", "paper_reference", "evaluate_gains", "open_storage", "tune",
    "best_feasible", "preset_record", "heldout_seeds", "main",
]

def __getattr__(name: str):
    """``SEARCH_SPACES``: each registered controller's tunable gains, a range ``(low, high)``
    (sampled on a log scale) or a list of choices (a named option), read from its
    :attr:`fjm_agents.controllers.registry.ControllerSpec.search_space` at each use; the controllers without one
    are not tunable."""
    if name == "SEARCH_SPACES":
        return _search_spaces()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def _search_spaces() -> dict[str, dict[str, tuple[float, float] | list[str]]]:
    from fjm_agents.controllers.registry import REGISTRY

    return {name: dict(spec.search_space) for name, spec in REGISTRY.items() if spec.search_space}


#: ``--sampler`` choices, and the CMA-ES initial step in the log of the gains (×1.65).
SAMPLERS = ("tpe", "cmaes")
CMAES_SIGMA0 = 0.5

#: First seed of the tuning set (the seeds are consecutive from here).
TUNING_SEED_START = 700_000
#: The most tuning seeds: those from :data:`TUNING_SEED_START` up to the first validation seed.
MAX_TUNING_SEEDS = min(s for s in VALIDATION_SEEDS if s > TUNING_SEED_START) - TUNING_SEED_START

#: RMS e1 (rad) an episode that diverged counts in the objective: far above any tracking error.
DIVERGED_RMS = 1.0

#: RMS torque after the transient (N·m) above which a robustness episode counts as failed:
#: 50× the default budget, far above what any of them needs (the paper gains: ≈ 0.2–3 N·m).
ROBUST_TORQUE_LIMIT = 100.0


def _scaled(**factors: float) -> dict[str, float]:
    return {name: getattr(PAPER_PARAMS, name) * f for name, f in factors.items()}


#: The robustness set: FJM-v0 overrides of the ``randomized`` scenario, run with every tuning
#: seed (its disturbances, references and initial angles); the true plant is fixed at the
#: paper's parameters scaled as named (no ±5 % spread), the controller keeps the nominal model.
ROBUSTNESS_VARIANTS: dict[str, dict[str, Any]] = {
    "K x0.7": {"params": {**asdict(PAPER_PARAMS), **_scaled(K=0.7)}, "param_spread": 0.0, "load_mass_ratio": None},
    "K x1.3": {"params": {**asdict(PAPER_PARAMS), **_scaled(K=1.3)}, "param_spread": 0.0, "load_mass_ratio": None},
    "J x0.7": {"params": {**asdict(PAPER_PARAMS), **_scaled(J=0.7)}, "param_spread": 0.0, "load_mass_ratio": None},
    "J x1.5": {"params": {**asdict(PAPER_PARAMS), **_scaled(J=1.5)}, "param_spread": 0.0, "load_mass_ratio": None},
    "load x0.9": {"param_spread": 0.0, "load_mass_ratio": (0.9, 0.9)},
    "load x2": {"param_spread": 0.0, "load_mass_ratio": (2.0, 2.0)},
}

#: Measurement noise (rad, rad/s on every state) of the tuning set's noisy copy.
NOISE_STD = 1e-3


def heldout_seeds() -> set[int]:
    """Every seed the held-out suite and the training validation use."""
    return {s for _, _, seeds in HELDOUT_CASES.values() for s in seeds} | set(VALIDATION_SEEDS)


@dataclass(frozen=True)
class TuningSet:
    """The episodes a tuning run evaluates.

    :param n_seeds: tuning episodes (seeds ``TUNING_SEED_START`` …).
    :param episode_seconds: episode length (s); must exceed the transient (2.4 s).
    :param robustness: run the robustness set (:data:`ROBUSTNESS_VARIANTS`).
    """

    n_seeds: int = 16
    episode_seconds: float = 5.0
    robustness: bool = True
    scenario: str = field(default=TRAIN_ENV["scenario"], init=False)

    def __post_init__(self) -> None:
        if isinstance(self.n_seeds, bool) or not isinstance(self.n_seeds, (int, np.integer)) \
                or not 1 <= self.n_seeds <= MAX_TUNING_SEEDS:
            raise ValueError(f"n_seeds must be an integer in [1, {MAX_TUNING_SEEDS}] (the seeds from {TUNING_SEED_START} "
                             f"on, below the first validation seed), got {self.n_seeds!r}")
        lo = PAPER_DEFINITIONS.mse_window[1]
        if isinstance(self.episode_seconds, bool) or not isinstance(self.episode_seconds, (int, float)) \
                or not math.isfinite(self.episode_seconds) or not self.episode_seconds > lo + 0.1:
            raise ValueError(f"episode_seconds must be a finite number that exceeds the transient ({lo} s) by > 0.1 s, "
                             f"got {self.episode_seconds!r}")
        if not isinstance(self.robustness, bool):
            raise TypeError(f"robustness must be True or False, got {self.robustness!r}")
        if set(TRAIN_ENV) != {"scenario"}:
            raise RuntimeError(f"the tuning set knows the training scenario only; TRAIN_ENV is {TRAIN_ENV}")
        # the seeds are a range: compared with the forbidden ones without making them
        overlap = {s for s in heldout_seeds() if TUNING_SEED_START <= s < TUNING_SEED_START + self.n_seeds}
        if overlap:  # the tuner must never see a held-out or validation episode
            raise RuntimeError(f"tuning seeds overlap the held-out/validation seeds: {sorted(overlap)}")

    @property
    def seeds(self) -> tuple[int, ...]:
        return tuple(range(TUNING_SEED_START, TUNING_SEED_START + self.n_seeds))

    def n_steps(self, dt: float = 1e-4) -> int:
        return int(round(self.episode_seconds / dt))

    def memory(self, workers: int | None = None) -> int:
        """The memory (bytes) of its largest batch, an upper estimate (:func:`fjm_agents.runners.batch.batch_memory`):
        the robustness set (every seed × :data:`ROBUSTNESS_VARIANTS`), else the tuning set and its
        noisy copy, with the Episode objects."""
        n = self.n_seeds * (len(ROBUSTNESS_VARIANTS) if self.robustness else 2)
        return batch_memory(n, self.n_steps(), 0, workers or default_workers(), built=True)

    def episodes(self, controller: str, gains: Mapping[str, Any]) -> list[Episode]:
        return [Episode(controller, s, self.scenario, controller_kwargs=dict(gains)) for s in self.seeds]

    def noisy_episodes(self, controller: str, gains: Mapping[str, Any]) -> list[Episode]:
        return [Episode(controller, s, self.scenario, config={"noise_std": NOISE_STD}, controller_kwargs=dict(gains))
                for s in self.seeds]

    def robustness_episodes(self, controller: str, gains: Mapping[str, Any]) -> list[Episode]:
        return [Episode(controller, s, self.scenario, config=cfg, controller_kwargs=dict(gains), labels={"variant": v})
                for v, cfg in ROBUSTNESS_VARIANTS.items() for s in self.seeds]

    def describe(self) -> dict[str, Any]:
        """A JSON-able definition (for the preset file)."""
        return {"scenario": self.scenario, "seeds": [self.seeds[0], self.seeds[-1]], "n_seeds": self.n_seeds,
                "episode_seconds": self.episode_seconds, "metrics_after_s": PAPER_DEFINITIONS.mse_window[1],
                "noisy_copy_noise_std": NOISE_STD,
                "robustness_variants": {k: {kk: vv for kk, vv in v.items() if kk != "params"} |
                                        ({"params": {kk: vv for kk, vv in v["params"].items()
                                                     if vv != getattr(PAPER_PARAMS, kk)}} if "params" in v else {})
                                        for k, v in ROBUSTNESS_VARIANTS.items()} if self.robustness else {}}


@dataclass
class Evaluation:
    """One gain set on a tuning set: the objective, the constraint values (<= 0: met) and the
    figures behind them."""

    objective: float
    constraints: dict[str, float]
    rms_e1: np.ndarray
    rms_torque: float
    rms_torque_noisy: float
    startup_peak: np.ndarray
    robustness: str  # "passed", "failed" or "skipped"
    robustness_divergences: dict[str, int]

    @property
    def feasible(self) -> bool:
        return all(v <= 0.0 for v in self.constraints.values())


@dataclass(frozen=True)
class Reference:
    """The paper gains' figures on a tuning set, which constraints 3 and 4 compare with."""

    rms_e1: np.ndarray
    startup_peak: np.ndarray
    objective: float
    rms_torque: float


def paper_reference(controller: str, tuning_set: TuningSet, workers: int | None = None) -> Reference:
    """The paper gains (the controller's defaults) on the tuning set."""
    res = run_batch(tuning_set.episodes(controller, {}), tuning_set.n_steps(), workers=workers)
    if res.metrics["diverged"].any():
        raise RuntimeError(f"the paper-gain {controller} diverges on the tuning set: the peak and per-episode "
                           "constraints need its figures")
    return Reference(rms_e1=res.metrics["rms_after"], startup_peak=res.metrics["max_abs_u_transient"],
                     objective=float(res.metrics["rms_after"].mean()),
                     rms_torque=float(res.metrics["rms_u_after"].mean()))


def evaluate_gains(controller: str, gains: Mapping[str, Any], tuning_set: TuningSet, reference: Reference,
                   budget: float, peak_ratio: float = 1.0, allow_worse: bool = False,
                   workers: int | None = None) -> Evaluation:
    """Objective and constraints of ``gains`` (see the module docstring)."""
    n = tuning_set.n_steps()
    k = tuning_set.n_seeds
    both = run_batch(tuning_set.episodes(controller, gains) + tuning_set.noisy_episodes(controller, gains), n,
                     workers=workers).metrics
    m = {name: v[:k] for name, v in both.items()}
    diverged, diverged_noisy = m["diverged"], both["diverged"][k:]
    rms = np.where(diverged, DIVERGED_RMS, m["rms_after"])
    objective = float(rms.mean())
    rms_torque = float(np.mean(m["rms_u_after"])) if not diverged.any() else math.inf
    rms_torque_noisy = float(np.mean(both["rms_u_after"][k:])) if not diverged_noisy.any() else math.inf
    constraints = {
        "divergences": float(diverged.sum() + diverged_noisy.sum()),
        "rms_torque": min(max(rms_torque, rms_torque_noisy) / budget - 1.0, 1e6),
        "startup_peak": float(np.max(m["max_abs_u_transient"] / reference.startup_peak)) - peak_ratio,
    }
    if not allow_worse:
        constraints["worse_than_paper"] = float(np.max(rms / reference.rms_e1)) - 1.0
    robustness, per_variant = "skipped", {}
    if tuning_set.robustness and all(v <= 0.0 for v in constraints.values()):
        eps = tuning_set.robustness_episodes(controller, gains)
        with warnings.catch_warnings():  # the variants are model mismatches on purpose, their divergences counted
            if _ModelMismatchWarning is not None:
                warnings.simplefilter("ignore", _ModelMismatchWarning)
            rm = run_batch(eps, n, workers=workers).metrics
        with np.errstate(invalid="ignore"):
            rd = rm["diverged"] | ~(rm["rms_u_after"] <= ROBUST_TORQUE_LIMIT)
        per_variant = {v: int(sum(d for d, e in zip(rd, eps) if e.labels["variant"] == v)) for v in ROBUSTNESS_VARIANTS}
        constraints["divergences"] += float(rd.sum())
        robustness = "failed" if rd.any() else "passed"
    return Evaluation(objective, constraints, m["rms_after"], rms_torque, rms_torque_noisy, m["max_abs_u_transient"],
                      robustness, per_variant)


def _import_optuna():
    return require("tune", "optuna")


def _constraints_of(trial) -> Sequence[float]:
    return trial.user_attrs["constraint_values"]


def _feasible_trials(study) -> list:
    optuna = _import_optuna()
    done = study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,))
    return [t for t in done if all(v <= 0.0 for v in t.user_attrs.get("constraint_values", [math.inf]))]


def best_feasible(study):
    """The complete trial with the lowest objective among those meeting every constraint (None if none)."""
    feasible = _feasible_trials(study)
    return min(feasible, key=lambda t: (t.value, t.number)) if feasible else None


#: Largest sampler seed (numpy's are 32-bit).
_MAX_SEED = 2**32 - 1


class TuneRefused(ValueError):
    """A tuning run refused before any episode ran: an argument, the storage, or a stored study
    run with other settings; the message names which."""


def _first_line(exc: BaseException) -> str:
    """The error that caused ``exc`` in the first place (a wrapper's message hides it), in one line."""
    while exc.__cause__ is not None or exc.__context__ is not None:
        exc = exc.__cause__ or exc.__context__
    text = str(exc).strip()
    return f"{type(exc).__name__}: {text.splitlines()[0]}" if text else type(exc).__name__


def open_storage(url: str, name: str = "storage"):
    """The Optuna storage at ``url`` (e.g. ``sqlite:///tune.db``), checked by writing to it:
    a study is created and deleted again.

    :param name: how the message names the URL (``"--storage"`` for the command).

    :raises TuneRefused: (a ``ValueError``) naming the URL and what its database said, when the
        storage cannot be opened or written (an unknown scheme, a read-only file or folder, …).
    """
    optuna = _import_optuna()
    if not isinstance(url, str):
        raise TypeError(f"{name} must be an Optuna storage URL (a str), got {type(url).__name__}")
    verbosity = optuna.logging.get_verbosity()
    optuna.logging.set_verbosity(optuna.logging.WARNING)  # the probe study is no news
    try:
        storage = optuna.storages.get_storage(url)
        probe = storage.create_new_study([optuna.study.StudyDirection.MINIMIZE],
                                         f"fjm-tune-write-check-{os.getpid()}-{time.time_ns()}")
        storage.delete_study(probe)
    except Exception as exc:  # each database driver raises its own errors
        raise TuneRefused(f"{name} {url!r} cannot be opened and written: {_first_line(exc)}") from exc
    finally:
        optuna.logging.set_verbosity(verbosity)
    return storage


def tune(controller: str = "rbcfc", *, budget: float = 2.0, n_trials: int = 300, seed: int = 0,
         tuning_set: TuningSet = TuningSet(), peak_ratio: float = 1.0, allow_worse: bool = False,
         storage: str | None = None, study_name: str | None = None, workers: int | None = None,
         progress: bool = True, timeout: float | None = None, command: str | None = None,
         start_from: Sequence[Mapping[str, Any]] = (), sampler_name: str = "tpe"):
    """Run (or continue) an Optuna study of ``controller``'s gains; returns ``(study, reference)``.

    :param controller: a registered controller with a search space (``rbcfc``, ``cbc``, ``afcfc``, ``ladrc``).
    :param budget: RMS torque budget after the transient (N·m), mean over the tuning set.
    :param n_trials: trials this call runs (a resumed study adds them to those it has).
    :param seed: the sampler's seed (plus the number of trials already in the study).
    :param tuning_set: the episodes (:class:`TuningSet`).
    :param peak_ratio: start-up peak torque allowed, as a multiple of the paper gains' peak.
    :param allow_worse: drop the "worse than the paper gains on no tuning episode" constraint.
    :param storage: an Optuna storage URL (``sqlite:///tune.db``) to keep and share the study, or
        a storage object; None: in memory. A URL is opened and written to (:func:`open_storage`)
        before any episode runs.
    :param study_name: the study's name in ``storage`` (default ``<controller>-<budget>Nm``).
    :param workers: simulator threads (default: all cores).
    :param timeout: stop starting trials after this many seconds.
    :param sampler_name: ``"tpe"`` (default) or ``"cmaes"`` (a local search around the first
        ``start_from`` gain set, else the paper gains; see the module docstring).
    :param start_from: gain sets to evaluate first in this run (e.g. a preset found at a tighter
        budget, which is feasible here too), before the sampler's own suggestions.
    :param command: the command line, kept in the study's ``runs`` history (with the seed and
        the trial count it started from), so a preset names every run that made its study.
    :raises TuneRefused: (a ``ValueError``) before any episode runs, for a bad argument, a tuning
        set beyond the memory bound (:meth:`TuningSet.memory`, :mod:`fjm_agents.common.memory`), a storage
        that cannot be opened and written, or a stored study run with other settings.
    """
    optuna = _import_optuna()
    # Everything that can refuse the run comes before any episode runs.
    spaces = _search_spaces()
    if controller not in spaces:
        raise TuneRefused(f"controller must be one of {sorted(spaces)}, got {controller!r}")
    for name, value in (("budget", budget), ("peak_ratio", peak_ratio)):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
            raise TuneRefused(f"{name} must be a finite number > 0, got {value!r}")
    for name, value, low, high in (("n_trials", n_trials, 0, None), ("seed", seed, 0, _MAX_SEED)):
        if isinstance(value, bool) or not isinstance(value, int) or value < low or (high is not None and value > high):
            raise TuneRefused(f"{name} must be an integer >= {low}" + (f" and <= {high}" if high is not None else "")
                              + f", got {value!r}")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise TuneRefused(f"workers must be None or an integer >= 1, got {workers!r}")
    if timeout is not None and (isinstance(timeout, bool) or not isinstance(timeout, (int, float))
                                or not math.isfinite(timeout) or timeout <= 0):
        raise TuneRefused(f"timeout must be None or a finite number of seconds > 0, got {timeout!r}")
    if not isinstance(tuning_set, TuningSet):
        raise TypeError(f"tuning_set must be a TuningSet, got {type(tuning_set).__name__}")
    if sampler_name not in SAMPLERS:
        raise TuneRefused(f"sampler must be one of {SAMPLERS}, got {sampler_name!r}")
    space = spaces[controller]
    for gains in start_from:
        unknown = set(gains) - set(space)
        if unknown:
            raise TuneRefused(f"start_from gains {sorted(unknown)} are not tunable for {controller}; "
                              f"allowed: {sorted(space)}")
    try:
        check_memory(tuning_set.memory(workers), f"the tuning set of n_seeds={tuning_set.n_seeds} episodes of "
                     f"episode_seconds={tuning_set.episode_seconds:g}", "give fewer seeds or shorter episodes")
    except ValueError as exc:
        raise TuneRefused(str(exc)) from None
    if sampler_name == "cmaes":
        require("tune", "cmaes")  # Optuna's CMA-ES sampler imports it when it samples, too late for a clear error
    where = storage if isinstance(storage, str) else "memory" if storage is None else type(storage).__name__
    if isinstance(storage, str):
        storage = open_storage(storage)
    study_name = study_name or f"{controller}-{budget:g}Nm"
    existing = 0
    if storage is not None:
        try:
            existing = len(optuna.load_study(study_name=study_name, storage=storage).trials)
        except KeyError:  # a new study
            existing = 0
    # Optuna >= 5 reads the constraints each trial stores (Trial.set_constraint); older ones ask constraints_func.
    set_constraint = hasattr(optuna.trial.Trial, "set_constraint")
    sampler_seed = (seed + existing) % (_MAX_SEED + 1)  # numpy's seeds are 32-bit
    if sampler_name == "tpe":
        sampler = optuna.samplers.TPESampler(seed=sampler_seed, multivariate=True,
                                             constraints_func=None if set_constraint else _constraints_of,
                                             n_startup_trials=min(20, max(1, n_trials // 5)))
    else:
        # CMA-ES around a start point (the first of start_from, else the paper gains), in the
        # log space of the gains; the choices stay at the start point's.
        start = dict(start_from[0]) if start_from else {k: v for k, v in POLICIES[controller]().gains.items() if k in space}
        x0 = {k: float(start[k]) for k, spec in space.items() if not isinstance(spec, list)}
        with warnings.catch_warnings():  # x0/sigma0 deprecated in Optuna 4.9 (kept up to 6), PartialFixed experimental
            warnings.simplefilter("ignore", FutureWarning)
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            sampler = optuna.samplers.PartialFixedSampler(
                {k: start[k] for k, spec in space.items() if isinstance(spec, list)},
                optuna.samplers.CmaEsSampler(x0=x0, sigma0=CMAES_SIGMA0, seed=sampler_seed))
    study = optuna.create_study(study_name=study_name, storage=storage, sampler=sampler, direction="minimize",
                                load_if_exists=True)
    settings = json.loads(json.dumps({"controller": controller, "budget": budget, "peak_ratio": peak_ratio,
                                      "allow_worse": allow_worse, "tuning_set": tuning_set.describe(),
                                      "sampler": sampler_name}))  # as stored
    stored = {"sampler": "tpe", **study.user_attrs.get("settings", settings)}  # studies before --sampler: TPE
    if stored != settings:
        raise TuneRefused(f"study {study_name!r} in {where} was run with other settings: "
                          f"{study.user_attrs['settings']}; give another --study-name")
    study.set_user_attr("settings", settings)
    reference = paper_reference(controller, tuning_set, workers)
    study.set_user_attr("runs", list(study.user_attrs.get("runs", [])) + [
        {"command": command, "sampler_seed": sampler_seed, "trials_before": existing, "n_trials": n_trials,
         "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")}])
    if not study.trials:
        # the starting point: the paper gains (inside every range)
        defaults = POLICIES[controller]().gains
        study.enqueue_trial({k: (defaults[k] if isinstance(spec, list) else float(defaults[k]))
                             for k, spec in space.items()})
    for gains in start_from:
        study.enqueue_trial(dict(gains))

    def objective(trial) -> float:
        gains = {k: (trial.suggest_categorical(k, spec) if isinstance(spec, list)
                     else trial.suggest_float(k, spec[0], spec[1], log=True)) for k, spec in space.items()}
        try:  # gains the controller refuses together (the LADRC's omega_o below its omega_c): no trial
            POLICIES[controller](sampling_check="ignore", **gains)
        except ValueError as exc:
            trial.set_user_attr("refused", str(exc))
            raise optuna.TrialPruned(str(exc)) from None
        ev = evaluate_gains(controller, gains, tuning_set, reference, budget, peak_ratio, allow_worse, workers)
        values = [ev.constraints[k] for k in sorted(ev.constraints)]
        trial.set_user_attr("constraint_values", values)
        if set_constraint:
            for key in sorted(ev.constraints):
                trial.set_constraint(key, ev.constraints[key])
        trial.set_user_attr("constraints", ev.constraints)
        trial.set_user_attr("rms_torque", ev.rms_torque)
        trial.set_user_attr("rms_torque_noisy", ev.rms_torque_noisy)
        trial.set_user_attr("max_startup_peak", float(np.max(ev.startup_peak)))
        trial.set_user_attr("robustness", ev.robustness)
        trial.set_user_attr("objective", ev.objective)
        if sampler_name == "cmaes" and not ev.feasible:
            # CMA-ES ranks trials by value: every infeasible one below every feasible one (whose
            # values are < DIVERGED_RMS), ordered by its total violation.
            return DIVERGED_RMS * (1.0 + sum(max(v, 0.0) for v in ev.constraints.values()))
        return ev.objective

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    with warnings.catch_warnings():
        # Gains whose sampled loop is unstable (on the nominal or a robustness variant's true plant) are
        # what the divergence constraint measures: the warnings would only repeat it for every such trial.
        if _SamplingWarning is not None:
            warnings.simplefilter("ignore", _SamplingWarning)
            warnings.simplefilter("ignore", _ModelMismatchWarning)
        # CMA-ES sees the constraints through the ranking of the values (see the module docstring)
        warnings.filterwarnings("ignore", message="Constraints have been set, but CmaEsSampler", category=UserWarning)
        study.optimize(objective, n_trials=n_trials, timeout=timeout, show_progress_bar=progress)
    return study, reference


def _versions() -> dict[str, str]:
    from importlib import metadata

    out = {"python": platform.python_version()}
    for dist in ("fjm-gym", "numpy", "numba", "scipy", "optuna", "gymnasium"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = "not installed"
    return out


def preset_record(study, reference: Reference, trial, *, seed: int, command: str, wall_time: float) -> dict[str, Any]:
    """The preset file's contents for ``trial`` of ``study``."""
    settings = study.user_attrs["settings"]
    controller = settings["controller"]
    return {
        "controller": controller,
        "gains": dict(trial.params),
        "objective": {"mean_rms_e1_rad": trial.user_attrs.get("objective", trial.value), "paper_gains_mean_rms_e1_rad": reference.objective,
                      "ratio_to_paper_gains": trial.value / reference.objective,
                      "definition": "mean over the tuning set of the RMS e1 for t > 2.4 s"},
        "rms_torque_Nm": trial.user_attrs["rms_torque"],
        "rms_torque_noisy_copy_Nm": trial.user_attrs["rms_torque_noisy"],
        "paper_gains_rms_torque_Nm": reference.rms_torque,
        "max_startup_peak_Nm": trial.user_attrs["max_startup_peak"],
        "paper_gains_max_startup_peak_Nm": float(np.max(reference.startup_peak)),
        "budgets": {"rms_torque_Nm": settings["budget"], "startup_peak_ratio_to_paper_gains": settings["peak_ratio"],
                    "worse_than_paper_gains_on_a_tuning_episode": settings["allow_worse"]},
        "constraints": trial.user_attrs["constraints"],
        "robustness": trial.user_attrs["robustness"],
        "tuning_set": settings["tuning_set"],
        "search_space": {k: list(v) for k, v in _search_spaces()[controller].items()},
        "sampler": {"name": settings.get("sampler", "tpe"), "seed": seed},
        "study": {"name": study.study_name, "trials": len(study.trials), "best_trial": trial.number,
                  "runs": study.user_attrs.get("runs", [])},
        "command": command,
        "wall_time_s": round(wall_time, 1),
        "versions": _versions(),
        "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
    }


def _default_preset(controller: str, budget: float) -> str:
    return f"tuned-{budget:g}Nm" if controller == "rbcfc" else f"{controller}-tuned-{budget:g}Nm"


def main(argv: list[str] | None = None) -> int:
    lo = PAPER_DEFINITIONS.mse_window[1] + 0.1
    parser = argparse.ArgumentParser(prog="fjm-tune", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--controller", default="rbcfc", choices=sorted(_search_spaces()))
    parser.add_argument("--budget", type=number(0, low_open=True), default=2.0,
                        help="RMS torque budget after the transient, N·m (2)")
    parser.add_argument("--n-trials", type=integer(0), default=300,
                        help="trials to run (300; added to a resumed study's)")
    parser.add_argument("--seed", type=integer(0, _MAX_SEED), default=0, help="sampler seed (0)")
    parser.add_argument("--tuning-seeds", type=integer(1, MAX_TUNING_SEEDS), default=16,
                        help=f"episodes in the tuning set (16; at most {MAX_TUNING_SEEDS}, and within the memory bound)")
    parser.add_argument("--episode-seconds", type=number(lo, low_open=True), default=5.0,
                        help=f"episode length, s (5; > {lo:g}, and within the memory bound)")
    parser.add_argument("--peak-ratio", type=number(0, low_open=True), default=1.0,
                        help="start-up peak torque allowed, times the paper gains' own peak (1)")
    parser.add_argument("--allow-worse", action="store_true",
                        help="allow tuning episodes worse than the paper gains")
    parser.add_argument("--no-robustness", action="store_true", help="skip the robustness set (not for presets)")
    parser.add_argument("--storage", default=None,
                        help="Optuna storage URL, e.g. sqlite:///tune.db (resumable); opened and written to first")
    parser.add_argument("--study-name", default=None, help="study name in --storage (default <controller>-<budget>Nm)")
    parser.add_argument("--preset", default=None, help="preset name to write (default tuned-<budget>Nm for the "
                        "RBCFC, <controller>-tuned-<budget>Nm otherwise)")
    parser.add_argument("--preset-dir", default=str(PRESET_DIR),
                        help="where to write it (the package's presets); checked before the study runs")
    parser.add_argument("--no-preset", action="store_true", help="write no preset")
    parser.add_argument("--sampler", default="tpe", choices=SAMPLERS,
                        help="tpe (default: global, constrained) or cmaes (local, around --start-from)")
    parser.add_argument("--start-from", action="append", default=[], metavar="PRESET",
                        help="evaluate this preset's gains first (repeatable), e.g. one tuned at a tighter budget")
    parser.add_argument("--workers", type=integer(1), default=None, help="simulator threads (all cores)")
    parser.add_argument("--timeout", type=number(0, low_open=True), default=None,
                        help="stop starting trials after this many s (> 0)")
    args = parser.parse_args(argv)
    # Every check before the study runs (hours, for a preset): a bad flag is one line, and no work is lost.
    try:
        tuning_set = TuningSet(args.tuning_seeds, args.episode_seconds, not args.no_robustness)
        check_memory(tuning_set.memory(args.workers),
                     f"--tuning-seeds {args.tuning_seeds} with --episode-seconds {args.episode_seconds:g}",
                     "give fewer --tuning-seeds or shorter --episode-seconds")
    except ValueError as exc:
        parser.error(str(exc))
    if args.no_preset and args.preset is not None:
        parser.error("--preset names the preset to write, and --no-preset writes none: give one of them")
    if args.no_robustness and args.preset is not None:
        parser.error("--preset: a study with --no-robustness writes no preset (presets pass the robustness set); "
                     "drop one of them")
    writes_preset = not args.no_preset and not args.no_robustness
    if writes_preset:
        name = args.preset or _default_preset(args.controller, args.budget)
        try:
            check_preset_name(name)
        except ValueError as exc:
            parser.error(f"--preset: {exc}")
        problem = folder_problem(args.preset_dir)
        if problem is not None:
            parser.error(f"--preset-dir {args.preset_dir!r} {problem} (or give --no-preset)")
        if (Path(args.preset_dir) / f"{name}.json").is_dir():
            parser.error(f"--preset {name!r}: {Path(args.preset_dir) / f'{name}.json'} is a folder")
    start_from = []
    for preset in args.start_from:
        try:
            gains = preset_gains(preset, args.controller)
        except ValueError as exc:
            parser.error(f"--start-from: {exc}")
        tunable = _search_spaces()[args.controller]
        unknown = set(gains) - set(tunable)
        if unknown:
            parser.error(f"--start-from {preset!r}: gains {sorted(unknown)} are not tunable for {args.controller}; "
                         f"allowed: {sorted(tunable)}")
        start_from.append(gains)
    require_extras(parser, [("tune", "optuna")] + ([("tune", "cmaes")] if args.sampler == "cmaes" else []))
    if args.storage is not None:
        try:
            open_storage(args.storage, "--storage")
        except ValueError as exc:
            parser.error(str(exc))
    t0 = time.perf_counter()
    command = "fjm-tune " + " ".join(shlex.quote(a) for a in (sys.argv[1:] if argv is None else argv))
    try:
        study, reference = tune(args.controller, budget=args.budget, n_trials=args.n_trials, seed=args.seed,
                                tuning_set=tuning_set, peak_ratio=args.peak_ratio, allow_worse=args.allow_worse,
                                storage=args.storage, study_name=args.study_name, workers=args.workers,
                                timeout=args.timeout, command=command, start_from=start_from,
                                sampler_name=args.sampler)
    except TuneRefused as exc:  # refused before any episode ran (e.g. a stored study with other settings)
        parser.error(str(exc))
    wall = time.perf_counter() - t0
    best = best_feasible(study)
    print(f"{len(study.trials)} trials in study {study.study_name!r}; this run: {wall:.0f} s")
    from fjm_agents.controllers.registry import spec_of

    own = "paper" if spec_of(args.controller).paper else "default"  # the controller's own gains: the reference
    print(f"{own} gains: mean RMS e1 {reference.objective:.4g} rad, RMS torque {reference.rms_torque:.3g} N·m")
    if best is None:
        print("no feasible trial: no preset written")
        return 1
    print(f"best feasible trial #{best.number}: mean RMS e1 {best.value:.4g} rad "
          f"({best.value / reference.objective:.3f}x the {own} gains), RMS torque {best.user_attrs['rms_torque']:.3g} N·m, "
          f"robustness {best.user_attrs['robustness']}")
    print("gains: " + ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in best.params.items()))
    if args.no_preset:
        return 0
    if args.no_robustness:
        print("--no-robustness: no preset written (a preset must pass the robustness set)")
        return 0
    name = args.preset or _default_preset(args.controller, args.budget)
    path = save_preset(name, preset_record(study, reference, best, seed=args.seed, command=command, wall_time=wall),
                       Path(args.preset_dir))
    print(f"wrote preset {name!r}: {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
