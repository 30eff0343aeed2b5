"""The plant of FJM-v0 as numpy functions, for model-based work (MPC, LQR, system identification).

Eq. (1)/(2) of the paper with the state ``x = [q, q̇, θ, θ̇]`` (rad, rad/s) and the motor torque
``u`` (N·m):

``q̇' = (w1 − K (q − θ) − M g L sin q)/I``,   ``θ̇' = (u + K (q − θ))/J + d2``,

with ``d1 = w1/I`` and ``d2`` the lumped disturbances of eq. (3) (rad/s²).

* :func:`f` — ``ẋ`` for given lumped disturbances ``d = (d1, d2)`` and parameters;
  :func:`linearize` — its Jacobians ``(A, B)``.
* :func:`f_env`, :func:`lumped_disturbances` and :func:`linearize_env` — the same with an env's
  own parameters and disturbance spec (time terms and state-dependent terms), i.e. the model the
  env integrates in its current episode.

Everything is vectorised over leading axes (numpy broadcasting) and calls no compiled kernel: the
arithmetic is the plant kernel's own Python source (:func:`fjm_gym.dynamics.accelerations` run on
numpy arrays) and the transcendental functions are the C library's (Python's :mod:`math`, which
the compiled kernels call too; numpy's own vectorised ``tanh`` differs from it in the last bit on
some CPUs). So :func:`f_env` equals :func:`fjm_gym.dynamics.derivative` bit for bit.
"""

from __future__ import annotations

import math
from typing import Any, Callable

import numpy as np

from fjm_gym.disturbances import KIND_CONSTANT, KIND_COS_VELOCITY, KIND_COULOMB, KIND_SINE, KIND_STEP, KIND_VELOCITY
from fjm_gym.dynamics import P_G, P_I, P_J, P_K, P_L, P_M, accelerations, lumped_from_numerators
from fjm_gym.params import FJMParams

__all__ = ["f", "linearize", "f_env", "lumped_disturbances", "linearize_env"]

# The kernels' Python functions: plain arithmetic that runs on numpy arrays as it is.
_accelerations = getattr(accelerations, "py_func", accelerations)
_lumped_from_numerators = getattr(lumped_from_numerators, "py_func", lumped_from_numerators)


# -- inputs ------------------------------------------------------------------------------------------


def _real(value: Any, name: str, what: str) -> np.ndarray:
    """``value`` as a float64 array of finite real numbers, or ``TypeError`` / ``ValueError`` naming ``name``."""
    if value is None or isinstance(value, (str, bytes)):
        raise TypeError(f"{name} must be {what}, got {value!r}")
    try:
        arr = np.asarray(value)
    except Exception as exc:  # e.g. a ragged list
        raise TypeError(f"{name} must be {what}, got {value!r} ({exc})") from None
    if arr.dtype.kind not in "fiu":  # bools, complex numbers, strings, objects (ints beyond int64)
        raise TypeError(f"{name} must be {what} of real numbers, got {value!r} (dtype {arr.dtype})")
    arr = arr.astype(np.float64, copy=False)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return arr


def _state(x: Any) -> np.ndarray:
    arr = _real(x, "x", "an array of shape (..., 4)")
    if arr.ndim == 0 or arr.shape[-1] != 4:
        raise ValueError(f"x must have shape (..., 4): [q, q̇, θ, θ̇] (rad, rad/s) along the last axis, "
                         f"got shape {arr.shape}")
    return arr


def _torque(u: Any, x: np.ndarray) -> np.ndarray:
    """``u`` of shape ``(...)``, or ``(..., 1)`` with as many axes as ``x`` (a column beside the states)."""
    arr = _real(u, "u", "a number or an array of shape (...) or (..., 1) (N·m)")
    if arr.ndim == x.ndim and arr.ndim > 0 and arr.shape[-1] == 1:
        arr = arr[..., 0]
    return arr


def _disturbances(d: Any) -> np.ndarray | None:
    if d is None:
        return None
    arr = _real(d, "d", "None or an array of shape (..., 2)")
    if arr.ndim == 0 or arr.shape[-1] != 2:
        raise ValueError(f"d must be None or have shape (..., 2): [d1, d2] (rad/s²) along the last axis, "
                         f"got shape {arr.shape}")
    return arr


def _batch_shape(**shapes: tuple) -> tuple:
    try:
        return np.broadcast_shapes(*shapes.values())
    except ValueError:
        listed = ", ".join(f"{name} {shape}" for name, shape in shapes.items())
        raise ValueError(f"the leading shapes of the arguments do not broadcast: {listed}") from None


def _kernel_inputs(env: Any) -> dict[str, Any]:
    """The current episode's parameters and disturbance tables of an FJM-v0 env (or a wrapper of one)."""
    base = getattr(env, "unwrapped", env)
    if not hasattr(base, "kernel_inputs"):
        raise TypeError(f"env must be an FJM-v0 environment (FJMEnv or gym.make('fjm_gym:FJM-v0')), "
                        f"got {type(base).__name__}")
    return base.kernel_inputs()


def _libm(fn: Callable[[float], float], a: np.ndarray) -> np.ndarray:
    """``fn`` (``math.sin``, ...) element by element: the C library's function, as the kernels call it."""
    a = np.asarray(a, dtype=np.float64)
    if a.ndim == 0:
        return np.float64(fn(float(a)))
    return np.fromiter(map(fn, a.ravel().tolist()), np.float64, a.size).reshape(a.shape)


# -- the disturbance table, as disturbance_time_sums and disturbance_state_part evaluate it ---------


def _time_part(t: np.ndarray, terms: np.ndarray, scale: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`fjm_gym.disturbances.disturbance_time_part` of the table ``terms`` at the times ``t``."""
    w1 = np.zeros(t.shape)
    w2 = np.zeros(t.shape)
    for row in terms:
        kind = int(row[1])
        if kind == KIND_CONSTANT:
            w = row[2]
        elif kind == KIND_SINE:
            w = row[2] * _libm(math.sin, row[3] * t + row[4])
        elif kind == KIND_STEP:
            w = np.where(t >= row[3], row[2], 0.0)
        else:
            continue
        if row[0] == 0.0:
            w1 = w1 + w
        else:
            w2 = w2 + w
    return w1 * scale, w2 * scale


def _state_part(qd: np.ndarray, thd: np.ndarray, terms: np.ndarray, scale: float,
                slope: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """:func:`fjm_gym.disturbances.disturbance_state_part` at the velocities ``q̇`` (w1) and ``θ̇``
    (w2); ``slope``: its derivatives ``∂w1/∂q̇`` and ``∂w2/∂θ̇`` instead."""
    w1 = np.zeros(qd.shape)
    w2 = np.zeros(thd.shape)
    for row in terms:
        kind = int(row[1])
        if kind <= KIND_STEP:
            continue
        channel = row[0]
        v = qd if channel == 0.0 else thd
        a = row[2]
        if kind == KIND_VELOCITY:
            w = a * v if not slope else np.full(v.shape, a)
        elif kind == KIND_COULOMB:
            th = _libm(math.tanh, v / row[3])
            w = -a * th if not slope else -a * (1.0 - th * th) / row[3]
        elif kind == KIND_COS_VELOCITY:
            w = a * _libm(math.cos, v) if not slope else -a * np.sin(v)
        else:  # a kind this module does not know: refuse rather than leave a term out
            raise ValueError(f"unknown disturbance kind {kind} in the env's disturbance table")
        if channel == 0.0:
            w1 = w1 + w
        else:
            w2 = w2 + w
    return w1 * scale, w2 * scale


# -- the model with given disturbances ---------------------------------------------------------------


def _derivative(x: np.ndarray, u: np.ndarray, w1: Any, w2: Any, p: np.ndarray, w2_in: float,
                shape: tuple) -> np.ndarray:
    """ẋ as :func:`fjm_gym.dynamics.derivative` computes it from the link torque ``w1`` and the
    motor's ``w2`` (divided by ``w2_in``)."""
    q, th = x[..., 0], x[..., 2]
    qdd, thdd = _accelerations(q, _libm(math.sin, q), th, u, w1, w2, p, w2_in)
    out = np.empty(shape + (4,))
    out[..., 0] = x[..., 1]
    out[..., 1] = qdd
    out[..., 2] = x[..., 3]
    out[..., 3] = thdd
    return out


def f(x: Any, u: Any = 0.0, d: Any = None, params: FJMParams | dict | None = None) -> np.ndarray:
    """The time derivative ``ẋ`` of model (2) (eq. (1) divided through):

    ``ẋ = [q̇, (I·d1 − K (q − θ) − M g L sin q)/I, θ̇, (u + K (q − θ))/J + d2]``.

    Vectorised: the leading axes of ``x``, ``u`` and ``d`` broadcast like numpy's.

    :param x: the state ``[q, q̇, θ, θ̇]`` (rad, rad/s), shape ``(..., 4)``.
    :param u: the motor torque (N·m), shape ``(...)``, or ``(..., 1)`` with as many axes as ``x``.
        For FJM-v0's normalised action ``a``, ``u = a · env.unwrapped.u_max``.
    :param d: the lumped disturbances ``[d1, d2]`` of eq. (3) (rad/s²), shape ``(..., 2)``;
        None: zero. An env's values at time ``t`` and state ``x``: :func:`lumped_disturbances`.
    :param params: the plant's :class:`~fjm_gym.params.FJMParams` (or a dict of its fields);
        None: the paper's (:data:`fjm_gym.params.PAPER_PARAMS`).
    :returns: ``ẋ``, float64 of shape ``(..., 4)``.
    :raises TypeError: if an argument is not real numbers (a bool, a string, None for ``x``).
    :raises ValueError: if an argument is not finite, has the wrong last axis, or the shapes do
        not broadcast.

    The operations are those of the compiled :func:`fjm_gym.dynamics.derivative`, in the same
    order: the kernel divides the link's torque ``w1`` together with the other link terms by
    ``I``, so ``d1`` enters as ``w1 = d1·I``, and it adds ``d2`` to ``θ̈`` as it is. ``f`` then
    equals the kernel bit for bit for a disturbance of link torque ``d1·I`` and lumped ``d2``;
    with an env's ``d1`` (a quotient ``w1/I``), ``d1·I`` may differ from the env's ``w1`` in
    the last bit: :func:`f_env` takes the env's torques as they are and is bit for bit.
    """
    x = _state(x)
    u = _torque(u, x)
    d = _disturbances(d)
    p = FJMParams.coerce(params, "params").as_array()
    if d is None:
        shape = _batch_shape(x=x.shape[:-1], u=u.shape)
        return _derivative(x, u, 0.0, 0.0, p, 1.0, shape)
    shape = _batch_shape(x=x.shape[:-1], u=u.shape, d=d.shape[:-1])
    return _derivative(x, u, d[..., 0] * p[P_I], d[..., 1], p, 1.0, shape)  # d2 / 1.0 is d2 exactly


def _jacobians(x: np.ndarray, shape: tuple, p: np.ndarray, dw1: Any = 0.0, dw2: Any = 0.0,
               w2_in: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """``(A, B)`` at the states ``x`` (batch shape ``shape``); ``dw1 = ∂w1/∂q̇``, ``dw2 = ∂w2/∂θ̇``."""
    M, g, L, K, I, J = (p[i] for i in (P_M, P_G, P_L, P_K, P_I, P_J))
    q = np.broadcast_to(x[..., 0], shape)
    A = np.zeros(shape + (4, 4))
    A[..., 0, 1] = 1.0
    A[..., 1, 0] = -(K + M * g * L * np.cos(q)) / I
    A[..., 1, 1] = np.broadcast_to(dw1, shape) / I
    A[..., 1, 2] = K / I
    A[..., 2, 3] = 1.0
    A[..., 3, 0] = K / J
    A[..., 3, 2] = -K / J
    A[..., 3, 3] = np.broadcast_to(dw2, shape) / w2_in
    B = np.zeros(shape + (4, 1))
    B[..., 3, 0] = 1.0 / J
    return A, B


def linearize(x: Any, u: Any = 0.0, d: Any = None,
              params: FJMParams | dict | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The analytic Jacobians ``A = ∂f/∂x`` and ``B = ∂f/∂u`` of :func:`f` at ``(x, u, d)``:

    ``A = [[0, 1, 0, 0], [−(K + M g L cos q)/I, 0, K/I, 0], [0, 0, 0, 1], [K/J, 0, −K/J, 0]]``,
    ``B = [0, 0, 0, 1/J]ᵀ``.

    With ``d`` given as an input, ``f`` is affine in ``u`` and ``d``: they do not change ``A`` and
    ``B`` (they are checked as :func:`f` checks them), and only ``q`` of ``x`` enters ``A``. At the
    origin the eigenvalues of ``A`` are two undamped pairs ``±iω``, the faster one
    :meth:`FJMParams.fastest_mode`. With an env's disturbances, whose velocity terms add damping
    (or feed energy), use :func:`linearize_env`.

    :param x: the state ``[q, q̇, θ, θ̇]``, shape ``(4,)`` or ``(..., 4)`` (one point per leading index).
    :param u: the torque (N·m), as in :func:`f`.
    :param d: the lumped disturbances ``[d1, d2]`` (rad/s²), as in :func:`f`.
    :param params: :class:`~fjm_gym.params.FJMParams`, a dict of its fields, or None (the paper's).
    :returns: ``(A, B)``, float64 of shapes ``(..., 4, 4)`` and ``(..., 4, 1)``: ``(4, 4)`` and
        ``(4, 1)`` for one point. ``ẋ ≈ f(x₀, u₀, d) + A (x − x₀) + B (u − u₀)``.
    """
    x = _state(x)
    u = _torque(u, x)
    d = _disturbances(d)
    p = FJMParams.coerce(params, "params").as_array()
    shapes = {"x": x.shape[:-1], "u": u.shape} if d is None else {"x": x.shape[:-1], "u": u.shape, "d": d.shape[:-1]}
    return _jacobians(x, _batch_shape(**shapes), p)


# -- the model of an env's episode ---------------------------------------------------------------------


def lumped_disturbances(env: Any, t: Any, x: Any) -> np.ndarray:
    """The true lumped disturbances ``[d1, d2]`` (rad/s²) of an env's current episode at time ``t``
    and state ``x``: its disturbance spec's time terms at ``t`` and velocity terms at ``x``, divided
    as its ``d2_reading`` says (``d1 = w1/I``, ``d2 = w2/I`` or ``w2/J``). Equal bit for bit to
    the compiled :func:`fjm_gym.dynamics.lumped_disturbances` and to ``info["d1"], info["d2"]``
    after a step to ``t``.

    :param env: an FJM-v0 env (:class:`~fjm_gym.env.FJMEnv`) or a wrapper of one (``gym.make``'s);
        its current episode's true parameters and disturbance (a scenario that randomises them
        draws new ones at each reset).
    :param t: time (s), shape ``(...)``.
    :param x: the state ``[q, q̇, θ, θ̇]``, shape ``(..., 4)``.
    :returns: float64 of shape ``(..., 2)``.
    """
    k = _kernel_inputs(env)
    t = _real(t, "t", "a number or an array of times (s)")
    x = _state(x)
    shape = _batch_shape(t=t.shape, x=x.shape[:-1])
    a1, a2 = _time_part(t, k["dist_terms"], k["dist_scale"])
    b1, b2 = _state_part(x[..., 1], x[..., 3], k["dist_terms"], k["dist_scale"])
    d1, d2 = _lumped_from_numerators(a1 + b1, a2 + b2, k["p"][P_I], k["w2_in"])
    out = np.empty(shape + (2,))
    out[..., 0] = d1
    out[..., 1] = d2
    return out


def f_env(env: Any, t: Any, x: Any, u: Any = 0.0) -> np.ndarray:
    """``ẋ`` of an env's plant in its current episode, at time ``t``: :func:`f` with the env's
    true parameters and its disturbance spec (time and velocity terms) instead of a given ``d``.
    Equal bit for bit to the compiled :func:`fjm_gym.dynamics.derivative` with the env's
    :meth:`~fjm_gym.env.FJMEnv.kernel_inputs`, which the env's RK4 steps evaluate.

    :param env: an FJM-v0 env or a wrapper of one (as :func:`lumped_disturbances`).
    :param t: time (s), shape ``(...)``.
    :param x: the state ``[q, q̇, θ, θ̇]``, shape ``(..., 4)``.
    :param u: the torque (N·m) the plant receives, as in :func:`f` (``action · u_max``; with a
        torque lag or slew limit, the actuator's output, which is not part of ``x``).
    :returns: float64 of shape ``(..., 4)``.
    """
    k = _kernel_inputs(env)
    t = _real(t, "t", "a number or an array of times (s)")
    x = _state(x)
    u = _torque(u, x)
    shape = _batch_shape(t=t.shape, x=x.shape[:-1], u=u.shape)
    a1, a2 = _time_part(t, k["dist_terms"], k["dist_scale"])
    b1, b2 = _state_part(x[..., 1], x[..., 3], k["dist_terms"], k["dist_scale"])
    return _derivative(x, u, a1 + b1, a2 + b2, k["p"], k["w2_in"], shape)


def linearize_env(env: Any, x: Any, u: Any = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """The analytic Jacobians ``(A, B)`` of :func:`f_env` at ``(x, u)``: :func:`linearize` with the
    env's true parameters plus the Jacobian of its disturbance's velocity terms,
    ``A[1, 1] = (∂w1/∂q̇)/I`` and ``A[3, 3] = (∂w2/∂θ̇)/w2_inertia`` (eq. (51)'s ``w2 = 0.1 θ̇``
    gives ``+0.1/I = 2`` 1/s: it feeds energy into the motor). This is the model the env
    integrates. The time terms of the disturbance are additive, so ``A`` and ``B`` do not depend
    on the time; the affine term at time ``t`` is ``f_env(env, t, x, u)``.

    :param env: an FJM-v0 env or a wrapper of one (as :func:`lumped_disturbances`).
    :param x: the state ``[q, q̇, θ, θ̇]``, shape ``(4,)`` or ``(..., 4)``.
    :param u: the torque (N·m), as in :func:`f` (it does not change ``A`` and ``B``). ``B`` is per
        N·m: for the normalised action, ``B · env.unwrapped.u_max``.
    :returns: ``(A, B)`` as :func:`linearize`.
    """
    k = _kernel_inputs(env)
    x = _state(x)
    u = _torque(u, x)
    shape = _batch_shape(x=x.shape[:-1], u=u.shape)
    dw1, dw2 = _state_part(x[..., 1], x[..., 3], k["dist_terms"], k["dist_scale"], slope=True)
    return _jacobians(x, shape, k["p"], dw1, dw2, k["w2_in"])
