"""A controller is checked against the env it runs on, wherever the two meet.

``dt``, ``u_max`` and ``measure`` make the loop: another one is a ``ValueError`` naming the field
and both values (an RBCFC built for 1e-4 s on a 5e-5 s env had 3× the error, silently; on 2e-4 s
it diverged after 120 steps; a full-state RBCFC on encoders returned a 0-step trajectory), unless
the controller was built with ``env_check="warn"`` (an ``EnvMismatchWarning``, and it runs as
built) or ``"ignore"``. A nominal model that differs from the env's without being asked for
(``nominal=``) is an ``EnvMismatchWarning``; a true plant the controller's linearised sampled loop
cannot hold (a model mismatch that was asked for) a ``ModelMismatchWarning``. Every runner:
construction with an env, ``simulate``, ``run_batch``, FJMResidual-v0 and its vector env, and
``predict`` where the observation tells.
"""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest

import fjm_gym  # noqa: F401  (registers the envs)
from fjm_agents import AFCFC, CBC, RBCFC
from fjm_agents.runners.batch import Episode, run_batch
from fjm_agents.runners.closed_loop import simulate
from fjm_agents.controllers.policy import EnvMismatchWarning
from fjm_agents.residual.residual_env import FJMResidualEnv
from fjm_agents.residual.residual_vector_env import FJMResidualVectorEnv
from fjm_agents.controllers.sampling import ModelMismatchWarning, SamplingWarning, sampled_spectral_radius, true_plant_radius
from fjm_gym.params import PAPER_PARAMS as P
from fjm_gym.scenarios import SCENARIOS

#: What a full-state controller on encoder angles is told, by its construction, predict and simulate.
NEEDS_FULL_STATE = "RBCFC needs q̇ and θ̇, but measure='encoders' measures only the link and motor angles"

#: (controller, env, what the ValueError must say): one per field, both directions.
LOOP_MISMATCHES = {
    "dt shorter": (lambda: RBCFC(dt=1e-4), dict(dt=5e-5),
                   r"RBCFC was built for dt=0\.0001 s, but the env's control period is dt=5e-05 s"),
    "dt longer": (lambda: CBC(dt=1e-4), dict(dt=2e-4),
                  r"CBC was built for dt=0\.0001 s, but the env's control period is dt=0\.0002 s"),
    "u_max larger": (lambda: RBCFC(u_max=2e4), dict(scenario="saturation"),
                     r"RBCFC was built for u_max=20000 N·m, but the env's action 1\.0 is u_max=5 N·m: every torque "
                     r"it commands would be applied ×0\.00025"),
    "u_max smaller": (lambda: AFCFC(u_max=5.0), dict(),
                      r"AFCFC was built for u_max=5 N·m, but the env's action 1\.0 is u_max=20000 N·m"),
    "full state on encoders": (lambda: RBCFC(), dict(measure="encoders"),
                               r"RBCFC was built for measure='full' \(9 observation entries\), but the env measures "
                               r"'encoders' \(7 entries\): " + NEEDS_FULL_STATE),
    "encoders on full state": (lambda: RBCFC(observer="eso", measure="encoders"), dict(),
                               r"RBCFC was built for measure='encoders' \(7 observation entries\), but the env "
                               r"measures 'full' \(9 entries\)"),
}
FIX = r"Build the controller from this env \(\w+\(env\)\), or pass env_check='warn' to run it anyway"


def _ours_as_errors() -> None:
    """Make the package's warnings errors (inside ``warnings.catch_warnings()``): not every warning,
    since numba warns while it compiles a kernel, which a cold kernel cache does here."""
    for category in (EnvMismatchWarning, ModelMismatchWarning, SamplingWarning):
        warnings.simplefilter("error", category)


@pytest.mark.parametrize("make, env_kwargs, match", LOOP_MISMATCHES.values(), ids=list(LOOP_MISMATCHES))
def test_simulate_refuses_a_controller_built_for_another_loop(make, env_kwargs, match):
    env = gym.make("FJM-v0", **env_kwargs)
    env.reset(seed=1)
    env.step(np.zeros(1, np.float32))
    before = env.unwrapped.state, env.unwrapped.time
    with pytest.raises(ValueError, match=match + ".*" + FIX):
        simulate(make(), env, seed=0, n_steps=100)
    # refused before the reset: the env is where it was
    assert np.array_equal(env.unwrapped.state, before[0]) and env.unwrapped.time == before[1]


def test_the_hardware_scenario_gets_predicts_error_from_simulate_too():
    # it used to return a 0-step trajectory marked diverged_in="controller"
    hardware = gym.make("FJM-v0", scenario="hardware")
    obs, _ = hardware.reset(seed=0)
    for call in (lambda: simulate(RBCFC(), hardware, seed=0, n_steps=10), lambda: RBCFC().predict(obs),
                 lambda: RBCFC(hardware)):
        with pytest.raises(ValueError, match=NEEDS_FULL_STATE):
            call()


@pytest.mark.parametrize("override, match", [
    ({"dt": 1.2e-4}, r"built for dt=0\.00012 s, but the env's control period is dt=0\.0001 s"),
    ({"u_max": 5.0}, r"built for u_max=5 N·m, but the env's action 1\.0 is u_max=20000 N·m"),
    ({"measure": "encoders", "observer": "kalman", "measurement_variance": 1e-10}, r"built for measure='encoders'"),
], ids=["dt", "u_max", "measure"])
def test_construction_from_an_env_refuses_an_override_that_does_not_fit_it(override, match):
    # the Python loop env.step(policy.predict(obs)) would otherwise run it with no runner to check
    env = gym.make("FJM-v0")
    with pytest.raises(ValueError, match=match):
        RBCFC(env, **override)
    with pytest.warns(EnvMismatchWarning, match=match):
        RBCFC(env, env_check="warn", **override)


def test_predict_says_which_measurement_an_observation_is():
    with pytest.raises(ValueError, match=r"got \(7,\): RBCFC was built for measure='full'.*" + NEEDS_FULL_STATE):
        RBCFC().predict(np.zeros(7))
    with pytest.raises(ValueError, match=r"got \(3, 9\): RBCFC was built for measure='encoders'"):
        RBCFC(observer="eso", measure="encoders").predict(np.zeros((3, 9)))
    with pytest.raises(ValueError, match=r"got \(8,\)$"):  # neither layout: nothing more to say
        RBCFC().predict(np.zeros(8))


def test_run_batch_refuses_before_any_episode_runs():
    ran = []
    episodes = [Episode("rbcfc", seed, "saturation") for seed in range(3)]
    episodes.append(Episode("rbcfc", 0, "saturation", controller_kwargs={"u_max": 2e4}))
    with pytest.raises(ValueError, match=r"RBCFC was built for u_max=20000 N·m, but the env's action 1\.0 is u_max=5"):
        run_batch(episodes, 1000, workers=2, progress=ran.append)
    assert ran == []
    with pytest.raises(ValueError, match=r"built for dt=0\.0002 s"):
        run_batch([Episode("cbc", 0, "paper", controller_kwargs={"dt": 2e-4})], 10)


@pytest.mark.parametrize("make", [
    lambda **kw: FJMResidualEnv(**kw), lambda **kw: gym.make("FJMResidual-v0", **kw),
    lambda **kw: FJMResidualVectorEnv(2, **kw),
    lambda **kw: gym.make_vec("FJMResidual-v0", num_envs=2, vectorization_mode="vector_entry_point", **kw),
], ids=["FJMResidualEnv", "gym.make", "FJMResidualVectorEnv", "make_vec"])
def test_the_residual_envs_refuse_a_base_built_for_another_loop(make):
    with pytest.raises(ValueError, match=r"RBCFC was built for u_max=20000 N·m, but the env's action 1\.0 is u_max=5"):
        make(scenario="saturation", base_kwargs={"u_max": 2e4})
    with pytest.raises(ValueError, match=r"CBC was built for dt=5e-05 s"):
        make(base="cbc", base_kwargs={"dt": 5e-5})


# -- env_check="warn" and "ignore" ----------------------------------------------------------------
def test_warn_runs_the_controller_as_built(python_step_loop):
    # RBCFC(u_max=5) on the paper env (7× the error of a matching one): warned of, then run exactly
    # as the Python loop runs it
    env = gym.make("FJM-v0")
    policy = RBCFC(u_max=5.0, env_check="warn")
    with pytest.warns(EnvMismatchWarning, match=r"RBCFC was built for u_max=5 N·m, but the env's action 1\.0 is "
                                                r"u_max=20000 N·m"):
        traj = simulate(policy, env, seed=0, n_steps=300)
    states, _, torques = python_step_loop(env, policy, 0, 300)
    np.testing.assert_array_equal(traj.x, states)
    np.testing.assert_array_equal(traj.u, torques)
    with pytest.warns(EnvMismatchWarning, match="u_max=5 N·m"):
        res = run_batch([Episode("rbcfc", 0, "paper", controller_kwargs={"u_max": 5.0, "env_check": "warn"})], 300,
                        record_every=1)
    np.testing.assert_array_equal(res.trajectories[0]["x"], states)


def test_warn_runs_the_residual_envs_base_as_built():
    # a zero residual reproduces simulate's run of the same mismatched base, bit for bit (the
    # residual env runs the base with its own u_max, as simulate does)
    kwargs = {"u_max": 5.0, "env_check": "warn"}
    with pytest.warns(EnvMismatchWarning):
        env = FJMResidualEnv(base_kwargs=kwargs)
    env.reset(seed=2)
    states = [env._x.copy()]
    for _ in range(30):
        env.step(np.zeros(1, np.float32))
        states.append(env._x.copy())
    fjm = gym.make("FJM-v0")
    with pytest.warns(EnvMismatchWarning):
        base = simulate(RBCFC(fjm, **kwargs), fjm, seed=2, n_steps=300)
    np.testing.assert_array_equal(np.array(states), base.x[::10])


def test_ignore_checks_nothing():
    with warnings.catch_warnings():
        _ours_as_errors()
        traj = simulate(RBCFC(dt=1e-4, env_check="ignore"), gym.make("FJM-v0", dt=5e-5), seed=0, n_steps=50)
        assert len(traj.u) == 50
        simulate(RBCFC(env_check="ignore"), gym.make("FJM-v0", params=P.replace(K=0.05)), seed=0, n_steps=5)


def test_env_check_is_checked():
    with pytest.raises(ValueError, match=r"env_check must be one of \('error', 'warn', 'ignore'\), got 'strict'"):
        RBCFC(env_check="strict")


# -- the nominal model ------------------------------------------------------------------------------
@pytest.mark.filterwarnings("ignore::fjm_agents.controllers.sampling.ModelMismatchWarning")  # K x0.01 is beyond the gains too
def test_a_nominal_model_not_asked_for_is_warned_of():
    soft = gym.make("FJM-v0", params=P.replace(K=0.05))  # nominal_params follow params: K = 0.05
    with pytest.warns(EnvMismatchWarning, match=r"RBCFC's nominal model \(the paper's: it was built without an env\) "
                                                r"differs from the env's nominal_params: K 5 \(controller\) vs 0\.05 "
                                                r"\(env\).*pass nominal= to run a model mismatch on purpose"):
        simulate(RBCFC(), soft, seed=0, n_steps=5)
    with pytest.warns(EnvMismatchWarning, match=r"CBC's nominal model \(the one of the env it was built from\) differs"):
        simulate(CBC(gym.make("FJM-v0")), soft, seed=0, n_steps=5)
    with warnings.catch_warnings():  # asked for: nominal=, or an env whose nominal_params are the controller's
        warnings.simplefilter("error", EnvMismatchWarning)
        simulate(CBC(nominal=P), soft, seed=0, n_steps=5)
        simulate(CBC(), gym.make("FJM-v0", params=P.replace(K=0.05), nominal_params=P), seed=0, n_steps=5)


def test_the_manual_loop_can_check_too():
    env = gym.make("FJM-v0", dt=5e-5)
    with pytest.raises(ValueError, match="dt=5e-05"):
        RBCFC().check_env(env)
    RBCFC(env).check_env(env)


# -- the true plant -----------------------------------------------------------------------------------
def test_the_true_plant_radius_is_the_sampling_checks_for_the_nominal_plant():
    for policy in (RBCFC(), CBC(), AFCFC(), RBCFC(observer="kalman", measurement_variance=1e-10),
                   RBCFC(saturation="aware", u_max=5.0), RBCFC(dt=2e-4, sampling_check="ignore")):
        assert true_plant_radius(policy, policy.nominal) == pytest.approx(sampled_spectral_radius(policy), abs=1e-12)
    # another period: the controller built for it (its discretised gains), not the policy's own
    policy = RBCFC()
    assert true_plant_radius(policy, policy.nominal, dt=1.2e-4) == pytest.approx(
        sampled_spectral_radius(policy, dt=1.2e-4), abs=1e-12)
    assert true_plant_radius(policy, policy.nominal, dt=1.2e-4) != pytest.approx(true_plant_radius(policy, policy.nominal))


def test_the_fast_zero_order_hold_is_scipys():
    # to rounding: both scale and square, the stiff plant (19 squarings) to 1e-9 of its entries
    from fjm_agents.controllers.sampling import _plant_zoh, _plant_zoh_series

    for p, dt, tol in ((P, 1e-4, 1e-12), (P.replace(K=5e5), 1e-4, 1e-8), (P.replace(K=0.05, J=1e-3), 1e-2, 1e-12),
                       (P, 1.0, 1e-10)):
        for ours, scipys in zip(_plant_zoh_series(p, dt), _plant_zoh(p, dt)):
            assert np.max(np.abs(ours - scipys)) <= tol * np.abs(scipys).max()


def test_a_true_plant_beyond_the_gains_is_warned_of_and_does_diverge():
    # the stiffness sweep's point ×0.01 (nominal model the paper's): the RBCFC's loop with the
    # true plant has radius 1.00012, and the episode diverges (after 0.9 s)
    env = gym.make("FJM-v0", params=P.replace(K=0.05), nominal_params=P)
    with pytest.warns(ModelMismatchWarning, match=r"RBCFC's sampled closed loop with the env's true plant is unstable "
                                                  r"\(spectral radius 1\.00012 >= 1.*K 5 \(nominal\) vs 0\.05 \(true\)"):
        assert simulate(RBCFC(env), env, seed=0, n_steps=20_000).diverged
    heavy = gym.make("FJM-v0", params=P.replace(M=0.375, I=0.075), nominal_params=P)  # within the gains' margin
    with warnings.catch_warnings():
        _ours_as_errors()
        assert not simulate(RBCFC(heavy), heavy, seed=0, n_steps=20_000).diverged


def test_run_batch_warns_once_for_the_diverged_episodes_it_explains():
    # the AFCFC on the stiffness ×0.01 point (the paper's model) diverges after 401 steps, predicted;
    # the RBCFC with the right model (K 0.05) after 26, which no linearisation predicts: not counted
    soft = {"params": {"K": 0.05}, "nominal_params": {}}
    episodes = [Episode("afcfc", s, "paper", config=soft) for s in range(2)] + [
        Episode("rbcfc", 0, "paper"), Episode("rbcfc", 0, "paper", config={"params": {"K": 0.05}})]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = run_batch(episodes, 1000, workers=2)
    assert res.metrics["diverged"].tolist() == [True, True, False, True]
    found = [w for w in caught if issubclass(w.category, ModelMismatchWarning)]
    assert len(found) == 1 and str(found[0].message).startswith("2 of the 3 diverged episodes (of 4) have a true plant")
    assert "episode 0 (afcfc, seed 0): radius 1.00916, K 5 (nominal) vs 0.05 (true)" in str(found[0].message)
    assert found[0].filename == __file__  # the caller's line
    with warnings.catch_warnings():  # nothing diverged, nothing to explain (and nothing computed)
        _ours_as_errors()
        run_batch(episodes[:2], 100)


def test_the_residual_env_warns_at_its_first_such_reset_only():
    env = FJMResidualEnv(params=P.replace(K=0.05), nominal_params=P)
    with pytest.warns(ModelMismatchWarning, match="K 5 \\(nominal\\) vs 0.05 \\(true\\)"):
        env.reset(seed=0)
    with warnings.catch_warnings():
        _ours_as_errors()
        env.reset(seed=1)


# -- what matches warns of nothing ------------------------------------------------------------------
@pytest.mark.parametrize("scenario", list(SCENARIOS))
def test_a_controller_built_from_its_env_passes_everywhere(scenario):
    kwargs = {"observer": "kalman"} if scenario == "hardware" else {}
    with warnings.catch_warnings():
        _ours_as_errors()
        env = gym.make("FJM-v0", scenario=scenario)
        simulate(RBCFC(env, **kwargs), env, seed=0, n_steps=20)
        run_batch([Episode("rbcfc", s, scenario, controller_kwargs=kwargs) for s in range(2)], 20, workers=1)
        FJMResidualEnv(scenario=scenario, base_kwargs=kwargs).reset(seed=0)


def test_a_sweep_warns_once_for_the_points_beyond_the_gains(tmp_path):
    # fjm-sweep --stiffness 0.01: the paper's model on purpose; the pre-run check of the
    # controllers (one control step) does not warn a second time
    from fjm_agents.commands.sweep import main

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert main(["--stiffness", "0.01,1", "--controllers", "rbcfc,afcfc", "--seeds", "2", "--duration", "1",
                     "--out", str(tmp_path)]) == 0
    found = [str(w.message) for w in caught if issubclass(w.category, ModelMismatchWarning)]
    assert len(found) == 1 and found[0].startswith("4 of the 4 diverged episodes (of 8)"), found
