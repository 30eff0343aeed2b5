"""The plant: eq. (1)/(2) of the paper, written once, and its RK4 integrator.

State ``x = [q, q̇, θ, θ̇]`` (NOTES.md §1). Parameters are read from the float64 array
``p = [M, g, L, K, I, J]`` (:meth:`FJMParams.as_array`). ``w2_inertia`` is the inertia that
divides w2 in ``d2`` (eq. (3)): the printed reading ``d2 = w2/I`` or the physical ``d2 = w2/J``
(NOTES.md §2); everything else is eq. (1) divided through.
"""

from __future__ import annotations

import math

import numpy as np

from fjm_gym._jit import njit
from fjm_gym.disturbances import disturbance_state_part, disturbance_time_part

__all__ = ["derivative", "lumped_disturbances", "rk4_step", "plant_step", "D2_READINGS", "w2_inertia"]

P_M, P_G, P_L, P_K, P_I, P_J = range(6)

#: How w2 enters d2 (eq. (3)); see NOTES.md §2.
D2_READINGS = ("printed", "physical")


def w2_inertia(d2_reading: str, p: np.ndarray) -> float:
    """The inertia dividing w2: ``I`` for the printed reading, ``J`` for the physical one."""
    if d2_reading == "printed":
        return float(p[P_I])
    if d2_reading == "physical":
        return float(p[P_J])
    raise ValueError(f"d2_reading must be one of {D2_READINGS}, got {d2_reading!r}")


@njit
def _accelerations(q, th, u, w1, w2, p, w2_in):
    spring = p[P_K] * (q - th)
    qdd = (w1 - spring - p[P_M] * p[P_G] * p[P_L] * math.sin(q)) / p[P_I]
    thdd = (u + spring) / p[P_J] + w2 / w2_in
    return qdd, thdd


@njit
def derivative(t, x, u, p, w2_in, dist_terms, dist_scale, out):
    """ẋ of model (2) at time ``t`` with torque ``u`` (N·m); written into ``out``."""
    a1, a2 = disturbance_time_part(t, dist_terms, dist_scale)
    b1, b2 = disturbance_state_part(x[1], x[3], dist_terms, dist_scale)
    qdd, thdd = _accelerations(x[0], x[2], u, a1 + b1, a2 + b2, p, w2_in)
    out[0] = x[1]
    out[1] = qdd
    out[2] = x[3]
    out[3] = thdd


@njit
def lumped_disturbances(t, x, p, w2_in, dist_terms, dist_scale):
    """The true ``d1 = w1/I`` and ``d2 = w2/w2_inertia`` of eq. (3) (rad/s²)."""
    a1, a2 = disturbance_time_part(t, dist_terms, dist_scale)
    b1, b2 = disturbance_state_part(x[1], x[3], dist_terms, dist_scale)
    return (a1 + b1) / p[P_I], (a2 + b2) / w2_in


@njit
def _stage(q, qd, th, thd, u, wt1, wt2, p, w2_in, dist_terms, dist_scale):
    b1, b2 = disturbance_state_part(qd, thd, dist_terms, dist_scale)
    qdd, thdd = _accelerations(q, th, u, wt1 + b1, wt2 + b2, p, w2_in)
    return qd, qdd, thd, thdd


@njit
def rk4_step(t, x, u, h, p, w2_in, dist_terms, dist_scale):
    """Advance ``x`` in place by one classic RK4 step of length ``h`` with ``u`` held.

    The time-only disturbance terms are evaluated once per distinct stage time (t, t+h/2, t+h).
    """
    x0, x1, x2, x3 = x[0], x[1], x[2], x[3]
    wa1, wa2 = disturbance_time_part(t, dist_terms, dist_scale)
    wm1, wm2 = disturbance_time_part(t + 0.5 * h, dist_terms, dist_scale)
    wb1, wb2 = disturbance_time_part(t + h, dist_terms, dist_scale)
    hh = 0.5 * h
    k10, k11, k12, k13 = _stage(x0, x1, x2, x3, u, wa1, wa2, p, w2_in, dist_terms, dist_scale)
    k20, k21, k22, k23 = _stage(x0 + hh * k10, x1 + hh * k11, x2 + hh * k12, x3 + hh * k13,
                                u, wm1, wm2, p, w2_in, dist_terms, dist_scale)
    k30, k31, k32, k33 = _stage(x0 + hh * k20, x1 + hh * k21, x2 + hh * k22, x3 + hh * k23,
                                u, wm1, wm2, p, w2_in, dist_terms, dist_scale)
    k40, k41, k42, k43 = _stage(x0 + h * k30, x1 + h * k31, x2 + h * k32, x3 + h * k33,
                                u, wb1, wb2, p, w2_in, dist_terms, dist_scale)
    h6 = h / 6.0
    x[0] = x0 + h6 * (k10 + 2.0 * k20 + 2.0 * k30 + k40)
    x[1] = x1 + h6 * (k11 + 2.0 * k21 + 2.0 * k31 + k41)
    x[2] = x2 + h6 * (k12 + 2.0 * k22 + 2.0 * k32 + k42)
    x[3] = x3 + h6 * (k13 + 2.0 * k23 + 2.0 * k33 + k43)


@njit
def plant_step(t, x, u, dt, n_sub, p, w2_in, dist_terms, dist_scale):
    """Advance ``x`` in place over one control period ``dt`` in ``n_sub`` RK4 sub-steps."""
    h = dt / n_sub
    for i in range(n_sub):
        rk4_step(t + i * h, x, u, h, p, w2_in, dist_terms, dist_scale)
