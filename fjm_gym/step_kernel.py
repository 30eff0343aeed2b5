"""The compiled body of one FJM-v0 step, shared by the env and the vector env."""

from __future__ import annotations

import math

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
