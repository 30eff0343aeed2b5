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


# -- every probe of the hostile-input review: each got a raw crash, a silent acceptance or a
# -- misnamed message before; each must now raise ValueError/TypeError naming the argument ----------

@pytest.mark.parametrize("action, error, match", [
    (True, TypeError, r"action must be a real number"),  # numpy reads it as 1.0: full torque
    (np.array([False]), TypeError, r"action must be a real number"),
    (10**400, ValueError, r"action must be finite, in \[-1, 1\]"),  # was OverflowError
    ([10**400], ValueError, r"action must be finite, in \[-1, 1\]"),
    (np.array([0.5], dtype=np.complex64), TypeError, r"action must be a real number"),
    ([[0.5], [0.5, 1.0]], TypeError, r"action must be a real number"),  # ragged
])
def test_more_bad_actions(env, action, error, match):
    with pytest.raises(error, match=match):
        env.step(action)


def test_torch_tensor_actions():
    torch = pytest.importorskip("torch")
    single = gym.make("FJM-v0")
    single.reset(seed=0)
    assert single.step(torch.tensor([0.25]))[4]["torque"] == 5.0e3  # was AttributeError on torch.dtype
    with pytest.raises(TypeError, match=r"action must be a real number"):
        single.step(torch.tensor([0.25], requires_grad=True))  # needs .detach(): say so, do not guess
    from fjm_gym.vector_env import FJMVectorEnv

    vec = FJMVectorEnv(2)
    vec.reset(seed=0)
    assert np.array_equal(vec.step(torch.tensor([[0.25], [-0.5]]))[4]["torque"], [5.0e3, -1.0e4])


@pytest.fixture
def vec():
    from fjm_gym.vector_env import FJMVectorEnv

    env = FJMVectorEnv(2)
    env.reset(seed=0)
    return env


@pytest.mark.parametrize("actions, error, match", [
    ([["0.5"], ["-1"]], TypeError, r"actions must be a real number or an array of shape \(2, 1\)"),  # was ±1e4 N·m
    (np.array([[1 + 1j], [0]]), TypeError, r"actions must be a real number"),  # complex: was accepted
    (np.array([[True], [False]]), TypeError, r"actions must be a real number"),
    ([[None], [0.1]], TypeError, r"actions must be a real number"),
    ([[10**400], [0.0]], ValueError, r"actions must be finite"),
    (np.zeros((2, 2)), ValueError, r"actions must have shape \(2, 1\) or \(2,\)"),
    (0.5, ValueError, r"actions must have shape \(2, 1\) or \(2,\)"),
    (np.array([[np.nan], [0.0]]), ValueError, r"actions must be finite, in \[-1, 1\]; copy 0"),
])
def test_vector_env_actions_follow_the_single_env_rules(vec, actions, error, match):
    with pytest.raises(error, match=match):
        vec.step(actions)
    obs, *_ = vec.step(np.zeros((2, 1)))  # nothing was stepped by the refused call
    assert np.isfinite(obs).all()


@pytest.mark.parametrize("kwargs, error, match", [
    ({"noise_std": True}, TypeError, r"noise_std must be a number or four numbers"),  # was noise 1.0
    ({"noise_std": [0.1, 0.1, True, 0.1]}, TypeError, r"noise_std must be"),
    ({"noise_std": "0.1"}, TypeError, r"noise_std must be"),
    ({"x0": [0.5, 0, 0, False]}, TypeError, r"x0 must be four numbers"),
    ({"load_mass_ratio": (1, 2, 3)}, TypeError, r"load_mass_ratio must be None or \(low, high\)"),  # was "too many values to unpack"
    ({"load_mass_ratio": "12"}, TypeError, r"load_mass_ratio must be"),  # was read as (1.0, 2.0)
    ({"load_mass_ratio": (True, 2)}, TypeError, r"load_mass_ratio must be"),
    ({"load_mass_ratio": 1.5}, TypeError, r"load_mass_ratio must be"),
    ({"substeps": 10**9}, ValueError, r"substeps must be an integer >= 1 and <= 10000"),  # was a hang
    ({"dt": 10**400}, ValueError, r"dt must be finite and > 0"),  # was OverflowError
    ({"dt": np.complex128(1e-4)}, TypeError, r"dt must be a real number"),
    ({"effort_weight": "1"}, TypeError, r"effort_weight must be a finite number >= 0"),
    ({"reference": {"kind": "random-multisine", "amplitude": -1}}, ValueError,
     r"reference\['amplitude'\] must be >= 0"),  # was numpy's "high - low < 0"
    ({"reference": {"kind": "random-multisine", "frequency": (0.1,)}}, TypeError,
     r"reference\['frequency'\] must be \(low, high\)"),
    ({"reference": {"kind": "random-multisine", "seed": "1"}}, TypeError, r"reference\['seed'\] must be an int or None"),
    ({"reference": {"kind": "random-multisine", "n": 10**6}}, ValueError, r"reference\['n'\] must be an integer >= 1 and <= 1000"),
    ({"reference": {"kind": "multisine", "amplitudes": ["0.1"], "frequencies": [0.1]}}, TypeError,
     r"reference\['amplitudes'\] must be a real number"),
    ({"disturbance": {"kind": "random", "w1_amplitude": -0.3}}, ValueError, r"disturbance\['w1_amplitude'\] must be >= 0"),
    ({"disturbance": {"kind": "random", "n_sines": True}}, ValueError, r"disturbance\['n_sines'\] must be an integer"),
    ({"disturbance": {"kind": "random", "velocity_gain": 0.1}}, TypeError, r"disturbance\['velocity_gain'\] must be \(low, high\)"),
    ({"disturbance": {"kind": "random", "seed": -1}}, ValueError, r"disturbance\['seed'\] must be an int or None"),
    ({"disturbance": {"w1": [{"kind": "constant", "value": 0.0}] * 1001}}, ValueError,
     r"disturbance\['w1'\] may have at most 1000 terms"),
])
def test_more_bad_constructor_arguments(kwargs, error, match):
    with pytest.raises(error, match=match):
        gym.make("FJM-v0", **kwargs)


@pytest.mark.parametrize("options, error, match", [
    ("x0", TypeError, r"options must be a dict"),
    ({"x0": [0.5, 0, 0, True]}, TypeError, r"options\['x0'\] must be four numbers"),
    ({"x0_spread": -1.0}, ValueError, r"options\['x0_spread'\] must be finite and >= 0"),
    ({"x0": [200.0, 0, 0, 0]}, ValueError, r"initial state .* lies outside state_bound"),
])
def test_bad_reset_options(env, options, error, match):
    with pytest.raises(error, match=match):
        env.reset(seed=0, options=options)


# -- FJMResidual-v0 ---------------------------------------------------------------------------------

@pytest.mark.parametrize("kwargs, error, match", [
    ({"start_time_max": -1.0}, ValueError, r"start_time_max must be a finite number >= 0"),  # was accepted
    ({"start_time_max": -0.5}, ValueError, r"start_time_max must be a finite number >= 0"),
    ({"start_time_max": float("nan")}, ValueError, r"start_time_max must be a finite number >= 0"),
    ({"start_time_max": 1e9}, ValueError, r"start_time_max must be <= 1000 s"),
    ({"effort_weight": -0.5}, ValueError, r"effort_weight must be a finite number >= 0"),  # was accepted
    ({"chatter_weight": -0.5}, ValueError, r"chatter_weight must be a finite number >= 0"),  # was accepted
    ({"chatter_weight": "3"}, TypeError, r"chatter_weight must be a finite number >= 0"),
    ({"action_every": 10**7}, ValueError, r"action_every must be an integer >= 1 and <= 1000000"),
    ({"noise_std": True}, TypeError, r"noise_std must be"),
    ({"load_mass_ratio": (1, 2, 3)}, TypeError, r"load_mass_ratio must be"),
])
def test_bad_residual_arguments(kwargs, error, match):
    with pytest.raises(error, match=match):
        gym.make("FJMResidual-v0", **kwargs)


@pytest.mark.parametrize("start_time, error", [
    (-1.0, ValueError),  # time ran from −1 s
    (float("nan"), ValueError),  # "cannot convert float NaN to integer"
    (1e9, ValueError),  # a 291 TiB MemoryError
    (10**400, ValueError),
    ("1", TypeError),
    (True, TypeError),
])
def test_bad_residual_start_time(start_time, error):
    env = gym.make("FJMResidual-v0")
    with pytest.raises(error, match=r"options\['start_time'\] must be None or a number of seconds in \[0, 1000\]"):
        env.reset(seed=0, options={"start_time": start_time})


def test_residual_reset_options_are_named():
    env = gym.make("FJMResidual-v0")
    with pytest.raises(ValueError, match=r"unknown reset option\(s\) \['t0'\]; allowed: \['x0', 'x0_spread', 'start_time'\]"):
        env.reset(options={"t0": 1.0})
    with pytest.raises(TypeError, match="options must be a dict"):
        env.reset(options=["start_time"])


@pytest.mark.parametrize("noise_std", [0.0, 0.01])
def test_residual_noise_table_is_bounded(noise_std):
    # The table grew with the episode (268 MB at 6·10⁶ control steps) even without noise; it is
    # now a ring of max(1024, action_every) rows (one row without noise), whatever the length.
    env = gym.make("FJMResidual-v0", noise_std=noise_std, action_every=200).unwrapped
    env.reset(seed=0, options={"start_time": 1.0})  # 10⁴ control steps
    for _ in range(20):
        env.step(np.zeros(1, np.float32))
    assert env._noise.shape == ((1024, 4) if noise_std else (1, 4))


def test_residual_noise_ring_gives_the_env_stream():
    # With noise, the ring must hand each control step the row FJM-v0's own step would use: the
    # base alone (zero residual) reproduces env.step(base.predict(obs)) bit for bit over 3 ring turns.
    from fjm_agents import RBCFC

    kwargs = dict(scenario="paper-noise", noise_std=0.001)
    res = gym.make("FJMResidual-v0", action_every=10, **kwargs).unwrapped
    res.reset(seed=3)
    for _ in range(310):  # 3100 control steps > 3 × 1024 rows
        res.step(np.zeros(1, np.float32))
    env = gym.make("FJM-v0", **kwargs)
    policy = RBCFC(env)
    obs, _ = env.reset(seed=3)
    for _ in range(3100):
        obs, *_ = env.step(policy.predict(obs)[0])
    assert np.array_equal(res._x, env.unwrapped.state)


# -- controllers --------------------------------------------------------------------------------------

@pytest.mark.parametrize("kwargs, error, match", [
    ({"sigma": 0}, TypeError, r"sigma must be a pair \(x1, x2\) of numbers > 0"),  # "'int' object is not iterable"
    ({"span": (1.0,)}, TypeError, r"span must be a pair"),
    ({"span": "ab"}, TypeError, r"span must be a pair"),
    ({"sigma": (0.5, 0.0)}, ValueError, r"sigma_x2 must be a finite number > 0"),
    ({"theta0": "0"}, ValueError, r"theta0 must be a finite number >= 0"),
    ({"B": True}, ValueError, r"B must be a finite number >= 0"),
    ({"n_mf": 10**6}, ValueError, r"n_mf must be an integer in \[1, 1000\]"),
    ({"dt": "1e-4"}, ValueError, r"dt must be a finite number > 0"),  # was "could not convert string to float"
    ({"u_max": None, "dt": 0.0}, ValueError, r"dt must be a finite number > 0"),
    ({"sampling_check": "warning"}, ValueError, r"sampling_check must be one of \('warn', 'error', 'ignore'\)"),
])
def test_bad_controller_arguments(kwargs, error, match):
    from fjm_agents import AFCFC

    with pytest.raises(error, match=match):
        AFCFC(gym.make("FJM-v0"), **kwargs)


def test_one_controller_on_two_envs():
    # One RBCFC stepped alternately on two envs used to mix their states silently. Each env now
    # keeps its own controller state (SB3's recurrent convention: state in, state out), which
    # gives each env exactly what a controller of its own gives; and the internal state refuses
    # a batch of another size instead of restarting silently.
    from fjm_agents import RBCFC

    envs = [gym.make("FJM-v0"), gym.make("FJM-v0", scenario="paper-noise")]
    shared = RBCFC(envs[0])
    own = [RBCFC(e) for e in envs]
    obs = [e.reset(seed=1)[0] for e in envs]
    states = [shared.new_state(1), shared.new_state(1)]
    for _ in range(200):
        for i, e in enumerate(envs):
            action, states[i] = shared.predict(obs[i], state=states[i])
            assert action == own[i].predict(obs[i])[0]
            obs[i], *_ = e.step(action)
    assert shared.state is None  # the internal state was never used
    shared.predict(obs[0])
    with pytest.raises(ValueError, match=r"running 1 environment\(s\), got a batch of 2: call reset\(\) first"):
        shared.predict(np.stack(obs))
    with pytest.raises(ValueError, match=r"state must have shape \(1, "):
        shared.predict(obs[0], state=np.zeros(3))
    with pytest.raises(TypeError, match="observation must be an array of real numbers"):
        shared.predict(np.array(["0"] * 9))


# -- fjm-sweep -------------------------------------------------------------------------------------

@pytest.mark.parametrize("argv, message", [
    (["--controllers", ","], "--controllers must be a comma-separated list"),  # ran 0 episodes, status 0
    (["--controllers", "rbcfc,"], "--controllers must be a comma-separated list"),
    (["--load-mass", "1,,2"], "--load-mass must be a comma-separated list"),  # read as [1, 2]
    (["--noise", "0.1,"], "--noise must be a comma-separated list"),
    (["--duration", "1e9"], "argument --duration: must be a number in (0, 1000]"),
    (["--max-episodes", "0"], "argument --max-episodes: must be an integer >= 1"),
    (["--load-mass", ",".join(map(str, range(1, 101))), "--stiffness", ",".join(map(str, range(1, 101))),
      "--seeds", "100", "--controllers", "rbcfc,cbc,afcfc"],
     "this sweep has 10000 points × 3 controllers × 100 seeds = 3000000 episodes, more than "
     "--max-episodes 10000; pass --yes"),  # started a 4.7 GB grid without a word
    (["--sample", "20", "--max-episodes", "10"], "20 points × 4 controllers × 1 seeds = 80 episodes"),  # all four
])
def test_bad_sweep_arguments(argv, message, tmp_path, capsys):
    from fjm_agents.commands.sweep import main

    with pytest.raises(SystemExit) as exc:
        main([*argv, "--out", str(tmp_path / "out")])
    assert exc.value.code == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "out").exists()  # refused before anything ran or was written


def test_other_entry_points_name_their_arguments():
    from fjm_agents import RBCFC, make_policy
    from fjm_agents.runners.closed_loop import simulate
    from fjm_gym.vector_env import FJMVectorEnv

    with pytest.raises(ValueError, match=r"num_envs must be an integer >= 1 and <= 16384"):
        FJMVectorEnv(10**9)  # would allocate 10⁹ copies
    vec = FJMVectorEnv(2, max_episode_steps=10)
    with pytest.raises(TypeError, match="options must be a dict"):
        vec.reset(seed=0, options="x0")
    with pytest.raises(TypeError, match="base_kwargs must be a dict"):
        gym.make("FJMResidual-v0", base_kwargs="k1=7")
    with pytest.raises(TypeError, match="env must be an FJM-v0 environment"):
        gym.make("FJMResidual-v0", env=42)
    with pytest.raises(ValueError, match="unknown controller"):
        make_policy(["rbcfc"])
    env = gym.make("FJM-v0")
    for n_steps in (-1, 0, 10**12, 2.5, True):
        with pytest.raises(ValueError, match=r"n_steps must be an integer >= 1 and <= 10000000"):
            simulate(RBCFC(env), env, n_steps=n_steps)
    with pytest.raises(TypeError, match="policy must be a reference policy"):
        simulate(object(), env, n_steps=10)
    with pytest.raises(TypeError, match="env must be an FJM-v0 environment"):
        simulate(RBCFC(env), object(), n_steps=10)


# -- run_batch and the sweep's Python API: every argument checked, naming it ------------------------

def _episode(**kwargs):
    from fjm_agents.runners.batch import Episode

    return Episode(**kwargs)


@pytest.mark.parametrize("args, kwargs, error, match", [
    ((None,), {}, TypeError, r"episodes must be an iterable of Episode objects \(e\.g\. a list\), got NoneType"),
    (("paper",), {}, TypeError, "episodes must be an iterable of Episode objects.*got str"),
    ((5,), {}, TypeError, "episodes must be an iterable of Episode objects.*got int"),
    (({"controller": "rbcfc"},), {}, TypeError, "episodes must be an iterable.*got dict"),
    ((["rbcfc"],), {}, TypeError, "episodes must be Episode objects, got str"),
    (("one",), {"n_steps": 10}, TypeError, "got str"),
    (([],), {"n_steps": "10"}, ValueError, "n_steps must be an integer >= 1, got '10'"),
    (([],), {"n_steps": 2.5}, ValueError, "n_steps must be an integer >= 1"),
    (([],), {"record_every": -1}, ValueError, "record_every must be an integer >= 0"),
    (([],), {"record_every": None}, ValueError, "record_every must be an integer >= 0"),
    (([],), {"workers": 0}, ValueError, "workers must be None or an integer >= 1"),
    (([],), {"workers": "2"}, ValueError, "workers must be None or an integer >= 1"),
    (([],), {"definitions": "paper"}, TypeError, "definitions must be a fjm_agents.runners.metrics.MetricDefinitions"),
    (([],), {"definitions": None}, TypeError, "definitions must be a fjm_agents.runners.metrics.MetricDefinitions"),
    (([],), {"progress": "yes"}, TypeError, "progress must be True, False or a function"),
])
def test_bad_run_batch_arguments(args, kwargs, error, match):
    from fjm_agents.runners.batch import run_batch

    with pytest.raises(error, match=match):
        run_batch(*args, **kwargs)


def test_one_episode_instead_of_a_list_says_so():
    from fjm_agents.runners.batch import run_batch

    with pytest.raises(TypeError, match=r"got one Episode: pass \[episode\]"):
        run_batch(_episode())
    with pytest.raises(TypeError, match="scenario must be a scenario name"):
        _episode(scenario=None)
    # a generator is an iterable of episodes, as documented
    assert run_batch((_episode() for _ in range(2)), 5, workers=1).metrics["steps"].tolist() == [5, 5]


@pytest.mark.parametrize("call, error, match", [
    (lambda s: s.parse_values(1.5, "--load-mass"), TypeError, "text must be a string"),
    (lambda s: s.sweep_points([1.0, 2.0]), TypeError, "values must be a dict"),
    (lambda s: s.sweep_points({"load_mass_ratio": "1,2"}), TypeError, r"values\['load_mass_ratio'\] must be"),
    (lambda s: s.sweep_points({"load_mass_ratio": [1.0]}, sample=-1), ValueError, "sample must be an integer >= 0"),
    (lambda s: s.sweep_points({"load_mass_ratio": [1.0]}, sample=2.5), TypeError, "sample must be an integer"),
    (lambda s: s.sweep_points({"load_mass_ratio": [1.0]}, seed=-1), ValueError, "seed must be an integer >= 0"),
    (lambda s: s.build_episodes(None, ["rbcfc"], [0]), TypeError, "points must be a list of parameter dicts"),
    (lambda s: s.build_episodes([{"load_mass_ratio": 1.0}], ["rbcfc"], [0]), TypeError, "points must be dicts with the keys"),
    (lambda s: s.build_episodes(s.sweep_points({}), "rbcfc", [0]), TypeError, "controllers must be a list of names, got str"),
    (lambda s: s.build_episodes(s.sweep_points({}), ["rbcfc"], 3), TypeError, "seeds must be a list"),
    (lambda s: s.build_episodes(s.sweep_points({}), ["rbcfc"], [-1]), ValueError, "seeds must be an integer >= 0"),
    (lambda s: s.build_episodes(s.sweep_points({}), ["rbcfc"], [0], scenario=None), TypeError, "scenario must be one of"),
    (lambda s: s.build_episodes(s.sweep_points({}), ["rbcfc"], [0], swept=["mass"]), ValueError, "swept must name"),
    (lambda s: s.check_controllers(None), TypeError, "episodes must be a list of Episode objects"),
    (lambda s: s.run_sweep(["x"], 10), TypeError, "episodes must be a list of Episode objects"),
    (lambda s: s.run_sweep([], 10, ray_address=5), TypeError, "ray_address must be None or"),
    (lambda s: s.run_sweep([], 10, ray_address="auto", chunk=0), ValueError, "chunk must be an integer >= 1"),
    (lambda s: s.write_csv(None, "x.csv"), TypeError, "rows must be a list of dicts"),
    (lambda s: s.write_csv([], None), TypeError, "path must be a file path"),
    (lambda s: s.plot_sweep([], "mass", "mse", "x.png", True), ValueError, "parameter must be one of"),
    (lambda s: s.plot_sweep([], "load_mass_ratio", "rms", "x.png", True), ValueError, "metric must be"),
])
def test_bad_sweep_api_arguments(call, error, match, tmp_path, monkeypatch):
    from fjm_agents.commands import sweep

    monkeypatch.chdir(tmp_path)
    with pytest.raises(error, match=match):
        call(sweep)
    assert list(tmp_path.iterdir()) == []  # refused before anything was written


# -- the memory bound: a run that cannot fit is refused before it allocates ----------------------------

@pytest.mark.parametrize("kwargs, match", [
    ({"n_steps": 10**15, "record_every": 1}, r"run_batch of 1 episode\(s\) with n_steps=1000000000000000, "
                                              r"record_every=1 needs an estimated \d.* PiB of memory"),
    ({"n_steps": 10**12}, r"n_steps=1000000000000, record_every=0 needs an estimated .* TiB"),  # the time-only table
])
def test_run_batch_beyond_the_memory_bound_is_refused(kwargs, match):
    from fjm_agents.runners.batch import run_batch
    from fjm_agents.common.memory import format_bytes, memory_bound

    with pytest.raises(ValueError, match=match) as info:
        run_batch([_episode()], **kwargs)
    assert f"more than the memory bound of {format_bytes(memory_bound())}" in str(info.value)
    assert "fewer n_steps, a larger record_every" in str(info.value)


def test_the_memory_bound_is_what_the_machine_has(monkeypatch):
    import os

    from fjm_agents.common import memory

    physical = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    assert 0 < memory.memory_bound() <= physical
    monkeypatch.setattr(memory, "_cgroup_limit", lambda: 2**30)  # a container's limit, below the machine's
    assert memory.memory_bound() == 2**30
    with pytest.raises(ValueError, match=r"x needs an estimated 2 GiB of memory, more than the memory bound of 1 GiB "
                                         r"\(this process's control-group memory limit\); fewer"):
        memory.check_memory(2**31, "x", "fewer")
    memory.check_memory(2**30, "x")  # at the bound: accepted
    monkeypatch.setattr(memory, "_cgroup_limit", lambda: None)
    monkeypatch.setattr(memory, "_physical_memory", lambda: None)
    assert memory.memory_bound() == memory.FALLBACK_BOUND
    assert [memory.format_bytes(n) for n in (512, 3 * 2**20, 1.5 * 2**30, 92 * 2**50)] == \
        ["512 B", "3 MiB", "1.5 GiB", "92 PiB"]


def test_batch_memory_counts_what_the_batch_allocates():
    from fjm_agents.runners.batch import batch_memory
    from fjm_gym.dynamics import time_terms_width

    n, steps = 10, 1000
    table = steps * time_terms_width(1) * 8
    base = batch_memory(n, steps, 0, workers=1)
    # recordings: 72 bytes per recorded point and episode; tables: at most one more than the threads running
    assert batch_memory(n, steps, 1, workers=1) - base == n * (steps + 1) * 72
    assert batch_memory(n, steps, 10, workers=1) - base == n * (steps // 10 + 1) * 72
    assert batch_memory(n, steps, 0, workers=4) - base == 3 * (table + (steps + 1) * 32)
    assert batch_memory(1, steps, 0, workers=4) == batch_memory(1, steps, 0, workers=1)
    assert batch_memory(n, steps, 0, substeps=3) > base


def test_simulate_beyond_the_memory_bound_is_refused(monkeypatch):
    from fjm_agents import RBCFC
    from fjm_agents.common import memory
    from fjm_agents.runners.closed_loop import SIMULATE_BYTES_PER_STEP, simulate

    env = gym.make("FJM-v0")
    monkeypatch.setattr(memory, "_bound_and_source", lambda: (2**20, "a test's bound"))
    n_steps = 2**20 // SIMULATE_BYTES_PER_STEP + 1  # within MAX_STEPS, beyond the bound
    with pytest.raises(ValueError, match=rf"simulate with n_steps={n_steps} needs an estimated .* more than the "
                                         rf"memory bound of 1 MiB \(a test's bound\); the recording takes "
                                         rf"{SIMULATE_BYTES_PER_STEP} bytes per step"):
        simulate(RBCFC(env), env, n_steps=n_steps)
