"""The compiled body of one FJM-v0 step, shared by the env and the vector env."""

from __future__ import annotations

import math

import numpy as np

from fjm_gym._jit import njit
from fjm_gym.dynamics import lumped_disturbances, plant_step
from fjm_gym.references import evaluate_reference

#: Layout of the ``out`` buffer written by :func:`env_step`.
OUT_OBS = slice(0, 9)  # [q, q̇, θ, θ̇] (true, before noise), y_d … y_d⁽⁴⁾
OUT_D1, OUT_D2, OUT_E1, OUT_REWARD = 9, 10, 11, 12
OUT_SIZE = 13


@njit
def observe(t, x, p, w2_in, dist_terms, dist_scale, ref_terms, out):
    """Fill ``out`` with the true state, the reference and the true ``d1, d2`` at ``t``."""
    for i in range(4):
        out[i] = x[i]
    ref = out[4:9]
    evaluate_reference(t, ref_terms, ref)
    d1, d2 = lumped_disturbances(t, x, p, w2_in, dist_terms, dist_scale)
    out[OUT_D1] = d1
    out[OUT_D2] = d2
    out[OUT_E1] = x[0] - out[4]


@njit
def reward(e1, u_norm, effort_weight):
    """``−min(e1², π²) − effort_weight·(u/u_max)²``, in ``[−π² − effort_weight, 0]``."""
    e2 = min(e1 * e1, math.pi * math.pi)
    return -e2 - effort_weight * u_norm * u_norm


@njit
def is_diverged(x, bound):
    for i in range(4):
        if not (abs(x[i]) <= bound[i]):  # also catches NaN
            return True
    return False


@njit
def env_step(x, t, u, u_norm, dt, n_sub, p, w2_in, dist_terms, dist_scale, ref_terms, bound, effort_weight, out):
    """Integrate the plant over one control period from time ``t`` with torque ``u`` held.

    ``x`` is advanced in place and ``out`` filled at ``t + dt`` unless the step diverges, in
    which case ``x`` and ``out`` keep their values from before the step and True is returned.
    """
    x0, x1, x2, x3 = x[0], x[1], x[2], x[3]
    plant_step(t, x, u, dt, n_sub, p, w2_in, dist_terms, dist_scale)
    if is_diverged(x, bound):
        x[0], x[1], x[2], x[3] = x0, x1, x2, x3
        out[OUT_REWARD] = -math.pi * math.pi - effort_weight
        return True
    observe(t + dt, x, p, w2_in, dist_terms, dist_scale, ref_terms, out)
    out[OUT_REWARD] = reward(out[OUT_E1], u_norm, effort_weight)
    return False


# -- the packed step used by FJMEnv.step ---------------------------------------------------------
# A call of a compiled function costs about 40 ns per array argument, more than the RK4 step
# itself, so FJMEnv keeps everything one episode needs in a single float64 vector ``ep``:
# a header (below), then the noise block, the disturbance table and the reference table.
EP_X = slice(0, 4)  # true state [q, q̇, θ, θ̇], advanced in place
EP_NOISE_I = 4  # row of the noise block the next observation uses
EP_DT, EP_N_SUB, EP_U_MAX, EP_EFFORT, EP_W2_IN, EP_DIST_SCALE, EP_NOISY = 5, 6, 7, 8, 9, 10, 11
EP_P = slice(12, 18)  # [M, g, L, K, I, J] of the true plant
EP_BOUND = slice(18, 22)  # state_bound, also the observation bound of entries 0–3
EP_NOISE_STD = slice(22, 26)
EP_OUT = slice(26, 26 + OUT_SIZE)  # the ``out`` buffer of env_step at the current state
EP_N_DIST = 26 + OUT_SIZE  # rows of the disturbance table
EP_N_REF = EP_N_DIST + 1  # rows of the reference table
EP_HEADER = EP_N_REF + 1
NOISE_BLOCK = 1024  # rows of standard-normal noise drawn from the env's RNG at a time
EP_NOISE = slice(EP_HEADER, EP_HEADER + 4 * NOISE_BLOCK)

#: Status codes returned by :func:`packed_step`.
STEP_OK, STEP_DIVERGED, STEP_NEED_NOISE, STEP_BAD_ACTION = 0, 1, 2, 3


def episode_size(n_dist: int, n_ref: int) -> int:
    """Length of ``ep`` for a disturbance table of ``n_dist`` rows and a reference table of ``n_ref``."""
    return EP_HEADER + 4 * NOISE_BLOCK + 5 * n_dist + 4 * n_ref


@njit
def episode_tables(ep):
    """Views of the noise block ``(NOISE_BLOCK, 4)``, the disturbance table ``(n, 5)`` and the
    reference table ``(m, 4)`` stored in ``ep``."""
    n_dist = int(ep[EP_N_DIST])
    n_ref = int(ep[EP_N_REF])
    a = EP_HEADER
    b = a + 4 * NOISE_BLOCK
    c = b + 5 * n_dist
    return ep[a:b].reshape((NOISE_BLOCK, 4)), ep[b:c].reshape((n_dist, 5)), ep[c:c + 4 * n_ref].reshape((n_ref, 4))


@njit
def measure(out, noise, i, noisy, noise_std, bound, obs):
    """``obs`` = the true state plus noise row ``i`` (clipped to the bounds), then the reference."""
    for j in range(4):
        if noisy:
            m = out[j] + noise[i, j] * noise_std[j]
            if m > bound[j]:
                m = bound[j]
            elif m < -bound[j]:
                m = -bound[j]
            obs[j] = m
        else:
            obs[j] = out[j]
    for j in range(4, 9):
        obs[j] = out[j]


@njit
def packed_observe(ep, k, obs):
    """Fill ``ep``'s ``out`` at step ``k``'s time and write the (noisy) observation into ``obs``.

    The caller makes sure a noise row is left (``ep[EP_NOISE_I] < NOISE_BLOCK``) when noise is on.
    """
    noise, dist_terms, ref_terms = episode_tables(ep)
    out = ep[EP_OUT]
    observe(k * ep[EP_DT], ep[EP_X], ep[EP_P], ep[EP_W2_IN], dist_terms, ep[EP_DIST_SCALE], ref_terms, out)
    i = int(ep[EP_NOISE_I])
    noisy = ep[EP_NOISY] != 0.0
    measure(out, noise, i, noisy, ep[EP_NOISE_STD], ep[EP_BOUND], obs)
    if noisy:
        ep[EP_NOISE_I] = i + 1


@njit
def packed_step(ep, k, action, obs, state, ref):
    """One ``FJMEnv.step`` from step index ``k``: validate and clip ``action[0]``, run
    :func:`env_step`, and write the observation, the true state and the reference.

    Returns ``(status, k, time, reward, torque, d1, d2)``. ``STEP_NEED_NOISE`` (the noise block
    is used up) and ``STEP_BAD_ACTION`` (NaN or infinite) return before anything is changed.
    """
    noisy = ep[EP_NOISY] != 0.0
    i = int(ep[EP_NOISE_I])
    if noisy and i >= NOISE_BLOCK:
        return STEP_NEED_NOISE, k, 0.0, 0.0, 0.0, 0.0, 0.0
    a = np.float64(action[0])
    if not math.isfinite(a):
        return STEP_BAD_ACTION, k, 0.0, 0.0, 0.0, 0.0, 0.0
    if a < -1.0:
        a = -1.0
    elif a > 1.0:
        a = 1.0
    noise, dist_terms, ref_terms = episode_tables(ep)
    u = a * ep[EP_U_MAX]
    dt = ep[EP_DT]
    out = ep[EP_OUT]
    diverged = env_step(ep[EP_X], k * dt, u, a, dt, int(ep[EP_N_SUB]), ep[EP_P], ep[EP_W2_IN], dist_terms,
                        ep[EP_DIST_SCALE], ref_terms, ep[EP_BOUND], ep[EP_EFFORT], out)
    if not diverged:
        k += 1
    measure(out, noise, i, noisy, ep[EP_NOISE_STD], ep[EP_BOUND], obs)
    if noisy:
        ep[EP_NOISE_I] = i + 1
    for j in range(4):
        state[j] = out[j]
    for j in range(5):
        ref[j] = out[4 + j]
    return (STEP_DIVERGED if diverged else STEP_OK), k, k * dt, out[OUT_REWARD], u, out[OUT_D1], out[OUT_D2]
