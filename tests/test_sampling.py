"""The controllers' sampling limit (fjm_agents.controllers.sampling) and what happens beyond it: a warning at
construction, and one clear outcome when a controller's own state diverges."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest

import fjm_gym  # noqa: F401
from fjm_agents import AFCFC, CBC, RBCFC
from fjm_agents.runners.closed_loop import simulate
from fjm_agents.controllers.policy import ControllerDivergedError
from fjm_agents.controllers.sampling import ModelMismatchWarning, SamplingWarning, sampled_spectral_radius, sampling_limit
from fjm_gym.params import PAPER_PARAMS as P


def test_rbcfc_limit_is_the_motor_loop_bound():
    # NOTES.md §14: the motor loop feeds back x4 with gain k4/J; a held proportional loop on an
    # integrator, x4 ← (1 − dt·k4/J)·x4, is stable for dt < 2J/k4. The full linearisation (RESOs,
    # filters, compensation) must agree: the other loops are two orders of magnitude slower.
    assert sampling_limit(RBCFC()) == pytest.approx(2 * P.J / 8.0, rel=1e-3)
    assert sampling_limit(RBCFC(k4=16.0, sampling_check="ignore")) == pytest.approx(2 * P.J / 16.0, rel=2e-3)


def test_cbc_limit_counts_the_analytic_derivative():
    # The CBC's u = −k4 e4 − … + J α̇3 also feeds x4 back through α̇3: by the chain rule along the
    # nominal model, ∂α̇3/∂x4 = −k3 − k2/I − k1 (α̇3 ∋ −k3 ė3, α̈2 ∋ −(k2/I + k1) x4), so the
    # motor-loop gain is (k4 + J(k1 + k2/I + k3))/J and the limit 2J/(k4 + J(k1 + k2/I + k3)).
    k1, k2, k3, k4 = 7.0, 25.0, 8.0, 8.0
    expected = 2 * P.J / (k4 + P.J * (k1 + k2 / P.I + k3))
    assert sampling_limit(CBC()) == pytest.approx(expected, rel=1e-3)


def test_limit_is_where_the_linearised_loop_turns_unstable():
    for policy in (RBCFC(), CBC(), AFCFC()):
        limit = sampling_limit(policy)
        assert sampled_spectral_radius(policy, 0.999 * limit) < 1.0 < sampled_spectral_radius(policy, 1.001 * limit)


@pytest.mark.parametrize("cls, beyond", [(RBCFC, 1.1), (CBC, 1.1), (AFCFC, 1.5)])
def test_the_limit_predicts_the_nonlinear_closed_loop(cls, beyond):
    # The paper scenario (eq. (51), nonlinear plant), 2 s. Below the limit the steady torque is a
    # few N·m (static gravity torque MgL = 1.1 N·m plus the disturbance); beyond it the RBCFC
    # and CBC chatter between ±u_max at every step and the AFCFC diverges. (The AFCFC's
    # adaptation θ̂ changes its loop as it runs, so just beyond its limit, 1.05–1.2×, it stays
    # bounded with a slowly growing oscillation; docs/controllers.md, "Sampling limit".)
    limit = sampling_limit(cls())
    below = gym.make("FJM-v0", dt=0.9 * limit)
    tr = simulate(cls(below), below, seed=0, n_steps=int(2 / (0.9 * limit)))
    assert not tr.diverged and np.abs(tr.u[tr.t[:-1] >= 1.0]).max() < 10.0
    above = gym.make("FJM-v0", dt=beyond * limit)
    with pytest.warns(SamplingWarning):
        policy = cls(above)
    tr = simulate(policy, above, seed=0, n_steps=int(2 / (beyond * limit)))
    u_max = above.unwrapped.u_max
    assert tr.diverged or np.abs(tr.u[tr.t[:-1] >= 1.0]).max() == u_max


def test_construction_beyond_the_limit_warns_or_refuses():
    env = gym.make("FJM-v0", dt=1e-3)  # RBCFC used to diverge here after 17 steps, silently
    with pytest.warns(SamplingWarning, match=r"RBCFC built for dt=0.001 s, beyond its sampling limit 0.000125 s"):
        RBCFC(env)
    with pytest.raises(ValueError, match=r"beyond its sampling limit 0.000125 s"):
        RBCFC(env, sampling_check="error")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        RBCFC(env, sampling_check="ignore")
        for cls in (RBCFC, CBC, AFCFC):
            cls(gym.make("FJM-v0"))  # the paper's 10 kHz: no warning
    with pytest.warns(SamplingWarning, match="residual|RBCFC"):
        gym.make("FJMResidual-v0", dt=1e-3)  # the residual env's base is checked too


@pytest.mark.parametrize("kwargs, cause", [
    ({"dt": 5e-3}, r"its control period dt=0.005 s exceeds its sampling limit 0.001153 s"),
    ({"noise_std": 10.0}, r"dt is within its sampling limit, so the measurements drove its internal state"),
])
def test_a_diverging_controller_is_one_outcome(kwargs, cause):
    # Cases where the AFCFC outputs NaN from a finite observation. env.step used to blame the
    # caller ("action must be finite") while simulate reported divergence. Now: predict raises
    # ControllerDivergedError naming the controller and the cause, at exactly the control step
    # where the compiled loop ends the episode as diverged in the controller.
    env = gym.make("FJM-v0", **kwargs)
    policy = AFCFC(env, sampling_check="ignore")
    obs, _ = env.reset(seed=0)
    steps = 0
    with pytest.raises(ControllerDivergedError, match=rf"AFCFC produced a non-finite torque .*{cause}"):
        while True:
            action, _ = policy.predict(obs)
            obs, _, terminated, _, _ = env.step(action)
            assert not terminated
            steps += 1
    tr = simulate(AFCFC(env, sampling_check="ignore"), env, seed=0, n_steps=steps + 10)
    assert tr.diverged and tr.info["diverged_in"] == "controller"
    assert tr.u.shape[0] == steps  # the compiled loop stopped at the same control step
    assert np.isfinite(tr.x).all()  # and kept the last finite state


def test_plant_divergence_is_named_as_such():
    # A lighter link (0.7×) is beyond the RBCFC's robustness margin at 10 kHz (test_controllers):
    # the plant leaves state_bound while the controller's torque is finite.
    light = P.replace(M=0.7 * P.M, I=0.7 * P.I)
    env = gym.make("FJM-v0", params=light, nominal_params=P)
    with pytest.warns(ModelMismatchWarning):  # and the true plant's check says so beforehand
        tr = simulate(RBCFC(env), env, seed=0, n_steps=5_000)
    assert tr.diverged and tr.info["diverged_in"] == "plant"
    assert simulate(RBCFC(env), gym.make("FJM-v0"), seed=0, n_steps=100).info["diverged_in"] is None


def test_the_shipped_radii_are_what_the_check_computes():
    # sampling_radii.json is what `python -m fjm_agents.controllers.sampling` writes from today's
    # code: every registered controller, default gains and each preset, each radius recomputed
    import json

    from fjm_agents.controllers import sampling

    shipped = json.loads(sampling.RADII_FILE.read_text())["radii"]
    assert sampling.shipped_radius_entries() == shipped, \
        "stale: regenerate with `python -m fjm_agents.controllers.sampling`"
    assert {e["controller"] for e in shipped.values()} >= {"rbcfc", "cbc", "afcfc", "ladrc"}


def test_a_shipped_radius_is_read_and_any_other_computed(monkeypatch):
    from fjm_agents.controllers import sampling

    def no_radius(*args):
        raise AssertionError("computed")

    monkeypatch.setattr(sampling, "_radius", no_radius)
    sampling._cached_radius.cache_clear()
    env = gym.make("FJM-v0")
    RBCFC(env)  # the default gains on FJM-v0's defaults: from the table, no compiled predict needed
    RBCFC(env, preset="tuned-2Nm")
    with pytest.raises(AssertionError, match="computed"):
        RBCFC(env, k1=7.5)  # other gains: computed
    sampling._cached_radius.cache_clear()
