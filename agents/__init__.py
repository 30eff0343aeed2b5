"""Reference policies (RBCFC, CBC, AFCFC) and their building blocks.

This folder is installed as the package ``fjm_agents`` (``import fjm_agents``): a top-level
``agents`` would collide with other distributions that install one (openai-agents).
"""

if __name__ != "fjm_agents":  # e.g. ``import agents`` from the repository's root folder
    raise ImportError(f"the repository's agents/ folder is the package fjm_agents (installed by `pip install -e .`): "
                      f"import it as `import fjm_agents`, not `import {__name__}`")

from fjm_agents import afcfc, cbc, ladrc, rbcfc
from fjm_agents.afcfc import AFCFC
from fjm_agents.cbc import CBC
from fjm_agents.ladrc import LADRC
from fjm_agents.rbcfc import RBCFC
from fjm_agents.registry import POLICIES, ControllerSpec, register
from fjm_gym import __version__  # one version for both packages of the distribution

__all__ = ["RBCFC", "CBC", "AFCFC", "LADRC", "POLICIES", "ControllerSpec", "register", "make_policy", "__version__"]

# The package's controllers, each one module that declares its SPEC (fjm_agents.registry): a new
# controller is its module and its entry here.
for _module in (rbcfc, cbc, afcfc, ladrc):
    register(_module.SPEC)


def make_policy(name: str, env=None, **kwargs):
    """Build a reference policy by name (a key of :data:`POLICIES`: ``rbcfc``, ``cbc``, ``afcfc``,
    ``ladrc``, and any controller registered with :func:`register`)."""
    if not isinstance(name, str) or name not in POLICIES:
        raise ValueError(f"unknown controller {name!r}; allowed: {sorted(POLICIES)}")
    return POLICIES[name](env, **kwargs)
