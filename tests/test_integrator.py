"""The plant's integrator is checked at construction: the RK4 step ``h = dt/substeps`` must resolve
the true plant's fastest mode ω (eq. (1) linearised at the origin), ``h·ω ≤ MAX_STEP_OMEGA``.

A stiffness ×1e5 (or a motor inertia ×1e-5) at one substep, or ``dt = 0.05`` s, made the plant
"diverge" within 3 steps: RK4's instability, not the plant's. Now every env refuses such a step,
naming ``substeps``, ``dt``, ω and the step allowed, and the smallest ``substeps`` that do; at that
``substeps`` the plant integrates as it does with a far finer step.
"""

from __future__ import annotations

import math
import re

import gymnasium as gym
import numpy as np
import pytest

import fjm_gym  # noqa: F401  (registers the envs)
from fjm_agents.residual.residual_env import FJMResidualEnv
from fjm_agents.residual.residual_vector_env import FJMResidualVectorEnv
from fjm_gym.env import FJMEnv
from fjm_gym.params import PAPER_PARAMS as P
from fjm_gym.scenarios import MAX_STEP_OMEGA, MAX_SUBSTEPS, RK4_STABILITY_BOUND, make_config
from fjm_gym.vector_env import FJMVectorEnv


def _rk4_amplification(z: complex) -> complex:
    """RK4's amplification factor R(z), z = h·λ, for y' = λy."""
    return 1 + z + z ** 2 / 2 + z ** 3 / 6 + z ** 4 / 24


def test_fastest_mode_is_the_spring_inertia_mode():
    # the closed form of the 2x2 stiffness problem's larger eigenvalue, apart from numpy's eigvals
    for p in (P, P.replace(K=5e5), P.replace(J=5e-9), P.replace(K=0.05), P.replace(M=2.0, L=1.0, I=0.01)):
        a, c, b = (p.K + p.M * p.g * p.L) / p.I, p.K / p.J, p.K ** 2 / (p.I * p.J)
        omega = math.sqrt(0.5 * (a + c + math.sqrt((a - c) ** 2 + 4 * b)))
        assert p.fastest_mode() == pytest.approx(omega, rel=1e-10)
    assert P.fastest_mode() * 1e-4 == pytest.approx(0.01005, rel=1e-3)  # the paper's plant at 10 kHz


def test_the_bounds_are_rk4s():
    # 2√2 is where RK4 stops damping an undamped mode and starts amplifying it
    assert abs(_rk4_amplification(1j * RK4_STABILITY_BOUND)) == pytest.approx(1.0, abs=1e-12)
    assert abs(_rk4_amplification(1j * RK4_STABILITY_BOUND * 1.01)) > 1.0
    assert abs(_rk4_amplification(1j * RK4_STABILITY_BOUND * 0.99)) < 1.0
    # at the accepted limit the mode loses 0.61 % of its amplitude and 0.56 % of its phase per step
    r = _rk4_amplification(1j * MAX_STEP_OMEGA)
    assert 1 - abs(r) == pytest.approx(0.0061, abs=1e-4)
    assert 1 - np.angle(r) / MAX_STEP_OMEGA == pytest.approx(0.0056, abs=1e-4)


#: (FJM-v0 keywords, the message's ω, the largest h, the smallest substeps that do)
REFUSED = [
    ({"params": P.replace(K=5e5)}, "3.178e+04", "3.147e-05", 4),  # stiffness ×1e5
    ({"params": P.replace(J=5e-9)}, "3.162e+04", "3.162e-05", 4),  # motor inertia ×1e-5
    ({"dt": 0.05}, "100.5", "0.00995", 6),  # the paper's plant at 20 Hz
    ({"params": P.replace(K=5e5), "substeps": 3}, "3.178e+04", "3.147e-05", 4),  # stable for RK4, but not resolved
]


@pytest.mark.parametrize("kwargs, omega, h_max, need", REFUSED, ids=["K", "J", "dt", "substeps-3"])
def test_a_step_that_does_not_resolve_the_plant_is_refused(kwargs, omega, h_max, need):
    substeps = kwargs.get("substeps", 1)
    with pytest.raises(ValueError, match=rf"substeps={substeps} with dt=\S+ s makes the RK4 step h=\S+ s, but the true "
                                         rf"plant's fastest mode \(eq\. \(1\) linearised at the origin: ω={re.escape(omega)} rad/s, "
                                         rf".* needs h <= {re.escape(h_max)} s .* use substeps >= {need} \(or a smaller dt\)"):
        make_config(**kwargs)
    make_config(**{**kwargs, "substeps": need})  # the smallest substeps named is accepted


@pytest.mark.parametrize("make", [
    lambda **kw: FJMEnv(**kw), lambda **kw: gym.make("FJM-v0", **kw), lambda **kw: FJMVectorEnv(2, **kw),
    lambda **kw: gym.make_vec("FJM-v0", num_envs=2, vectorization_mode="vector_entry_point", **kw),
    lambda **kw: FJMResidualEnv(**kw), lambda **kw: FJMResidualVectorEnv(2, **kw),
], ids=["FJMEnv", "gym.make", "FJMVectorEnv", "make_vec", "FJMResidualEnv", "FJMResidualVectorEnv"])
def test_every_env_refuses_it(make):
    with pytest.raises(ValueError, match="use substeps >= 4"):
        make(params=P.replace(K=5e5))


def test_the_accepted_step_integrates_the_plant():
    # Free oscillation of the stiff plant (no torque, no disturbance): at the smallest substeps
    # accepted (h·ω = 0.79) the state follows a 16× finer integration to within 1 % of the
    # amplitude per control period (4 RK4 steps, each off by about y⁶/144 in amplitude and y⁵/120 in
    # phase, 0.2 %; that adds up over many periods of the mode, docs/env.md), never growing faster.
    def run(substeps):
        env = FJMEnv(params=P.replace(K=5e5), nominal_params=P, disturbance="none", substeps=substeps)
        env.reset(seed=0, options={"x0": [0.01, 0.0, 0.0, 0.0]})
        return np.array([env.step(np.zeros(1, np.float32))[4]["state"] for _ in range(5)])

    coarse, fine = run(4), run(64)
    assert np.max(np.abs(fine[:, 2])) > 0.015  # the motor swings through the mode (amplitude 0.01 about 0.01)
    error = np.max(np.abs(coarse[:, [0, 2]] - fine[:, [0, 2]]), axis=1)
    assert np.all(error <= 0.01 * 0.01 * np.arange(1, 6)), error


def test_the_range_drawn_at_reset_is_checked_at_construction():
    # K chosen so that the configured plant is resolved (h·ω = 0.95) but the stiffest plant that
    # param_spread can draw (K ×1.05, J ×0.95) is not
    stiff = P.replace(K=4.5e4)
    assert 0.9 < stiff.fastest_mode() * 1e-4 < 1.0
    make_config(params=stiff)
    with pytest.raises(ValueError, match=r"the true plant's fastest mode over the range drawn at reset "
                                         r"\(load_mass_ratio, param_spread\).*use substeps >= 2"):
        make_config("randomized", params=stiff)
    cfg = make_config("randomized", params=stiff, substeps=2)
    assert cfg.stiffest_params().fastest_mode() > stiff.fastest_mode() * 1.05
    # ... and no episode draws a plant beyond it
    env = FJMEnv("randomized", params=stiff, substeps=2)
    worst = cfg.stiffest_params().fastest_mode()
    for seed in range(50):
        assert env.reset(seed=seed)[1]["params"].fastest_mode() <= worst


def test_beyond_max_substeps_the_message_asks_for_a_smaller_dt():
    with pytest.raises(ValueError, match=rf"use dt <= \S+ s \(substeps >= \d+ is beyond {MAX_SUBSTEPS}\)"):
        make_config(params=P.replace(K=5e13))


def test_a_soft_plant_is_not_an_integrator_problem():
    # Stiffness ×0.01 slows the plant (ω = 10 rad/s): the integrator is fine, and a controller's
    # trouble with it is the controller's (tests/test_controller_env.py).
    cfg = make_config(params=P.replace(K=0.05))
    assert cfg.params.fastest_mode() * cfg.dt < 2e-3
