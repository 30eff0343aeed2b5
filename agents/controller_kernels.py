"""Each controller's step as the compiled closed loops call it, by the controller's name.

A closed loop is written once for any controller (:func:`fjm_agents.closed_loop_step.closed_loop_step`)
and compiled for each controller apart (:func:`fjm_agents.closed_loop_step.closed_loop_step_for`):
it calls ``controller_step(s, c, x, sin_x1, r, alpha1_residual, torque_residual, u_max, signals)``,
the step given here, and returns the applied torque (N·m). Only the loops' modules import this
one, inside the functions that specialise them, so that a compiled loop reaches the sources of its
own controller alone (:mod:`fjm_gym._cache`).

(``policy.predict`` calls each controller's own kernel, :meth:`fjm_agents.policy.ReferencePolicy.predict`.)
"""

from __future__ import annotations

from fjm_agents.afcfc import afcfc_step
from fjm_agents.cbc import cbc_step
from fjm_agents.controller_ids import AFCFC_ID, CBC_ID, KIND_IDS, NONE_ID, RBCFC_ID
from fjm_agents.rbcfc import rbcfc_act_sin
from fjm_agents.signals import residual_only_step
from fjm_gym._jit import Kernel

__all__ = ["KIND_IDS", "RBCFC_ID", "CBC_ID", "AFCFC_ID", "NONE_ID", "CONTROLLER_STEPS", "residual_only_step",
           "controller_step_of"]


#: The step of each controller (a key of :data:`KIND_IDS`), with the arguments above.
CONTROLLER_STEPS: dict[str, Kernel] = {"rbcfc": rbcfc_act_sin, "cbc": cbc_step, "afcfc": afcfc_step,
                                       "none": residual_only_step}


def controller_step_of(kind: str) -> Kernel:
    """The step of the controller ``kind`` (a key of :data:`KIND_IDS`)."""
    if kind not in CONTROLLER_STEPS:
        raise ValueError(f"kind must be one of {sorted(CONTROLLER_STEPS)}, got {kind!r}")
    return CONTROLLER_STEPS[kind]
