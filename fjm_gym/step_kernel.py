"""The plant side of one control step, written once: actuator → plant over the period →
divergence check → what is observed at the period's end (and FJM-v0's reward).

Every runner goes through :func:`plant_period`: FJM-v0's ``step`` (:func:`packed_step`), its
vector env (:func:`fjm_step`, one copy), and the compiled closed loops of the controllers
(:func:`fjm_agents.runners.closed_loop_step.closed_loop_step`, which adds the measurement and the controller in
front of it). The measurement model is :mod:`fjm_gym.sensors`, the actuator model
:mod:`fjm_gym.actuator`, the plant :mod:`fjm_gym.dynamics`.

The time-only terms of a step (the disturbance's time part at the RK4 stage times, the
reference at the step's end) come as a row of :func:`fjm_gym.dynamics.step_time_terms`: the
env computes it per step, the batch simulator and the vector env read it from a table shared by
many episodes. Same kernel, same arguments, so the numbers are the same bit for bit.
"""

from __future__ import annotations

import math

import numpy as np

from fjm_gym._jit import njit, njit_inline
from fjm_gym._views import borrow
from fjm_gym.actuator import actuate, reset_actuator
from fjm_gym.disturbances import disturbance_state_part
from fjm_gym.dynamics import (P_I, P_J, lumped_disturbances, lumped_from_numerators, plant_step_from_terms,
                              step_time_terms)
from fjm_gym.records import EPISODE
from fjm_gym.references import evaluate_reference
from fjm_gym.sensors import measure_state, observation_of

__all__ = ["observe", "reward", "is_diverged", "reads_true_state", "measure", "observation", "plant_period",
           "true_disturbances", "disturbance_numerators", "divide_disturbance_numerators", "fjm_step", "draw_episode",
           "new_episode", "episode_buffer_size", "episode_tables", "packed_observe", "packed_reset", "packed_step",
           "NOISE_BLOCK", "STEP_OK", "STEP_DIVERGED", "STEP_NEED_NOISE", "STEP_BAD_ACTION"]


@njit_inline
def observe(plant, t, x, dist_terms, ref_terms, out):
    """Fill ``out`` (:data:`fjm_gym.records.TRUE_VALUES`) with the true state, the reference and
    the true ``d1, d2`` at ``t`` (at a reset; after a step :func:`plant_period` fills it from the
    step's time-only terms).

    :param plant: the plant's record (:data:`fjm_gym.records.PLANT`).
    :param x: the true state.
    """
    ox = out.x
    for i in range(4):
        ox[i] = x[i]
    ref = borrow(out.ref)  # a plain array, as the time-terms row the reference is written to elsewhere
    evaluate_reference(t, ref_terms, ref)
    out.d1, out.d2 = lumped_disturbances(t, x, plant.p, plant.w2_in, dist_terms, plant.dist_scale)
    out.e1 = x[0] - ref[0]


@njit_inline
def reward(e1, u_norm, effort_weight):
    """``−min(e1², π²) − effort_weight·(u/u_max)²``, in ``[−π² − effort_weight, 0]``."""
    e2 = min(e1 * e1, math.pi * math.pi)
    return -e2 - effort_weight * u_norm * u_norm


@njit_inline
def is_diverged(x, bound):
    """Whether the state left ``±bound`` or is not finite."""
    for i in range(4):
        if not (abs(x[i]) <= bound[i]):  # also catches NaN
            return True
    return False


@njit_inline
def reads_true_state(sensor):
    """Whether the sensor's record ``sensor`` reads a state within the bounds as that state, bit
    for bit (no noise, no quantisation, the full state): :func:`fjm_gym.sensors.measure_state`'s
    clip to ``±bound`` is then the identity. Every state a step keeps is within them (else the
    step diverged) and FJM-v0 refuses an initial state outside. It is the flag ``sensor.exact``,
    set by :func:`fjm_gym.sensors.new_sensor`: one load per step where four fields were read."""
    return sensor.exact


@njit_inline
def measure(sensor, bound, out, noise, i, meas):
    """What the controller receives, into ``meas`` (:data:`fjm_gym.records.MEASUREMENT`): ``meas.x``
    the measured state (:func:`fjm_gym.sensors.measure_state` of the true state ``out.x`` with
    noise row ``i`` and the sensor's record ``sensor``; NaN for what is not measured, clipped to
    ``±bound``), ``meas.ref`` the exact reference.

    :returns: whether ``meas.x`` is ``out.x`` bit for bit (:func:`reads_true_state`: then it is a
        copy, without the sensor model's work per entry).
    """
    ox = out.x
    mx = meas.x
    exact = reads_true_state(sensor)
    if exact:
        for j in range(4):
            mx[j] = ox[j]
    else:
        measure_state(sensor, bound, ox, noise, i, mx)
    mr = meas.ref
    ref = out.ref
    for j in range(5):
        mr[j] = ref[j]
    return exact


@njit_inline
def observation(sensor, bound, out, noise, i, meas, obs):
    """FJM-v0's observation ``obs`` (:func:`fjm_gym.sensors.observation_of`) of :func:`measure`'s ``meas``."""
    measure(sensor, bound, out, noise, i, meas)
    observation_of(sensor, meas, obs)


@njit_inline
def plant_period(plant, x, a, act, dist_terms, row, sin_q0, b1_0, b2_0, out):
    """The plant side of one control step from the state ``x``.

    The actuator (:func:`fjm_gym.actuator.actuate` with the actuator's record ``act``, advanced in
    place) turns the action ``a`` into the torque ``u`` the plant receives (the period's mean);
    the plant (the record ``plant``, :data:`fjm_gym.records.PLANT`) is integrated over
    ``plant.dt`` in ``plant.n_sub`` RK4 sub-steps with the time-only terms ``row``
    (:func:`fjm_gym.dynamics.step_time_terms` of this step); if the state leaves ``±plant.bound``
    or is not finite, ``x``, ``out`` and the actuator's state keep their values from before the step.
    Otherwise ``out`` (:data:`fjm_gym.records.TRUE_VALUES`) holds, at the step's end, the true
    state ``out.x``, the reference ``out.ref`` and ``out.e1``; ``out.d1, out.d2`` only after
    :func:`true_disturbances` (a runner that records them every n-th step saves two divisions per step).

    :param sin_q0, b1_0, b2_0: ``sin x[0]`` and the state parts of ``(w1, w2)`` at ``x`` (the
        first RK4 stage's; callers share them with what they computed already).
    :returns: ``(diverged, a, u, b1, b2)``: the action as applied, the torque (N·m), and the
        state parts at the new state (those at ``x`` if diverged): the next step's ``b1_0, b2_0``.
    """
    u_prev = act.u
    dt = plant.dt
    n_sub = plant.n_sub
    dist_scale = plant.dist_scale
    a, u = actuate(a, plant.u_max, act, dt)
    x0, x1, x2, x3 = x[0], x[1], x[2], x[3]
    plant_step_from_terms(x, u, dt, n_sub, plant.p, plant.w2_in, dist_terms, dist_scale, row, sin_q0, b1_0, b2_0)
    if is_diverged(x, plant.bound):
        x[0], x[1], x[2], x[3] = x0, x1, x2, x3
        act.u = u_prev
        return True, a, u, b1_0, b2_0
    j = 6 * n_sub
    ox = out.x
    for m in range(4):
        ox[m] = x[m]
    ref = out.ref
    # read before written: ``row`` and ``out`` may be one array for all LLVM knows, so a copy
    # value by value (read, write, read, ...) compiles to more instructions
    r0, r1, r2, r3, r4 = row[j + 2], row[j + 3], row[j + 4], row[j + 5], row[j + 6]
    ref[0], ref[1], ref[2], ref[3], ref[4] = r0, r1, r2, r3, r4
    b1, b2 = disturbance_state_part(x[1], x[3], dist_terms, dist_scale)
    out.e1 = x[0] - ref[0]
    return False, a, u, b1, b2


@njit_inline
def true_disturbances(plant, row, b1, b2, out):
    """``out.d1, out.d2``: the true ``d1, d2`` at the end of the step of time-only terms ``row``,
    from the state parts ``b1, b2`` at the new state (what :func:`plant_period` returns)."""
    w1, w2 = disturbance_numerators(plant, row, b1, b2)
    out.d1, out.d2 = lumped_from_numerators(w1, w2, plant.p[P_I], plant.w2_in)


@njit_inline
def disturbance_numerators(plant, row, b1, b2):
    """The numerators ``(w1, w2)`` of :func:`true_disturbances`' ``d1 = w1/I``, ``d2 = w2/w2_inertia``
    (:func:`fjm_gym.dynamics.lumped_from_parts` of the step's time-only parts and ``b1, b2``);
    :func:`divide_disturbance_numerators` divides them (a recorder of many time points divides in
    one pass, off the step's critical path)."""
    j = 6 * plant.n_sub
    dist_scale = plant.dist_scale
    return row[j] * dist_scale + b1, row[j + 1] * dist_scale + b2


@njit_inline
def divide_disturbance_numerators(plant, w):
    """``w`` (float64, pairs ``w1, w2`` of :func:`disturbance_numerators`) into ``d1, d2`` in place,
    with :func:`fjm_gym.dynamics.lumped_from_numerators`."""
    inertia = plant.p[P_I]
    w2_in = plant.w2_in
    for j in range(w.shape[0] // 2):
        w[2 * j], w[2 * j + 1] = lumped_from_numerators(w[2 * j], w[2 * j + 1], inertia, w2_in)


@njit_inline
def fjm_step(plant, sensor, x, a, act, dist_terms, row, b1_0, b2_0, noise, i, out, meas, obs):
    """One FJM-v0 step (of one env, or of copy ``i`` of the vector env) with the finite action ``a``.

    :func:`plant_period` from ``x`` with the step's time-only terms ``row`` and the state parts
    ``b1_0, b2_0`` at ``x``; then :func:`true_disturbances`, the reward into ``out.reward`` (its
    lower bound ``−π² − plant.effort_weight`` if the step diverged) and the observation into ``obs``
    (:func:`observation` with noise row ``i`` of ``noise`` and the sensor's record ``sensor``, of
    the last finite state; ``meas``, a :data:`fjm_gym.records.MEASUREMENT` record, is its scratch).
    ``act`` is the actuator's record of this env or copy (:func:`fjm_gym.actuator.new_actuator`).
    Returns ``(diverged, u, b1, b2)`` as :func:`plant_period`.
    """
    diverged, a, u, b1, b2 = plant_period(plant, x, a, act, dist_terms, row, math.sin(x[0]), b1_0, b2_0, out)
    if diverged:
        out.reward = -math.pi * math.pi - plant.effort_weight
    else:
        true_disturbances(plant, row, b1, b2, out)
        out.reward = reward(out.e1, a, plant.effort_weight)
    observation(sensor, plant.bound, out, noise, i, meas, obs)
    return diverged, u, b1, b2


@njit_inline
def draw_episode(d, drawn, j, x0, x0_spread, plant, x):
    """An episode's randomisation from its uniform numbers: the one draw of ``FJMEnv.reset`` and of
    every reset of its vector env.

    ``drawn[j:j + d.n_draws]`` are the reset's uniform numbers in [0, 1), in the RNG's stream order
    (:meth:`fjm_gym.env.EpisodeDraw.draw`): the load-mass ratio, the five parameter factors of M, L,
    K, I, J (those ``d`` draws), then the four of ``x(0)``. Each is turned into its value by NumPy's
    formula (``Generator.uniform(lo, hi)`` is ``lo + (hi − lo)·u``), so the numbers are those of
    ``rng.uniform`` bit for bit.

    :param d: the draw's record (:data:`fjm_gym.records.RESET_DRAW`).
    :param x0, x0_spread: ``x(0)`` before its spread and the spread's half-widths.
    :param plant: the plant's record (:data:`fjm_gym.records.PLANT`): ``p`` and ``w2_in`` are written.
    :param x: the state, written with ``x(0)``.
    :returns: whether ``x(0)`` lies inside ``plant.bound``.
    """
    p = plant.p
    base = d.base_p
    for m in range(6):
        p[m] = base[m]
    if d.random_mass:
        lo, hi = d.ratio_lo, d.ratio_hi
        ratio = lo + (hi - lo) * drawn[j]
        j += 1
        p[0] = p[0] * ratio  # M and I scale together: a load of the same shape
        p[P_I] = p[P_I] * ratio
    s = d.param_spread
    if s > 0.0:
        lo, hi = 1.0 - s, 1.0 + s
        p[0] = p[0] * (lo + (hi - lo) * drawn[j])  # M, L, K, I, J (g is not drawn)
        for m in range(1, 5):
            p[m + 1] = p[m + 1] * (lo + (hi - lo) * drawn[j + m])
        j += 5
    plant.w2_in = p[P_J] if d.w2_in_is_j else p[P_I]
    bound = plant.bound
    inside = True
    for m in range(4):
        x[m] = x0[m] + (-1.0 + 2.0 * drawn[j + m]) * x0_spread[m]
        inside = inside and abs(x[m]) < bound[m]
    return inside


# -- the packed step used by FJMEnv.step ---------------------------------------------------------
# A compiled function's dispatcher checks each argument at each call, which costs more than the
# RK4 step itself (`python benchmarks/bench_env.py`), so FJMEnv keeps everything one episode needs
# in two arrays: the header, an
# :data:`fjm_gym.records.EPISODE` array of length 1, and a float64 buffer of what varies in
# length: the noise block, the disturbance table, the reference table and the row of time-only
# terms of the current step (:func:`episode_tables`).
NOISE_BLOCK = 1024  # rows of standard-normal noise drawn from the env's RNG at a time

#: Status codes returned by :func:`packed_step`.
STEP_OK, STEP_DIVERGED, STEP_NEED_NOISE, STEP_BAD_ACTION = 0, 1, 2, 3


def new_episode() -> np.ndarray:
    """An episode header (:data:`fjm_gym.records.EPISODE`, length 1), all zeros."""
    return np.zeros(1, EPISODE)


def episode_buffer_size(n_dist: int, n_ref: int, n_sub: int) -> int:
    """Length of the float64 buffer beside the header for a disturbance table of ``n_dist`` rows,
    a reference table of ``n_ref`` and ``n_sub`` RK4 sub-steps per control period."""
    return 4 * NOISE_BLOCK + 5 * n_dist + 4 * n_ref + 6 * n_sub + 7


@njit_inline
def episode_tables(h, buf):
    """Views of the noise block ``(NOISE_BLOCK, 4)``, the disturbance table ``(n, 5)``, the
    reference table ``(m, 4)`` and the time-terms row stored in ``buf``, the float64 buffer
    beside the header record ``h`` (:data:`fjm_gym.records.EPISODE`; its ``n_dist``, ``n_ref`` and
    ``plant.n_sub`` give the sizes, :func:`episode_buffer_size` the buffer's length)."""
    b = 4 * NOISE_BLOCK
    c = b + 5 * h.n_dist
    d = c + 4 * h.n_ref
    return (buf[:b].reshape((NOISE_BLOCK, 4)), buf[b:c].reshape((h.n_dist, 5)), buf[c:d].reshape((h.n_ref, 4)),
            buf[d:d + 6 * h.plant.n_sub + 7])


@njit
def packed_observe(header, buf, k, obs):
    """Fill the header's ``out`` at step ``k``'s time and write the (noisy) observation into ``obs``.

    :param header: the episode header (:data:`fjm_gym.records.EPISODE`, length 1); ``buf`` the
        float64 buffer beside it.
    The caller makes sure a noise row is left (``noise_i < NOISE_BLOCK``) when noise is on.
    """
    h = header[0]
    noise, dist_terms, ref_terms, _ = episode_tables(h, buf)
    plant = h.plant
    observe(plant, k * plant.dt, borrow(h.x), dist_terms, ref_terms, h.out)
    i = h.noise_i
    observation(h.sensor, plant.bound, h.out, noise, i, h.meas, obs)
    if h.sensor.noisy:
        h.noise_i = i + 1


@njit
def packed_reset(header, buf, drawn, obs):
    """The compiled part of ``FJMEnv.reset``: :func:`draw_episode` of the header's episode from the
    reset's uniform numbers ``drawn`` (with the header's ``x0``, ``x0_spread``), the actuator at rest
    and, without noise, the reset observation into ``obs`` (with noise the caller draws the noise
    block first, then :func:`packed_observe`).

    :param header: the episode header (:data:`fjm_gym.records.EPISODE`, length 1); ``buf`` the
        float64 buffer beside it, holding this episode's tables.
    :returns: whether ``x(0)`` lies inside the bounds (if not, nothing is observed).
    """
    h = header[0]
    plant = h.plant
    x = h.x
    if not draw_episode(h.draw, drawn, 0, h.x0, h.x0_spread, plant, x):
        return False
    reset_actuator(h.act)  # the motor starts without torque
    if not h.sensor.noisy:
        noise, dist_terms, ref_terms, _ = episode_tables(h, buf)
        observe(plant, 0.0, borrow(x), dist_terms, ref_terms, h.out)
        observation(h.sensor, plant.bound, h.out, noise, 0, h.meas, obs)
    return True


@njit
def packed_step(header, buf, k, action, obs, state, ref):
    """One ``FJMEnv.step`` from step index ``k``: validate ``action[0]``, run :func:`fjm_step`,
    and write the observation, the true state and the reference.

    :param header: the episode header (:data:`fjm_gym.records.EPISODE`, length 1), advanced;
        ``buf`` the float64 buffer beside it (:func:`episode_tables`).
    Returns ``(status, k, time, reward, torque, d1, d2)``. ``STEP_NEED_NOISE`` (the noise block
    is used up) and ``STEP_BAD_ACTION`` (NaN or infinite) return before anything is changed.
    """
    h = header[0]
    sensor = h.sensor
    noisy = sensor.noisy
    i = h.noise_i
    if noisy and i >= NOISE_BLOCK:
        return STEP_NEED_NOISE, k, 0.0, 0.0, 0.0, 0.0, 0.0
    a = np.float64(action[0])
    if not math.isfinite(a):
        return STEP_BAD_ACTION, k, 0.0, 0.0, 0.0, 0.0, 0.0
    noise, dist_terms, ref_terms, row = episode_tables(h, buf)
    plant = h.plant
    x = borrow(h.x)  # a plain array, as the closed loops pass the state (one compile of the step)
    out = h.out
    dt = plant.dt
    step_time_terms(k, dt, plant.n_sub, dist_terms, ref_terms, row)
    b1, b2 = disturbance_state_part(x[1], x[3], dist_terms, plant.dist_scale)
    diverged, u, _, _ = fjm_step(plant, sensor, x, a, h.act, dist_terms, row, b1, b2, noise, i, out, h.meas, obs)
    if not diverged:
        k += 1
    if noisy:
        h.noise_i = i + 1
    ox = out.x
    for j in range(4):
        state[j] = ox[j]
    oref = out.ref
    for j in range(5):
        ref[j] = oref[j]
    return (STEP_DIVERGED if diverged else STEP_OK), k, k * dt, out.reward, u, out.d1, out.d2
