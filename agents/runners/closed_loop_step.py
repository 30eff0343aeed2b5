"""The one closed-loop step: measurement → controller (+ residual) → actuator → plant → divergence.

Every compiled closed loop is this step in a loop: the episode runner
(:func:`fjm_agents.runners.closed_loop.run_closed_loop`, behind :func:`~fjm_agents.runners.closed_loop.simulate`
and :func:`~fjm_agents.runners.batch.run_batch`) and FJMResidual-v0's control steps
(:func:`fjm_agents.residual.residual_kernel.residual_control_steps`). They differ only in what they do
around it (record, accumulate metrics, hold an agent's action). What it advances is one record of
the closed loop's per-episode state (:attr:`fjm_agents.controllers.records.ControllerRecords.closed_loop`), which the
episode runner takes as an array of one and FJMResidual-v0's episode record begins with. The plant
side is FJM-v0's own (:func:`fjm_gym.step_kernel.plant_period`), so a loop of this step is
``env.step(policy.predict(obs))`` bit for bit.
"""

from __future__ import annotations

import functools
import math

from fjm_agents.controllers.registry import spec_of
from fjm_agents.runners.residual_channels import residual_inputs
from fjm_gym._jit import Kernel, njit_inline, placeholder, specialise
from fjm_gym._views import borrow
from fjm_gym.step_kernel import measure, plant_period

__all__ = ["closed_loop_step", "closed_loop_step_for"]

#: The controller's step (:attr:`fjm_agents.controllers.registry.ControllerSpec.step`), given by :func:`closed_loop_step_for`.
controller_step = placeholder("controller_step", "closed_loop_step_for(kind)")
#: Whether the controller's step takes ``sin`` of the measured ``q`` (:attr:`~fjm_agents.controllers.registry.ControllerSpec.measured_sin`),
#: a constant of each compiled copy.
MEASURED_SIN = False


@njit_inline
def closed_loop_step(loop, c, u_max, sensor, noise, i, residual, res_target, res_applied, dist_terms, row, signals):
    """One control step of the controller this copy is compiled for (:func:`closed_loop_step_for`)
    on the FJM plant, advancing the closed loop ``loop``.

    ``loop`` is a closed-loop record (:attr:`fjm_agents.controllers.records.ControllerRecords.closed_loop`; or a record that begins
    with its fields: FJMResidual-v0's episode, :attr:`~fjm_agents.controllers.records.ControllerRecords.residual_episode`), read
    and advanced in place: the state ``loop.x``, the controller's state ``loop.s``, the actuator
    ``loop.act``, the true values ``loop.out`` (at ``loop.x`` on entry), the measurement
    ``loop.meas`` and the state parts ``loop.b1, loop.b2`` of ``(w1, w2)`` at ``loop.x``; the
    plant ``loop.plant`` is read only.

    1. measurement: ``loop.meas`` = the measured state and the reference, from ``loop.out`` with
       noise row ``i`` of ``noise`` and the sensor's record ``sensor``
       (:data:`fjm_gym.records.SENSOR`; :func:`fjm_gym.step_kernel.measure`);
    2. residual (``residual``: a :data:`fjm_agents.controllers.records.RESIDUAL_SETTINGS_DTYPE` record;
       with ``residual.channel`` ≥ 0, :func:`fjm_agents.runners.residual_channels.residual_inputs` with the
       agent's ``res_target`` and the previously applied ``res_applied``);
    3. controller (``controller_step``: the step of the controller this copy is compiled for,
       :attr:`fjm_agents.controllers.registry.ControllerSpec.step`; the state record
       ``loop.s``, the constants record ``c`` (:mod:`fjm_agents.controllers.records`), its torque of action 1
       ``u_max``), which records the float32 action ``loop.s.sig.action`` as ``policy.predict``
       returns it;
    4. actuator, plant over ``loop.plant.dt``, divergence (:func:`fjm_gym.step_kernel.plant_period`
       with the disturbance table ``dist_terms`` and the step's time-only terms ``row``).

    :returns: ``(diverged, u, applied)``: whether the plant left its bounds (then ``loop.x``,
        ``loop.out``, ``loop.act`` and ``loop.b1, loop.b2`` are as before the step), the torque
        the plant received (N·m, the period's mean) and the residual action applied now.
    """
    plant = loop.plant
    out = loop.out
    meas = loop.meas
    x = borrow(loop.x)  # (a record field too, but a C view of it is faster to index in the RK4 stages)
    exact = measure(sensor, plant.bound, out, noise, i, meas)
    mx = meas.x
    mref = meas.ref
    sin_q = math.sin(x[0])
    # A controller with measured_sin (the RBCFC) needs sin of the measured q, the plant's first RK4
    # stage sin of the true q: one sin
    # when they are the same number: a reading of the true state (``out.x`` is ``x``), told by the
    # sensor's record (cheaper than comparing the numbers: ``python benchmarks/bench_batch.py``), or
    # an equal reading (a zero is left out: ±0 are equal but their sines differ in sign).
    if exact or (mx[0] == x[0] and x[0] != 0.0):
        sin_m = sin_q
    elif MEASURED_SIN:
        sin_m = math.sin(mx[0])
    else:
        sin_m = 0.0  # not read by the other controllers
    a1_res = 0.0
    u_res = 0.0
    if residual.channel >= 0:
        a1_res, u_res, res_applied = residual_inputs(residual, res_target, res_applied, mx[0] - mref[0])
    # meas.x and meas.ref are views of the record's memory, without reference counting
    s = loop.s
    controller_step(s, c, mx, sin_m, mref, a1_res, u_res, u_max, signals)
    diverged, _, u, b1, b2 = plant_period(plant, x, s.sig.action, loop.act, dist_terms, row, sin_q, loop.b1, loop.b2,
                                          out)
    loop.b1 = b1
    loop.b2 = b2
    return diverged, u, res_applied


@functools.cache
def closed_loop_step_for(kind: str) -> Kernel:
    """:func:`closed_loop_step` compiled for the controller ``kind`` alone (a registered name,
    :mod:`fjm_agents.controllers.registry`): a loop of it compiles only that controller's code."""
    spec = spec_of(kind)
    return specialise(closed_loop_step, kind, controller_step=spec.step, MEASURED_SIN=spec.measured_sin)
