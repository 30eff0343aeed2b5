"""The controllers: RBCFC, CBC, AFCFC and LADRC, their registry and the records they keep.

Each controller is one module that declares its :class:`~fjm_agents.controllers.registry.ControllerSpec`;
importing this package registers the package's own (a new controller is its module and its line
below).
"""

from fjm_agents.controllers import afcfc, cbc, ladrc, rbcfc
from fjm_agents.controllers.registry import POLICIES, ControllerSpec, make_policy, register

__all__ = ["POLICIES", "ControllerSpec", "make_policy", "register"]

for _module in (rbcfc, cbc, afcfc, ladrc):
    register(_module.SPEC)
