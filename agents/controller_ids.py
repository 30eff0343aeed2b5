"""The controllers' ids in the compiled loops (:mod:`fjm_agents.controller_kernels` dispatches on them).

A module of its own, importing nothing: the policy base class and the runners need the ids,
and the dispatch module imports every controller, which imports the policy base class.
"""

from __future__ import annotations

__all__ = ["RBCFC_ID", "CBC_ID", "AFCFC_ID", "NONE_ID", "KIND_IDS", "KIND_NAMES"]

#: ``NONE_ID``: no base controller (FJMResidual-v0's ``base="none"``: the torque is the residual alone).
RBCFC_ID, CBC_ID, AFCFC_ID, NONE_ID = 0, 1, 2, 3
KIND_IDS = {"rbcfc": RBCFC_ID, "cbc": CBC_ID, "afcfc": AFCFC_ID, "none": NONE_ID}
#: Id -> name, the inverse of :data:`KIND_IDS`.
KIND_NAMES = {i: name for name, i in KIND_IDS.items()}
