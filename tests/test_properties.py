"""Property-based tests (Hypothesis): valid and invalid constructor keywords, disturbance and
reference specs, reset options, actions and controller gains.

Properties:

* a valid draw builds, resets and steps, and every step's observation and reward are finite and
  within their spaces, or the step terminates with ``info["diverged"]``;
* an invalid draw (one entry of a valid draw replaced by a bad value) raises ``ValueError`` or
  ``TypeError`` whose message names the argument, and leaves an env that was already running
  able to continue.

The ``ci`` profile (default) is derandomised, so CI sees the same examples at every run; set
``HYPOTHESIS_PROFILE=thorough`` for a longer randomised search.
"""

from __future__ import annotations

import math
import os
import warnings

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, event, given, settings
from hypothesis import strategies as st

import fjm_gym  # noqa: F401
from fjm_agents import POLICIES
from fjm_agents.controllers.policy import ControllerDivergedError
from fjm_agents.controllers.registry import spec_of
from fjm_gym.env import FJMEnv
from fjm_agents.residual.residual_env import FJMResidualEnv
from fjm_gym.scenarios import SCENARIOS
from fjm_gym.vector_env import FJMVectorEnv

settings.register_profile("ci", max_examples=60, deadline=None, derandomize=True, database=None,
                          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
settings.register_profile("thorough", max_examples=1000, deadline=None, database=None,
                          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

ERRORS = (ValueError, TypeError)

# -- valid draws ------------------------------------------------------------------------------------

small = st.floats(-1.0, 1.0, allow_nan=False)
nonneg = st.floats(0.0, 0.1, allow_nan=False)
sine_term = st.fixed_dictionaries(
    {"kind": st.sampled_from(["sine", "cosine"]), "amplitude": small, "frequency": st.floats(0.0, 5.0)},
    optional={"phase": small})
state_term = st.one_of(
    st.fixed_dictionaries({"kind": st.just("constant"), "value": small}),
    st.fixed_dictionaries({"kind": st.just("step"), "amplitude": small, "time": st.floats(0.0, 1.0)}),
    st.fixed_dictionaries({"kind": st.just("velocity"), "gain": st.floats(-0.1, 0.1)}),
    st.fixed_dictionaries({"kind": st.just("viscous"), "coefficient": nonneg}),
    st.fixed_dictionaries({"kind": st.just("coulomb"), "level": nonneg}, optional={"smoothing": st.floats(1e-4, 1e-1)}),
    st.fixed_dictionaries({"kind": st.just("cos_velocity"), "gain": st.floats(-0.01, 0.01)}),
)
pair = lambda lo, hi: st.tuples(st.floats(lo, hi), st.floats(lo, hi)).map(sorted).map(tuple)  # noqa: E731
disturbances = st.one_of(
    st.sampled_from(["paper", "none"]),
    st.fixed_dictionaries({}, optional={"w1": st.lists(st.one_of(sine_term, state_term), max_size=3),
                                        "w2": st.lists(st.one_of(sine_term, state_term), max_size=3),
                                        "scale": st.floats(0.0, 2.0)}),
    st.fixed_dictionaries({"kind": st.just("random")}, optional={
        "n_sines": st.integers(0, 4), "w1_amplitude": st.floats(0.0, 0.5), "w2_amplitude": st.floats(0.0, 0.5),
        "frequency": pair(0.0, 3.0), "velocity_gain": pair(-0.1, 0.1), "cos_velocity_gain": pair(0.0, 0.01),
        "scale": st.floats(0.0, 2.0), "seed": st.one_of(st.none(), st.integers(0, 2**32))}),
)
# Amplitudes and frequencies keep y_d⁽⁴⁾ = a·(2πf)⁴ inside the observation bound 1e6.
references = st.one_of(
    st.just("paper"),
    st.fixed_dictionaries({"kind": st.just("sine"), "amplitude": small, "frequency": st.floats(0.0, 2.0)},
                          optional={"phase": small, "offset": small}),
    st.integers(1, 3).flatmap(lambda n: st.fixed_dictionaries(
        {"kind": st.just("multisine"), "amplitudes": st.lists(st.floats(-0.3, 0.3), min_size=n, max_size=n),
         "frequencies": st.lists(st.floats(0.0, 2.0), min_size=n, max_size=n)},
        optional={"phases": st.lists(small, min_size=n, max_size=n), "offset": small})),
    st.fixed_dictionaries({"kind": st.just("random-multisine")}, optional={
        "n": st.integers(1, 5), "amplitude": st.floats(0.0, 1.0), "frequency": pair(0.0, 1.0),
        "seed": st.one_of(st.none(), st.integers(0, 1000))}),
    st.fixed_dictionaries({"kind": st.just("quintic-step"), "final": small, "start": st.floats(0.0, 1.0),
                           "duration": st.floats(0.5, 2.0)}, optional={"initial": small}),
)
four = lambda s: st.one_of(s, st.lists(s, min_size=4, max_size=4))  # noqa: E731
params = st.fixed_dictionaries({}, optional={k: st.floats(0.5, 2.0).map(lambda f, k=k: f * getattr(
    __import__("fjm_gym.params").params.PAPER_PARAMS, k)) for k in ("M", "L", "K", "I", "J")})
env_kwargs = st.fixed_dictionaries({}, optional={
    "params": params, "nominal_params": params, "disturbance": disturbances, "d2_reading": st.sampled_from(["printed", "physical"]),
    "reference": references, "noise_std": four(nonneg), "dt": st.floats(1e-5, 2e-4), "substeps": st.integers(1, 4),
    "x0": st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4), "x0_spread": four(nonneg),
    "u_max": st.floats(1.0, 2e4), "effort_weight": st.floats(0.0, 10.0), "load_mass_ratio": st.one_of(st.none(), pair(0.5, 2.0)),
    "param_spread": st.floats(0.0, 0.3),
})
scenarios = st.sampled_from(sorted(SCENARIOS))
valid_action = st.one_of(
    st.floats(-2.0, 2.0), st.integers(-3, 3),
    st.floats(-2.0, 2.0).map(lambda a: np.array([a], dtype=np.float32)),
    st.floats(-2.0, 2.0).map(lambda a: np.array([[a]])),
    st.floats(-2.0, 2.0).map(np.float64),
)
reset_options = st.one_of(st.none(), st.fixed_dictionaries({}, optional={
    "x0": st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4), "x0_spread": four(nonneg)}))

# -- invalid values, by argument: (bad value, a word its error message must contain) --------------

not_a_number = st.sampled_from([None, "1", b"1", True, 1j, [1.0, "x"], {"a": 1}, object()])
non_finite = st.sampled_from([math.nan, math.inf, -math.inf, 10**400])
negative = st.floats(-1e6, -1e-9)
BAD_ENV_VALUES = {
    "noise_std": st.one_of(not_a_number, non_finite, negative, st.just([0.1, 0.1]), st.just([0.1, 0.1, True, 0.1])),
    "x0_spread": st.one_of(not_a_number, non_finite, negative, st.just([[0.0] * 4])),
    "x0": st.one_of(not_a_number, non_finite, st.just([0.5, 0.0]), st.just([200.0, 0, 0, 0])),
    "dt": st.one_of(not_a_number, non_finite, negative, st.just(0.0)),
    "u_max": st.one_of(not_a_number, non_finite, negative, st.just(0.0)),
    "substeps": st.one_of(not_a_number, st.integers(-5, 0), st.just(10**9), st.just(1.5)),
    "effort_weight": st.one_of(not_a_number, non_finite, negative),
    "param_spread": st.one_of(not_a_number, non_finite, negative, st.floats(1.0, 10.0)),
    "load_mass_ratio": st.one_of(st.sampled_from([(1, 2, 3), (2.0, 1.0), (0.0, 1.0), "12", 1.5, (True, 2), (1, math.inf)])),
    "state_bound": st.sampled_from([(1, 2), (100.0, 1e4, 100.0, 0.0), (100.0, 1e4, 100.0, math.nan), "big"]),
    "d2_reading": st.sampled_from(["exact", None, 1]),
    "params": st.sampled_from([{"M": -1.0}, {"K": "5"}, {"k": 5.0}, [0.25], {"I": math.nan}, {"J": True}]),
    "nominal_params": st.sampled_from([{"M": -1.0}, {"K": "5"}, {"k": 5.0}, [0.25]]),
    "disturbance": st.sampled_from([
        "papr", 42, {"w3": []}, {"w1": [{"kind": "sine", "amplitude": 1.0}]}, {"w1": "sine"},
        {"w1": [{"kind": "square"}]}, {"w1": [{"kind": "sine", "amplitude": "a", "frequency": 1.0}]},
        {"kind": "random", "w1_amplitude": -1.0}, {"kind": "random", "frequency": (1.0,)},
        {"kind": "random", "n_sines": 10**6}, {"kind": "random", "seed": "x"}, {"scale": math.inf}]),
    "reference": st.sampled_from([
        "papr", 3.0, {"kind": "triangle"}, {"kind": "sine", "amplitude": 1.0}, {"kind": "sine", "amplitude": 1.0,
                                                                                 "frequency": 100.0},
        {"kind": "random-multisine", "amplitude": -1}, {"kind": "random-multisine", "n": 0},
        {"kind": "random-multisine", "frequency": (2.0, 1.0)}, {"kind": "multisine", "amplitudes": ["a"],
                                                                "frequencies": [1.0]},
        {"kind": "quintic-step", "final": 1.0, "start": 0.0, "duration": 0.0}]),
}
# The word each message names: the argument itself (FJMParams fields are named "FJMParams.M").
NAMED = {"params": "params", "nominal_params": "nominal_params"}
bad_action = st.one_of(not_a_number, non_finite, st.sampled_from([
    np.array([np.nan], dtype=np.float32), np.zeros(2), np.zeros((1, 2)), [], [[0.1], [0.2]],
    np.array(["0.5"]), np.array([1 + 0j]), np.array([True]), [10**400]]))


def _names(message: str, argument: str) -> bool:
    return argument.lower() in message.lower()


def _check_step(env, obs, reward, terminated, info) -> None:
    if terminated:
        assert info["diverged"]
    assert np.all(np.isfinite(obs)) and env.observation_space.contains(np.asarray(obs, env.observation_space.dtype))
    assert math.isfinite(reward)


# -- FJM-v0 ---------------------------------------------------------------------------------------

@given(scenario=scenarios, kwargs=env_kwargs, seed=st.integers(0, 2**31), options=reset_options,
       actions=st.lists(valid_action, min_size=1, max_size=6))
def test_valid_env_draws_run_finite(scenario, kwargs, seed, options, actions):
    try:
        env = FJMEnv(scenario, **kwargs)
        obs, info = env.reset(seed=seed, options=options)
    except ERRORS as exc:
        # Valid pieces can still combine into a task the env refuses by design: a reference too fast
        # for the observation bounds, or x0 ± spread outside state_bound. The refusal must say so.
        assert any(word in str(exc) for word in ("observation bounds", "state_bound", "x0")), exc
        event("refused: an out-of-bounds combination")
        return
    assert np.all(np.isfinite(obs)) and env.observation_space.contains(obs)
    # slew limit or lag (fjm_gym.actuator, the "hardware" scenario): over a period the torque moves
    # monotonically from where it was towards the command, so its mean lies between the two
    dynamic = env.config.torque_rate_limit is not None or env.config.torque_lag is not None
    for action in actions:
        before = env.kernel_inputs()["act"][0]["u"]
        obs, reward, terminated, truncated, info = env.step(action)
        _check_step(env, obs, reward, terminated, info)
        command = np.clip(float(np.asarray(action).ravel()[0]), -1, 1) * env.u_max
        if not dynamic:
            assert info["torque"] == pytest.approx(command)
        else:
            slack = 1e-12 * env.u_max
            assert min(before, command) - slack <= info["torque"] <= max(before, command) + slack
        if terminated:
            event("diverged")
            break


@given(scenario=scenarios, kwargs=env_kwargs, bad=st.sampled_from(sorted(BAD_ENV_VALUES)), data=st.data())
def test_invalid_constructor_argument_is_named(scenario, kwargs, bad, data):
    value = data.draw(BAD_ENV_VALUES[bad], label=bad)
    with pytest.raises(ERRORS) as err:
        FJMEnv(scenario, **{**kwargs, bad: value})
    assert _names(str(err.value), NAMED.get(bad, bad)), (bad, value, str(err.value))


@given(kwargs=env_kwargs, action=bad_action)
def test_invalid_action_is_refused_by_single_and_vector_env(kwargs, action):
    kwargs = {k: v for k, v in kwargs.items() if k not in ("x0", "x0_spread")}  # x0 inside the bounds
    env = FJMEnv("paper", **kwargs)
    env.reset(seed=0)
    with pytest.raises(ERRORS) as err:
        env.step(action)
    assert "action" in str(err.value)
    assert env.step(np.zeros(1, np.float32))[4]["time"] == pytest.approx(env.dt)  # nothing was stepped
    vec = FJMVectorEnv(2, max_episode_steps=10, **kwargs)
    vec.reset(seed=0)
    batch = np.array([action, action], dtype=object) if np.ndim(action) == 0 else [action, action]
    with pytest.raises(ERRORS) as err:
        vec.step(batch)
    assert "actions" in str(err.value)


@given(options=st.one_of(
    st.sampled_from(["x0", ["x0"], 1.0]),
    st.fixed_dictionaries({"x0": st.one_of(not_a_number, non_finite, st.just([0.5, 0.0]), st.just([200.0, 0, 0, 0]))}),
    st.fixed_dictionaries({"x0_spread": st.one_of(not_a_number, non_finite, negative)}),
    st.dictionaries(st.sampled_from(["seed", "x1", "start_time", "reset_mask"]), st.just(0.0), min_size=1)))
def test_invalid_reset_option_is_named(options):
    env = FJMEnv("paper")
    with pytest.raises(ERRORS) as err:
        env.reset(seed=0, options=options)
    message = str(err.value)
    assert "option" in message or "x0" in message or "initial state" in message, message


@given(kwargs=env_kwargs, n=st.integers(1, 3), steps=st.integers(1, 5), data=st.data())
def test_valid_vector_env_draws_run_finite(kwargs, n, steps, data):
    kwargs = {k: v for k, v in kwargs.items() if k not in ("x0", "x0_spread", "reference")}
    vec = FJMVectorEnv(n, max_episode_steps=3, **kwargs)
    obs, _ = vec.reset(seed=0)
    assert np.all(np.isfinite(obs))
    for _ in range(steps):
        a = data.draw(st.lists(st.floats(-2.0, 2.0), min_size=n, max_size=n).map(np.array))
        obs, rew, term, trunc, info = vec.step(a.reshape(n, 1) if data.draw(st.booleans()) else a)
        assert np.all(np.isfinite(obs)) and np.all(np.isfinite(rew))
        assert np.array_equal(term, info["diverged"])


# -- FJMResidual-v0 -------------------------------------------------------------------------------

residual_kwargs = st.fixed_dictionaries({}, optional={
    "base": st.sampled_from(["rbcfc", "cbc", "afcfc"]), "action_every": st.integers(1, 20),
    "residual_scale": st.floats(1e-4, 1.0), "start": st.sampled_from(["zero", "snapshot"]),
    "start_time_max": st.floats(0.0, 0.02), "error_floor": st.floats(1e-8, 1e-3), "effort_weight": st.floats(0.0, 10.0),
    "chatter_weight": st.floats(0.0, 10.0), "noise_std": st.floats(0.0, 1e-3)})
BAD_RESIDUAL_VALUES = {
    "base": st.sampled_from(["pid", None, 1]), "residual": st.sampled_from(["force", None]),
    "action_every": st.one_of(not_a_number, st.integers(-3, 0), st.just(10**7), st.just(2.5)),
    "residual_scale": st.one_of(not_a_number, non_finite, negative, st.just(0.0)),
    "start": st.sampled_from(["middle", None]),
    "start_time_max": st.one_of(not_a_number, non_finite, negative, st.just(1e9)),
    "error_floor": st.one_of(not_a_number, non_finite, negative, st.just(0.0)),
    "effort_weight": st.one_of(not_a_number, non_finite, negative),
    "chatter_weight": st.one_of(not_a_number, non_finite, negative),
    "noise_std": st.one_of(not_a_number, non_finite, negative),
}


@given(kwargs=residual_kwargs, seed=st.integers(0, 1000), actions=st.lists(valid_action, min_size=1, max_size=4))
def test_valid_residual_draws_run_finite(kwargs, seed, actions):
    env = FJMResidualEnv(**kwargs)
    obs, _ = env.reset(seed=seed)
    assert env.observation_space.contains(obs)
    lo, hi = env.reward_range
    for action in actions:
        obs, reward, terminated, _, info = env.step(action)
        assert env.observation_space.contains(obs)
        assert lo <= reward <= hi
        assert terminated == info["diverged"]
        if terminated:
            break


@given(kwargs=residual_kwargs, bad=st.sampled_from(sorted(BAD_RESIDUAL_VALUES)), data=st.data())
def test_invalid_residual_argument_is_named(kwargs, bad, data):
    value = data.draw(BAD_RESIDUAL_VALUES[bad], label=bad)
    with pytest.raises(ERRORS) as err:
        FJMResidualEnv(**{**kwargs, bad: value})
    assert _names(str(err.value), bad), (bad, value, str(err.value))


@given(start_time=st.one_of(not_a_number.filter(lambda v: v is not None), non_finite, negative,
                            st.floats(1000.001, 1e12)))  # None is valid: the start rule decides
def test_invalid_residual_start_time_is_named(start_time):
    env = FJMResidualEnv()
    with pytest.raises(ERRORS, match=r"options\['start_time'\]"):
        env.reset(seed=0, options={"start_time": start_time})


# -- controllers ----------------------------------------------------------------------------------

def _numeric_gains(name: str) -> dict[str, tuple[float, float]]:
    """A controller's tunable numeric gains and their ranges (its fjm-tune search space)."""
    return {k: v for k, v in spec_of(name).search_space.items() if isinstance(v, tuple)}


def _gains(name: str):
    # within the first decade of each range above its low end: where the paper's gains sit
    return st.fixed_dictionaries({}, optional={k: st.floats(lo, min(hi, 30.0 * lo))
                                               for k, (lo, hi) in _numeric_gains(name).items()})


controller_and_gains = st.sampled_from(sorted(POLICIES)).flatmap(lambda name: st.tuples(st.just(name), _gains(name)))
BAD_GAIN = st.one_of(not_a_number, non_finite, negative, st.just(0.0))


@given(named=controller_and_gains, steps=st.integers(1, 20), seed=st.integers(0, 100))
def test_valid_controllers_act_finite_or_say_why(named, steps, seed):
    name, gains = named
    assume(gains.get("omega_o", math.inf) > gains.get("omega_c", 0.0))  # the LADRC's observer must be the faster
    env = gym.make("FJM-v0")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # large k4 is beyond the sampling limit: tested in test_sampling
        policy = POLICIES[name](env, **gains)
    obs, _ = env.reset(seed=seed)
    for _ in range(steps):
        try:
            action, _ = policy.predict(obs)
        except ControllerDivergedError as exc:
            assert name.upper() in str(exc)
            return
        assert env.action_space.contains(action)
        obs, _, terminated, _, info = env.step(action)
        if terminated:
            assert info["diverged"]
            return


named_gain = st.sampled_from(sorted(POLICIES)).flatmap(
    lambda name: st.tuples(st.just(name), st.sampled_from([*_numeric_gains(name), "dt", "u_max"])))


@given(named=named_gain, value=BAD_GAIN)
def test_invalid_controller_argument_is_named(named, value):
    name, gain = named
    if value is None and gain in ("dt", "u_max", "omega_o"):
        value = "1e-4"  # None is valid there: the env's, the LADRC's default
    with pytest.raises(ERRORS) as err:
        POLICIES[name](gym.make("FJM-v0"), **{gain: value})
    assert gain in str(err.value)
