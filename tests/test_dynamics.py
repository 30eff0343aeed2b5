"""The plant against the paper: eq. (1) written here independently, and RK4's order of accuracy."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fjm_gym.disturbances import compile_disturbance
from fjm_gym.dynamics import derivative, lumped_disturbances, plant_step, w2_inertia
from fjm_gym.params import PAPER_PARAMS, FJMParams

# -- eq. (1) and the disturbances, written out independently of fjm_gym ---------------------------


def eq1_accelerations(x, u, w1, w2, prm: FJMParams, d2_reading: str) -> tuple[float, float]:
    """Solve eq. (1) for (q̈, θ̈):  I q̈ + K(q − θ) + MgL sin q = w1,  J θ̈ − K(q − θ) = u + w2.

    The printed eq. (3) divides w2 by I instead of J (NOTES.md §2): then θ̈ carries w2/I.
    """
    q, _, th, _ = x
    qdd = (w1 - prm.K * (q - th) - prm.M * prm.g * prm.L * math.sin(q)) / prm.I
    if d2_reading == "physical":
        thdd = (u + w2 + prm.K * (q - th)) / prm.J
    else:
        thdd = (u + prm.K * (q - th)) / prm.J + w2 / prm.I
    return qdd, thdd


def paper_w(t, x):
    """Eq. (51): w1 = 0.005 cos q̇ + 0.3 sin 2πt, w2 = 0.1 θ̇ + 0.3 cos 2πt."""
    _, qd, _, thd = x
    return 0.005 * math.cos(qd) + 0.3 * math.sin(2 * math.pi * t), 0.1 * thd + 0.3 * math.cos(2 * math.pi * t)


#: Every other disturbance kind, on both channels, with a global scale.
OTHER_SPEC = {
    "w1": [
        {"kind": "constant", "value": 0.2},
        {"kind": "sine", "amplitude": 0.5, "frequency": 3.0, "phase": 0.4},
        {"kind": "step", "amplitude": -0.7, "time": 5.0},
        {"kind": "viscous", "coefficient": 0.02},
        {"kind": "coulomb", "level": 0.1, "smoothing": 0.01},
    ],
    "w2": [
        {"kind": "cosine", "amplitude": 0.4, "frequency": 0.5, "phase": -1.0},
        {"kind": "velocity", "gain": -0.05},
        {"kind": "cos_velocity", "gain": 0.03},
        {"kind": "coulomb", "level": 0.2},  # default smoothing 1e-3 rad/s
        {"kind": "step", "amplitude": 0.3, "time": 2.0},
    ],
    "scale": 1.7,
}


def other_w(t, x):
    _, qd, _, thd = x
    w1 = (0.2 + 0.5 * math.sin(2 * math.pi * 3.0 * t + 0.4) + (-0.7 if t >= 5.0 else 0.0) - 0.02 * qd
          - 0.1 * math.tanh(qd / 0.01))
    w2 = (0.4 * math.cos(2 * math.pi * 0.5 * t - 1.0) - 0.05 * thd + 0.03 * math.cos(thd)
          - 0.2 * math.tanh(thd / 1e-3) + (0.3 if t >= 2.0 else 0.0))
    return 1.7 * w1, 1.7 * w2


CASES = [("paper", paper_w), (OTHER_SPEC, other_w), ("none", lambda t, x: (0.0, 0.0))]


def _random_params(rng) -> list[FJMParams]:
    # The paper's and a perturbed set: a swapped parameter index would show in the second.
    perturbed = PAPER_PARAMS.replace(**{k: getattr(PAPER_PARAMS, k) * rng.uniform(0.5, 2.0) for k in "MgLKIJ"})
    return [PAPER_PARAMS, perturbed]


@pytest.mark.parametrize("d2_reading", ["printed", "physical"])
@pytest.mark.parametrize("spec, w_of", CASES, ids=["eq51", "other-kinds", "none"])
def test_derivative_is_eq1(spec, w_of, d2_reading):
    rng = np.random.default_rng(42)
    terms, scale = compile_disturbance(spec)
    out = np.empty(4)
    for prm in _random_params(rng):
        p = prm.as_array()
        w2_in = w2_inertia(d2_reading, p)
        for _ in range(300):
            x = rng.uniform([-3, -50, -3, -500], [3, 50, 3, 500])
            t = rng.uniform(0, 10)
            u = rng.uniform(-2000, 2000)
            derivative(t, x, u, p, w2_in, terms, scale, out)
            w1, w2 = w_of(t, x)
            qdd, thdd = eq1_accelerations(x, u, w1, w2, prm, d2_reading)
            assert out[0] == x[1] and out[2] == x[3]
            # Same sums in another order: a few roundings of the largest term, ~1e-15 of it;
            # 1e-12 of the terms' magnitude is far below any wrong coefficient (a w2/I ↔ w2/J
            # swap or a sign is ≥ 1e-4 of it here).
            spring = abs(prm.K * (x[0] - x[2]))
            mag_q = (abs(w1) + spring + prm.M * prm.g * prm.L) / prm.I
            mag_th = (abs(u) + spring) / prm.J + abs(w2) / w2_in
            assert out[1] == pytest.approx(qdd, abs=1e-12 * mag_q), (t, x, u)
            assert out[3] == pytest.approx(thdd, abs=1e-12 * mag_th), (t, x, u)
            d1, d2 = lumped_disturbances(t, x, p, w2_in, terms, scale)
            assert d1 == pytest.approx(w1 / prm.I, rel=1e-12, abs=1e-15)
            assert d2 == pytest.approx(w2 / (prm.I if d2_reading == "printed" else prm.J), rel=1e-12, abs=1e-15)


def test_d2_readings_differ_by_i_over_j():
    """NOTES.md §2: the physical d2 = w2/J is I/J = 100 times the printed w2/I."""
    p = PAPER_PARAMS.as_array()
    terms, scale = compile_disturbance("paper")
    x = np.array([0.3, 1.0, 0.2, 10.0])
    _, d2_printed = lumped_disturbances(0.1, x, p, w2_inertia("printed", p), terms, scale)
    _, d2_physical = lumped_disturbances(0.1, x, p, w2_inertia("physical", p), terms, scale)
    assert d2_physical == pytest.approx(100.0 * d2_printed, rel=1e-14)


# -- the integrator --------------------------------------------------------------------------------


def _eq1_rk4_step(t, x, u, h, prm, w_of, d2_reading):
    """One classic RK4 step of eq. (1), plain Python."""
    def f(tt, xx):
        w1, w2 = w_of(tt, xx)
        qdd, thdd = eq1_accelerations(xx, u, w1, w2, prm, d2_reading)
        return np.array([xx[1], qdd, xx[3], thdd])

    k1 = f(t, x)
    k2 = f(t + h / 2, x + h / 2 * k1)
    k3 = f(t + h / 2, x + h / 2 * k2)
    k4 = f(t + h, x + h * k3)
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


@pytest.mark.parametrize("spec, w_of", CASES[:2], ids=["eq51", "other-kinds"])
def test_plant_step_is_rk4_of_eq1(spec, w_of):
    """plant_step over one control period with n sub-steps = n plain RK4 steps of eq. (1)."""
    rng = np.random.default_rng(7)
    terms, scale = compile_disturbance(spec)
    p = PAPER_PARAMS.as_array()
    for n_sub in (1, 3):
        for _ in range(50):
            x0 = rng.uniform([-1, -5, -1, -50], [1, 5, 1, 50])
            t, u, dt = rng.uniform(0, 10), rng.uniform(-50, 50), 1e-4
            x = x0.copy()
            plant_step(t, x, u, dt, n_sub, p, w2_inertia("printed", p), terms, scale)
            expected = x0
            for i in range(n_sub):
                expected = _eq1_rk4_step(t + i * dt / n_sub, expected, u, dt / n_sub, PAPER_PARAMS, w_of, "printed")
            # Rounding only: ~1e-16 of each increment, relative to the state's own size.
            np.testing.assert_allclose(x, expected, rtol=1e-13, atol=1e-13)


def test_rk4_order_of_accuracy():
    """Halving the step divides the error by 2⁴ = 16: the observed order log2(e(h)/e(h/2)) lies in
    [3.5, 4.5].

    Smooth case: the paper's disturbance (smooth in t and in the state), printed d2, a constant
    torque, 0.1 s from x(0) = [0.5, 0, 0, 0]. The physical d2 is not used here: its w2 = 0.1 θ̇
    becomes a growth rate of 200 1/s, and e^20 over the interval swamps the comparison. The
    band: the error is C h⁴ (1 + O(h λ)) with λ ≈ √(K/J) = 100 1/s the fastest mode, so at the
    steps used (h λ ≤ 0.4) the observed order is within a few hundredths of 4; a stage time or
    weight gotten wrong leaves a first- or second-order term, which shows as an order ≤ 3.1 at
    these steps (tried by hand: the time-only disturbance at t in every stage gives 3.1, 1.5,
    1.1, 1.0). The reference (h / 1024 of the coarsest) is more accurate than the finest step
    by a factor of ~10⁷, and the finest error (~4e-8) is far above round-off (~1e-13).
    """
    terms, scale = compile_disturbance("paper")
    p = PAPER_PARAMS.as_array()
    w2_in = w2_inertia("printed", p)
    t0, T, u = 0.37, 0.1, 3.0
    weights = np.array([1.0, 1e-2, 1.0, 1e-2])  # angles in rad, speeds in 100 rad/s

    def integrate(n_sub):
        x = np.array([0.5, 0.0, 0.0, 0.0])
        plant_step(t0, x, u, T, n_sub, p, w2_in, terms, scale)  # n_sub RK4 steps over T
        return x

    reference = integrate(25 * 1024)
    steps = [25, 50, 100, 200, 400]  # h = 4 ms … 0.25 ms
    errors = [np.linalg.norm((integrate(n) - reference) * weights) for n in steps]
    orders = [math.log2(errors[i] / errors[i + 1]) for i in range(len(errors) - 1)]
    assert all(3.5 <= o <= 4.5 for o in orders), orders
