"""The one closed-loop step: measurement → controller (+ residual) → actuator → plant → divergence.

Every compiled closed loop is this step in a loop: the episode runner
(:func:`fjm_agents.closed_loop.run_closed_loop`, behind :func:`~fjm_agents.closed_loop.simulate`
and :func:`~fjm_agents.batch.run_batch`) and FJMResidual-v0's control steps
(:func:`fjm_agents.residual_kernel.residual_control_steps`). They differ only in what they do
around it (record, accumulate metrics, hold an agent's action). The plant side is FJM-v0's own
(:func:`fjm_gym.step_kernel.plant_period`), so a loop of this step is ``env.step(policy.predict(obs))``
bit for bit.
"""

from __future__ import annotations

import math

from fjm_agents.controller_kernels import RBCFC_ID, controller_act_sin
from fjm_agents.residual_channels import residual_inputs
from fjm_gym._jit import njit_inline
from fjm_gym._views import borrow_span
from fjm_gym.step_kernel import measure, plant_period

__all__ = ["closed_loop_step"]


@njit_inline
def closed_loop_step(kind, s, c, u_max, act, x, out, meas, noise, i, noisy, noise_std, bound, sensor,
                     res_channel, res_target, res_applied, res_filt_coef, res_k1, res_k1_limit,
                     dt, n_sub, p, w2_in, dist_terms, dist_scale, row, b1_0, b2_0):
    """One control step of controller ``kind`` on the FJM plant, from the state ``x``.

    1. measurement: ``meas`` = the measured state and the reference, from ``out`` (the true values
       at ``x``) with noise row ``i`` and the sensor constants ``sensor``
       (:func:`fjm_gym.step_kernel.measure`);
    2. residual (``res_channel`` ≥ 0, :func:`fjm_agents.residual_channels.residual_inputs` with the
       agent's ``res_target`` and the previously applied ``res_applied``);
    3. controller (:func:`fjm_agents.controller_kernels.controller_act_sin`; state record ``s``,
       constants record ``c``, :mod:`fjm_agents.records`), which records the float32 action
       (``s.sig.action``) as ``policy.predict`` returns it;
    4. actuator, plant over ``dt``, divergence (:func:`fjm_gym.step_kernel.plant_period` with the
       actuator vector ``act``, advanced in place, the step's time-only terms ``row`` and the state
       parts ``b1_0, b2_0`` at ``x``).

    :returns: ``(diverged, u, applied, b1, b2)``: whether the plant left its bounds (``x``,
        ``out`` as before the step), the torque the plant received (N·m, the period's mean), the
        residual action applied now, and the state parts at the new state (the next step's ``b1_0, b2_0``).
    """
    measure(out, noise, i, noisy, noise_std, bound, sensor, meas)
    sin_q = math.sin(x[0])
    # The RBCFC needs sin of the measured q, the plant's first RK4 stage sin of the true q: one
    # sin when they are the same number (a zero is left out: ±0 are equal but their sines differ in sign).
    if meas[0] == x[0] and x[0] != 0.0:
        sin_m = sin_q
    elif kind == RBCFC_ID:
        sin_m = math.sin(meas[0])
    else:
        sin_m = 0.0  # not read by the other controllers
    a1_res = 0.0
    u_res = 0.0
    if res_channel >= 0:
        a1_res, u_res, res_applied = residual_inputs(res_channel, res_target, res_applied, res_filt_coef, res_k1,
                                                     res_k1_limit, meas[0] - meas[4])
    # borrowed views (fjm_gym._views): a slice per step would cost reference counting in the loop
    controller_act_sin(kind, s, c, borrow_span(meas, 0, 4), sin_m, borrow_span(meas, 4, 5), a1_res, u_res, u_max)
    diverged, _, u, b1, b2 = plant_period(x, s.sig.action, u_max, act, dt, n_sub, p, w2_in, dist_terms, dist_scale,
                                          row, sin_q, b1_0, b2_0, bound, out)
    return diverged, u, res_applied, b1, b2
