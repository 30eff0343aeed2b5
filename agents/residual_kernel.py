"""Compiled inner loop of FJMResidual-v0: N control steps of base controller + plant."""

from __future__ import annotations

import math

from fjm_agents.closed_loop_step import closed_loop_step
from fjm_agents.residual_channels import CHANNEL_ALPHA1, CHANNEL_K1_SCALE, CHANNEL_TORQUE, residual_inputs
from fjm_gym._jit import njit, njit_inline
from fjm_gym._views import borrow, borrow_matrix, borrow_row
from fjm_gym.disturbances import disturbance_state_part
from fjm_gym.dynamics import step_time_terms

__all__ = ["CHANNEL_ALPHA1", "CHANNEL_TORQUE", "CHANNEL_K1_SCALE", "residual_inputs", "residual_control_steps",
           "residual_observation", "residual_agent_step"]


@njit_inline
def residual_control_steps(kind, s, c, u_max, plant, sensor, act, x, k0, dist_terms, ref_terms, noise, terms, scratch, n,
                           channel, target, filt, filt_coef, k1, k1_limit, out, meas):
    """Run ``n`` control steps from step ``k0`` with the agent's residual ``target`` held.

    ``plant``, ``sensor``, ``act``, ``out`` and ``meas`` are records (:mod:`fjm_gym.records`: the
    env's plant, sensor and actuator, the last two advanced like the state ``x``), and so are ``s``
    and ``c`` (:mod:`fjm_agents.records`: the base controller's state, advanced, and its
    constants). ``out`` holds
    the true values at step ``k0`` (true state, reference, ...) and is advanced; ``meas`` receives
    the last measurement (measured state, reference). ``noise`` is a ring buffer: step ``k`` reads
    row ``k % len(noise)``, which must hold row ``k`` of the env's noise stream (the caller keeps
    the table bounded that way). ``terms`` holds the time-only terms of steps ``0 … len(terms) − 1``
    (:func:`fjm_gym.dynamics.fill_time_terms`, shared by the vector env's copies; zero rows: none),
    later steps compute theirs into ``scratch`` (:func:`fjm_gym.dynamics.time_terms_width` floats):
    the same kernel with the same arguments, so the same numbers. ``filt[0]`` is the applied
    action, advanced at every control step by :func:`fjm_agents.residual_channels.residual_inputs`
    with ``channel, filt_coef, k1, k1_limit``. Each step is the one closed-loop step
    (:func:`fjm_agents.closed_loop_step.closed_loop_step`), i.e. exactly
    ``env.step(base.predict(obs))`` of FJM-v0 (same kernels, same noise row ``k``), with the
    residual entering the base controller. Returns ``(steps done, diverged, Σ e1², max |e1|, Σ u²)``
    over the true ``e1`` and the torque the plant received at each step.

    Inlined into :func:`residual_agent_step`, which hands it borrowed views of its arrays
    (:mod:`fjm_gym._views`).
    """
    sum_e2 = 0.0
    max_e = 0.0
    sum_u2 = 0.0
    n_shared = terms.shape[0]
    n_noise = noise.shape[0]
    applied = filt[0]
    b1, b2 = disturbance_state_part(x[1], x[3], dist_terms, plant.dist_scale)
    for j in range(n):
        k = k0 + j
        if k < n_shared:
            row = borrow_row(terms, k)
        else:
            row = scratch
            step_time_terms(k, plant.dt, plant.n_sub, dist_terms, ref_terms, row)
        diverged, u, applied, b1, b2 = closed_loop_step(
            kind, s, c, u_max, plant, sensor, act, x, out, meas, noise, k % n_noise,
            channel, target, applied, filt_coef, k1, k1_limit, dist_terms, row, b1, b2)
        if diverged:
            filt[0] = applied
            return j, True, sum_e2, max_e, sum_u2
        sum_u2 += u * u
        e1 = out.e1
        sum_e2 += e1 * e1
        if abs(e1) > max_e:
            max_e = abs(e1)
    filt[0] = applied
    return n, False, sum_e2, max_e, sum_u2


@njit
def _slog(x):
    return math.copysign(math.log1p(abs(x)), x)


@njit
def residual_observation(meas, ref, s, d_prev, prev_action, obs):
    """Fill the agent's observation (:data:`fjm_agents.residual_env.OBSERVATION_NAMES`), clipped to ±10,
    and store the current estimates in ``d_prev`` for the next call (``meas``: the measured state,
    ``ref``: the reference)."""
    sig = s[0].sig
    d1 = sig.d1_hat
    d2 = sig.d2_hat
    # With encoders the speeds are not measured (NaN, fjm_gym.sensors): the base's observer
    # estimates stand in for them (never the true state).
    qd = meas[1] if not math.isnan(meas[1]) else sig.x2_hat
    thd = meas[3] if not math.isnan(meas[3]) else sig.x4_hat
    obs[0] = _slog((meas[0] - ref[0]) / 1e-4)
    obs[1] = _slog((qd - ref[1]) / 1e-3)
    obs[2] = _slog((meas[0] - meas[2]) / 1e-2)
    obs[3] = _slog((thd - ref[1]) / 1e-2)
    obs[4] = ref[0]
    obs[5] = ref[1]
    obs[6] = ref[2]
    obs[7] = math.sin(meas[0])
    obs[8] = d1 / 10.0
    obs[9] = d2 / 100.0
    obs[10] = _slog((d1 - d_prev[0]) / 1e-2)
    obs[11] = _slog((d2 - d_prev[1]) / 1e-1)
    obs[12] = _slog(sig.torque_command)
    obs[13] = prev_action
    for i in range(obs.shape[0]):
        if obs[i] > 10.0:
            obs[i] = 10.0
        elif obs[i] < -10.0:
            obs[i] = -10.0
    d_prev[0] = d1
    d_prev[1] = d2


@njit
def residual_agent_step(kind, s, c, u_max, plant, sensor, act, x, k0, dist_terms, ref_terms, noise, terms, scratch, n,
                        channel, target, filt, filt_coef, k1, k1_limit, out, meas, d_prev, prev_action, action_scale, obs,
                        copy):
    """One agent step in one call: :func:`residual_control_steps` then :func:`residual_observation`.

    ``s``, ``plant``, ``act``, ``out``, ``meas`` are record arrays (:mod:`fjm_agents.records`,
    :mod:`fjm_gym.records`) of which the records of ``copy`` are used (0 for one env; the vector
    env passes its arrays of all copies, as a slice per copy would cost reference counting);
    ``c`` and ``sensor`` have length 1.
    The observation's "previous action" is ``prev_action`` when the action is held
    (``filt_coef`` 1), else the applied action at the step's end, ``filt[0] / action_scale``.

    Every plain array must be C-contiguous: the control steps read borrowed views of them
    (:mod:`fjm_gym._views`). Needed: without them numba counts references to the arrays at every
    control step. Measured side by side (CPU time per control step of the vector env's 64 copies,
    two loaded cores, load 4.7, before the controller's state became a record): 398 ns before
    (plain arrays, time-only terms computed at each step), 442 ns with the vector env's shared
    time-only terms but plain arrays, 244 ns with views but without the shared terms, 181 ns with
    both (``python benchmarks/bench_residual_vector.py`` measures the last).
    """
    plant, sensor, act, out, meas = plant[copy], sensor[0], act[copy], out[copy], meas[copy]
    state, x, filt = s[copy], borrow(x), borrow(filt)
    noise, dist_terms, ref_terms = borrow_matrix(noise), borrow_matrix(dist_terms), borrow_matrix(ref_terms)
    terms, scratch = borrow_matrix(terms), borrow(scratch)
    done, diverged, sum_e2, max_e, sum_u2 = residual_control_steps(
        kind, state, c[0], u_max, plant, sensor, act, x, k0, dist_terms, ref_terms, noise, terms, scratch, n, channel,
        target, filt, filt_coef, k1, k1_limit, out, meas)
    shown = prev_action if filt_coef == 1.0 else filt[0] / action_scale
    residual_observation(meas.x, out.ref, s[copy:copy + 1], borrow(d_prev), shown, borrow(obs))
    return done, diverged, sum_e2, max_e, sum_u2
