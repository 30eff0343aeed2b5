"""State observers for output feedback: encoder angles → ``q̂, q̂̇, θ̂, θ̂̇`` and ``d̂1, d̂2``.

The paper's RESOs (8)–(9) need the measured velocities; a real joint measures only the two
angles (encoders). Per subsystem, on the *model-assisted* form of the RESOs — the known nominal
terms as a model input ``f``, the lumped disturbance ``d`` as an extended state — both observers
here use the same discrete model of ``z = [angle, rate, d]``::

    angle'' = f + d,   ḋ = 0 (ESO) or white noise (Kalman: a random walk),   y = angle + noise

link: ``z = [q, q̇, d1]``, ``f1 = −(K/I)(q − θ) − (MgL/I) sin q`` (x3 + g1 of (8) in the state
order ``[q, q̇, θ, θ̇]``); motor: ``z = [θ, θ̇, d2]``, ``f2 = u/J + (K/J)(q − θ)`` (u/J + g2 of (9)).
Over one control period ``f`` is held (the torque is, and the angles are read once per period),
so the model is discretised exactly by the zero-order hold, ``z⁺ = Φ z + Γ f`` with
``[Φ Γ] = expm([[A, B], [0, 0]]·dt)`` (for this chain ``Φ = [[1, dt, dt²/2], [0, 1, dt], [0, 0, 1]]``,
``Γ = [dt²/2, dt, 0]``).

Both are *current estimators* (filter form): at control step ``k`` the estimate is corrected
with the angle just read, ``ẑ_k = z⁻_k + L (y_k − z⁻_k[0])``, the controller uses ``ẑ_k``, then
the estimate is predicted over the period with the torque actually applied (reading note 16),
``z⁻_{k+1} = Φ ẑ_k + Γ f_k``. The prediction error ``e = z − z⁻`` then obeys
``e_{k+1} = Φ (I − L C) e_k`` (``C = [1, 0, 0]``) plus what the model does not contain.

* **ESO** (:func:`eso_gain`): the gain places all three eigenvalues of ``Φ (I − L C)`` at
  ``exp(−ω_o dt)``: the exact discrete image of the continuous-time ESO's triple pole at
  ``−ω_o`` (bandwidth parametrisation), by Ackermann's formula.
* **Kalman** (:func:`kalman_design`): the steady-state gain of the same model with a random walk
  on ``d`` of intensity ``q_d`` (``E[(d(t+τ) − d(t))²] = q_d τ``; its discrete covariance ``Q``
  by Van Loan's integral, in closed form) and measurement variance ``R = Δ²/12 + σ²`` (quantisation step ``Δ``,
  Gaussian noise ``σ``), from the discrete algebraic Riccati equation, solved by iterating the
  filter's own covariance recursion to its fixed point (:func:`kalman_design` says why).

The angles in ``f`` are the observers' own corrected estimates at the step (``model_input=
"estimated"``, default: filtered values; with raw readings a 13-bit motor encoder's count,
times ``K/J = 10⁴``, enters the motor model as a 7.7 rad/s² step) or the raw readings
(``"measured"``, the RESOs' choice: the error dynamics are then exactly the designed ones on a
noise-free linear plant). In the RBCFC's closed loop the two differ by a few per cent.

The compiled kernels (:func:`fjm_observer_correct`, :func:`fjm_observer_predict`) run on a
float64 state block ``[q̂, q̂̇, d̂1, θ̂, θ̂̇, d̂2]`` (the RBCFC's state field ``s.obs``) and a constants
block from :func:`fjm_observer_constants` (the RBCFC's constants field ``c.obs``,
:mod:`fjm_agents.controllers.records`); gains are computed once in Python. On its first step the observer
starts at the first reading, zero rates and zero disturbances (reading note 8).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.linalg import expm

from fjm_gym._jit import njit, njit_inline

__all__ = [
    "OBSERVERS", "MODEL_INPUTS", "DEFAULT_BANDWIDTH", "DEFAULT_INTENSITY", "observer_constants",
    "env_measurement_variance", "KalmanDesign", "chain_matrices", "eso_gain", "random_walk_covariance",
    "kalman_design", "error_matrix", "fjm_observer_constants", "chain_correct", "chain_predict",
    "fjm_observer_correct", "fjm_observer_predict", "OBS_STATE_SIZE", "OBS_C_SIZE", "RICCATI_MAX_STEPS",
]

#: Names of the observers (``RBCFC(observer=...)``).
OBSERVERS = ("eso", "kalman")
#: Which angles the model input ``f`` uses (module docstring).
MODEL_INPUTS = ("estimated", "measured")

#: Layout of one subsystem's constants: Φ (3×3, row-major), Γ (3), L (3).
_M_PHI, _M_GAMMA, _M_L, M_SIZE = 0, 9, 12, 15
#: Layout of the FJM observer's constants: link block, motor block, nominal-model constants.
OC_LINK, OC_MOTOR = 0, M_SIZE
OC_K_OVER_I, OC_MGL_OVER_I, OC_K_OVER_J, OC_INV_J, OC_MEASURED = range(2 * M_SIZE, 2 * M_SIZE + 5)
OBS_C_SIZE = 2 * M_SIZE + 5
#: Layout of the observer's state block: ``[q̂, q̂̇, d̂1, θ̂, θ̂̇, d̂2]``.
OBS_STATE_SIZE = 6


def _positive(name: str, value: Any) -> float:
    ok = not isinstance(value, bool) and isinstance(value, (int, float, np.integer, np.floating))
    if not ok or not math.isfinite(value) or value <= 0:
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return float(value)


def _nonnegative(name: str, value: Any) -> float:
    ok = not isinstance(value, bool) and isinstance(value, (int, float, np.integer, np.floating))
    if not ok or not math.isfinite(value) or value < 0:
        raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
    return float(value)


def _chain_a(order: int = 3) -> np.ndarray:
    """Continuous ``A`` of a chain of integrators with its extended state last: for ``[angle,
    rate, d]`` (``order`` 3) angle' = rate, rate' = f + d, d' = 0; for ``order`` n each state is the
    next one's integral and the last, ``d``, is held."""
    a = np.zeros((order, order))
    for i in range(order - 1):
        a[i, i + 1] = 1.0
    return a


def _output_row(order: int = 3) -> np.ndarray:
    """``C``: the first state is measured."""
    c = np.zeros((1, order))
    c[0, 0] = 1.0
    return c


_C = _output_row(3)


def chain_matrices(dt: float, order: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold ``Φ (n×n)``, ``Γ (n,)`` of the chain (``order`` n states, the extended one
    last) with ``f`` held over ``dt``; ``f`` enters the state before the extended one (the rate of
    ``[angle, rate, d]``).

    :param dt: control period (s), > 0.
    :param order: states of the chain, ≥ 2 (3: the subsystems' ``[angle, rate, d]``).
    """
    dt = _positive("dt", dt)
    m = np.zeros((order + 1, order + 1))
    m[:order, :order] = _chain_a(order)
    m[order - 2, order] = 1.0  # f enters the rate
    e = expm(m * dt)
    return e[:order, :order], e[:order, order]


def error_matrix(dt: float, gain: np.ndarray) -> np.ndarray:
    """``Φ (I − L C)``: one period of the prediction error of a current estimator with gain ``L``."""
    phi, _ = chain_matrices(dt)
    return phi @ (np.eye(3) - np.outer(np.asarray(gain, dtype=float), _C[0]))


def eso_gain(dt: float, bandwidth: float, order: int = 3) -> np.ndarray:
    """Current-estimator gain ``L (n,)`` placing the eigenvalues of ``Φ (I − L C)`` all at
    ``λ = exp(−ω_o dt)`` (the discrete image of the continuous n-fold pole at ``−ω_o``: the
    bandwidth parametrisation of an extended state observer) for the chain of ``order`` n states
    (:func:`chain_matrices`).

    Ackermann's formula for the predictor gain ``L_p = Φ L`` (eigenvalues of ``Φ − L_p C``):
    ``L_p = (Φ − λI)ⁿ O⁻¹ eₙ`` with the observability matrix ``O = [C; CΦ; …; CΦⁿ⁻¹]``.

    :param dt: control period (s), > 0.
    :param bandwidth: ω_o (rad/s), > 0.
    :param order: states of the chain (3: the subsystems' ``[angle, rate, d]``).
    """
    omega = _positive("bandwidth", bandwidth)
    phi, _ = chain_matrices(dt, order)
    lam = math.exp(-omega * dt)
    c = _output_row(order)
    rows = [c]
    for _ in range(order - 1):
        rows.append(rows[-1] @ phi)
    obs = np.vstack(rows)
    shifted = phi - lam * np.eye(order)
    power = shifted
    for _ in range(order - 1):
        power = power @ shifted
    last = np.zeros(order)
    last[-1] = 1.0
    lp = power @ np.linalg.solve(obs, last)
    return np.linalg.solve(phi, lp)


def random_walk_covariance(dt: float, intensity: float) -> np.ndarray:
    """Discrete process-noise covariance ``Q = ∫₀^dt e^{Aτ} G q_d Gᵀ e^{Aᵀτ} dτ`` of a random walk
    on ``d`` (``G = e3``): for this chain ``e^{Aτ} G = [τ²/2, τ, 1]``, so (what Van Loan's method
    gives, in closed form)

    ``Q = q_d [[dt⁵/20, dt⁴/8, dt³/6], [dt⁴/8, dt³/3, dt²/2], [dt³/6, dt²/2, dt]]``.

    Written out rather than by ``expm``: a matrix exponential's last bits depend on the BLAS
    kernels of the machine, and the Kalman filter's closed loop on quantised angles turns such
    differences into different results (:func:`kalman_design`).

    :param dt: control period (s), > 0.
    :param intensity: ``q_d`` ((unit of d)²/s), >= 0.
    """
    t = _positive("dt", dt)
    q = _nonnegative("intensity", intensity)
    return q * np.array([[t**5 / 20, t**4 / 8, t**3 / 6], [t**4 / 8, t**3 / 3, t**2 / 2], [t**3 / 6, t**2 / 2, t]])


@dataclass(frozen=True)
class KalmanDesign:
    """A steady-state Kalman filter of the chain.

    :param gain: the current-estimator gain ``L = P⁻Cᵀ (C P⁻ Cᵀ + R)⁻¹`` (3,).
    :param prior: ``P⁻``, the steady prediction-error covariance (solution of the DARE).
    :param posterior: ``P⁺ = (I − L C) P⁻``, the covariance of the corrected estimate's error.
    :param process: ``Q``, the discrete process-noise covariance.
    :param measurement: ``R``.
    """

    gain: np.ndarray
    prior: np.ndarray
    posterior: np.ndarray
    process: np.ndarray
    measurement: float


#: At most this many steps of the covariance recursion in :func:`kalman_design` (about 0.5 s).
RICCATI_MAX_STEPS = 10_000_000


@njit
def _riccati_fixed_point(phi, q, r, max_steps, prior):
    """Iterate the filter's covariance recursion ``P⁻ ← Φ (P⁻ − P⁻Cᵀ C P⁻ / (C P⁻ Cᵀ + R)) Φᵀ + Q``
    (``C = e1``) from ``P⁻ = Q`` until no entry changes by more than 2⁻⁵⁰ of itself in a step;
    writes the last ``P⁻`` into ``prior`` and returns the number of steps taken (−1: not within
    ``max_steps``). A step's change is the Riccati equation's residual, so it is then at rounding
    level; the distance to the exact solution is about that divided by ``1 − ρ²`` (``ρ`` the
    spectral radius of ``Φ (I − L C)``; about 1e-12 for the encoder designs, which settle in a few
    thousand steps). Plain scalar arithmetic in a fixed order (no BLAS, no fused multiply-add), so
    every IEEE-754 machine takes the same steps to the same bits."""
    for i in range(3):
        for j in range(3):
            prior[i, j] = q[i, j]
    post = np.empty((3, 3))
    half = np.empty((3, 3))
    for step in range(1, max_steps + 1):
        s = prior[0, 0] + r
        for i in range(3):
            for j in range(3):
                post[i, j] = prior[i, j] - prior[i, 0] * prior[0, j] / s
        for i in range(3):
            for j in range(3):
                acc = 0.0
                for k in range(3):
                    acc += phi[i, k] * post[k, j]
                half[i, j] = acc
        settled = True
        for i in range(3):
            for j in range(i, 3):
                acc = 0.0
                for k in range(3):
                    acc += half[i, k] * phi[j, k]
                value = acc + q[i, j]
                if abs(value - prior[i, j]) > abs(value) * 2.0**-50:
                    settled = False
                prior[i, j] = value
                prior[j, i] = value  # the recursion keeps P⁻ symmetric: the upper triangle, mirrored
        if settled:
            return step
    return -1


def kalman_design(dt: float, intensity: float, measurement_variance: float) -> KalmanDesign:
    """The steady-state Kalman filter of ``[angle, rate, d]`` with a random walk on ``d``.

    ``P⁻`` solves the discrete algebraic Riccati equation; it is found by running the filter's own
    covariance recursion from ``P⁻ = Q`` until it stops changing (``_riccati_fixed_point``).
    Not by :func:`scipy.linalg.solve_discrete_are`: with a 10 kHz period and encoder-sized ``R``
    the equation is badly scaled (``Q``'s entries span 5·10⁻²²·q_d to 10⁻⁴·q_d), and that solver's
    answer then depends on the machine's BLAS kernels in the 8th digit (2.3e-8 of the gain between
    OpenBLAS's Haswell and Sandybridge kernels on one machine), which the closed loop on quantised
    angles turns into RMS torques up to tens of per cent apart. The recursion's fixed point is the
    same to the bit on every machine and satisfies the equation to rounding.

    :param dt: control period (s), > 0.
    :param intensity: random-walk intensity ``q_d`` of ``d`` ((rad/s²)²/s), > 0.
    :param measurement_variance: ``R`` (rad²), > 0 (``Δ²/12 + σ²``,
        :func:`fjm_gym.sensors.measurement_variance`).
    :raises ValueError: a bad argument, or a filter so slow that the recursion has not settled
        within :data:`RICCATI_MAX_STEPS` steps.
    """
    q = random_walk_covariance(dt, _positive("intensity", intensity))
    r = _positive("measurement_variance", measurement_variance)
    phi, _ = chain_matrices(dt)
    prior = np.empty((3, 3))
    if _riccati_fixed_point(phi, q, r, RICCATI_MAX_STEPS, prior) < 0:
        raise ValueError(f"the Kalman filter's covariance did not settle within {RICCATI_MAX_STEPS} steps "
                         f"(intensity={intensity!r}, measurement_variance={measurement_variance!r}, dt={dt!r}): "
                         "raise the intensity or the period")
    gain = prior[:, 0] / (prior[0, 0] + r)
    posterior = prior - np.outer(gain, prior[0])  # (I − L C) P⁻, entry by entry
    return KalmanDesign(gain=gain, prior=prior, posterior=0.5 * (posterior + posterior.T), process=q, measurement=r)


def _block(dt: float, gain: np.ndarray) -> np.ndarray:
    phi, gamma = chain_matrices(dt)
    return np.concatenate([phi.ravel(), gamma, np.asarray(gain, dtype=float)])


def fjm_observer_constants(nominal: Any, dt: float, link_gain: np.ndarray, motor_gain: np.ndarray,
                           model_input: str = "estimated") -> np.ndarray:
    """The constants block (:data:`OBS_C_SIZE`) of the two subsystem observers for the kernels.

    :param nominal: nominal model (:class:`fjm_gym.params.FJMParams`): ``K, I, J, M, g, L``.
    :param dt: control period (s).
    :param link_gain: current-estimator gain of the link observer (from :func:`eso_gain` or
        :func:`kalman_design`).
    :param motor_gain: the motor observer's.
    :param model_input: ``"estimated"`` or ``"measured"`` (module docstring).
    """
    if model_input not in MODEL_INPUTS:
        raise ValueError(f"model_input must be one of {MODEL_INPUTS}, got {model_input!r}")
    c = np.zeros(OBS_C_SIZE)
    c[OC_LINK:OC_LINK + M_SIZE] = _block(dt, link_gain)
    c[OC_MOTOR:OC_MOTOR + M_SIZE] = _block(dt, motor_gain)
    p = nominal
    c[OC_K_OVER_I] = p.K / p.I
    c[OC_MGL_OVER_I] = p.M * p.g * p.L / p.I
    c[OC_K_OVER_J] = p.K / p.J
    c[OC_INV_J] = 1.0 / p.J
    c[OC_MEASURED] = 1.0 if model_input == "measured" else 0.0
    return c


def _pair(name: str, value: Any) -> tuple[float, float]:
    """``value`` as (link, motor): one number for both or two numbers, each finite and > 0."""
    items = tuple(value) if isinstance(value, (tuple, list, np.ndarray)) else (value, value)
    if len(items) != 2:
        raise ValueError(f"{name} must be a number or (link, motor), got {value!r}")
    return _positive(f"{name}[0] (link)", items[0]), _positive(f"{name}[1] (motor)", items[1])


#: Defaults of the RBCFC's observer options (:func:`observer_constants`), (link, motor), chosen on
#: the training distribution (``fjm_agents.common.heldout.TRAIN_ENV``, seeds 1–4, 10 s, 17/13-bit
#: encoders) by one rule: the largest value of a grid whose RMS torque after 2.4 s stays within
#: the 2 N·m goal (the torque noise grows with the link observer's bandwidth, the tracking error
#: falls with it; the motor side hardly matters). ESO grid 300, 320, 350, 380, 600 rad/s (motor
#: 200); Kalman grid 10, 12, 15, 20, 30 (rad/s²)²/s (motor 100). ``python -m
#: fjm_agents.commands.encoder_report`` shows the grid, table (c) (docs/hardware.md, "Encoders and observers").
DEFAULT_BANDWIDTH = (350.0, 200.0)
DEFAULT_INTENSITY = (12.0, 100.0)


def observer_constants(observer: str, nominal: Any, dt: float, *, bandwidth: Any = DEFAULT_BANDWIDTH,
                       intensity: Any = DEFAULT_INTENSITY, measurement_variance: Any = None,
                       model_input: str = "estimated") -> np.ndarray:
    """The constants block of the link and motor observers from a controller's options.

    :param observer: ``"eso"`` or ``"kalman"``.
    :param nominal: nominal model.
    :param dt: control period (s).
    :param bandwidth: ESO bandwidth ω_o (rad/s): one number or (link, motor).
    :param intensity: Kalman random-walk intensity ``q_d`` of d1 and d2 ((rad/s²)²/s): one number
        or (link, motor).
    :param measurement_variance: Kalman ``R`` (rad²) of the link and motor angle readings: one
        number or (link, motor); required for ``"kalman"``.
    :param model_input: ``"estimated"`` or ``"measured"`` (module docstring).
    """
    if model_input not in MODEL_INPUTS:
        raise ValueError(f"observer_input must be one of {MODEL_INPUTS}, got {model_input!r}")
    if observer == "eso":
        w1, w2 = _pair("observer_bandwidth", bandwidth)
        gains = eso_gain(dt, w1), eso_gain(dt, w2)
    elif observer == "kalman":
        q1, q2 = _pair("observer_intensity", intensity)
        if measurement_variance is None:
            raise ValueError("measurement_variance (rad², link and motor) is needed by the Kalman observer: give it, "
                             "or build the controller from an env with encoder quantisation or angle noise")
        r1, r2 = _pair("measurement_variance", measurement_variance)
        gains = kalman_design(dt, q1, r1).gain, kalman_design(dt, q2, r2).gain
    else:
        raise ValueError(f"observer must be None or one of {OBSERVERS}, got {observer!r}")
    return fjm_observer_constants(nominal, dt, gains[0], gains[1], model_input)


def env_measurement_variance(env: Any) -> tuple[float, float] | None:
    """``(R_link, R_motor)`` (rad²) of an FJM env's angle readings, ``Δ²/12 + σ²``
    (:func:`fjm_gym.sensors.measurement_variance`); None without an env."""
    from fjm_gym.sensors import measurement_variance

    cfg = getattr(getattr(env, "unwrapped", env), "config", None)
    if cfg is None:
        return None
    r = (measurement_variance(cfg.link_encoder_counts, float(cfg.noise_std[0])),
         measurement_variance(cfg.motor_encoder_counts, float(cfg.noise_std[2])))
    if min(r) == 0.0:
        raise ValueError("observer='kalman' needs a measurement variance, but this env's angle readings are exact "
                         "(no encoder quantisation and no noise): give measurement_variance=(link, motor) in rad², "
                         "or use observer='eso'")
    return r


# -- compiled kernels ----------------------------------------------------------------------------

@njit_inline
def chain_correct(z, m, y):
    """Correct ``z = [angle, rate, d]`` (in place) with the reading ``y``: ``z += L (y − z[0])``."""
    innovation = y - z[0]
    z[0] += m[_M_L] * innovation
    z[1] += m[_M_L + 1] * innovation
    z[2] += m[_M_L + 2] * innovation


@njit_inline
def chain_predict(z, m, f):
    """Advance ``z`` (in place) over one period with the model input ``f`` held: ``z = Φ z + Γ f``."""
    z0, z1, z2 = z[0], z[1], z[2]
    for r in range(3):
        z[r] = m[3 * r] * z0 + m[3 * r + 1] * z1 + m[3 * r + 2] * z2 + m[_M_GAMMA + r] * f


@njit_inline
def fjm_observer_correct(z, c, fresh, q_meas, theta_meas):
    """Correct both observers with the encoder angles (``z`` the 6-entry state block, in place).

    On the first step (``fresh``) the estimate starts at the readings, zero rates and zero
    disturbances, so the first innovation is zero.
    """
    if fresh:
        z[0], z[1], z[2] = q_meas, 0.0, 0.0
        z[3], z[4], z[5] = theta_meas, 0.0, 0.0
    chain_correct(z[0:3], c[OC_LINK:OC_LINK + 15], q_meas)
    chain_correct(z[3:6], c[OC_MOTOR:OC_MOTOR + 15], theta_meas)


@njit_inline
def fjm_observer_predict(z, c, u, q_meas, theta_meas):
    """Predict both observers over the period with the applied torque ``u`` held (in place)."""
    if c[OC_MEASURED] == 1.0:
        q, th = q_meas, theta_meas
    else:
        q, th = z[0], z[3]
    f1 = -c[OC_K_OVER_I] * (q - th) - c[OC_MGL_OVER_I] * math.sin(q)
    f2 = u * c[OC_INV_J] + c[OC_K_OVER_J] * (q - th)
    chain_predict(z[0:3], c[OC_LINK:OC_LINK + 15], f1)
    chain_predict(z[3:6], c[OC_MOTOR:OC_MOTOR + 15], f2)
