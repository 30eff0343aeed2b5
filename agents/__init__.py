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

import importlib.abc
import importlib.machinery
import sys
import warnings

from fjm_agents.controllers import POLICIES, ControllerSpec, make_policy, register
from fjm_agents.controllers.afcfc import AFCFC
from fjm_agents.controllers.cbc import CBC
from fjm_agents.controllers.ladrc import LADRC
from fjm_agents.controllers.rbcfc import RBCFC
from fjm_gym import __version__  # one version for both packages of the distribution

__all__ = ["RBCFC", "CBC", "AFCFC", "LADRC", "POLICIES", "ControllerSpec", "register", "make_policy", "__version__"]


# Module paths before the sub-packages (``fjm_agents.batch`` is now ``fjm_agents.runners.batch``):
# they still import, with a DeprecationWarning, until the next minor release.
_MOVED = {"memory": "common", "heldout": "common", "observers": "blocks", "reso": "blocks",
          "command_filter": "blocks", "limited_command_filter": "blocks", "compensation": "blocks",
          "fuzzy": "blocks", "registry": "controllers", "records": "controllers", "signals": "controllers",
          "sampling": "controllers", "policy": "controllers", "presets": "controllers",
          "rbcfc": "controllers", "cbc": "controllers", "cbc_laws": "controllers", "afcfc": "controllers",
          "ladrc": "controllers", "codegen": "controllers", "closed_loop_step": "runners",
          "closed_loop": "runners", "batch": "runners", "metrics": "runners", "residual_channels": "runners",
          "residual_kernel": "residual", "residual_env": "residual", "residual_vector_env": "residual",
          "residual_init": "residual", "sb3_vec_env": "residual", "training_run": "residual",
          "benchmark": "commands", "sweep": "commands", "tune": "commands", "reproduce": "commands",
          "compile": "commands", "plots": "commands", "encoder_report": "commands",
          "saturation_report": "commands", "train": "commands"}


class _MovedModuleFinder(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Imports ``fjm_agents.<old>[.<sub>]`` as the module at its new path (one module, two names)."""

    def find_spec(self, fullname, path=None, target=None):
        package, _, rest = fullname.partition(".")
        if package == __name__ and rest.partition(".")[0] in _MOVED:
            return importlib.machinery.ModuleSpec(fullname, self)
        return None

    def create_module(self, spec):
        rest = spec.name.partition(".")[2]
        new = f"{__name__}.{_MOVED[rest.partition('.')[0]]}.{rest}"
        warnings.warn(f"{spec.name} moved to {new}; the old path goes in the next minor release",
                      DeprecationWarning, stacklevel=2)
        module = importlib.import_module(new)
        self._spec = module.__spec__  # the import system sets the alias's spec on it next
        return module

    def exec_module(self, module):
        module.__spec__ = self._spec  # the new module, already executed, with its own spec (reload works)


sys.meta_path.insert(0, _MovedModuleFinder())  # before the editable install's finder of a checkout
