"""The plant: eq. (1)/(2) of the paper, written once, and its RK4 integrator.

State ``x = [q, q̇, θ, θ̇]`` (reading note 1). Parameters are read from the float64 array
``p = [M, g, L, K, I, J]`` (:meth:`FJMParams.as_array`). ``w2_inertia`` is the inertia that
divides w2 in ``d2`` (eq. (3)): the printed reading ``d2 = w2/I`` or the physical ``d2 = w2/J``
(reading note 2); everything else is eq. (1) divided through.

The RK4 step is split so that loops running many steps can share what does not depend on the
state (:func:`rk4_core` takes the time-only disturbance terms and stage 1's ``sin q`` and
velocity terms as arguments). Every caller — :func:`plant_step` (the env), the batch simulator
and the vector env — goes through :func:`rk4_core`, and the shared values are computed by the
same kernels from the same arguments (times from :func:`rk4_stage_times`), so all of them give
the same numbers bit for bit.
"""

from __future__ import annotations

import math

import numpy as np

from fjm_gym._jit import njit, njit_inline
from fjm_gym._views import borrow_row
from fjm_gym.disturbances import disturbance_state_part, disturbance_time_part, disturbance_time_sums
from fjm_gym.references import evaluate_reference

__all__ = [
    "derivative", "lumped_disturbances", "lumped_from_parts", "lumped_from_numerators", "rk4_step", "rk4_core",
    "rk4_stage_times", "plant_step", "plant_step_from_terms", "step_time_terms", "step_time_terms_after", "fill_time_terms",
    "time_terms_width",
    "D2_READINGS", "w2_inertia",
]

P_M, P_G, P_L, P_K, P_I, P_J = range(6)

#: How w2 enters d2 (eq. (3)); see reading note 2.
D2_READINGS = ("printed", "physical")


def w2_inertia(d2_reading: str, p: np.ndarray) -> float:
    """The inertia dividing w2: ``I`` for the printed reading, ``J`` for the physical one."""
    if d2_reading == "printed":
        return float(p[P_I])
    if d2_reading == "physical":
        return float(p[P_J])
    raise ValueError(f"d2_reading must be one of {D2_READINGS}, got {d2_reading!r}")


@njit_inline
def accelerations(q, sin_q, th, u, w1, w2, p, w2_in):
    """``(q̈, θ̈)`` of eq. (1) with ``sin q`` given (callers that already have it share it)."""
    spring = p[P_K] * (q - th)
    qdd = (w1 - spring - p[P_M] * p[P_G] * p[P_L] * sin_q) / p[P_I]
    thdd = (u + spring) / p[P_J] + w2 / w2_in
    return qdd, thdd


@njit_inline
def _accelerations(q, th, u, w1, w2, p, w2_in):
    return accelerations(q, math.sin(q), th, u, w1, w2, p, w2_in)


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


@njit_inline
def lumped_from_parts(a1, a2, b1, b2, p, w2_in):
    """``d1 = w1/I`` and ``d2 = w2/w2_inertia`` from the time-only parts ``a`` and the
    state parts ``b`` of ``(w1, w2)`` (both already scaled)."""
    return lumped_from_numerators(a1 + b1, a2 + b2, p[P_I], w2_in)


@njit_inline
def lumped_from_numerators(w1, w2, inertia, w2_in):
    """``d1 = w1/I`` and ``d2 = w2/w2_inertia``: the one place the lumped disturbances are divided
    (``inertia`` is ``p[P_I]``, ``w2_in`` the inertia dividing ``w2``)."""
    return w1 / inertia, w2 / w2_in


@njit
def lumped_disturbances(t, x, p, w2_in, dist_terms, dist_scale):
    """The true ``d1 = w1/I`` and ``d2 = w2/w2_inertia`` of eq. (3) (rad/s²)."""
    a1, a2 = disturbance_time_part(t, dist_terms, dist_scale)
    b1, b2 = disturbance_state_part(x[1], x[3], dist_terms, dist_scale)
    return lumped_from_parts(a1, a2, b1, b2, p, w2_in)


@njit_inline
def _stage(q, sin_q, qd, th, thd, u, wt1, wt2, b1, b2, p, w2_in):
    qdd, thdd = accelerations(q, sin_q, th, u, wt1 + b1, wt2 + b2, p, w2_in)
    return qd, qdd, thd, thdd


@njit_inline
def rk4_core(x, u, h, p, w2_in, dist_terms, dist_scale, wa1, wa2, wm1, wm2, wb1, wb2, sin_q0, b1_0, b2_0):
    """Advance ``x`` in place by one classic RK4 step of length ``h`` with ``u`` held.

    :param wa1, wa2, wm1, wm2, wb1, wb2: the time-only parts of ``(w1, w2)`` (scaled) at the
        stage times ``t, t + h/2, t + h`` (:func:`rk4_stage_times`).
    :param sin_q0: ``sin x[0]``; :param b1_0, b2_0: the state parts of ``(w1, w2)`` at ``x``.
    """
    x0, x1, x2, x3 = x[0], x[1], x[2], x[3]
    hh = 0.5 * h
    k10, k11, k12, k13 = _stage(x0, sin_q0, x1, x2, x3, u, wa1, wa2, b1_0, b2_0, p, w2_in)
    q, qd, th, thd = x0 + hh * k10, x1 + hh * k11, x2 + hh * k12, x3 + hh * k13
    b1, b2 = disturbance_state_part(qd, thd, dist_terms, dist_scale)
    k20, k21, k22, k23 = _stage(q, math.sin(q), qd, th, thd, u, wm1, wm2, b1, b2, p, w2_in)
    q, qd, th, thd = x0 + hh * k20, x1 + hh * k21, x2 + hh * k22, x3 + hh * k23
    b1, b2 = disturbance_state_part(qd, thd, dist_terms, dist_scale)
    k30, k31, k32, k33 = _stage(q, math.sin(q), qd, th, thd, u, wm1, wm2, b1, b2, p, w2_in)
    q, qd, th, thd = x0 + h * k30, x1 + h * k31, x2 + h * k32, x3 + h * k33
    b1, b2 = disturbance_state_part(qd, thd, dist_terms, dist_scale)
    k40, k41, k42, k43 = _stage(q, math.sin(q), qd, th, thd, u, wb1, wb2, b1, b2, p, w2_in)
    h6 = h / 6.0
    x[0] = x0 + h6 * (k10 + 2.0 * k20 + 2.0 * k30 + k40)
    x[1] = x1 + h6 * (k11 + 2.0 * k21 + 2.0 * k31 + k41)
    x[2] = x2 + h6 * (k12 + 2.0 * k22 + 2.0 * k32 + k42)
    x[3] = x3 + h6 * (k13 + 2.0 * k23 + 2.0 * k33 + k43)


@njit_inline
def rk4_stage_times(t, h):
    """The three distinct stage times of an RK4 step from ``t``: ``t, t + h/2, t + h``."""
    return t, t + 0.5 * h, t + h


@njit_inline
def rk4_step(t, x, u, h, p, w2_in, dist_terms, dist_scale):
    """Advance ``x`` in place by one classic RK4 step of length ``h`` with ``u`` held.

    The time-only disturbance terms are evaluated once per distinct stage time (t, t+h/2, t+h).
    """
    ta, tm, tb = rk4_stage_times(t, h)
    wa1, wa2 = disturbance_time_part(ta, dist_terms, dist_scale)
    wm1, wm2 = disturbance_time_part(tm, dist_terms, dist_scale)
    wb1, wb2 = disturbance_time_part(tb, dist_terms, dist_scale)
    b1, b2 = disturbance_state_part(x[1], x[3], dist_terms, dist_scale)
    rk4_core(x, u, h, p, w2_in, dist_terms, dist_scale, wa1, wa2, wm1, wm2, wb1, wb2, math.sin(x[0]), b1, b2)


@njit
def plant_step(t, x, u, dt, n_sub, p, w2_in, dist_terms, dist_scale):
    """Advance ``x`` in place over one control period ``dt`` in ``n_sub`` RK4 sub-steps."""
    h = dt / n_sub
    for i in range(n_sub):
        rk4_step(t + i * h, x, u, h, p, w2_in, dist_terms, dist_scale)


# -- the time-only terms of one control step, for loops that share them -----------------------------
# Layout of a row (``time_terms_width(n_sub)`` floats) for the step from t = k·dt:
#   [6i .. 6i+5]  unscaled (w1, w2) sums at the stage times of sub-step i (t_i, t_i + h/2, t_i + h)
#   [6n, 6n+1]    unscaled (w1, w2) sums at t + dt (what the observation's d1, d2 use)
#   [6n+2 .. +6]  the reference y_d … y_d⁽⁴⁾ at t + dt
# Unscaled: the consumer multiplies by the disturbance scale, as disturbance_time_part does, so
# one row serves episodes that differ only in that scale.


@njit_inline
def time_terms_width(n_sub):
    """Length of one row of :func:`step_time_terms` for ``n_sub`` RK4 sub-steps (also from Python)."""
    return 6 * n_sub + 7


@njit
def step_time_terms(k, dt, n_sub, dist_terms, ref_terms, row):
    """Fill ``row`` with the time-only terms of the control step from ``t = k·dt`` (layout above)."""
    step_time_terms_after(k, dt, n_sub, dist_terms, ref_terms, row, math.nan, 0.0, 0.0)


@njit_inline
def step_time_terms_after(k, dt, n_sub, dist_terms, ref_terms, row, t_prev, w1_prev, w2_prev):
    """:func:`step_time_terms`, reusing ``(w1_prev, w2_prev)``, the sums at time ``t_prev``, if
    a stage time equals it exactly (the previous step's last stage time ``(k−1)·dt + dt`` is
    often the same float as ``k·dt``). Returns the last stage time and its sums, for the next."""
    t = k * dt
    h = dt / n_sub
    for i in range(n_sub):
        ta, tm, tb = rk4_stage_times(t + i * h, h)
        if ta == t_prev:
            row[6 * i], row[6 * i + 1] = w1_prev, w2_prev
        else:
            row[6 * i], row[6 * i + 1] = disturbance_time_sums(ta, dist_terms)
        row[6 * i + 2], row[6 * i + 3] = disturbance_time_sums(tm, dist_terms)
        row[6 * i + 4], row[6 * i + 5] = disturbance_time_sums(tb, dist_terms)
        t_prev, w1_prev, w2_prev = tb, row[6 * i + 4], row[6 * i + 5]
    j = 6 * n_sub
    if t + dt == t_prev:  # the last stage time is the step's end (always so for one sub-step)
        row[j], row[j + 1] = w1_prev, w2_prev
    else:
        row[j], row[j + 1] = disturbance_time_sums(t + dt, dist_terms)
    evaluate_reference(t + dt, ref_terms, row[j + 2:j + 7])
    return t_prev, w1_prev, w2_prev


@njit
def fill_time_terms(dt, n_sub, dist_terms, ref_terms, table):
    """Row ``k`` of ``table`` = :func:`step_time_terms` of step ``k``, for every row."""
    t_prev, w1_prev, w2_prev = math.nan, 0.0, 0.0
    for k in range(table.shape[0]):
        t_prev, w1_prev, w2_prev = step_time_terms_after(k, dt, n_sub, dist_terms, ref_terms, borrow_row(table, k),
                                                         t_prev, w1_prev, w2_prev)


@njit_inline
def plant_step_from_terms(x, u, dt, n_sub, p, w2_in, dist_terms, dist_scale, row, sin_q0, b1_0, b2_0):
    """:func:`plant_step` with the step's time-only terms ``row`` (:func:`step_time_terms`) and
    the first stage's ``sin x[0]`` and state parts ``(b1_0, b2_0)`` at ``x`` given."""
    h = dt / n_sub
    for i in range(n_sub):
        j = 6 * i
        if i > 0:
            sin_q0 = math.sin(x[0])
            b1_0, b2_0 = disturbance_state_part(x[1], x[3], dist_terms, dist_scale)
        rk4_core(x, u, h, p, w2_in, dist_terms, dist_scale,
                 row[j] * dist_scale, row[j + 1] * dist_scale, row[j + 2] * dist_scale,
                 row[j + 3] * dist_scale, row[j + 4] * dist_scale, row[j + 5] * dist_scale, sin_q0, b1_0, b2_0)
