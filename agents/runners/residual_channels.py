"""Where a learned residual enters a base controller (FJMResidual-v0's ``residual`` option)."""

from __future__ import annotations

import math

from fjm_gym._jit import njit_inline

__all__ = ["CHANNEL_NONE", "CHANNEL_ALPHA1", "CHANNEL_TORQUE", "CHANNEL_K1_SCALE", "residual_inputs"]

#: What the agent's residual acts on; ``CHANNEL_NONE``: no residual (the base controller alone).
CHANNEL_NONE, CHANNEL_ALPHA1, CHANNEL_TORQUE, CHANNEL_K1_SCALE = -1, 0, 1, 2


@njit_inline
def residual_inputs(settings, target, applied, e1):
    """The residuals ``(α1, torque)`` of one control step, and the action now applied.

    :param settings: the residual's settings, a :data:`fjm_agents.controllers.records.RESIDUAL_SETTINGS_DTYPE`
        record (``channel``, ``filt_coef``, ``k1``, ``k1_limit``); its channel is not ``CHANNEL_NONE``.
    :param target: the agent's residual (the channel's unit).
    :param applied: the action applied at the previous control step.
    :param e1: the measured tracking error (rad), read by ``CHANNEL_K1_SCALE``.

    ``filt_coef`` 1 holds the agent's ``target`` (the plain residual, bit for bit); a coefficient
    in (0, 1) moves the applied action towards it by that fraction of the gap (``1 − exp(−dt/τ)``:
    the exact zero-order-hold discretisation of the first-order lag ``τ ḟ = a − f``). Then ``channel``:

    * ``CHANNEL_ALPHA1``: the applied action (rad/s) is added to α1;
    * ``CHANNEL_TORQUE``: it (N·m) is added to the torque;
    * ``CHANNEL_K1_SCALE``: it is ln of a gain factor ``m``: the α1 law becomes
      ``α1 = −m·k1·e1 + ẏ_d`` with the measured ``e1``, i.e. the residual ``−(m − 1)·k1·e1``
      (learned gain scheduling of k1), clipped to ``±k1_limit`` (rad/s).
    """
    filt_coef = settings.filt_coef
    f = target if filt_coef == 1.0 else applied + filt_coef * (target - applied)
    channel = settings.channel
    if channel == CHANNEL_ALPHA1:
        return f, 0.0, f
    if channel == CHANNEL_TORQUE:
        return 0.0, f, f
    a1 = -(math.exp(f) - 1.0) * settings.k1 * e1
    k1_limit = settings.k1_limit
    if a1 > k1_limit:
        a1 = k1_limit
    elif a1 < -k1_limit:
        a1 = -k1_limit
    return a1, 0.0, f
