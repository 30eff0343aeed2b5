"""One draw of an episode: FJM-v0's reset and its vector env's resets draw through the same code
(fjm_gym.env.EpisodeDraw in Python, fjm_gym.step_kernel.draw_episode compiled), with the same
numbers from the env's RNG in the same order as FJM-v0 has always drawn them."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, SyncVectorEnv

import fjm_gym  # noqa: F401  (registers FJM-v0)
import fjm_gym.env as env_module
import fjm_gym.vector_env as vector_module
from fjm_gym._jit import njit_inline, specialise
from fjm_gym.disturbances import draw_random_disturbance, is_random_disturbance
from fjm_gym.dynamics import w2_inertia
from fjm_gym.env import EpisodeDraw, FJMEnv
from fjm_gym.references import draw_random_reference, is_random_reference
from fjm_gym.step_kernel import NOISE_BLOCK, draw_episode, packed_reset
from fjm_gym.vector_env import FJMVectorEnv

CASES = {
    "paper": ("paper", {}, None),
    "paper-noise": ("paper-noise", {}, None),
    "load-mass": ("load-mass", {"param_spread": 0.1, "x0_spread": (0.1, 0.2, 0.05, 0.0)}, None),
    "randomized": ("randomized", {}, None),
    "randomized-noise-physical": ("randomized", {"noise_std": 0.01, "d2_reading": "physical"}, None),
    "hardware": ("hardware", {"x0_spread": 0.01}, None),
    "options": ("load-mass", {}, {"x0": [0.1, 0.0, -0.2, 0.0], "x0_spread": [0.05, 0.0, 0.1, 0.0]}),
}


def former_draw(cfg, rng, options):
    """FJM-v0's reset draw as FJMEnv.reset made it in Python: the load-mass ratio, the parameter
    factors, the random disturbance and reference, x(0), the noise block, in this order."""
    params = cfg.params
    if cfg.load_mass_ratio is not None:
        ratio = rng.uniform(*cfg.load_mass_ratio)
        params = params.replace(M=params.M * ratio, I=params.I * ratio)
    if cfg.param_spread > 0:
        f = rng.uniform(1 - cfg.param_spread, 1 + cfg.param_spread, size=5)
        params = params.replace(M=params.M * f[0], L=params.L * f[1], K=params.K * f[2], I=params.I * f[3],
                                J=params.J * f[4])
    dist, ref = cfg.disturbance, cfg.reference
    dist = draw_random_disturbance(dist, rng) if is_random_disturbance(dist) else None
    ref = draw_random_reference(ref, rng) if is_random_reference(ref) else None
    options = options or {}
    x0 = np.array(options.get("x0", cfg.x0), dtype=np.float64)
    spread = np.broadcast_to(np.array(options.get("x0_spread", cfg.x0_spread), dtype=np.float64), (4,))
    x0 = x0 + rng.uniform(-1.0, 1.0, size=4) * spread
    noise = rng.standard_normal((NOISE_BLOCK, 4)) if np.any(np.asarray(cfg.noise_std) > 0) else None
    return params, dist, ref, x0, noise


@pytest.mark.parametrize("case", list(CASES))
def test_reset_draws_what_it_drew_before_in_the_same_order(case):
    """The parameters, disturbance, reference, x(0) and noise block of each reset equal the former
    Python draw's bit for bit, and the env's RNG is left where that draw left it (a seeded reset,
    then two resets continuing the stream)."""
    scenario, kwargs, options = CASES[case]
    env = FJMEnv(scenario, **kwargs)
    cfg = env.config
    rng = seeding.np_random(3)[0]
    for seed in (3, None, None):
        _, info = env.reset(seed=seed, options=options)
        params, dist, ref, x0, noise = former_draw(cfg, rng, options)
        assert env.np_random.bit_generator.state == rng.bit_generator.state
        assert info["params"] == params == env.true_params
        ki = env.kernel_inputs()
        np.testing.assert_array_equal(ki["p"], params.as_array())
        np.testing.assert_array_equal(ki["plant"]["p"][0], params.as_array())
        assert ki["w2_in"] == ki["plant"]["w2_in"][0] == w2_inertia(cfg.d2_reading, params.as_array())
        np.testing.assert_array_equal(info["state"], x0)
        np.testing.assert_array_equal(env.state, x0)
        if dist is not None:
            assert env.disturbance_spec == dist
        if ref is not None:
            assert env.reference_spec == ref
        if noise is not None:
            np.testing.assert_array_equal(env.draw_noise(NOISE_BLOCK), noise)


@pytest.mark.parametrize("scenario, kwargs", [("paper-noise", {}), ("randomized", {}),
                                              ("randomized", {"noise_std": 0.01})])
def test_vector_copies_leave_their_rngs_where_fjm_v0_leaves_its_own(scenario, kwargs):
    """Each copy's RNG after its resets (the first and the autoresets) and its noise blocks is in
    the state of the RNG of gym.make("FJM-v0") stepped alike: the same draws in the same order."""
    vec = FJMVectorEnv(2, scenario=scenario, max_episode_steps=20, **kwargs)
    ref = SyncVectorEnv([lambda: gym.make("FJM-v0", scenario=scenario, max_episode_steps=20, **kwargs)
                         for _ in range(2)], autoreset_mode=AutoresetMode.NEXT_STEP)

    def same_states(when):
        for i in range(2):
            assert vec._rngs[i].bit_generator.state == ref.envs[i].unwrapped.np_random.bit_generator.state, (when, i)

    vec.reset(seed=4), ref.reset(seed=4)
    same_states("reset")
    zero = np.zeros((2, 1), dtype=np.float32)
    for t in range(70):  # three autoresets per copy
        np.testing.assert_array_equal(vec.step(zero)[0], ref.step(zero)[0])
        same_states(t)


def _transformed(method):
    """``method`` of EpisodeDraw followed by ``u → 1 − u`` of every uniform number it drew."""
    def patched(self, rng, numbers, *args):
        result = method(self, rng, numbers, *args)
        numbers[:] = 1.0 - numbers
        return result
    return patched


@pytest.mark.parametrize("scenario, kwargs", [("load-mass", {"x0_spread": 0.1}), ("randomized", {}),
                                              ("paper-noise", {"load_mass_ratio": (1.0, 2.0)})])
def test_a_change_of_the_python_draw_changes_both_envs_alike(monkeypatch, scenario, kwargs):
    """EpisodeDraw is the draw both envs reset with: patched, it changes FJM-v0's episodes and its
    vector env's (the first reset and the compiled autoresets) in the same way."""
    def episodes(n_resets):
        env, vec = FJMEnv(scenario, **kwargs), FJMVectorEnv(1, scenario=scenario, max_episode_steps=1, **kwargs)
        ours = [env.reset(seed=7 if k == 0 else None)[1] for k in range(n_resets)]
        theirs = [vec.reset(seed=7)[1]] + [vec.step(np.zeros(1))[4] for _ in range(2 * n_resets - 2)][1::2]
        for k, (a, b) in enumerate(zip(ours, theirs)):
            np.testing.assert_array_equal(a["state"], b["state"][0], err_msg=str(k))
            assert a["params"] == b["params"][0], k
            np.testing.assert_array_equal(a["reference"], b["reference"][0], err_msg=str(k))
        return [(a["state"].tolist(), a["params"]) for a in ours]

    before = episodes(4)
    monkeypatch.setattr(EpisodeDraw, "draw", _transformed(EpisodeDraw.draw))
    monkeypatch.setattr(EpisodeDraw, "draw_ahead", _transformed(EpisodeDraw.draw_ahead))
    after = episodes(4)
    assert all(a != b for a, b in zip(before, after))


@njit_inline
def _stiffer_draw(d, drawn, j, x0, x0_spread, plant, x):
    inside = draw_episode(d, drawn, j, x0, x0_spread, plant, x)
    plant.p[3] = 2.0 * plant.p[3]  # K doubled
    x[1] = drawn[j]  # and q̇(0) the first uniform number
    return inside


def test_both_resets_run_the_one_compiled_draw(monkeypatch):
    """FJM-v0's compiled reset and the vector env's (its reset and its steps' autoresets) call
    draw_episode and read none of the draw's constants themselves; with draw_episode replaced
    (the same kernels compiled with another global), both envs' resets change alike."""
    draw_fields = {"ratio_lo", "ratio_hi", "param_spread", "base_p", "random_mass", "w2_in_is_j", "n_before"}
    for kernel in (packed_reset, vector_module._reset_copy):
        names = set(kernel.py_func.__code__.co_names)
        assert "draw_episode" in names and not names & draw_fields, kernel
    for kernel in (vector_module._reset_copies, vector_module._step_serial, vector_module._step_parallel):
        names = set(kernel.py_func.__code__.co_names)
        assert "_reset_copy" in names and "draw_episode" not in names and not names & draw_fields, kernel

    kwargs = dict(scenario="load-mass", param_spread=0.05, x0_spread=0.01)
    env, vec = FJMEnv(**kwargs), FJMVectorEnv(1, **kwargs)
    _, info = env.reset(seed=2)
    p = info["params"].as_array()
    monkeypatch.setattr(env_module, "packed_reset", specialise(packed_reset, "stiffer", draw_episode=_stiffer_draw))
    reset_copy = specialise(vector_module._reset_copy, "stiffer", draw_episode=_stiffer_draw)
    monkeypatch.setattr(vector_module, "_reset_copies",
                        specialise(vector_module._reset_copies, "stiffer", _reset_copy=reset_copy))
    _, a = env.reset(seed=2)
    _, b = vec.reset(seed=2)
    assert a["params"].K == 2.0 * p[3] and a["params"].M == p[0]
    assert a["params"] == b["params"][0] == vec.true_params[0]
    assert a["state"][1] == b["state"][0, 1] == seeding.np_random(2)[0].random()  # the ratio's number
    np.testing.assert_array_equal(a["state"], b["state"][0])


def test_reset_options_hold_for_that_reset_only_also_when_refused():
    env = FJMEnv("paper", x0_spread=0.0)
    _, info = env.reset(seed=0, options={"x0": [0.1, 0.0, 0.0, 0.0], "x0_spread": 0.1})
    assert abs(info["state"][0] - 0.1) <= 0.1 and info["state"][0] != 0.1
    with pytest.raises(ValueError, match=r"options\['x0_spread'\]"):
        env.reset(options={"x0": [0.3, 0.0, 0.0, 0.0], "x0_spread": -1.0})
    with pytest.raises(ValueError, match=r"initial state \[200.0, 0.0, 0.0, 0.0\] lies outside state_bound"):
        env.reset(options={"x0": [200.0, 0.0, 0.0, 0.0]})
    _, info = env.reset()
    np.testing.assert_array_equal(info["state"], env.config.x0)
