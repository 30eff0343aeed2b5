"""A reference controller's signals, shared by all controllers and loops, and the torque they apply.

Each controller keeps one state record per environment (:class:`fjm_agents.controllers.records.ControllerRecords`):
``s.sig``, the *signals* it computed at the last control step (what the paper plots: d̂_i, α_i,
z_i, z_id, ξ_i, e_i, v_i, the torque; :data:`SIGNALS`), then its own *internal states*, which are
advanced over the control period after the torque is computed. The fields and their units are in
:mod:`fjm_agents.controllers.records`.
"""

from __future__ import annotations

from fjm_agents.controllers.records import SIGNALS  # noqa: F401  (re-exported)
from fjm_gym._jit import njit_inline
from fjm_gym.actuator import action_of_torque

__all__ = ["SIGNALS", "apply_torque", "residual_only_step"]



@njit_inline
def apply_torque(s, u_cmd, residual_torque, u_max):
    """Add the residual, clip to ±u_max, round as a float32 action; record and return the torque.

    ``s`` is the controller's state record. The env receives ``action = float32(u/u_max)`` and
    applies ``float64(action)·u_max``, so this is exactly the torque the plant sees (reading
    note 16: the observer must be fed it).
    """
    a = action_of_torque(u_cmd + residual_torque, u_max)
    u = a * u_max
    sig = s.sig
    sig.torque_command = u_cmd
    sig.action = a
    sig.torque = u
    return u


@njit_inline
def residual_only_step(s, c, x, sin_x1, r, alpha1_residual, torque_residual, u_max, signals):
    """The closed loops' step without a base controller (FJMResidual-v0's ``base="none"``,
    :data:`fjm_agents.controllers.registry.NONE`): the torque is the residual alone."""
    return apply_torque(s, 0.0, torque_residual, u_max)
