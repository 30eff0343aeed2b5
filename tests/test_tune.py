"""fjm-tune and the gain presets: round trip, tuning-set disjointness, a tiny resumable study."""

from __future__ import annotations

import json
import sys

import gymnasium as gym
import numpy as np
import pytest

import fjm_gym  # noqa: F401
from fjm_agents import CBC, RBCFC, make_policy
from fjm_agents.controllers import presets as presets_module
from fjm_agents.runners.batch import Episode, run_batch
from fjm_agents.common.heldout import HELDOUT_CASES, TRAIN_ENV, VALIDATION_SEEDS
from fjm_agents.controllers.presets import available_presets, load_preset, save_preset

optuna = pytest.importorskip("optuna")  # the test extra installs it

from fjm_agents.commands import tune  # noqa: E402

GAINS = {"k1": 13.0, "k2": 11.0, "k3": 90.0, "k4": 1.5, "omega_n": 1200.0, "zeta": 1.3, "beta1": 200.0,
         "beta2": 6.0, "scf_init": "lemma1"}


@pytest.fixture
def preset_dir(tmp_path, monkeypatch):
    """Presets read from and written to a temporary folder (the package's stay untouched)."""
    monkeypatch.setattr(presets_module, "PRESET_DIR", tmp_path)
    return tmp_path


def test_preset_round_trip_gives_the_explicit_gains_trajectory(preset_dir):
    save_preset("my-rbcfc", {"controller": "rbcfc", "gains": GAINS})
    assert available_presets() == ["my-rbcfc"] and available_presets("cbc") == []
    env = gym.make("FJM-v0")
    assert RBCFC(env, preset="my-rbcfc").gains == RBCFC(env, **GAINS).gains
    np.testing.assert_array_equal(make_policy("rbcfc", env, preset="my-rbcfc").constants, RBCFC(env, **GAINS).constants)
    # the same trajectory, bit for bit, as with the gains given explicitly
    n = 3000
    by_name = run_batch([Episode("rbcfc", 3, "randomized", controller_kwargs={"preset": "my-rbcfc"})], n,
                        record_every=1, workers=1).trajectories[0]
    explicit = run_batch([Episode("rbcfc", 3, "randomized", controller_kwargs=GAINS)], n, record_every=1,
                         workers=1).trajectories[0]
    for key in ("x", "u"):
        np.testing.assert_array_equal(by_name[key], explicit[key])
    # the residual env's base takes it too
    res = gym.make("FJMResidual-v0", base_kwargs={"preset": "my-rbcfc"}).unwrapped
    np.testing.assert_array_equal(res.base_policy.constants, RBCFC(env, **GAINS).constants)


def test_explicit_gains_override_the_preset_and_bad_names_are_refused(preset_dir):
    save_preset("my-rbcfc", {"controller": "rbcfc", "gains": GAINS})
    save_preset("my-cbc", {"controller": "cbc", "gains": {"k1": 9.0}})
    p = RBCFC(preset="my-rbcfc", k1=20.0)
    assert p.gains["k1"] == 20.0 and p.gains["beta1"] == GAINS["beta1"] and p.preset == "my-rbcfc"
    assert CBC(preset="my-cbc").gains["k1"] == 9.0
    with pytest.raises(ValueError, match=r"unknown preset 'nope'.*my-rbcfc"):
        RBCFC(preset="nope")
    with pytest.raises(ValueError, match="is for 'cbc', not 'rbcfc'"):
        RBCFC(preset="my-cbc")
    with pytest.raises(ValueError, match="preset must be a preset name"):
        RBCFC(preset="../etc/passwd")


def test_shipped_presets_load_with_their_gains():
    names = available_presets()
    for name in names:
        preset = load_preset(name)
        policy = make_policy(preset["controller"], preset=name)
        assert all(policy.gains[k] == (tuple(v) if isinstance(v, list) else v) for k, v in preset["gains"].items())
        for key in ("objective", "budgets", "constraints", "tuning_set", "command", "versions", "date", "sampler"):
            assert key in preset, (name, key)
        assert preset["robustness"] == "passed" and all(v <= 0 for v in preset["constraints"].values())


def test_tuning_set_is_disjoint_from_the_heldout_suite_and_validation(monkeypatch):
    ts = tune.TuningSet()
    forbidden = {s for _, _, seeds in HELDOUT_CASES.values() for s in seeds} | set(VALIDATION_SEEDS)
    assert tune.heldout_seeds() == forbidden
    assert not set(ts.seeds) & forbidden and len(set(ts.seeds)) == ts.n_seeds
    # every tuning and robustness episode is of the training scenario
    eps = ts.episodes("rbcfc", {}) + ts.noisy_episodes("rbcfc", {}) + ts.robustness_episodes("rbcfc", {})
    assert {e.scenario for e in eps} == {TRAIN_ENV["scenario"]}
    assert {e.seed for e in eps} == set(ts.seeds)
    # the check is in the code: a tuning set that would overlap is refused
    monkeypatch.setattr(tune, "TUNING_SEED_START", 0)
    with pytest.raises(RuntimeError, match="overlap"):
        tune.TuningSet()


def test_tiny_tuning_run_improves_on_the_paper_gains_and_resumes(tmp_path):
    """Six trials on two 2.6 s episodes, torque, peak and per-episode constraints loose: the
    sampler's random start-up trials (log-uniform over ranges that reach 14× the paper's k1) find
    a lower mean RMS e1 than the paper gains (trial 0). A second call continues the study."""
    ts = tune.TuningSet(n_seeds=2, episode_seconds=2.6, robustness=False)
    storage = f"sqlite:///{tmp_path / 'tune.db'}"
    kwargs = dict(budget=1e4, peak_ratio=1e3, allow_worse=True, tuning_set=ts, storage=storage, study_name="tiny",
                  progress=False, workers=1)
    study, reference = tune.tune("rbcfc", n_trials=6, seed=0, **kwargs)
    assert len(study.trials) == 6
    first = study.trials[0]
    assert first.params["k1"] == 7.0 and first.params["scf_init"] == "zero"  # the paper gains start the study
    assert first.value == pytest.approx(reference.objective, rel=1e-12)
    best = tune.best_feasible(study)
    assert best is not None and best.value < first.value
    again, _ = tune.tune("rbcfc", n_trials=3, seed=0, **kwargs)
    assert len(again.trials) == 9
    assert tune.best_feasible(again).value <= best.value
    assert {t.number for t in again.trials} == set(range(9))
    # other settings in the same study are refused
    with pytest.raises(ValueError, match="other settings"):
        tune.tune("rbcfc", n_trials=1, **{**kwargs, "budget": 3.0})
    record = tune.preset_record(again, reference, tune.best_feasible(again), seed=0, command="fjm-tune …", wall_time=1.0)
    path = save_preset("tiny", record, tmp_path)
    loaded = load_preset("tiny", "rbcfc", tmp_path)
    assert loaded["gains"] == tune.best_feasible(again).params and json.loads(path.read_text())["name"] == "tiny"
    assert loaded["tuning_set"]["seeds"] == [ts.seeds[0], ts.seeds[-1]]


def test_cli_runs_a_study_from_its_storage(tmp_path, capsys):
    args = ["--n-trials", "2", "--tuning-seeds", "1", "--episode-seconds", "2.6", "--no-robustness",
            "--budget", "1000", "--peak-ratio", "1000", "--allow-worse",
            "--storage", f"sqlite:///{tmp_path / 't.db'}", "--study-name", "cli", "--preset-dir", str(tmp_path),
            "--workers", "1"]
    assert tune.main(args) == 0
    assert tune.main(args) == 0
    out = capsys.readouterr().out
    assert "4 trials in study 'cli'" in out and "no preset written" in out
    assert not list(tmp_path.glob("*.json"))


def test_constraints_flag_what_they_should():
    ts = tune.TuningSet(n_seeds=2, episode_seconds=2.6, robustness=True)
    ref = tune.paper_reference("rbcfc", ts, workers=1)
    paper = tune.evaluate_gains("rbcfc", {}, ts, ref, budget=10.0, workers=1)
    # the paper gains meet their own peak and per-episode bounds exactly (ratio 1) ...
    assert paper.constraints["startup_peak"] == 0.0 and paper.constraints["worse_than_paper"] == 0.0
    # ... but not the robustness set: they diverge with the true stiffness x1.3
    assert paper.robustness == "failed" and paper.robustness_divergences["K x1.3"] == 2
    tight = tune.evaluate_gains("rbcfc", {}, ts, ref, budget=0.01, workers=1)
    assert tight.constraints["rms_torque"] > 0 and tight.robustness == "skipped"


def test_missing_optuna_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "optuna", None)
    with pytest.raises(ImportError, match=r"needs the 'tune' extra.*pip install -e \"\.\[tune\]\""):
        tune.tune("rbcfc", n_trials=1)


def test_search_spaces_hold_the_paper_gains():
    for controller, space in tune.SEARCH_SPACES.items():
        defaults = make_policy(controller).gains
        for name, spec in space.items():
            if isinstance(spec, list):
                assert defaults[name] in spec
            else:
                assert spec[0] <= defaults[name] <= spec[1], (controller, name)


@pytest.mark.parametrize("controller", ["cbc", "afcfc"])
def test_the_other_controllers_tune_through_the_same_code(controller):
    ts = tune.TuningSet(n_seeds=1, episode_seconds=2.6, robustness=False)
    study, reference = tune.tune(controller, n_trials=3, budget=1e4, peak_ratio=1e3, allow_worse=True, tuning_set=ts,
                                 progress=False, workers=1)
    assert len(study.trials) == 3 and set(study.trials[1].params) == set(tune.SEARCH_SPACES[controller])
    assert study.trials[0].value == pytest.approx(reference.objective, rel=1e-12)  # its paper gains first


def test_cmaes_searches_around_its_start_point(preset_dir):
    save_preset("start", {"controller": "rbcfc", "gains": GAINS})
    ts = tune.TuningSet(n_seeds=1, episode_seconds=2.6, robustness=False)
    study, _ = tune.tune("rbcfc", n_trials=4, budget=1e4, peak_ratio=1e3, allow_worse=True, tuning_set=ts,
                         progress=False, workers=1, sampler_name="cmaes", start_from=[GAINS])
    assert study.trials[1].params == GAINS  # the start point is evaluated first
    # the choices stay at the start point's; the gains move
    assert all(t.params["scf_init"] == "lemma1" for t in study.trials[1:])
    assert study.trials[3].params["k1"] != GAINS["k1"]
