"""Bad input (issue 2, point 7): each raises ValueError or TypeError naming the argument and
what is allowed."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import fjm_gym  # noqa: F401


@pytest.fixture
def env():
    env = gym.make("FJM-v0")
    env.reset(seed=0)
    return env


# -- actions ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("action", [
    np.array([np.nan], dtype=np.float32),  # the compiled fast path
    np.array([np.inf]),
    np.array([-np.inf], dtype=np.float32),
    [float("nan")],  # the general path
    float("inf"),
    np.float64(-np.inf),
])
def test_non_finite_action(env, action):
    with pytest.raises(ValueError, match=r"action must be finite, in \[-1, 1\]"):
        env.step(action)
    # nothing was stepped: the next valid step is the first one
    assert env.step(np.zeros(1, np.float32))[4]["time"] == 1e-4


@pytest.mark.parametrize("action", [np.zeros(2, np.float32), np.zeros((2, 1)), np.zeros(0), [0.1, 0.2]])
def test_action_of_wrong_shape(env, action):
    with pytest.raises(ValueError, match=r"action must have shape \(1,\).*got shape"):
        env.step(action)


@pytest.mark.parametrize("action", ["abc", "0.5", np.array(["x"]), object(), None, 1j, np.array([1 + 1j]),
                                    {"torque": 1.0}])
def test_action_that_is_not_a_real_number(env, action):
    with pytest.raises(TypeError, match=r"action must be a real number or an array of shape \(1,\)"):
        env.step(action)


@pytest.mark.parametrize("action, torque", [
    (np.array([1], dtype=np.int64), 2.0e4),  # castable types are accepted
    (np.array([[0.25]]), 5.0e3),  # any shape of size 1
    (0.25, 5.0e3),
    (np.array([0.25], dtype=object), 5.0e3),
])
def test_castable_actions_are_accepted(env, action, torque):
    assert env.step(action)[4]["torque"] == torque


# -- constructor arguments ------------------------------------------------------------------------

def test_unknown_scenario():
    with pytest.raises(ValueError, match=r"unknown scenario 'papers'; allowed: \['paper', 'paper-noise'"):
        gym.make("FJM-v0", scenario="papers")
    with pytest.raises(ValueError, match="unknown scenario"):
        gym.make("FJM-v0", scenario=None)


@pytest.mark.parametrize("field", ["M", "g", "L", "K", "I", "J"])
@pytest.mark.parametrize("value", [-1.0, 0.0, float("nan"), float("inf")])
def test_non_positive_physical_parameter(field, value):
    with pytest.raises(ValueError, match=rf"FJMParams\.{field} must be finite and > 0"):
        gym.make("FJM-v0", params={field: value})
    with pytest.raises(ValueError, match=rf"FJMParams\.{field} must be finite and > 0"):
        gym.make("FJM-v0", nominal_params={field: value})


def test_bad_parameter_field_or_type():
    with pytest.raises(ValueError, match=r"unknown FJMParams field\(s\) \['k'\]; allowed: M, g, L, K, I, J"):
        gym.make("FJM-v0", params={"k": 5.0})
    with pytest.raises(TypeError, match=r"FJMParams\.K must be a real number"):
        gym.make("FJM-v0", params={"K": "5"})
    with pytest.raises(TypeError, match="params must be an FJMParams, a dict of its fields, or None"):
        gym.make("FJM-v0", params=[0.25, 9.8])


@pytest.mark.parametrize("dt", [0.0, -1e-4, float("nan"), float("inf")])
def test_non_positive_dt(dt):
    with pytest.raises(ValueError, match="dt must be finite and > 0"):
        gym.make("FJM-v0", dt=dt)


@pytest.mark.parametrize("kwargs, error, match", [
    ({"dt": "1e-4"}, TypeError, "dt must be a real number"),
    ({"u_max": 0.0}, ValueError, "u_max must be finite and > 0"),
    ({"substeps": 0}, ValueError, "substeps must be an integer >= 1"),
    ({"substeps": 1.5}, ValueError, "substeps must be an integer >= 1"),
    ({"d2_reading": "exact"}, ValueError, r"d2_reading must be one of \('printed', 'physical'\)"),
    ({"state_bound": (100.0, 1e4, 100.0, 0.0)}, ValueError, "state_bound must be four finite numbers > 0"),
    ({"x0": (200.0, 0.0, 0.0, 0.0)}, ValueError, "x0 ± x0_spread must lie inside state_bound"),
    ({"x0": (0.5, 0.0)}, ValueError, "x0 must be four numbers"),
    ({"effort_weight": -1.0}, ValueError, "effort_weight must be a finite number >= 0"),
    ({"param_spread": 1.0}, ValueError, "param_spread must be < 1"),
    ({"load_mass_ratio": (2.0, 1.0)}, ValueError, "load_mass_ratio must be"),
])
def test_other_bad_arguments(kwargs, error, match):
    with pytest.raises(error, match=match):
        gym.make("FJM-v0", **kwargs)


def test_bad_render_mode():
    from fjm_gym.env import FJMEnv  # gym.make would first warn about the unknown mode itself

    with pytest.raises(ValueError, match=r"render_mode must be None or one of \['human', 'rgb_array'\]"):
        FJMEnv(render_mode="ansi")


@pytest.mark.parametrize("noise_std, match", [
    ([0.1, 0.1], r"noise_std must be a number or four numbers"),
    (np.full((2, 2), 0.1), r"noise_std must be a number or four numbers"),
    (-0.1, r"noise_std must be finite and >= 0"),
    ([0.1, 0.1, float("nan"), 0.1], r"noise_std must be finite and >= 0"),
])
def test_bad_noise_std(noise_std, match):
    with pytest.raises(ValueError, match=match):
        gym.make("FJM-v0", noise_std=noise_std)


def test_unknown_override_keyword():
    with pytest.raises(ValueError, match=r"unknown FJM-v0 argument\(s\) \['time_step'\]; allowed: .*'dt'"):
        gym.make("FJM-v0", time_step=1e-4)


# -- disturbance specs ---------------------------------------------------------------------------

SINE = {"kind": "sine", "amplitude": 0.3, "frequency": 1.0}


@pytest.mark.parametrize("disturbance, error, match", [
    ("papr", ValueError, r"unknown disturbance preset 'papr'; allowed: \['none', 'paper'\]"),
    ({"w1": [SINE], "w3": []}, ValueError, r"unknown key\(s\) \['w3'\] in disturbance; allowed: \['scale', 'w1', 'w2'\]"),
    ({"w1": [{**SINE, "freq": 2.0}]}, ValueError,
     r"unknown key\(s\) \['freq'\] in disturbance\['w1'\]\[0\] \(kind 'sine'\); allowed"),
    ({"w2": [{"kind": "square", "amplitude": 1.0}]}, ValueError,
     r"disturbance\['w2'\]\[0\]: unknown disturbance kind 'square'; allowed: \['constant', 'cos_velocity'"),
    ({"w1": [{"amplitude": 1.0}]}, ValueError, r"disturbance\['w1'\]\[0\] must be a dict with a 'kind'"),
    ({"w1": [{"kind": "sine", "amplitude": 1.0}]}, ValueError, r"needs key 'frequency'"),
    ({"w1": [{**SINE, "amplitude": "big"}]}, TypeError, r"disturbance\['w1'\]\[0\]\['amplitude'\] must be a real number"),
    ({"w1": [{**SINE, "frequency": -1.0}]}, ValueError, r"\['frequency'\] must be >= 0 Hz"),
    ({"w1": [{"kind": "viscous", "coefficient": -0.1}]}, ValueError, r"\['coefficient'\] must be >= 0"),
    ({"w1": [{"kind": "coulomb", "level": 0.1, "smoothing": 0.0}]}, ValueError, "'smoothing' > 0"),
    ({"w1": "sine"}, TypeError, r"disturbance\['w1'\] must be a list of term dicts"),
    ({"w1": [], "scale": float("nan")}, ValueError, r"disturbance\['scale'\] must be finite"),
    ({"kind": "random", "n_sine": 3}, ValueError, r"unknown key\(s\) \['n_sine'\] in disturbance \(kind 'random'\)"),
    ({"kind": "random", "frequency": (3.0, 1.0)}, ValueError, r"disturbance\['frequency'\] must be \(low, high\)"),
    ({"kind": "random", "seed": 1.5}, TypeError, r"disturbance\['seed'\] must be an int or None"),
    (42, TypeError, "disturbance must be a preset name or a dict"),
])
def test_bad_disturbance(disturbance, error, match):
    with pytest.raises(error, match=match):
        gym.make("FJM-v0", disturbance=disturbance)


# -- reference specs --------------------------------------------------------------------------------

@pytest.mark.parametrize("reference, error, match", [
    ("papr", ValueError, r"unknown reference preset 'papr'; allowed: \['paper'\]"),
    ({"kind": "triangle"}, ValueError, r"reference: unknown reference kind 'triangle'; allowed: \['multisine'"),
    ({"amplitude": 1.0}, ValueError, "unknown reference kind None"),
    ({"kind": "sine", "amplitude": 0.5, "frequency": 0.2, "freq": 1.0}, ValueError,
     r"unknown key\(s\) \['freq'\] in reference \(kind 'sine'\)"),
    ({"kind": "sine", "amplitude": 0.5}, ValueError, r"reference \(kind 'sine'\) needs key 'frequency'"),
    ({"kind": "multisine", "amplitudes": [1, 2], "frequencies": [0.1]}, ValueError, "must be 1-D of equal length"),
    ({"kind": "quintic-step", "final": 1.0, "start": 0.0, "duration": 0.0}, ValueError,
     r"reference\['duration'\] must be > 0 s"),
    ({"kind": "random-multisine", "n": 0}, ValueError, r"reference\['n'\] must be an integer >= 1"),
    ({"kind": "sine", "amplitude": 1.0, "frequency": 100.0}, ValueError, "beyond the observation bounds"),
    (3.0, TypeError, "reference must be a preset name or a dict"),
])
def test_bad_reference(reference, error, match):
    with pytest.raises(error, match=match):
        gym.make("FJM-v0", reference=reference)
