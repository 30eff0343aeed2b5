"""Reference policies (RBCFC, CBC, AFCFC, LADRC), what runs them, and residual RL on top of them.

The sub-packages are layers, each importing only those before it:

* :mod:`fjm_agents.common`: argument checks of the commands, the memory bound, held-out seeds;
* :mod:`fjm_agents.blocks`: the paper's building blocks (RESO, command filters, compensation,
  fuzzy approximator, observers);
* :mod:`fjm_agents.controllers`: the controllers, their registry, records and presets;
* :mod:`fjm_agents.runners`: the closed-loop step, the episode runner, the batch simulator, metrics;
* :mod:`fjm_agents.residual`: FJMResidual-v0, its vector env, residual initialisation, training;
* :mod:`fjm_agents.commands`: the ``fjm-*`` commands and their reports.

This folder is installed as the package ``fjm_agents`` (``import fjm_agents``): a top-level
``agents`` would collide with other distributions that install one (openai-agents).
"""

if __name__ != "fjm_agents":  # e.g. ``import agents`` from the repository's root folder
    raise ImportError(f"the repository's agents/ folder is the package fjm_agents (installed by `pip install -e .`): "
                      f"import it as `import fjm_agents`, not `import {__name__}`")

from fjm_agents.controllers import POLICIES, ControllerSpec, make_policy, register
from fjm_agents.controllers.afcfc import AFCFC
from fjm_agents.controllers.cbc import CBC
from fjm_agents.controllers.ladrc import LADRC
from fjm_agents.controllers.rbcfc import RBCFC
from fjm_gym import __version__  # one version for both packages of the distribution

__all__ = ["RBCFC", "CBC", "AFCFC", "LADRC", "POLICIES", "ControllerSpec", "register", "make_policy", "__version__"]
