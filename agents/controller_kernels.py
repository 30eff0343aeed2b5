"""Dispatch from a controller id to its compiled step, for loops written once for all three.

(``policy.predict`` calls each controller's own kernel, :meth:`fjm_agents.policy.ReferencePolicy.predict`.)
"""

from __future__ import annotations

from fjm_agents.afcfc import afcfc_act
from fjm_agents.cbc import cbc_act
from fjm_agents.controller_ids import AFCFC_ID, CBC_ID, KIND_IDS, NONE_ID, RBCFC_ID
from fjm_agents.rbcfc import rbcfc_act, rbcfc_act_sin
from fjm_agents.signals import apply_torque
from fjm_gym._jit import njit, njit_inline

__all__ = ["KIND_IDS", "RBCFC_ID", "CBC_ID", "AFCFC_ID", "NONE_ID", "controller_act", "controller_act_sin"]


@njit
def controller_act(kind, s, c, x, r, alpha1_residual, torque_residual, u_max):
    """One control step of controller ``kind``; returns the applied torque (N·m).

    ``kind == NONE_ID`` is "no base controller": the torque is the residual alone.
    """
    if kind == RBCFC_ID:
        return rbcfc_act(s, c, x, r, alpha1_residual, torque_residual, u_max)
    if kind == CBC_ID:
        return cbc_act(s, c, x, r, alpha1_residual, torque_residual, u_max)
    if kind == AFCFC_ID:
        return afcfc_act(s, c, x, r, alpha1_residual, torque_residual, u_max)
    return apply_torque(s, 0.0, torque_residual, u_max)


@njit_inline
def controller_act_sin(kind, s, c, x, sin_x1, r, alpha1_residual, torque_residual, u_max, signals):
    """:func:`controller_act` with ``sin x[0]`` given (used by the RBCFC; the others compute
    what they need themselves). Same result as :func:`controller_act` when ``sin_x1`` is
    ``math.sin(x[0])``; with ``signals`` False the RBCFC leaves its plotted signals unwritten
    (:func:`fjm_agents.rbcfc.rbcfc_act_sin`; the other controllers write theirs always)."""
    if kind == RBCFC_ID:
        return rbcfc_act_sin(s, c, x, sin_x1, r, alpha1_residual, torque_residual, u_max, signals)
    return controller_act(kind, s, c, x, r, alpha1_residual, torque_residual, u_max)
