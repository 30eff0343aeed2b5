"""The actuator model of FJM-v0: from the normalised action to the torque the plant receives.

Called from the one closed-loop step (:func:`fjm_gym.step_kernel.plant_period`, which every
runner goes through: FJM-v0's ``step``, the vector env, the compiled closed loops), so a new
actuator model (torque slew limit, first-order lag) is written here once and every runner has it.

The model: the action is clipped to ``[-1, 1]`` and ``c = action · u_max`` (N·m) is the commanded
torque (so ``u_max`` is the torque limit); the motor's torque ``u`` follows it through an optional
slew-rate limit R (``FJMConfig.torque_rate_limit``, N·m/s) and an optional first-order lag τ
(``FJMConfig.torque_lag``, s), a current-controlled servo amplifier's two dynamic limits:

``u̇ = S_R((c − u)/τ)``  (``S_R`` clips to ``[−R, R]``; τ = 0: ``u̇ = R·sign(c − u)`` until ``u = c``)

With ``c`` held over the control period this is solved exactly (a ramp at ±R while
``|c − u| > Rτ``, then the exponential approach); the plant receives the *mean* of ``u`` over the
period, held over its RK4 sub-steps (the exact torque impulse of the period), and ``u`` at the end
of the period is the actuator's state for the next one (``act.u``, zero at reset: the motor
starts without torque). Both off (the default): ``u = c``, exactly today's numbers. The controllers' side of the action channel,
:func:`action_of_torque`, is here too: a reference policy returns ``float32(u / u_max)``
(stable-baselines3's action dtype), so the compiled loops round exactly as
``env.step(policy.predict(obs))`` does.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from fjm_gym._jit import njit_inline
from fjm_gym.records import ACTUATOR

__all__ = ["clip_action", "torque_of_action", "action_of_torque", "new_actuator", "reset_actuator", "actuate",
           "check_actuator_option"]


@njit_inline
def clip_action(a):
    """``a`` clipped to ``[-1, 1]`` (a NaN stays NaN: the callers check finiteness first)."""
    if a < -1.0:
        return -1.0
    if a > 1.0:
        return 1.0
    return a


@njit_inline
def torque_of_action(a, u_max):
    """The torque (N·m) the plant receives over the control period for the action ``a``.

    :param a: the normalised action (float64; clipped to ``[-1, 1]``).
    :param u_max: the torque of the action 1 (N·m).
    :returns: ``(a_clipped, u)``: the action as applied and the torque.
    """
    a = clip_action(a)
    return a, a * u_max


@njit_inline
def action_of_torque(u, u_max):
    """The action a controller sends for the torque ``u`` (N·m): ``u / u_max`` clipped to
    ``[-1, 1]`` and rounded to float32, as ``policy.predict`` returns it."""
    return float(np.float32(clip_action(u / u_max)))


def check_actuator_option(name: str, value: Any) -> float | None:
    """``value`` of the option ``name`` (``torque_rate_limit`` or ``torque_lag``) as a float, or None
    (off); raises ``TypeError``/``ValueError`` naming the option unless it is None or a finite number > 0."""
    if value is None:
        return None
    what = f"{name} must be None (off) or a finite number > 0 ({_UNITS[name]}), got {value!r}"
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TypeError(what)
    try:
        ok = math.isfinite(value) and value > 0
    except OverflowError:  # an int beyond float64
        ok = False
    if not ok:
        raise ValueError(what)
    return float(value)


_UNITS = {"torque_rate_limit": "N·m/s", "torque_lag": "s"}


def new_actuator(torque_rate_limit: float | None, torque_lag: float | None, dt: float) -> np.ndarray:
    """An actuator at rest (no torque): a :data:`fjm_gym.records.ACTUATOR` array of length 1.

    :param torque_rate_limit: slew-rate limit R of the torque (N·m/s, > 0) or None (off).
    :param torque_lag: time constant τ of the first-order lag (s, > 0) or None (off).
    :param dt: control period (s).
    """
    rate = math.inf if torque_rate_limit is None else float(torque_rate_limit)
    tau = 0.0 if torque_lag is None else float(torque_lag)
    act = np.zeros(1, ACTUATOR)
    a = act[0]
    a["rate"] = rate
    a["tau"] = tau
    a["decay"] = math.exp(-dt / tau) if tau > 0.0 else 0.0
    a["mean"] = tau * -math.expm1(-dt / tau) / dt if tau > 0.0 else 0.0
    a["direct"] = int(tau == 0.0 and rate == math.inf)
    a["u"] = 0.0
    return act


@njit_inline
def reset_actuator(act):
    """Back to rest at an episode's start: the motor has no torque (``act``: an actuator's record)."""
    act.u = 0.0


@njit_inline
def actuate(a, u_max, act, dt):
    """The torque (N·m) the plant receives over the control period for the action ``a``, and
    the actuator's state ``act.u`` advanced to the period's end (module docstring).

    :param a: the normalised action (float64; clipped to ``[-1, 1]``).
    :param u_max: the torque of the action 1 (N·m).
    :param act: the actuator's record (:data:`fjm_gym.records.ACTUATOR`, :func:`new_actuator`), advanced in place.
    :param dt: control period (s).
    :returns: ``(a_clipped, u)``: the action as applied and the mean torque over the period.
    """
    a, c = torque_of_action(a, u_max)
    if act.direct != 0:  # no dynamics: the torque is the command (the paper's model)
        act.u = c
        return a, c
    rate, tau = act.rate, act.tau
    u0 = act.u
    d = c - u0
    gap = abs(d) - rate * tau  # how far beyond the lag's linear range (|c − u| ≤ Rτ) the torque is
    s = 1.0 if d >= 0.0 else -1.0
    if gap > 0.0:  # slewing at ±R first, for t_s = gap/R
        t_s = gap / rate
        if t_s >= dt:  # all period long
            act.u = u0 + s * rate * dt
            return a, u0 + s * rate * (0.5 * dt)
        u_s = u0 + s * gap  # where the slew ends: |c − u_s| = Rτ
        h = dt - t_s
        if tau == 0.0:  # a pure slew limiter reaches the command
            act.u = c
            return a, (t_s * 0.5 * (u0 + c) + h * c) / dt
        decay = math.exp(-h / tau)
        act.u = c - (c - u_s) * decay
        return a, (t_s * 0.5 * (u0 + u_s) + h * c - (c - u_s) * tau * (1.0 - decay)) / dt
    if tau == 0.0:  # within one period's reach of a pure slew limiter with |d| = 0
        act.u = c
        return a, c
    act.u = c - d * act.decay
    return a, c - d * act.mean
