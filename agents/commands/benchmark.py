"""Classic versus learned control on the held-out suite, at equal torque (``fjm-benchmark``).

Evaluates, on every case of :data:`fjm_agents.common.heldout.HELDOUT_CASES` (10 s from t = 0,
deterministic policies, the cases' seeds):

* the classic controllers: the RBCFC with the paper's gains, the RBCFC with every shipped gain
  preset (:mod:`fjm_agents.controllers.presets`, made by ``fjm-tune`` on the training distribution), each preset
  also with the command-filter lag feed-forward (``alpha1_feedforward="filter-delay"``, our
  extension, :class:`fjm_agents.controllers.rbcfc.RBCFC`; row "… + feed-forward"), and every other
  registered controller (CBC, AFCFC, LADRC: their default gains and each of their presets), through the batch simulator (:func:`fjm_agents.runners.batch.run_batch`);
* every learned controller listed in ``agents/policies/manifest.json`` (residuals on the paper
  gains or on a preset, policies learned from scratch), through FJMResidual-v0 (all episodes of
  one model batched through one ``predict`` per agent step); each episode's residual is then
  replayed through the batch simulator (:class:`fjm_agents.runners.batch.ResidualReplay`), which must give
  the same trajectory bit for bit (checked) and records the torque at every control step.

Columns (t ≥ 2.4 s means "after the transient", the end of the paper's MSE window):

* mean RMS e1: each case's mean over its seeds, then the mean over the cases;
* **ratio to the best classic at equal or lower torque**: the classic row with the lowest mean
  RMS e1 among the classic rows (without failures) whose mean RMS torque is ≤ this row's
  (:func:`best_classic_at_or_below`); its worst case is the largest per-case ratio to that same
  classic row;
* mean RMS torque after the transient (all cases) and over the noise-free cases only;
* start-up peak torque: the largest |torque| at t ≤ 2.4 s over the suite;
* torque power above 50 Hz: the fraction of the applied torque's mean square after the
  transient at frequencies above 50 Hz (Welch periodogram, :func:`torque_power_above`), mean
  over the cases;
* failures: episodes that left the state bounds (left out of the means; a failed case makes the
  worst-case ratio infinite).

Learned rows are mean ± std over their training seeds (each seed compared with the best classic
at or below its own torque). The verdict line says which side is better at equal torque, and
separately whether the bar for learned control (mean ≤ 0.70× with no case above 1.05×) is met.
"""

from __future__ import annotations

import argparse
import contextlib
import inspect
import json
import math
import time
import warnings
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import fjm_gym  # noqa: F401
from fjm_agents.common._cli import integer, number, output_folder, require_extras
from fjm_gym._extras import require
from fjm_agents.common.heldout import HELDOUT_CASES, case_env_kwargs
from fjm_agents.runners.metrics import PAPER_DEFINITIONS

POLICY_DIR = Path(__file__).resolve().parents[1] / "policies"  # data of the package root
MANIFEST = POLICY_DIR / "manifest.json"
TRANSIENT_END = PAPER_DEFINITIONS.mse_window[1]  # s: RMS values after this (Table 1's MSE window ends here)
STEADY_START = PAPER_DEFINITIONS.steady_start  # s: steady max |e1| from here on, as in Table 1
HF_CUTOFF = 50.0  # Hz: the "torque power above" column
CONTROL_DT = 1e-4  # s: the held-out cases' control period (FJM-v0's)
POLICY_KINDS = ("residual", "scratch")
ALGOS = ("sac", "td3", "ppo")


@dataclass
class EpisodeResult:
    """One episode's figures (NaN when it failed)."""

    rms_e1: float
    steady_max: float
    rms_torque: float
    failed: bool
    startup_peak: float = math.nan
    hf_fraction: float = math.nan


# -- the torque spectrum -------------------------------------------------------------------------

def torque_power_above(u: np.ndarray, dt: float, cutoff: float = HF_CUTOFF, segment_seconds: float = 0.8192) -> float:
    """The fraction of the mean square of ``u`` (DC included) at frequencies above ``cutoff``.

    Welch's periodogram (:func:`scipy.signal.welch`: Hann window, segments of
    ``segment_seconds``, half overlap, no detrending, so the mean torque counts as power at
    0 Hz), integrated above and over all frequencies.

    :param u: torque samples, one per control period ``dt`` (s).
    :param cutoff: Hz.
    """
    from scipy.signal import welch

    u = np.asarray(u, dtype=float)
    if u.ndim != 1 or u.size < 16 or not np.all(np.isfinite(u)):
        raise ValueError(f"u must be a 1-D array of >= 16 finite samples, got shape {u.shape}")
    nperseg = min(u.size, int(round(segment_seconds / dt)))
    f, p = welch(u, fs=1.0 / dt, window="hann", nperseg=nperseg, detrend=False, scaling="density")
    total = float(p.sum())
    return float(p[f > cutoff].sum() / total) if total > 0 else 0.0


def _from_trajectory(metrics: Mapping[str, np.ndarray], i: int, traj: Mapping[str, np.ndarray] | None,
                     dt: float) -> EpisodeResult:
    if metrics["diverged"][i]:
        return EpisodeResult(math.nan, math.nan, math.nan, True)
    hf = math.nan
    if traj is not None:
        u = traj["u"][:-1]  # the torque applied from each control step (the last point has none)
        hf = torque_power_above(u[traj["t"][:-1] > TRANSIENT_END], dt)
    return EpisodeResult(rms_e1=float(metrics["rms_after"][i]), steady_max=float(metrics["steady_max"][i]),
                         rms_torque=float(metrics["rms_u_after"][i]), failed=False,
                         startup_peak=float(metrics["max_abs_u_transient"][i]), hf_fraction=hf)


# -- classic controllers -------------------------------------------------------------------------

def _case_episodes(controller: str, controller_kwargs: Mapping[str, Any] | None = None):
    from fjm_agents.runners.batch import Episode

    episodes = []
    for case, (_, _, seeds) in HELDOUT_CASES.items():
        kwargs = case_env_kwargs(case)
        scenario = kwargs.pop("scenario")
        for seed in seeds:
            episodes.append(Episode(controller, seed, scenario, config=kwargs,
                                    controller_kwargs=dict(controller_kwargs or {}), labels={"case": case}))
    return episodes


def _check_duration(duration: Any) -> float:
    """An episode length the figures can be taken from: at least 0.1 s after the transient."""
    if isinstance(duration, bool) or not isinstance(duration, (int, float, np.integer, np.floating)) \
            or not math.isfinite(duration) or not duration >= TRANSIENT_END + 0.1:
        raise ValueError(f"duration must be a finite number of seconds >= {TRANSIENT_END + 0.1:g} (the figures are "
                         f"of t > {TRANSIENT_END:g} s), got {duration!r}")
    return float(duration)


def evaluate_classic(name: str, duration: float = 10.0, controller_kwargs: Mapping[str, Any] | None = None,
                     workers: int | None = None) -> dict[str, list[EpisodeResult]]:
    """Run a registered controller (``rbcfc``, ``cbc``, ``afcfc``, ``ladrc``, …; keyword arguments such as
    ``{"preset": "tuned-2Nm"}``) on every held-out case; ``{case: [result per seed]}``."""
    from fjm_agents.runners.batch import run_batch

    duration = _check_duration(duration)
    episodes = _case_episodes(name, controller_kwargs)
    dt = CONTROL_DT
    res = run_batch(episodes, int(round(duration / dt)), record_every=1, workers=workers)
    out: dict[str, list[EpisodeResult]] = {case: [] for case in HELDOUT_CASES}
    for i, ep in enumerate(episodes):
        out[ep.labels["case"]].append(_from_trajectory(res.metrics, i, res.trajectories[i], dt))
    return out


# -- learned controllers -------------------------------------------------------------------------

def policy_env_kwargs(entry: Mapping[str, Any]) -> dict[str, Any]:
    """FJMResidual-v0 keywords of a manifest entry: ``base``, ``residual``, the action shaping it
    was trained with (``action_every``, ``residual_scale``, ``action_filter`` from its ``args``,
    train.py's meaning: 0 is the env's default) and ``base_kwargs`` (e.g. ``{"preset": ...}``;
    the entry's own field, else its training ``args``). Reward weights, training noise and the
    training start do not enter: the benchmark starts every episode at t = 0."""
    from fjm_agents.residual.residual_env import FJMResidualEnv

    args = dict(entry.get("args") or {})
    kwargs: dict[str, Any] = {"base": entry.get("base", args.get("base", "rbcfc")),
                              "residual": entry.get("residual", args.get("residual", "alpha1"))}
    accepted = inspect.signature(FJMResidualEnv.__init__).parameters
    for key in ("action_every", "residual_scale", "action_filter"):
        if key in args and args[key] and key in accepted:
            kwargs[key] = args[key]
    base_kwargs = entry.get("base_kwargs", args.get("base_kwargs"))
    if isinstance(base_kwargs, str):
        base_kwargs = json.loads(base_kwargs)
    if base_kwargs:
        if not isinstance(base_kwargs, Mapping):
            raise ValueError(f"manifest entry {entry.get('file')!r}: base_kwargs must be a dict, got {base_kwargs!r}")
        kwargs["base_kwargs"] = dict(base_kwargs)
    for key, value in (entry.get("env_kwargs") or {}).items():  # explicit keywords win
        kwargs[key] = value
    return kwargs


def _replay(env, n_steps: int, targets: np.ndarray):
    """The :class:`fjm_agents.runners.batch.ResidualReplay` of an FJMResidual-v0 episode whose agent set
    ``targets`` (``action·residual_scale``, one per agent step)."""
    from fjm_agents.runners.batch import ResidualReplay

    per_step = np.repeat(targets, env.action_every)[:n_steps]
    k1 = float(env.base_policy.gains["k1"]) if env.residual == "k1-scale" else 0.0
    return ResidualReplay(env.residual, per_step, env.action_filter_coef, k1, env.k1_scale_limit)


def evaluate_residual(model, base: str = "rbcfc", residual: str = "alpha1", duration: float = 10.0,
                      record_case: str | None = "paper", workers: int | None = None,
                      **env_kwargs: Any) -> tuple[dict[str, list[EpisodeResult]], np.ndarray | None]:
    """Run an SB3 model on FJMResidual-v0 for every held-out case and seed, batched, then replay
    each episode's residual through the batch simulator for per-control-step torques.

    :param env_kwargs: further FJMResidual-v0 keywords (``action_every``, ``base_kwargs``, …).
    Returns per-case results and, for ``record_case``, the e1 at the end of every agent step.
    """
    from fjm_agents.runners.batch import Episode, run_batch
    from fjm_agents.residual.residual_env import FJMResidualEnv

    duration = _check_duration(duration)
    cases = [(case, seed) for case, (_, _, seeds) in HELDOUT_CASES.items() for seed in seeds]
    envs = [FJMResidualEnv(base=base, residual=residual, **env_kwargs, **case_env_kwargs(case)) for case, _ in cases]
    obs = np.stack([env.reset(seed=seed)[0] for env, (_, seed) in zip(envs, cases)])
    dt = envs[0].fjm.dt
    every = envs[0].action_every
    n_agent = int(round(duration / envs[0].dt))
    n_steps = n_agent * every
    targets = np.zeros((len(envs), n_agent))
    e1_ends = np.full((len(envs), n_agent), np.nan)
    failed = np.zeros(len(envs), dtype=bool)
    for k in range(n_agent):
        actions, _ = model.predict(obs, deterministic=True)
        for i, env in enumerate(envs):
            if failed[i]:
                continue
            o, _, terminated, _, info = env.step(actions[i])
            obs[i] = o
            targets[i, k] = info["residual"]
            e1_ends[i, k] = info["e1"]
            failed[i] = terminated
    # The replay: same kernels, the residual as the env applied it; checked against the env's e1.
    episodes = []
    for i, ((case, seed), env) in enumerate(zip(cases, envs)):
        kw = case_env_kwargs(case)
        scenario = kw.pop("scenario")
        controller_kwargs = dict(env_kwargs.get("base_kwargs") or {})
        episodes.append(Episode(base, seed, scenario, config=kw, controller_kwargs=controller_kwargs,
                                labels={"case": case}, residual=_replay(env, n_steps, targets[i])))
    res = run_batch(episodes, n_steps, record_every=1, workers=workers)
    out: dict[str, list[EpisodeResult]] = {case: [] for case in HELDOUT_CASES}
    for i, ep in enumerate(episodes):
        tr = res.trajectories[i]
        ends = tr["x"][every::every, 0] - tr["y_d"][every::every]
        ok = ~np.isnan(e1_ends[i])
        if failed[i]:  # the env's last e1 is of the state it kept; the replay records none after a divergence
            ok[np.flatnonzero(ok)[-1]] = False
        if bool(res.metrics["diverged"][i]) != bool(failed[i]) or not np.array_equal(ends[ok], e1_ends[i][ok]):
            raise RuntimeError(f"the batch replay of a learned episode ({ep.labels['case']}, seed {ep.seed}) differs "
                               "from FJMResidual-v0's trajectory: the two implementations of the residual disagree")
        out[ep.labels["case"]].append(_from_trajectory(res.metrics, i, tr, dt))
    trace = None
    if record_case is not None:
        rec = [i for i, (c, _) in enumerate(cases) if c == record_case][:1]
        trace = e1_ends[rec[0]] if rec else None
    return out, trace


#: The module of each algorithm's policy class, as an SB3 zip records it (``data``'s
#: ``policy_class``): what tells a SAC model from a TD3 or PPO one before it is loaded.
_POLICY_MODULES = {"sac": ("stable_baselines3.sac.policies",), "td3": ("stable_baselines3.td3.policies",),
                   "ppo": ("stable_baselines3.common.policies", "stable_baselines3.ppo.policies")}


def _check_zip(path: Path, algo: str | None = None) -> None:
    """``path`` is an intact zip holding an SB3 model (of ``algo`` when given, as its saved policy
    class says); raises naming the file and what is wrong."""
    if not path.is_file():
        raise FileNotFoundError(f"policy file {path} (listed in the manifest) does not exist")
    if not zipfile.is_zipfile(path):
        raise ValueError(f"policy file {path} is not a zip archive (truncated or corrupt?); "
                         "restore it from the repository or retrain it with the manifest's command")
    with zipfile.ZipFile(path) as zf:
        bad = zf.testzip()
        if bad is not None:
            raise ValueError(f"policy file {path} is corrupt (member {bad!r} fails its CRC); restore or retrain it")
        if "data" not in zf.namelist():
            raise ValueError(f"policy file {path} is a zip but not an SB3 model (it has no 'data' member, the "
                             f"model's saved settings; it holds {sorted(zf.namelist())[:5]})")
        try:
            data = json.loads(zf.read("data"))
        except ValueError:
            raise ValueError(f"policy file {path} is not an SB3 model (its 'data' member is not SB3's JSON)") from None
    module = (data.get("policy_class") or {}).get("__module__") if isinstance(data, Mapping) else None
    if algo is not None and isinstance(module, str):
        held = [a for a, modules in _POLICY_MODULES.items() if module in modules]
        if held and algo not in held:
            raise ValueError(f"policy file {path} holds a {held[0].upper()} model (policy class from {module}), "
                             f"but its entry says algo {algo!r}: give \"algo\": \"{held[0]}\"")


def read_manifest(manifest: Path = MANIFEST) -> list[dict[str, Any]]:
    """The manifest's policy entries, validated (required keys, kinds, algorithms, files: each an
    SB3 model of the entry's algorithm)."""
    manifest = Path(manifest)
    if not manifest.is_file():
        raise FileNotFoundError(f"no policy manifest at {manifest}: the learned rows need it "
                                "(run fjm-benchmark --no-learned for the classic rows only)")
    try:
        data = json.loads(manifest.read_text())
    except ValueError as exc:
        raise ValueError(f"policy manifest {manifest} is not valid JSON: {exc}") from exc
    entries = data.get("policies") if isinstance(data, Mapping) else None
    if not isinstance(entries, list):
        raise ValueError(f"policy manifest {manifest} must hold {{'policies': [...]}}")
    for j, entry in enumerate(entries):
        where = _where(manifest, j, entry)
        if not isinstance(entry, Mapping) or not all(k in entry for k in ("file", "kind", "algo")):
            raise ValueError(f"{where}: needs 'file', 'kind' and 'algo', got {entry!r}")
        if not isinstance(entry["file"], str) or not entry["file"]:
            raise ValueError(f"{where}: file must be the name of a zip beside the manifest, got {entry['file']!r}")
        if entry["kind"] not in POLICY_KINDS:
            raise ValueError(f"{where}: kind must be one of {POLICY_KINDS}, got {entry['kind']!r}")
        if entry["algo"] not in ALGOS:
            raise ValueError(f"{where}: algo must be one of {ALGOS}, got {entry['algo']!r}")
        try:
            _check_zip(manifest.parent / entry["file"], entry["algo"])
        except FileNotFoundError as exc:
            raise FileNotFoundError(f"{where}: {exc}") from None
        except ValueError as exc:
            raise ValueError(f"{where}: {exc}") from None
    return entries


def _where(manifest: Path, j: int, entry: Any) -> str:
    """How an error names a manifest entry: the manifest, the entry's index and its file."""
    file = entry.get("file") if isinstance(entry, Mapping) else None
    return f"policy manifest {manifest}, entry {j}" + (f" ({file!r})" if isinstance(file, str) else "")


def load_shipped(kind: str = "residual", manifest: Path = MANIFEST) -> list[tuple[str, object, dict]]:
    """The policies of ``kind`` (``residual`` or ``scratch``) in ``manifest``, loaded:
    ``(file, model, entry)``. A missing manifest or policy file, a damaged zip, a file that is
    not an SB3 model of the entry's algorithm, or a model whose observation or action does not
    fit the entry's FJMResidual-v0 raises, naming the entry."""
    sb3 = require("train", "stable_baselines3")
    PPO, SAC, TD3 = sb3.PPO, sb3.SAC, sb3.TD3
    from fjm_agents.residual.residual_env import FJMResidualEnv

    if kind not in POLICY_KINDS:
        raise ValueError(f"kind must be one of {POLICY_KINDS}, got {kind!r}")
    algos = {"sac": SAC, "td3": TD3, "ppo": PPO}
    manifest = Path(manifest)
    out = []
    spaces: dict[str, tuple] = {}
    for j, entry in enumerate(read_manifest(manifest)):
        if entry["kind"] != kind:
            continue
        where = _where(manifest, j, entry)
        path = manifest.parent / entry["file"]
        try:
            model = algos[entry["algo"]].load(path, device="cpu")
        except Exception as exc:  # SB3 raises what the file's contents make it raise
            raise ValueError(f"{where}: policy file {path} cannot be loaded as an SB3 {entry['algo'].upper()} model "
                             f"(truncated or corrupt?): {type(exc).__name__}: {exc}") from exc
        try:
            kw = policy_env_kwargs(entry)
            key = json.dumps(kw, sort_keys=True, default=str)
            if key not in spaces:
                env = FJMResidualEnv(**kw)
                spaces[key] = (env.observation_space.shape, env.action_space.shape)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{where}: FJMResidual-v0 rejects the entry's settings: {exc}") from exc
        held = (model.observation_space.shape, model.action_space.shape)
        if held != spaces[key]:
            raise ValueError(f"{where}: the model observes {held[0]} and acts {held[1]}, but FJMResidual-v0 with the "
                             f"entry's settings {kw} observes {spaces[key][0]} and acts {spaces[key][1]}: the entry's "
                             "base, residual or observation is not the one the model was trained with")
        out.append((entry["file"], model, dict(entry)))
    return out


def learned_label(entry: Mapping[str, Any]) -> str:
    """The row a manifest entry belongs to (its seeds are grouped under it)."""
    if entry.get("label"):
        return str(entry["label"])
    kw = policy_env_kwargs(entry)
    algo = entry["algo"].upper()
    if entry["kind"] == "scratch" or kw["base"] == "none":
        label = f"{algo} from scratch"
    else:
        preset = (kw.get("base_kwargs") or {}).get("preset")
        label = f"{kw['base'].upper()} {preset or '(paper gains)'} + {algo} residual on {kw['residual']}"
    from fjm_agents.residual.residual_env import FJMResidualEnv

    defaults = {k: p.default for k, p in inspect.signature(FJMResidualEnv.__init__).parameters.items()}
    extras = [f"{k}={v}" for k, v in sorted(kw.items())
              if k not in ("base", "residual", "base_kwargs") and defaults.get(k, inspect.Parameter.empty) != v]
    others = {k: v for k, v in (kw.get("base_kwargs") or {}).items() if k != "preset"}
    extras += [f"{k}={v}" for k, v in sorted(others.items())]
    return label + (f" ({', '.join(extras)})" if extras else "")


# -- summaries and the equal-torque rule ----------------------------------------------------------

def _noisy_cases() -> set[str]:
    return {case for case in HELDOUT_CASES if case_env_kwargs(case).get("noise_std")}


def suite_summary(per_case: Mapping[str, list[EpisodeResult]]) -> dict[str, float]:
    """Suite figures of one run: means over the cases of each case's mean over its seeds (failed
    episodes left out and counted in ``failures``); ``startup_peak`` is the suite's maximum."""
    noisy = _noisy_cases()

    def case_means(key: str, cases=None) -> list[float]:
        return [float(np.nanmean([getattr(r, key) for r in rs])) for c, rs in per_case.items()
                if cases is None or c in cases]

    with _quiet_nan():  # a case whose every seed failed is NaN
        summary = {k: float(np.nanmean(case_means(k))) for k in ("rms_e1", "steady_max", "rms_torque", "hf_fraction")}
        summary["rms_torque_noise_free"] = float(np.nanmean(case_means("rms_torque", set(per_case) - noisy)))
        summary["startup_peak"] = float(np.nanmax(case_means("startup_peak")))
    summary["failures"] = int(sum(r.failed for rs in per_case.values() for r in rs))
    return summary


_suite_summary = suite_summary  # the earlier name


def best_classic_at_or_below(torque: float, classic: Mapping[str, Mapping[str, float]]) -> str | None:
    """The equal-torque reference of a row whose mean RMS torque is ``torque``: among the
    ``classic`` rows (``{label: {"rms_e1": …, "rms_torque": …, "failures": …}}``) without failures
    and with ``rms_torque <= torque``, the one with the lowest mean RMS e1 (ties: the lower
    torque, then the label). None when no classic row spends that little."""
    eligible = [(v["rms_e1"], v["rms_torque"], label) for label, v in classic.items()
                if not v.get("failures") and v["rms_torque"] <= torque and math.isfinite(v["rms_e1"])]
    return min(eligible)[2] if eligible else None


def case_means(per_case: Mapping[str, list[EpisodeResult]]) -> dict[str, float]:
    """Each case's mean RMS e1 over its seeds (NaN if any seed failed)."""
    return {c: (math.nan if any(r.failed for r in rs) else float(np.mean([r.rms_e1 for r in rs])))
            for c, rs in per_case.items()}


def equal_torque_ratios(per_case: Mapping[str, list[EpisodeResult]], reference: Mapping[str, list[EpisodeResult]]
                        ) -> tuple[float, float]:
    """(mean RMS e1 ratio, worst per-case ratio) of a run to its reference classic run; a failed
    case makes the worst case infinite."""
    ours, theirs = case_means(per_case), case_means(reference)
    ratios = [ours[c] / theirs[c] if math.isfinite(ours[c]) else math.inf for c in per_case]
    return suite_summary(per_case)["rms_e1"] / suite_summary(reference)["rms_e1"], max(ratios)


# -- the command ------------------------------------------------------------------------------

CLASSIC, LEARNED = "classic", "learned"
#: The bar for learned control to earn its place: mean RMS e1 ratio to the best classic at equal or
#: lower torque at most this, and no single case above :data:`BAR_WORST_CASE`.
BAR_MEAN, BAR_WORST_CASE = 0.70, 1.05


def _fmt(values: Sequence[float], digits: int = 3) -> str:
    values = [v for v in values if not (isinstance(v, float) and math.isnan(v))]
    if not values:
        return "n/a"
    if any(math.isinf(v) for v in values):
        return "inf"
    return f"{np.mean(values):.{digits}g}" + (f" ± {np.std(values):.2g}" if len(values) > 1 else "")


def _episodes_per_suite() -> int:
    return sum(len(seeds) for _, _, seeds in HELDOUT_CASES.values())


def main(argv: list[str] | None = None) -> int:
    from fjm_agents.runners.batch import batch_memory, default_workers
    from fjm_agents.common.memory import check_memory

    parser = argparse.ArgumentParser(prog="fjm-benchmark", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=output_folder, default="benchmark_results",
                        help="output folder, created if missing (default: benchmark_results)")
    parser.add_argument("--duration", type=number(STEADY_START, low_open=True), default=10.0,
                        help=f"episode length in s, > {STEADY_START:g} (the steady stage starts there; default: 10); "
                             "every episode is recorded at every 0.1 ms step, within the memory bound")
    parser.add_argument("--no-learned", action="store_true", help="evaluate the classic controllers only")
    parser.add_argument("--manifest", default=None, help="policy manifest (default: the shipped one)")
    parser.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    parser.add_argument("--workers", type=integer(1), default=None, help="simulator threads (default: all cores)")
    args = parser.parse_args(argv)
    if args.manifest is not None and args.no_learned:
        parser.error("--manifest lists learned controllers, and --no-learned evaluates none: give one of them")
    args.manifest = args.manifest or str(MANIFEST)
    n_steps = int(round(args.duration / CONTROL_DT))
    n_episodes = _episodes_per_suite()
    # one suite recorded at every step at a time; a learned one also holds its residual per step (twice)
    needed = batch_memory(n_episodes, n_steps, 1, args.workers or default_workers()) + \
        (0 if args.no_learned else n_episodes * n_steps * 16)
    try:
        check_memory(needed, f"--duration {args.duration:g} ({n_episodes} held-out episodes of {n_steps} steps, "
                     "recorded at every step)", "give a shorter --duration")
    except ValueError as exc:
        parser.error(str(exc))
    # before any work: every extra the run needs, named at once
    require_extras(parser, ([] if args.no_plots else [("plots", "matplotlib")])
                   + ([] if args.no_learned else [("train", "stable_baselines3"), ("train", "torch")]))
    t0 = time.perf_counter()
    learned = []
    if not args.no_learned:
        try:  # before any work: a broken manifest stops the run with its message
            learned = [(learned_label(e), m, e) for kind in POLICY_KINDS
                       for _, m, e in load_shipped(kind, Path(args.manifest))]
        except (FileNotFoundError, ValueError) as exc:
            parser.exit(2, f"fjm-benchmark: error: {exc}\n")
    from tqdm import tqdm

    from fjm_agents.controllers.presets import available_presets, load_preset

    if learned:  # the shipped policies run in torch (the train extra); the classic controllers need none
        require("train", "torch").set_num_threads(1)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    from fjm_agents.controllers.registry import REGISTRY, controller_names

    def defaults(name: str) -> tuple[str, str, Any]:  # a controller with its own defaults (the paper's gains)
        return (f"{name.upper()} ({'paper' if REGISTRY[name].paper else 'default'} gains)", CLASSIC, (name, {}))

    # every registered controller in its order, each with its own gains, then its presets by budget
    presets = [load_preset(name) for name in available_presets()]
    presets.sort(key=lambda p: (p.get("budgets", {}).get("rms_torque_Nm", math.inf), p["name"]))
    jobs: list[tuple[str, str, Any]] = []
    for controller in controller_names():
        jobs.append(defaults(controller))
        for preset in (p for p in presets if p["controller"] == controller):
            name = preset["name"]
            jobs.append((f"{controller.upper()} {name}", CLASSIC, (controller, {"preset": name})))
            if controller == "rbcfc":  # the classic lag fix (RBCFC alpha1_feedforward) counts as classic
                jobs.append((f"RBCFC {name} + feed-forward", CLASSIC,
                             ("rbcfc", {"preset": name, "alpha1_feedforward": "filter-delay"})))
    jobs += [(label, LEARNED, (model, entry)) for label, model, entry in learned]
    rows: dict[str, list[dict[str, list[EpisodeResult]]]] = {}
    kinds: dict[str, str] = {}
    traces: dict[str, np.ndarray] = {}
    for label, kind, what in tqdm(jobs, desc="held-out suite", unit="controller"):
        if kind == CLASSIC:
            res = evaluate_classic(what[0], args.duration, what[1], workers=args.workers)
        else:
            model, entry = what
            kw = policy_env_kwargs(entry)
            res, trace = evaluate_residual(model, duration=args.duration, workers=args.workers, **kw)
            if trace is not None:
                traces.setdefault(label, trace)
        rows.setdefault(label, []).append(res)
        kinds[label] = kind
    report = build_report(rows, kinds, args.duration)
    print("\n" + report["text"])
    (out / "benchmark.md").write_text(report["markdown"])
    _write_csv(rows, out / "benchmark.csv")
    if not args.no_plots:
        _plots(rows, kinds, report["summaries"], traces, out,
               {label: what for label, kind, what in jobs if kind == CLASSIC})
    print(f"\nwrote {out}/benchmark.md, benchmark.csv{', plots' if not args.no_plots else ''}; "
          f"wall time {time.perf_counter() - t0:.1f} s")
    return 0


def build_report(rows: Mapping[str, list[Mapping[str, list[EpisodeResult]]]], kinds: Mapping[str, str],
                 duration: float) -> dict[str, Any]:
    """Tables, verdict and per-run summaries (``summaries[label][run]``) of the benchmark."""
    summaries = {label: [suite_summary(r) for r in runs] for label, runs in rows.items()}
    classic = {label: s[0] for label, s in summaries.items() if kinds[label] == CLASSIC}
    refs: dict[str, list[str | None]] = {}
    ratios: dict[str, list[tuple[float, float]]] = {}
    for label, runs in rows.items():
        refs[label], ratios[label] = [], []
        for run, s in zip(runs, summaries[label]):
            ref = best_classic_at_or_below(s["rms_torque"], classic)
            refs[label].append(ref)
            ratios[label].append(equal_torque_ratios(run, rows[ref][0]) if ref is not None else (math.nan, math.nan))
    head = ("| controller | runs | mean RMS e1 (rad) | vs best classic at ≤ its torque | worst case vs it | "
            "that classic | RMS torque (N·m) | RMS torque, noise-free cases (N·m) | start-up peak torque (N·m) | "
            "torque power > 50 Hz | failures |")
    lines = [head, "|" + "---|" * 11]
    for label, runs in rows.items():
        s = summaries[label]
        rs = ratios[label]
        ref_names = sorted({r for r in refs[label] if r is not None}) or ["none at ≤ this torque"]
        worst = max((w for _, w in rs), default=math.nan)
        lines.append(f"| {label} | {len(runs)} | {_fmt([x['rms_e1'] for x in s])} | {_fmt([m for m, _ in rs])} | "
                     f"{_fmt([worst])} | {', '.join(ref_names)} | {_fmt([x['rms_torque'] for x in s])} | "
                     f"{_fmt([x['rms_torque_noise_free'] for x in s])} | {_fmt([x['startup_peak'] for x in s])} | "
                     f"{_fmt([x['hf_fraction'] for x in s], 2)} | {sum(x['failures'] for x in s)} |")
    table = "\n".join(lines)
    case_lines = ["| case | " + " | ".join(rows) + " |", "|---|" + "---|" * len(rows)]
    for case in HELDOUT_CASES:
        cells = [_fmt([float(np.mean([r.rms_e1 for r in res[case]])) for res in runs]) for runs in rows.values()]
        case_lines.append(f"| {case} | " + " | ".join(cells) + " |")
    case_table = "\n".join(case_lines)
    verdict = verdict_line(rows, kinds, summaries, refs, ratios)
    intro = (f"Held-out suite ({', '.join(HELDOUT_CASES)}), {duration:g} s episodes from t = 0; RMS values and "
             f"torque spectra after the transient (t > {TRANSIENT_END:g} s), start-up peak over t ≤ {TRANSIENT_END:g} s; "
             "learned rows: mean ± std over training seeds. \"vs best classic at ≤ its torque\": the ratio of mean "
             "RMS e1 to the classic row with the lowest mean RMS e1 among those (without failures) whose mean RMS "
             "torque is at most this row's; \"worst case\": the largest per-case ratio to that row (worst seed).")
    text = (intro + "\n\n" + table + "\n\nRMS e1 (rad, t > 2.4 s) per held-out case:\n\n" + case_table
            + "\n\n" + verdict)
    # the tables and the verdict between markers, so that a page can include them as they are written
    markdown = ("Produced by `fjm-benchmark --out docs/benchmark`.\n\n<!-- --8<-- [start:tables] -->\n" + text
                + "\n<!-- --8<-- [end:tables] -->\n\n![RMS e1 vs RMS torque](pareto.png)\n")
    return {"text": text, "markdown": markdown, "verdict": verdict, "summaries": summaries, "refs": refs,
            "ratios": ratios}


def verdict_line(rows, kinds, summaries, refs, ratios) -> str:
    """The plain verdict: which side is better at equal or lower torque, and, separately, whether
    the best learned controller meets the bar (mean ≤ :data:`BAR_MEAN`× with no case above
    :data:`BAR_WORST_CASE`×)."""
    bar = f"The bar for learned control (≤ {BAR_MEAN:.2f}× with no case above {BAR_WORST_CASE:.2f}×)"
    learned = [label for label in rows if kinds[label] == LEARNED]
    if not learned:
        return "Verdict: no learned controller was evaluated (no manifest entries, or --no-learned)."
    scored = []
    for label in learned:
        means = [m for m, _ in ratios[label]]
        if any(r is None for r in refs[label]):
            continue
        scored.append((float(np.mean(means)), label))
    if not scored:
        return ("Verdict: no learned controller spends as little torque as any classic row, so none can be compared "
                f"at equal torque. {bar} is not met.")
    best_ratio, best = min(scored)
    per_seed = [m for m, _ in ratios[best]]
    worst = max(w for _, w in ratios[best])
    ref = ", ".join(sorted(set(refs[best])))
    torque = np.mean([s["rms_torque"] for s in summaries[best]])
    # Learned control is better only if every training seed beats its classic reference on the suite mean.
    if max(per_seed) < 1.0:
        better = "the best learned controller is better than the best classic one (on every seed)"
    elif best_ratio >= 1.0:
        better = "the best classic controller is better than every learned one"
    else:
        better = ("neither is clearly better (the best learned controller is better on average but not on "
                  "every seed)")
    met = best_ratio <= BAR_MEAN and worst <= BAR_WORST_CASE
    seeds = ", ".join(f"{r:.2f}" for r in per_seed)
    return (f"Verdict: at equal or lower RMS torque, {better}. The best learned controller, {best} "
            f"({len(rows[best])} seed(s), {torque:.3g} N·m), has {best_ratio:.2f}× (per seed: {seeds}) the mean RMS "
            f"e1 of {ref}, the best classic at or below its torque, and up to {worst:.2f}× on a single case. "
            f"{bar} is {'met' if met else 'not met'}.")


def _write_csv(rows, path: Path) -> None:
    with path.open("w") as f:
        f.write("controller,run,case,seed_index,rms_e1,steady_max,rms_torque,startup_peak,hf_fraction,failed\n")
        for label, results in rows.items():
            for run, res in enumerate(results):
                for case, eps in res.items():
                    for j, r in enumerate(eps):
                        f.write(f"\"{label}\",{run},{case},{j},{r.rms_e1},{r.steady_max},{r.rms_torque},"
                                f"{r.startup_peak},{r.hf_fraction},{int(r.failed)}\n")


def classic_front(points: Sequence[tuple[float, float, str]]) -> list[tuple[float, float, str]]:
    """The Pareto front of ``(rms_torque, rms_e1, label)`` points: those no other point beats on
    both (sorted by torque)."""
    front, best = [], math.inf
    for torque, e1, label in sorted(points):
        if e1 < best:
            front.append((torque, e1, label))
            best = e1
    return front


def _plots(rows, kinds, summaries, traces, out: Path, classic_specs: Mapping[str, tuple[str, dict]]) -> None:
    require("plots", "matplotlib").use("Agg")
    plt = require("plots", "matplotlib.pyplot")

    # RMS e1 against RMS torque, log axes: the classic front and the learned points.
    fig, ax = plt.subplots(figsize=(9, 5.5))
    points = [(s[0]["rms_torque"], s[0]["rms_e1"], label) for label, s in summaries.items()
              if kinds[label] == CLASSIC and not s[0]["failures"]]
    front = classic_front(points)
    right = max(x["rms_torque"] for s in summaries.values() for x in s if math.isfinite(x["rms_torque"])) * 2
    ax.step([p[0] for p in front] + [right], [p[1] for p in front] + [front[-1][1]], where="post", color="0.3",
            lw=1.2, label="classic Pareto front (best classic at ≤ torque)")
    for torque, e1, label in points:
        ax.plot(torque, e1, "s", ms=7, label=label)
    for label, s in summaries.items():
        if kinds[label] != LEARNED:
            continue
        xs = np.array([x["rms_torque"] for x in s])
        ys = np.array([x["rms_e1"] for x in s])
        ax.errorbar(xs.mean(), ys.mean(), xerr=xs.std() if len(s) > 1 else None,
                    yerr=ys.std() if len(s) > 1 else None, fmt="o", ms=7, capsize=3, label=f"{label} (seeds: ×)")
        ax.plot(xs, ys, "x", color=ax.lines[-1].get_color() if ax.lines else None, ms=5)
    ax.set_xscale("log")
    ax.set_xlabel("mean RMS torque (N·m), t > 2.4 s")
    ax.set_ylabel("mean RMS e1 (rad), t > 2.4 s")
    ax.grid(True, which="both", alpha=0.3)
    _save(fig, ax, "Held-out suite: tracking error against torque (fjm-benchmark)", out / "pareto.png", legend_size=6)

    cases = list(HELDOUT_CASES)
    fig, ax = plt.subplots(figsize=(12, 4.8))
    width = 0.8 / len(rows)
    for j, (label, results) in enumerate(rows.items()):
        vals = np.array([[np.mean([r.rms_e1 for r in res[c]]) for c in cases] for res in results])
        with _quiet_nan():  # failed cases are NaN: no bar
            mean = np.nanmean(vals, axis=0)
            err = np.nanstd(vals, axis=0) if len(results) > 1 else None
        ax.bar(np.arange(len(cases)) + (j - (len(rows) - 1) / 2) * width, mean, width, yerr=err, label=label)
    ax.set_xticks(np.arange(len(cases)), cases, rotation=25, ha="right")
    ax.set_ylabel("RMS e1 (rad), t > 2.4 s")
    _save(fig, ax, "Held-out suite: classic vs learned (fjm-benchmark)", out / "heldout_rms_e1.png", legend_size=6)
    if not traces:
        return
    from fjm_agents.runners.batch import Episode, run_batch

    n = len(next(iter(traces.values())))
    every = 10
    fig, ax = plt.subplots(figsize=(9, 3.8))
    for label, (controller, kwargs) in classic_specs.items():
        if controller != "rbcfc":
            continue
        tr = run_batch([Episode(controller, 0, "paper", controller_kwargs=kwargs)], n * every,
                       record_every=every).trajectories[0]
        ax.plot(tr["t"][1:], np.abs(tr["x"][1:, 0] - tr["y_d"][1:]), lw=0.8, label=label)
    t = np.arange(1, n + 1) * every * 1e-4
    for label, trace in traces.items():
        ax.plot(t, np.abs(trace), lw=0.8, label=label)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("|e1| (rad)")
    _save(fig, ax, "Paper scenario: |e1|, classic and learned (fjm-benchmark)", out / "paper_e1_residual.png",
          legend_size=6)


def _save(fig, ax, title: str, path: Path, legend_size: int = 8) -> None:
    plt = require("plots", "matplotlib.pyplot")

    ax.set_yscale("log")
    ax.set_title(title)
    ax.legend(fontsize=legend_size)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


@contextlib.contextmanager
def _quiet_nan():
    """Means over arrays with NaN (failed episodes) without numpy's warnings."""
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        yield


if __name__ == "__main__":
    raise SystemExit(main())
