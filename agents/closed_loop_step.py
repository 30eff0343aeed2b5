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
from fjm_gym.step_kernel import measure, plant_period

__all__ = ["closed_loop_step"]


@njit_inline
def closed_loop_step(kind, s, c, u_max, plant, sensor, act, x, out, meas, noise, i,
                     residual, res_target, res_applied, dist_terms, row, b1_0, b2_0):
    """One control step of controller ``kind`` on the FJM plant, from the state ``x``.

    1. measurement: ``meas`` (:data:`fjm_gym.records.MEASUREMENT`) = the measured state and the
       reference, from ``out`` (:data:`fjm_gym.records.TRUE_VALUES`, the true values at ``x``)
       with noise row ``i`` and the sensor's record ``sensor`` (:func:`fjm_gym.step_kernel.measure`);
    2. residual (``residual``: a :data:`fjm_agents.records.RESIDUAL_SETTINGS_DTYPE` record;
       with ``residual.channel`` ≥ 0, :func:`fjm_agents.residual_channels.residual_inputs` with the
       agent's ``res_target`` and the previously applied ``res_applied``);
    3. controller (:func:`fjm_agents.controller_kernels.controller_act_sin`; state record ``s``,
       constants record ``c`` (:mod:`fjm_agents.records`), its torque of action 1 ``u_max``), which
       records the float32 action ``s.sig.action`` as ``policy.predict`` returns it;
    4. actuator, plant over ``plant.dt``, divergence (:func:`fjm_gym.step_kernel.plant_period`
       with the plant's record ``plant``, the actuator's record ``act``, advanced in place, the
       step's time-only terms ``row`` and the state parts ``b1_0, b2_0`` at ``x``).

    :returns: ``(diverged, u, applied, b1, b2)``: whether the plant left its bounds (``x``,
        ``out`` as before the step), the torque the plant received (N·m, the period's mean), the
        residual action applied now, and the state parts at the new state (the next step's ``b1_0, b2_0``).
    """
    exact = measure(sensor, plant.bound, out, noise, i, meas)
    mx = meas.x
    mref = meas.ref
    sin_q = math.sin(x[0])
    # The RBCFC needs sin of the measured q, the plant's first RK4 stage sin of the true q: one sin
    # when they are the same number: a reading of the true state (``out.x`` is ``x``), told by the
    # sensor's record (a test of the numbers alone made the batch simulator's RBCFC episodes 4 %
    # slower), or an equal reading (a zero is left out: ±0 are equal but their sines differ in sign).
    if exact or (mx[0] == x[0] and x[0] != 0.0):
        sin_m = sin_q
    elif kind == RBCFC_ID:
        sin_m = math.sin(mx[0])
    else:
        sin_m = 0.0  # not read by the other controllers
    a1_res = 0.0
    u_res = 0.0
    if residual.channel >= 0:
        a1_res, u_res, res_applied = residual_inputs(residual, res_target, res_applied, mx[0] - mref[0])
    # meas.x and meas.ref are views of the record's memory, without reference counting
    controller_act_sin(kind, s, c, mx, sin_m, mref, a1_res, u_res, u_max)
    diverged, _, u, b1, b2 = plant_period(plant, x, s.sig.action, act, dist_terms, row, sin_q, b1_0, b2_0, out)
    return diverged, u, res_applied, b1, b2
