"""Compiled inner loop of FJMResidual-v0: N control steps of base controller + plant."""

from __future__ import annotations

import functools
import math

import numba
import numpy as np

from fjm_agents.runners.closed_loop_step import closed_loop_step, closed_loop_step_for
from fjm_agents.controllers.registry import spec_of
from fjm_agents.runners.residual_channels import CHANNEL_ALPHA1, CHANNEL_K1_SCALE, CHANNEL_TORQUE, residual_inputs
from fjm_gym._jit import Kernel, njit, njit_inline, specialise
from fjm_gym._views import borrow, borrow_matrix, borrow_prefix, borrow_row
from fjm_gym.disturbances import disturbance_state_part
from fjm_gym.dynamics import step_time_terms

__all__ = ["CHANNEL_ALPHA1", "CHANNEL_TORQUE", "CHANNEL_K1_SCALE", "residual_inputs", "residual_control_steps",
           "residual_observation", "agent_observation", "residual_agent_step", "agent_step_for"]

#: The closed loop's record type of the base controller (each compiled copy's, :func:`agent_step_for`):
#: the episode record's first fields, handed to the one step as such (:func:`fjm_gym._views.borrow_prefix`),
#: so that the step is the episode runner's, compiled once.
_CLOSED_LOOP = None


@njit_inline
def residual_control_steps(g, e, dist_terms, ref_terms, noise, terms, scratch, n, target, base_only):
    """Run ``n`` control steps of episode ``e`` with the agent's residual ``target`` held.

    :param g: the env's constants, a ``records.residual_constants`` record of the base (:class:`fjm_agents.controllers.records.ControllerRecords`)
        (the base controller ``g.c``, ``g.kind``, the sensor ``g.sensor``, the residual's settings
        ``g.residual`` and those of none, ``g.base_only_residual``).
    :param e: the episode, a ``records.residual_episode`` record, advanced
        in place: its closed loop's fields (``records.closed_loop``'s: the
        state ``e.x``, the base's state ``e.s``, the actuator ``e.act``, the true values ``e.out``
        at step ``e.k`` on entry, the last measurement ``e.meas``, the state parts ``e.b1, e.b2``)
        and the applied residual ``e.filt`` (not ``e.k``: the caller adds the steps done).
    :param dist_terms, ref_terms: the episode's disturbance and reference tables.
    :param noise: a ring buffer: step ``k`` reads row ``k % len(noise)``, which must hold row
        ``k`` of the env's noise stream (the caller keeps the table bounded that way).
    :param terms, scratch: the time-only terms of steps ``0 … len(terms) − 1``
        (:func:`fjm_gym.dynamics.fill_time_terms`, shared by the vector env's copies; zero rows:
        none); later steps compute theirs into ``scratch``
        (:func:`fjm_gym.dynamics.time_terms_width` floats): the same kernel with the same
        arguments, so the same numbers.
    :param target: the agent's residual (res: the channel's unit), reaching the base through
        the action filter and the channel (:func:`fjm_agents.runners.residual_channels.residual_inputs`).
    :param base_only: no residual at all (a reset's run-up to a snapshot start, the shadow run of
        ``reward_baseline="base"``): the residual's settings are ``g.base_only_residual``
        (``CHANNEL_NONE``: the step adds none) and ``e.filt`` is left alone.

    Each step is the one closed-loop step (:func:`fjm_agents.runners.closed_loop_step.closed_loop_step`),
    i.e. exactly ``env.step(base.predict(obs))`` of FJM-v0 (same kernels, same noise row ``k``),
    with the residual entering the base controller. Returns ``(steps done, diverged, Σ e1², max
    |e1|, Σ u²)`` over the true ``e1`` and the torque the plant received at each step.

    Inlined into :func:`residual_agent_step` (twice: the episode and the shadow run of
    ``reward_baseline="base"``), which hands it borrowed views of its arrays
    (:mod:`fjm_gym._views`).
    """
    if base_only:
        residual, applied = g.base_only_residual, 0.0
    else:
        residual, applied = g.residual, e.filt
    plant = e.plant
    x = e.x
    sum_e2 = 0.0
    max_e = 0.0
    sum_u2 = 0.0
    n_shared = terms.shape[0]
    n_noise = noise.shape[0]
    k0 = e.k
    e.b1, e.b2 = disturbance_state_part(x[1], x[3], dist_terms, plant.dist_scale)
    done = n
    diverged = False
    for j in range(n):
        k = k0 + j
        if k < n_shared:
            row = borrow_row(terms, k)
        else:
            row = scratch
            step_time_terms(k, plant.dt, plant.n_sub, dist_terms, ref_terms, row)
        # the episode record begins with the closed loop's fields: the step advances them in place
        diverged, u, applied = closed_loop_step(borrow_prefix(e, _CLOSED_LOOP), g.c, g.u_max, g.sensor, noise,
                                                k % n_noise, residual, target, applied, dist_terms, row, True)
        if diverged:
            done = j
            break
        sum_u2 += u * u
        e1 = e.out.e1
        sum_e2 += e1 * e1
        if abs(e1) > max_e:
            max_e = abs(e1)
    if not base_only:
        e.filt = applied
    return done, diverged, sum_e2, max_e, sum_u2


@njit
def _slog(x):
    return math.copysign(math.log1p(abs(x)), x)


@njit_inline
def residual_observation(e, shown):
    """Fill episode ``e``'s observation ``e.obs64`` (:data:`fjm_agents.residual.residual_env.OBSERVATION_NAMES`)
    from its last measurement ``e.meas``, its reference ``e.out.ref`` and its base's signals
    ``e.s.sig``, clipped to ±10, with ``shown`` as the previous action, and store the current
    estimates in ``e.d_prev`` for the next call (``e``: a
    ``records.residual_episode`` record)."""
    meas = e.meas.x
    ref = e.out.ref
    sig = e.s.sig
    d_prev = e.d_prev
    obs = e.obs64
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
    obs[13] = shown
    for i in range(obs.shape[0]):
        if obs[i] > 10.0:
            obs[i] = 10.0
        elif obs[i] < -10.0:
            obs[i] = -10.0
    d_prev[0] = d1
    d_prev[1] = d2


@njit_inline
def agent_observation(g, e, obs, i):
    """Row ``i`` of ``obs`` (float32): the agent's observation of episode ``e`` for the env's
    ``observation`` option (``g.full_observation``): the full one, ``e.obs64`` rounded to float32,
    or the reference one (:data:`fjm_agents.residual.residual_env.REFERENCE_OBSERVATION_NAMES`: y_d, ẏ_d,
    ÿ_d, y_d⁽³⁾/10, y_d⁽⁴⁾/100, the previous action), clipped to ±10."""
    o64 = e.obs64
    if g.full_observation != 0:
        for m in range(obs.shape[1]):
            obs[i, m] = np.float32(o64[m])
    else:
        y = e.out.ref
        obs[i, 0] = np.float32(min(max(y[0], -10.0), 10.0))
        obs[i, 1] = np.float32(min(max(y[1], -10.0), 10.0))
        obs[i, 2] = np.float32(min(max(y[2], -10.0), 10.0))
        obs[i, 3] = np.float32(min(max(y[3] / 10.0, -10.0), 10.0))
        obs[i, 4] = np.float32(min(max(y[4] / 100.0, -10.0), 10.0))
        obs[i, 5] = np.float32(min(max(o64[13], -10.0), 10.0))


@njit
def residual_agent_step(consts, episodes, shadows, i, dist_terms, ref_terms, noise, terms, scratch, n, action,
                        base_only, obs):
    """One agent step of episode ``i`` in one call: :func:`residual_control_steps`, with
    ``reward_baseline="base"`` the shadow base-only run over the same control steps, then the
    observation (:func:`residual_observation`, :func:`agent_observation`), the reward and the
    step's info values; ``e.k`` is advanced by the steps done and ``e.prev_action`` becomes
    ``action``. Both FJMResidual-v0 envs call it, so the reward is written here alone.

    :param consts: an array of one ``records.residual_constants`` record of the base (:class:`fjm_agents.controllers.records.ControllerRecords`).
    :param episodes: an array of ``records.residual_episode`` records
        (one for FJMResidualEnv; the vector env passes all its copies' with the copy's index
        ``i``, as a slice per copy would cost reference counting), of which record ``i`` is
        advanced.
    :param shadows: as many ``records.residual_episode`` records, the
        shadow base-only runs of ``reward_baseline="base"`` (``g.reward_baseline`` 1; else not
        read): record ``i`` starts as a copy of episode ``i`` at its reset, with ``alive`` 1, and
        runs the base controller alone over each agent step's control steps (the same noise rows
        and time-only terms); once it diverges ``alive`` is 0 and it is not run again.
    :param dist_terms, ref_terms, noise, terms, scratch: the episode's tables, as
        :func:`residual_control_steps` takes them.
    :param n: control steps (``action_every`` for an agent step; 0: only the observation, a reset's).
    :param action: the agent's action in [-1, 1]; the residual is ``action·residual_scale``.
    :param base_only: the base controller alone (:func:`residual_control_steps`: a reset's run-up
        and observation); the observation then shows the previous action 0, neither ``e.filt``
        nor ``e.prev_action`` changes, the shadow is not run and the reward is 0.
    :param obs: float32 observations, one row per episode: row ``i`` is written.
    :returns: ``(steps done, reward, time, e1_rms, e1_max, e1, torque, torque_rms, residual,
        diverged)``: FJMResidual-v0's reward (0 with ``base_only``) and the values of its step's
        info, in its order: the time ``e.k·dt`` (s) at the end, the RMS of the true ``e1`` (rad;
        NaN if diverged or with ``base_only``) and its max ``|e1|`` over the control steps,
        ``e1`` at the end, the base's torque ``sig.torque`` (N·m) at the last step, the RMS of
        the torque the plant received, ``action·residual_scale`` (res), whether the plant
        diverged.

    The reward: the divergence reward if the plant diverged, else ``−log10(1 + e1_rms /
    error_floor) − effort_weight·a² − chatter_weight·(a − a_prev)² − torque_weight·log10(1 +
    torque_rms / 1 N·m)``; relative to the base, the shadow's error and torque terms over the same
    steps are subtracted from the episode's first (so the base itself earns exactly 0). The
    observation's "previous action" is ``action`` when the action is held (``g.residual.filt_coef`` 1), else
    the applied action at the step's end, ``e.filt / residual_scale``.

    Every plain array must be C-contiguous: the control steps read borrowed views of them
    (:mod:`fjm_gym._views`), without which numba counts references to the arrays at every control
    step (``python benchmarks/bench_residual_vector.py``). The records
    (:mod:`fjm_agents.controllers.records`) need no view: a record and its nested fields point into their
    array without a reference count.
    """
    g = consts[0]
    e = episodes[i]
    target = 0.0 if base_only else action * g.residual_scale
    dist_b, ref_b, noise_b, terms_b, scratch_b = (borrow_matrix(dist_terms), borrow_matrix(ref_terms),
                                                  borrow_matrix(noise), borrow_matrix(terms), borrow(scratch))
    done, diverged, sum_e2, max_e, sum_u2 = residual_control_steps(
        g, e, dist_b, ref_b, noise_b, terms_b, scratch_b, n, target, base_only)
    e.k += done
    # The shadow base-only run over the same steps, while it has not diverged: its mean squares
    # over the agent step (none once it diverged: the plain reward).
    relative = False
    base_e2 = 0.0
    base_u2 = 0.0
    if g.reward_baseline != 0 and not base_only and not diverged:
        sh = shadows[i]
        if sh.alive != 0:
            sh.k = e.k - done
            sh_done, sh_diverged, sh_e2, _, sh_u2 = residual_control_steps(
                g, sh, dist_b, ref_b, noise_b, terms_b, scratch_b, done, 0.0, True)
            sh.k += sh_done
            if sh_diverged:
                sh.alive = 0
            else:
                relative = True
                base_e2 = sh_e2 / done
                base_u2 = sh_u2 / done
    if base_only:
        shown = 0.0
    elif g.residual.filt_coef == 1.0:
        shown = action
    else:
        shown = e.filt / g.residual_scale
    residual_observation(e, shown)
    agent_observation(g, e, obs, i)
    reward = 0.0
    e_rms = math.nan
    if not base_only:
        # Python's ``(a - a_prev) ** 2`` is libm's pow, which differs from a product in the last
        # bit for about 1 % of float32 pairs; the exponent read at run time keeps LLVM from
        # making pow(x, 2.0) a product (the bit-for-bit tests against recorded runs need pow).
        penalty = g.effort_weight * action * action + g.chatter_weight * math.pow(action - e.prev_action,
                                                                                  g.chatter_exponent)
        e.prev_action = action
        if diverged:
            reward = g.divergence_reward
        else:
            e_rms = math.sqrt(sum_e2 / done)
            error_term = math.log10(1.0 + e_rms / g.error_floor)
            torque_term = math.log10(1.0 + math.sqrt(sum_u2 / done)) if g.torque_weight != 0.0 else 0.0
            if relative:  # differences first, so the base itself earns exactly 0
                error_term -= math.log10(1.0 + math.sqrt(base_e2) / g.error_floor)
                if g.torque_weight != 0.0:
                    torque_term -= math.log10(1.0 + math.sqrt(base_u2))
            reward = -error_term - penalty
            if g.torque_weight != 0.0:
                reward -= g.torque_weight * torque_term
    return (done, reward, e.k * g.dt, e_rms, max_e, e.out.e1, e.s.sig.torque, math.sqrt(sum_u2 / max(done, 1)),
            action * g.residual_scale, diverged)


@functools.cache
def agent_step_for(kind: str) -> Kernel:
    """:func:`residual_agent_step` compiled for the base controller ``kind`` alone (a registered
    name, :mod:`fjm_agents.controllers.registry`; ``"none"``: no base)."""
    loop_type = numba.from_dtype(spec_of(kind).records.closed_loop)
    steps = specialise(residual_control_steps, kind, closed_loop_step=closed_loop_step_for(kind), _CLOSED_LOOP=loop_type)
    return specialise(residual_agent_step, kind, residual_control_steps=steps)
