"""Start a residual policy from the base controller: the actor's last layer at zero.

A residual policy adds its action to a base controller's (FJMResidual-v0's action 0 is "no
residual"). SB3 initialises the actor's output layer at random, so an untrained SAC, TD3 or PPO
policy starts *worse* than the base controller and spends its first steps unlearning that.
With the output layer's weights and bias at zero, the deterministic action of the untrained
policy is exactly the centre of the action space (0 for the residual envs' ``[-1, 1]``): the
untrained policy is the base controller, and learning starts from it. The gradients still flow
(the hidden layers feed the zeroed layer, whose own gradient is not zero), and SAC's or PPO's
exploration noise (a separate ``log_std``) is left as it is.

``fjm-train`` does this when it builds a model. For other clients:

* any SB3 model: ``zero_last_layer(model)`` before ``model.learn``;
* RL Baselines3 Zoo: in the hyperparameter file, ``callback: fjm_agents.residual.residual_init.ZeroLastLayerCallback``.

Needs the ``train`` extra (torch and stable-baselines3).
"""

from __future__ import annotations

from typing import TypeVar

from fjm_gym._extras import require

torch = require("train", "torch")
BaseCallback = require("train", "stable_baselines3.common.callbacks").BaseCallback

__all__ = ["zero_last_layer", "ZeroLastLayerCallback"]

Model = TypeVar("Model")


def _last_linear(module: torch.nn.Module) -> torch.nn.Linear:
    """The last ``Linear`` of ``module`` (TD3's ``mu`` is ``Sequential(..., Linear, Tanh)``)."""
    layers = [m for m in module.modules() if isinstance(m, torch.nn.Linear)]
    if not layers:
        raise TypeError(f"{type(module).__name__} has no Linear layer to zero")
    return layers[-1]


def output_layers(policy: torch.nn.Module) -> list[torch.nn.Linear]:
    """The layers whose output is the deterministic action (before squashing or clipping).

    ``actor.mu`` (and ``actor_target.mu``) of SAC, TD3, DDPG and sb3-contrib's TQC and CrossQ;
    ``action_net`` of PPO, A2C and sb3-contrib's RecurrentPPO.

    :param policy: an SB3 policy (``model.policy``).
    :raises TypeError: for a policy with neither.
    """
    actor = getattr(policy, "actor", None)
    if actor is not None and hasattr(actor, "mu"):
        layers = [_last_linear(actor.mu)]
        target = getattr(policy, "actor_target", None)
        if target is not None:  # TD3/DDPG: the target starts as a copy of the actor, and stays one
            layers.append(_last_linear(target.mu))
        return layers
    if isinstance(getattr(policy, "action_net", None), torch.nn.Linear):
        return [policy.action_net]
    raise TypeError(f"{type(policy).__name__} has neither actor.mu (SAC, TD3, TQC) nor action_net (PPO, A2C, "
                    f"RecurrentPPO): cannot start it from the base controller")


def zero_last_layer(model: Model) -> Model:
    """Set the weights and bias of the actor's output layer of an SB3 ``model`` to zero, so that
    its deterministic action is the centre of the action space (0: the base controller alone).

    :param model: an SB3 (or sb3-contrib) model: SAC, TD3, DDPG, PPO, A2C, TQC, CrossQ,
        RecurrentPPO, or anything with ``model.policy.actor.mu`` or ``model.policy.action_net``.
    :returns: ``model`` itself (changed in place).
    :raises TypeError: for a model whose policy has no such layer.
    """
    policy = getattr(model, "policy", None)
    if not isinstance(policy, torch.nn.Module):
        raise TypeError(f"model must be a stable-baselines3 model (with a torch policy), got {type(model).__name__}")
    with torch.no_grad():
        for layer in output_layers(policy):
            layer.weight.zero_()
            layer.bias.zero_()
    return model


class ZeroLastLayerCallback(BaseCallback):
    """SB3 callback applying :func:`zero_last_layer` when a *new* model starts training.

    ``model.learn(..., callback=ZeroLastLayerCallback())``, or in an RL Zoo hyperparameter file
    ``callback: fjm_agents.residual.residual_init.ZeroLastLayerCallback``. A model that has already
    trained (``num_timesteps > 0``: a second ``learn`` call, a resumed run, the Zoo's
    ``--trained-agent``) is left as it is, so training never restarts from the base.

    :param verbose: 1 prints when the layer is zeroed.
    """

    def __init__(self, verbose: int = 0) -> None:
        super().__init__(verbose)
        self.applied = False

    def _on_training_start(self) -> None:
        if self.model.num_timesteps == 0:
            zero_last_layer(self.model)
            self.applied = True
            if self.verbose:
                print("ZeroLastLayerCallback: actor output layer set to zero (the untrained policy is the base)")

    def _on_step(self) -> bool:
        return True
