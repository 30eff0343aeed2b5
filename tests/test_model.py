"""The model API (fjm_gym.model: f, linearize and their env versions) against the compiled plant, and
FJMEnv.set_state against an env that stepped to the same state."""

from __future__ import annotations

import copy
import math

import gymnasium as gym
import numpy as np
import pytest
from scipy.signal import cont2discrete

from fjm_gym import model
from fjm_gym.disturbances import compile_disturbance
from fjm_gym.dynamics import derivative, lumped_disturbances, w2_inertia
from fjm_gym.env import FJMEnv
from fjm_gym.params import PAPER_PARAMS, FJMParams
from fjm_gym.step_kernel import NOISE_BLOCK
from test_dynamics import OTHER_SPEC  # every disturbance kind, on both channels, with a global scale

U = 2.0**-53  # unit roundoff of float64

PERTURBED = FJMParams(M=0.4, g=9.81, L=0.3, K=7.0, I=0.08, J=0.0009)


def _points(rng, n):
    """Random states, times and torques over a wide range."""
    x = rng.uniform([-3, -50, -3, -500], [3, 50, 3, 500], (n, 4))
    return x, rng.uniform(0, 10, n), rng.uniform(-2000, 2000, n)


def _kernel_derivatives(t, x, u, p, w2_in, terms, scale):
    out = np.empty((len(x), 4))
    for i in range(len(x)):
        derivative(t[i], x[i], u[i], p, w2_in, terms, scale, out[i])
    return out


# -- f against the compiled derivative ---------------------------------------------------------------


@pytest.mark.parametrize("d2_reading", ["printed", "physical"])
@pytest.mark.parametrize("params", [PAPER_PARAMS, PERTURBED], ids=["paper", "perturbed"])
def test_f_equals_the_compiled_derivative_bit_for_bit(params, d2_reading):
    """f(x, u, d) against dynamics.derivative with the constant disturbance of link torque d1·I and
    lumped d2 (w2 = a torque, d2 = w2/w2_inertia as the kernel divides it), on random inputs."""
    rng = np.random.default_rng(0)
    p = params.as_array()
    w2_in = w2_inertia(d2_reading, p)
    x, t, u = _points(rng, 2000)
    d1 = rng.uniform(-100, 100, len(x))
    w2 = rng.uniform(-1, 1, len(x))
    d2 = w2 / w2_in
    expected = np.empty((len(x), 4))
    for i in range(len(x)):
        terms, scale = compile_disturbance({"w1": [{"kind": "constant", "value": d1[i] * params.I}],
                                            "w2": [{"kind": "constant", "value": w2[i]}]})
        derivative(t[i], x[i], u[i], p, w2_in, terms, scale, expected[i])
    got = model.f(x, u, np.stack([d1, d2], axis=-1), params)
    assert got.shape == (len(x), 4)
    assert got.tobytes() == expected.tobytes()
    # no disturbance: the kernel with the preset "none"
    terms, scale = compile_disturbance("none")
    assert model.f(x, u, None, params).tobytes() == _kernel_derivatives(t, x, u, p, w2_in, terms, scale).tobytes()


def test_f_takes_params_as_a_dict_and_defaults_to_the_papers():
    x = np.array([0.3, -1.0, 0.1, 4.0])
    assert model.f(x, 0.5).tobytes() == model.f(x, 0.5, params=PAPER_PARAMS).tobytes()
    assert model.f(x, 0.5, params={"K": 7.0}).tobytes() == model.f(x, 0.5, params=PAPER_PARAMS.replace(K=7.0)).tobytes()
    assert model.f(x, 0.5, params={"K": 7.0})[1] != model.f(x, 0.5)[1]


@pytest.mark.parametrize("spec, d2_reading", [("paper", "printed"), (OTHER_SPEC, "physical"), (OTHER_SPEC, "printed")],
                         ids=["eq51", "other-kinds-physical", "other-kinds-printed"])
def test_f_env_and_lumped_disturbances_equal_the_kernels_bit_for_bit(spec, d2_reading):
    env = FJMEnv("paper", disturbance=spec, d2_reading=d2_reading, params=PERTURBED)
    k = env.kernel_inputs()
    rng = np.random.default_rng(1)
    x, t, u = _points(rng, 3000)
    x[:300, 1] = rng.uniform(-0.05, 0.05, 300)  # velocities near 0, where the Coulomb terms bend
    x[:300, 3] = rng.uniform(-0.005, 0.005, 300)
    t[:100] = 2.0  # the steps' switching times
    t[100:200] = 5.0
    expected = _kernel_derivatives(t, x, u, k["p"], k["w2_in"], k["dist_terms"], k["dist_scale"])
    assert model.f_env(env, t, x, u).tobytes() == expected.tobytes()
    d = np.array([lumped_disturbances(t[i], x[i], k["p"], k["w2_in"], k["dist_terms"], k["dist_scale"])
                  for i in range(len(x))])
    assert model.lumped_disturbances(env, t, x).tobytes() == d.tobytes()
    # f with the env's d gives the same accelerations within an ulp of d1·I (the link's quotient)
    approx = model.f(x, u, d, PERTURBED)
    assert approx[:, 3].tobytes() == expected[:, 3].tobytes()  # d2 is added as the kernel adds it
    assert np.allclose(approx[:, 1], expected[:, 1], rtol=0, atol=1e-12 * np.abs(expected[:, 1]).max())


def test_f_env_follows_the_episode_of_a_randomising_scenario():
    env = gym.make("fjm_gym:FJM-v0", scenario="randomized")
    rng = np.random.default_rng(2)
    x, t, u = _points(rng, 200)
    for seed in (0, 1):
        env.reset(seed=seed)
        k = env.unwrapped.kernel_inputs()  # this episode's drawn parameters and disturbance
        expected = _kernel_derivatives(t, x, u, k["p"], k["w2_in"], k["dist_terms"], k["dist_scale"])
        assert model.f_env(env, t, x, u).tobytes() == expected.tobytes()


def test_lumped_disturbances_are_the_infos_after_a_step():
    env = FJMEnv("paper", disturbance=OTHER_SPEC)
    env.reset(seed=0)
    rng = np.random.default_rng(3)
    for k in range(200):
        _, _, _, _, info = env.step(rng.uniform(-1e-4, 1e-4, 1))
        # step k evaluates them at the end of its period, k·dt + dt, at the new state
        d = model.lumped_disturbances(env, k * env.dt + env.dt, info["state"])
        assert (d[0], d[1]) == (info["d1"], info["d2"])


def test_shapes_broadcast_like_numpy():
    rng = np.random.default_rng(4)
    x = rng.uniform(-1, 1, (2, 3, 4))
    u = rng.uniform(-1, 1, 3)
    d = rng.uniform(-1, 1, (2, 1, 2))
    got = model.f(x, u, d)
    assert got.shape == (2, 3, 4)
    for i in range(2):
        for j in range(3):
            assert got[i, j].tobytes() == model.f(x[i, j], u[j], d[i, 0]).tobytes()
    assert model.f(x[0, 0], 0.3).shape == (4,)
    assert model.f(x[0, 0], [0.3]).tobytes() == model.f(x[0, 0], 0.3).tobytes()  # (1,) beside (4,)
    col = model.f(x[0], u[:, None])  # (3, 1) beside (3, 4): a column of torques, one per state
    assert col.shape == (3, 4) and col.tobytes() == model.f(x[0], u).tobytes()
    assert model.f(np.zeros(4), u).shape == (3, 4)  # one state, three torques
    A, B = model.linearize(x, u, d)
    assert A.shape == (2, 3, 4, 4) and B.shape == (2, 3, 4, 1)
    assert A[1, 2].tobytes() == model.linearize(x[1, 2])[0].tobytes()
    env = FJMEnv()
    assert model.f_env(env, np.array([0.0, 0.1]), x[0, :2], 0.0).shape == (2, 4)
    assert model.lumped_disturbances(env, 0.1, x).shape == (2, 3, 2)
    assert model.linearize_env(env, x)[0].shape == (2, 3, 4, 4)


@pytest.mark.parametrize("call, error, match", [
    (lambda: model.f([0.0, 0.0, 0.0]), ValueError, r"x must have shape \(\.\.\., 4\).*got shape \(3,\)"),
    (lambda: model.f(0.0), ValueError, r"x must have shape \(\.\.\., 4\).*got shape \(\)"),
    (lambda: model.f([0.0, math.nan, 0.0, 0.0]), ValueError, "x must be finite"),
    (lambda: model.f([True, False, False, False]), TypeError, "x must be an array of shape .* of real numbers"),
    (lambda: model.f(None), TypeError, "x must be an array"),
    (lambda: model.f("0000"), TypeError, "x must be an array"),
    (lambda: model.f(np.zeros(4), math.inf), ValueError, "u must be finite"),
    (lambda: model.f(np.zeros(4), 1j), TypeError, "u must be a number or an array"),
    (lambda: model.f(np.zeros((3, 4)), np.zeros(2)), ValueError, r"do not broadcast: x \(3,\), u \(2,\)"),
    (lambda: model.f(np.zeros(4), 0.0, [1.0, 2.0, 3.0]), ValueError, r"d must be None or have shape \(\.\.\., 2\)"),
    (lambda: model.f(np.zeros((3, 4)), 0.0, np.zeros((2, 2))), ValueError, r"do not broadcast: .* d \(2,\)"),
    (lambda: model.f(np.zeros(4), params={"Q": 1.0}), ValueError, r"params: unknown FJMParams field"),
    (lambda: model.f(np.zeros(4), params=[1.0]), TypeError, "params must be an FJMParams"),
    (lambda: model.linearize([0.0, 0.0]), ValueError, r"x must have shape \(\.\.\., 4\)"),
    (lambda: model.linearize(np.zeros(4), d=[0.0]), ValueError, r"d must be None or have shape"),
    (lambda: model.f_env(object(), 0.0, np.zeros(4)), TypeError, "env must be an FJM-v0 environment"),
    (lambda: model.f_env(gym.make("Pendulum-v1"), 0.0, np.zeros(4)), TypeError, "got PendulumEnv"),
    (lambda: model.f_env(FJMEnv(), math.nan, np.zeros(4)), ValueError, "t must be finite"),
    (lambda: model.lumped_disturbances(FJMEnv(), "0", np.zeros(4)), TypeError, "t must be a number"),
    (lambda: model.linearize_env(FJMEnv(), np.zeros(5)), ValueError, r"x must have shape"),
])
def test_bad_inputs(call, error, match):
    with pytest.raises(error, match=match):
        call()


# -- linearize against central differences -----------------------------------------------------------
# The central difference D = (f(x + h) − f(x − h))/(2h) of one component f_i in one input x_j differs
# from the derivative by the truncation h²/6·|∂³f_i/∂x_j³| (Taylor, at some point within ±h) plus the
# rounding of the two evaluations over 2h: δ_i/h, δ_i a bound of |computed f_i − f_i|. f_i is a sum of
# terms computed in at most 8 roundings each (q − θ, ×K, M·g·L and ×sin q, the libm sine, the sums, the
# division; the disturbance sums), so δ_i ≤ 8u·S_i with S_i the sum of the terms' magnitudes. The third
# derivatives: −MgL sin q/I in q gives MgL/I; the velocity terms a·v nothing, a·cos v at most |a|, the
# Coulomb term −a·tanh(v/s) at most 2|a|/s³ (|tanh'''| ≤ 2), each times the scale over I or w2_inertia;
# everything else is linear. The test allows twice the sum (the step h itself is the exact difference
# of the two points, (x + h) − (x − h), so it adds no error of its own).


def _third_derivative_bounds(p, w2_in, terms, scale):
    """max |∂³f_i/∂x_j³| for (i, j) = (1, q), (1, q̇), (3, θ̇); 0 elsewhere."""
    M, g, L, K, I, J = p
    m3 = np.zeros((4, 5))  # columns: q, q̇, θ, θ̇, u
    m3[1, 0] = M * g * L / I
    for channel, kind, a, b, _ in terms:
        kind = int(kind)
        bound = (2 * abs(a) / b**3 if kind == 4 else abs(a) if kind == 5 else 0.0) * abs(scale)  # coulomb, cos_velocity
        if channel == 0:
            m3[1, 1] += bound / I
        else:
            m3[3, 3] += bound / w2_in
    return m3


def _rounding_bounds(x, u, p, w2_in, terms, scale, d=None):
    """δ_i of f_1 and f_3 at each point (f_0 = q̇, f_2 = θ̇ are exact), rows of shape (n, 4)."""
    M, g, L, K, I, J = p
    w1 = np.zeros(len(x)) if d is None else np.abs(d[:, 0] * I)
    w2 = np.zeros(len(x)) if d is None else np.abs(d[:, 1] * w2_in)
    for channel, kind, a, b, c in terms:  # every term's magnitude bound, wherever it applies
        mag = abs(a) * abs(scale)
        if channel == 0:
            w1 = w1 + mag + (abs(x[:, 1]) * mag if int(kind) == 3 else 0.0)
        else:
            w2 = w2 + mag + (abs(x[:, 3]) * mag if int(kind) == 3 else 0.0)
    spring = K * (np.abs(x[:, 0]) + np.abs(x[:, 2]))
    delta = np.zeros((len(x), 4))
    delta[:, 1] = 8 * U * (w1 + spring + M * g * L) / I
    delta[:, 3] = 8 * U * ((np.abs(u) + spring) / J + w2 / w2_in)
    return delta


def _central_differences(fun, x, u, h):
    """(A, B) by central differences of fun(x, u), steps h (n, 5), and the steps actually taken."""
    n = len(x)
    A = np.empty((n, 4, 4))
    B = np.empty((n, 4, 1))
    taken = np.empty((n, 5))
    for j in range(5):
        xp, xm, up, um = x.copy(), x.copy(), u.copy(), u.copy()
        if j < 4:
            xp[:, j] += h[:, j]
            xm[:, j] -= h[:, j]
            step = xp[:, j] - xm[:, j]
        else:
            up += h[:, 4]
            um -= h[:, 4]
            step = up - um
        diff = (fun(xp, up) - fun(xm, um)) / step[:, None]
        taken[:, j] = step / 2
        if j < 4:
            A[:, :, j] = diff
        else:
            B[:, :, 0] = diff
    return A, B, taken


def _check_against_differences(A, B, fun, x, u, m3, delta):
    h = 1e-4 * np.maximum(1.0, np.abs(np.concatenate([x, u[:, None]], axis=1)))
    A_fd, B_fd, h = _central_differences(fun, x, u, h)
    J_fd = np.concatenate([A_fd, B_fd], axis=2)
    J = np.concatenate([A, B], axis=2)
    tol = 2 * (h[:, None, :] ** 2 / 6 * m3[None] + delta[:, :, None] / h[:, None, :])
    bad = np.abs(J_fd - J) > tol
    assert not bad.any(), (np.argwhere(bad)[:5], J[bad][:5], J_fd[bad][:5], tol[bad][:5])
    # the tolerance is far below the entries it checks: a wrong coefficient would show
    assert np.all(tol[:, 1, 0] < 1e-5 * np.abs(J[:, 1, 0])) and np.all(tol[:, 3, 4] < 1e-5 * np.abs(J[:, 3, 4]))


@pytest.mark.parametrize("params", [PAPER_PARAMS, PERTURBED], ids=["paper", "perturbed"])
def test_linearize_is_the_jacobian_of_f(params):
    rng = np.random.default_rng(5)
    x, _, u = _points(rng, 500)
    d = rng.uniform(-100, 100, (len(x), 2))
    A, B = model.linearize(x, u, d, params)
    p = params.as_array()
    no_terms = np.zeros((0, 5))
    _check_against_differences(A, B, lambda xx, uu: model.f(xx, uu, d, params), x, u,
                               _third_derivative_bounds(p, params.I, no_terms, 1.0),
                               _rounding_bounds(x, u, p, 1.0, no_terms, 1.0, d))
    A1, B1 = model.linearize(x[7], u[7], d[7], params)
    assert A1.shape == (4, 4) and B1.shape == (4, 1)
    assert A1.tobytes() == A[7].tobytes() and B1.tobytes() == B[7].tobytes()
    assert np.array_equal(model.linearize(x[7], 0.0, None, params)[0], A1)  # u and d do not enter


FRICTION_SPEC = {
    "w1": [{"kind": "cos_velocity", "gain": 0.005}, {"kind": "sine", "amplitude": 0.3, "frequency": 1.0},
           {"kind": "viscous", "coefficient": 0.01}, {"kind": "coulomb", "level": 0.05, "smoothing": 0.5}],
    "w2": [{"kind": "velocity", "gain": 0.1}, {"kind": "cosine", "amplitude": 0.3, "frequency": 1.0},
           {"kind": "coulomb", "level": 0.02, "smoothing": 2.0}, {"kind": "cos_velocity", "gain": 0.03}],
    "scale": 1.3,
}


@pytest.mark.parametrize("spec, d2_reading", [("paper", "printed"), (FRICTION_SPEC, "physical"),
                                              (FRICTION_SPEC, "printed")], ids=["eq51", "friction-physical", "friction-printed"])
def test_linearize_env_is_the_jacobian_of_f_env(spec, d2_reading):
    env = FJMEnv("paper", disturbance=spec, d2_reading=d2_reading, params=PERTURBED)
    k = env.kernel_inputs()
    rng = np.random.default_rng(6)
    x, t, u = _points(rng, 500)
    x[:100, 1] = rng.uniform(-2, 2, 100)  # where the Coulomb terms bend
    x[:100, 3] = rng.uniform(-5, 5, 100)
    A, B = model.linearize_env(env, x, u)
    _check_against_differences(A, B, lambda xx, uu: model.f_env(env, t, xx, uu), x, u,
                               _third_derivative_bounds(k["p"], k["w2_in"], k["dist_terms"], k["dist_scale"]),
                               _rounding_bounds(x, u, k["p"], k["w2_in"], k["dist_terms"], k["dist_scale"]))
    # the plant's part is linearize's; the disturbance adds the velocity columns' diagonal only
    A0, B0 = model.linearize(x, u, params=PERTURBED)
    assert B.tobytes() == B0.tobytes()
    diff = A - A0
    diff[:, 1, 1] = diff[:, 3, 3] = 0.0
    assert not diff.any()
    assert np.all(A[:, 3, 3] != 0.0)


def test_linearize_env_of_the_paper_disturbance():
    """Eq. (51)'s w2 = 0.1 θ̇ feeds energy into the motor: A[3, 3] = 0.1/I = 2 1/s (printed reading);
    0.005 cos q̇ has no slope at q̇ = 0."""
    env = gym.make("fjm_gym:FJM-v0")  # through the wrappers
    A, B = model.linearize_env(env, np.zeros(4))
    A0, _ = model.linearize(np.zeros(4))
    assert A[3, 3] == pytest.approx(2.0, rel=1e-15) and A[1, 1] == 0.0
    assert np.array_equal(np.delete(A.ravel(), 15), np.delete(A0.ravel(), 15))
    assert np.max(np.linalg.eigvals(A).real) > 0.9  # unstable without control


def test_linearization_at_the_origin_has_two_undamped_pairs():
    A, B = model.linearize(np.zeros(4))
    M, g, L, K, I, J = PAPER_PARAMS.as_array()
    mgl = M * g * L
    expected = np.array([[0, 1, 0, 0], [-(K + mgl) / I, 0, K / I, 0], [0, 0, 0, 1], [K / J, 0, -K / J, 0]])
    assert np.array_equal(A, expected) and np.array_equal(B, [[0], [0], [0], [1 / J]])
    lam = np.linalg.eigvals(A)
    assert np.all(np.abs(lam.real) <= 1e-12 * np.abs(lam))
    # λ² = s solves s² + (a + c) s + MgL·K/(I·J) = 0 with a = (K + MgL)/I, c = K/J
    a, c = (K + mgl) / I, K / J
    root = math.sqrt((a + c) ** 2 - 4 * mgl * K / (I * J))
    fast, slow = math.sqrt((a + c + root) / 2), math.sqrt((a + c - root) / 2)
    omegas = np.sort(np.abs(lam.imag))
    assert omegas == pytest.approx([slow, slow, fast, fast], rel=1e-12)
    assert fast == pytest.approx(PAPER_PARAMS.fastest_mode(), rel=1e-12)
    assert fast == pytest.approx(100.4998, abs=1e-4) and slow == pytest.approx(4.6724, abs=1e-4)


# -- the discrete model against the env's step -------------------------------------------------------


def _zoh(A, B, dt):
    Ad, Bd, *_ = cont2discrete((A, B, np.eye(4), np.zeros((4, 1))), dt, method="zoh")
    return Ad, Bd


def _rk4_tail(A, v, dt):
    """Entrywise bound of Σ_{k≥5} dt^k/k!·A^(k−1)·v, what one RK4 step of ẋ = A x + b leaves out of
    the exact step (RK4 is the Taylor series of the flow up to dt⁴): the same series in |A|, |v|."""
    absA = np.abs(A)
    term = np.linalg.matrix_power(absA, 4) @ np.abs(v)
    tail = np.zeros(4)
    for k in range(5, 60):
        tail += dt**k / math.factorial(k) * term
        term = absA @ term
    return tail


def test_zoh_model_matches_one_env_step_from_the_origin():
    """scipy's zero-order hold of (A, B) at the origin against one env step of a small torque from the
    origin, no disturbance.

    The env integrates the nonlinear plant by RK4 over dt. From the origin with u = 1e-3 N·m the link
    moves by ~1e-15 rad in a step, so sin q = q to the last bit (|sin q − q| ≤ |q|³/6): the env's step is
    RK4 of the linear model, the series Σ_{k≤4} dt^k/k!·A^(k−1)·B·u, and the zero-order hold is the whole
    series. The difference is the tail from dt⁵ on (_rk4_tail), plus rounding: the RK4 step's ~40
    operations per entry and scipy's matrix exponential, allowed 1e-12 of each entry. A first enters
    the step at dt² (dt²/2·A·B·u: θ), K/I and K/J at dt³ (q̇, θ̇): a model wrong in them by 0.1 % is
    off by orders of magnitude more than this tolerance, far inside O(dt²).
    """
    env = FJMEnv("paper", disturbance="none", x0=(0.0, 0.0, 0.0, 0.0))
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([5e-8]))
    u = info["torque"]
    assert u == pytest.approx(1e-3, rel=1e-12)
    A, B = model.linearize(np.zeros(4))
    Ad, Bd = _zoh(A, B, env.dt)
    x_zoh = Bd[:, 0] * u
    tol = _rk4_tail(A, B[:, 0] * u, env.dt) + 1e-12 * np.abs(x_zoh)
    assert np.all(np.abs(info["state"] - x_zoh) <= tol), (info["state"], x_zoh, tol)
    assert np.all(tol < 1e-4 * np.abs(x_zoh))  # every entry is checked to 1e-4 of itself at least
    for wrong in (PAPER_PARAMS.replace(K=5.005), PAPER_PARAMS.replace(J=0.0005005)):
        Aw, Bw = model.linearize(np.zeros(4), params=wrong)
        assert np.any(np.abs(info["state"] - _zoh(Aw, Bw, env.dt)[1][:, 0] * u) > tol)


def test_zoh_model_predicts_the_env_step_of_a_perturbation_at_a_state():
    """At a state off the equilibrium (set with set_state), the change of the env's step for a small
    change (δx, δu) of its start and torque against Ad·δx + Bd·δu of the model linearised there.

    The difference is (1) the second order of the step map, ≈ dt·½·|∂²f₁/∂q²|·δq² with ∂²f₁/∂q² =
    MgL sin q/I (the only curved term; f is linear in the rest), (2) A changing along the step: its
    gravity entry by up to (MgL/I)·|q̇|·s at time s into it, ∫₀^dt of that times δq: dt²/2·(MgL/I)·|q̇|·|δq|, (3) RK4's tail from dt⁵ on (_rk4_tail of A·δx + B·δu), and (4) the
    rounding of the two steps' states, ~40u of each entry's magnitude, twice; the test allows 4 times
    the sum. The gravity entry of A (cos q) changes the q̇ entry of the prediction by ~1e-9 here.
    """
    env = FJMEnv("paper", disturbance="none")
    env.reset(seed=0)
    x0 = np.array([0.3, 0.5, 0.2, -1.0])
    a0, da = 1e-5, 2e-9
    u_max = env.u_max
    dx = np.array([1e-5, -2e-5, 3e-5, 1e-4])
    env.set_state(x0, t=0.0)
    _, _, _, _, info0 = env.step(np.array([a0]))
    env.set_state(x0 + dx, t=0.0)
    _, _, _, _, info1 = env.step(np.array([a0 + da]))
    du = info1["torque"] - info0["torque"]
    assert du == pytest.approx(da * u_max, rel=1e-6)
    A, B = model.linearize(x0, info0["torque"])
    Ad, Bd = _zoh(A, B, env.dt)
    predicted = Ad @ dx + Bd[:, 0] * du
    dt = env.dt
    M, g, L, K, I, J = PAPER_PARAMS.as_array()
    second = np.array([0, dt * 0.5 * M * g * L * abs(math.sin(x0[0])) / I * dx[0] ** 2, 0, 0])
    drift = np.array([0, dt**2 / 2 * M * g * L / I * abs(x0[1]) * abs(dx[0]), 0, 0])
    tail = _rk4_tail(A, A @ dx + B[:, 0] * du, dt)
    rounding = 2 * 40 * U * np.maximum(np.abs(info0["state"]), np.abs(info1["state"]))
    tol = 4 * (second + drift + tail + rounding)
    actual = info1["state"] - info0["state"]
    assert np.all(np.abs(actual - predicted) <= tol), (actual, predicted, tol)
    A_origin, _ = model.linearize(np.zeros(4))  # the gravity slope of the origin instead of the state's
    wrong = _zoh(A_origin, B, dt)[0] @ dx + Bd[:, 0] * du
    assert np.abs(actual - wrong)[1] > 100 * tol[1]


# -- set_state -----------------------------------------------------------------------------------------


def _actions(n, seed=7):
    return np.random.default_rng(seed).uniform(-1e-4, 1e-4, (n, 1))  # ±2 N·m


def _roll(env, actions):
    out = []
    for a in actions:
        obs, reward, terminated, truncated, info = env.step(a)
        out.append((obs, reward, terminated, truncated, info))
    return out


def _same_infos(a, b):
    return all(a[k] == b[k] if np.isscalar(a[k]) else a[k].tobytes() == b[k].tobytes() for k in a)


def test_set_state_continues_like_the_env_that_stepped_there():
    n, m = 257, 300
    actions = _actions(n + m)
    env_a, env_b = FJMEnv("paper"), FJMEnv("paper")
    env_a.reset(seed=3)
    last = _roll(env_a, actions[:n])[-1]
    x_n, t_n = env_a.state, env_a.time
    env_b.reset(seed=3)
    obs_b = env_b.set_state(x_n, t=n * env_b.dt)
    assert env_b.time == t_n and env_b.state.tobytes() == x_n.tobytes()
    assert obs_b.tobytes() == last[0].tobytes()  # the observation the next step acts from
    for ra, rb in zip(_roll(env_a, actions[n:]), _roll(env_b, actions[n:])):
        assert ra[0].tobytes() == rb[0].tobytes() and ra[1:4] == rb[1:4] and _same_infos(ra[4], rb[4])
    # without t the time stays 0: the reference and the disturbances are another episode's
    env_c = FJMEnv("paper")
    env_c.reset(seed=3)
    env_c.set_state(x_n)
    assert env_c.time == 0.0
    rc = env_c.step(actions[n])
    assert rc[4]["time"] == env_c.dt and rc[4]["reference"].tobytes() != last[4]["reference"].tobytes()


def test_set_state_with_noise_what_is_identical():
    """With noise the plant is the same (true states, rewards, d1, d2, torques, the reference), but an
    observation's noise row is the next of the env's own stream: env B, reset and set, measures with rows
    1, 2, ... of its stream, env A after n steps with rows n + 1, ... So the measured states differ (and
    are exactly B's true states plus its rows' noise)."""
    n, m = 100, 50
    actions = _actions(n + m)
    env_a, env_b, env_c = FJMEnv("paper-noise"), FJMEnv("paper-noise"), FJMEnv("paper-noise")
    env_a.reset(seed=4)
    _roll(env_a, actions[:n])
    env_b.reset(seed=4)
    obs_b = env_b.set_state(env_a.state, t=env_a.time)
    env_c.reset(seed=4)
    rows = env_c.draw_noise(m + 2)  # the stream both envs draw from (row 0: the reset's observation)
    std = np.array(env_c.config.noise_std)
    assert obs_b[:4].tobytes() == (env_a.state + rows[1] * std).tobytes()
    for j, (ra, rb) in enumerate(zip(_roll(env_a, actions[n:]), _roll(env_b, actions[n:]))):
        assert ra[1:4] == rb[1:4]
        assert _same_infos(ra[4], rb[4])
        assert ra[0][4:].tobytes() == rb[0][4:].tobytes()  # the reference is exact
        assert rb[0][:4].tobytes() == (rb[4]["state"] + rows[2 + j] * std).tobytes()
        assert np.all(ra[0][:4] != rb[0][:4])


def test_set_state_keeps_the_time_the_actuator_and_the_rng():
    env = FJMEnv("hardware", noise_std=0.01)  # an actuator with a lag and a slew limit, and noise
    env.reset(seed=5)
    _roll(env, _actions(50) * 1e4)  # ±1 of 5 N·m: the actuator's torque is in motion
    twin = copy.deepcopy(env)
    act, rng_state, time = env._h["act"].copy(), copy.deepcopy(env.np_random.bit_generator.state), env.time
    env.set_state(env.state)
    assert env.time == time and env._h["act"].tobytes() == act.tobytes()
    assert env.np_random.bit_generator.state == rng_state  # the block has rows left: no draw
    # the same state and time: the plant continues as the twin's, actuator included; the observations
    # take the rows after the one set_state took
    actions = _actions(30, seed=9) * 1e4
    for ra, rb in zip(_roll(env, actions), _roll(twin, actions)):
        assert ra[1:4] == rb[1:4] and _same_infos(ra[4], rb[4])
        assert ra[0][:2].tobytes() != rb[0][:2].tobytes()
    # (an actuator put back at rest would show in the torque)
    rest = copy.deepcopy(twin)
    rest._h["act"] = rest._actuator_at_rest
    assert rest.step(actions[0])[4]["torque"] != copy.deepcopy(twin).step(actions[0])[4]["torque"]


def test_set_state_draws_a_noise_block_only_when_the_env_would():
    env = FJMEnv("paper-noise")
    env.reset(seed=6)
    _roll(env, np.zeros((NOISE_BLOCK - 1, 1)))  # rows 1 … 1023 used: the block is used up
    twin = copy.deepcopy(env)
    env.set_state(env.state)
    twin.step(np.zeros(1))  # the step a set_state stands in for draws the next block
    assert env.np_random.bit_generator.state == twin.np_random.bit_generator.state
    assert env._buf[:4 * NOISE_BLOCK].tobytes() == twin._buf[:4 * NOISE_BLOCK].tobytes()
    assert env._h[0]["noise_i"] == twin._h[0]["noise_i"] == 1


def test_set_state_then_a_diverging_step_reports_the_set_state():
    env = FJMEnv("paper")
    env.reset(seed=0)
    x = np.array([0.1, 0.0, 0.0, 0.99e5])  # the motor at its speed bound: one push leaves it
    obs = env.set_state(x, t=2 * env.dt)
    obs2, reward, terminated, _, info = env.step(np.ones(1))
    assert terminated and info["diverged"] and info["time"] == 2 * env.dt
    assert info["state"].tobytes() == x.tobytes() and obs2.tobytes() == obs.tobytes()


def test_set_state_through_gym_make():
    """Gymnasium's wrappers do not pass set_state on: call it on env.unwrapped. The TimeLimit wrapper
    counts the steps since the reset, whatever the time is set to."""
    env = gym.make("fjm_gym:FJM-v0", max_episode_steps=5)
    env.reset(seed=0)
    with pytest.raises(AttributeError):
        env.set_state(np.zeros(4))
    env.unwrapped.set_state(np.zeros(4), t=3e-4)
    ends = [env.step(np.zeros(1, dtype=np.float32))[3] for _ in range(5)]
    assert ends == [False] * 4 + [True] and env.unwrapped.time == pytest.approx(8e-4, rel=1e-12)


@pytest.mark.parametrize("kwargs, error, match", [
    ({"x": [0.0, 0.0, 0.0]}, ValueError, r"x must be four numbers \[q, q̇, θ, θ̇\], got \[0.0, 0.0, 0.0\]"),
    ({"x": np.zeros((4, 1))}, ValueError, "x must be four numbers"),
    ({"x": 0.0}, ValueError, "x must be four numbers"),
    ({"x": [0.0, math.nan, 0.0, 0.0]}, ValueError, "x must be finite"),
    ({"x": [0.0, 0.0, math.inf, 0.0]}, ValueError, "x must be finite"),
    ({"x": [101.0, 0.0, 0.0, 0.0]}, ValueError, r"x must lie within state_bound \(\|x_i\| <= \[100.0, 10000.0, 100.0, 100000.0\]\)"),
    ({"x": [0.0, 0.0, 0.0, -1.1e5]}, ValueError, "x must lie within state_bound"),
    ({"x": [True, 0.0, 0.0, 0.0]}, TypeError, "x must be four numbers"),
    ({"x": "0000"}, TypeError, "x must be four numbers"),
    ({"x": None}, TypeError, "x must be four numbers"),
    ({"x": [0.0, 0.0, 0.0, 0.0], "t": -1e-4}, ValueError, r"t must be None \(keep the time\) or a whole number k of control periods k·dt \(dt = 0.0001 s\) with 0 <= k <= 2\*\*53, got -0.0001 \(-1 periods\)"),
    ({"x": [0.0, 0.0, 0.0, 0.0], "t": 1.5e-4}, ValueError, r"whole number k of control periods .* got 0.00015 \(1.5 periods\)"),
    ({"x": [0.0, 0.0, 0.0, 0.0], "t": math.nan}, ValueError, r"got nan \(nan periods\)"),
    ({"x": [0.0, 0.0, 0.0, 0.0], "t": math.inf}, ValueError, r"got inf \(inf periods\)"),
    ({"x": [0.0, 0.0, 0.0, 0.0], "t": 10**400}, ValueError, r"\(inf periods\)"),
    ({"x": [0.0, 0.0, 0.0, 0.0], "t": 1e300}, ValueError, "0 <= k <= 2\\*\\*53"),
    ({"x": [0.0, 0.0, 0.0, 0.0], "t": True}, TypeError, "t must be None .* a real number, got True"),
    ({"x": [0.0, 0.0, 0.0, 0.0], "t": "0.1"}, TypeError, "t must be None .* a real number, got '0.1'"),
])
def test_set_state_bad_inputs(kwargs, error, match):
    env = FJMEnv("paper")
    env.reset(seed=0)
    env.step(np.zeros(1))
    before = (env.state.tobytes(), env.time, env._h.tobytes())
    with pytest.raises(error, match=match):
        env.set_state(**kwargs)
    assert (env.state.tobytes(), env.time, env._h.tobytes()) == before  # nothing changed


def test_set_state_accepts_times_written_as_periods():
    env = FJMEnv("paper")
    env.reset(seed=0)
    for k in (0, 1, 3, 2500, 99_999, 100_000, 10**9):
        env.set_state(np.zeros(4), t=k * env.dt)
        assert env.time == k * env.dt
    env.set_state(np.zeros(4), t=0.25)  # 0.25/1e-4 is 2500 within rounding
    assert env.time == 2500 * env.dt
    env.set_state(np.zeros(4), t=np.float32(0.5))  # a float32 time: within 1e-6 of 5000 periods
    assert env.time == 5000 * env.dt
    env.set_state(np.zeros(4), t=1)
    assert env.time == 10_000 * env.dt
