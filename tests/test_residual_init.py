"""zero_last_layer and ZeroLastLayerCallback: an untrained residual policy is the base controller."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3 import PPO, SAC, TD3
from stable_baselines3.common.callbacks import BaseCallback, CallbackList

import fjm_gym  # noqa: F401
from fjm_agents.residual.residual_init import ZeroLastLayerCallback, output_layers, zero_last_layer


def _algorithms():
    algos = [("sac", SAC, {}), ("td3", TD3, {}), ("ppo", PPO, {"n_steps": 64, "batch_size": 64})]
    try:
        import sb3_contrib
    except ImportError:  # the examples extra; without it the contrib algorithms are not tested
        return algos
    return algos + [("tqc", sb3_contrib.TQC, {}), ("recurrent-ppo", sb3_contrib.RecurrentPPO, {"n_steps": 64,
                                                                                             "batch_size": 64})]


ALGOS = _algorithms()
POLICY = {"recurrent-ppo": "MlpLstmPolicy"}


def _model(name, algo, kwargs, seed=0):
    env = gym.make("FJMResidualTrain-v0", max_episode_steps=50)
    policy_kwargs = {"net_arch": [16, 16]} if name != "recurrent-ppo" else {"net_arch": [16], "lstm_hidden_size": 8}
    return algo(POLICY.get(name, "MlpPolicy"), env, seed=seed, device="cpu", policy_kwargs=policy_kwargs, **kwargs)


def _deterministic_actions(model, n: int = 20) -> np.ndarray:
    """The deterministic actions on observations of a base-only run (the states a residual sees)."""
    env = gym.make("FJMResidualTrain-v0")
    obs, _ = env.reset(seed=3)
    actions = []
    for _ in range(n):
        actions.append(model.predict(obs, deterministic=True)[0])
        obs, *_ = env.step(np.zeros(1, np.float32))
    return np.array(actions)


@pytest.mark.parametrize("name, algo, kwargs", ALGOS, ids=[a[0] for a in ALGOS])
def test_zero_last_layer_makes_the_untrained_policy_the_base(name, algo, kwargs):
    model = _model(name, algo, kwargs)
    before = _deterministic_actions(model)
    assert np.any(before != 0)  # SB3's random initialisation is not the base
    assert zero_last_layer(model) is model
    after = _deterministic_actions(model)
    np.testing.assert_array_equal(after, np.zeros_like(after))  # exactly FJMResidual-v0's "no residual"
    for layer in output_layers(model.policy):
        assert not torch.any(layer.weight) and not torch.any(layer.bias)


def test_the_td3_target_actor_starts_equal_to_the_actor():
    model = _model("td3", TD3, {})
    zero_last_layer(model)
    obs = torch.full((1, model.observation_space.shape[0]), 0.1)
    assert torch.equal(model.policy.actor(obs), model.policy.actor_target(obs))


class _Probe(BaseCallback):
    """Records the deterministic actions when training starts (after the callbacks before it)."""

    def __init__(self) -> None:
        super().__init__()
        self.actions = None

    def _on_training_start(self) -> None:
        self.actions = _deterministic_actions(self.model, 5)

    def _on_step(self) -> bool:
        return True


@pytest.mark.parametrize("name, algo, kwargs", ALGOS[:3], ids=[a[0] for a in ALGOS[:3]])
def test_the_callback_zeroes_a_new_model_and_leaves_a_trained_one(name, algo, kwargs):
    model = _model(name, algo, {**kwargs, **({"learning_starts": 32} if name != "ppo" else {})})
    zero, probe = ZeroLastLayerCallback(), _Probe()
    model.learn(64, callback=CallbackList([zero, probe]))
    assert zero.applied
    np.testing.assert_array_equal(probe.actions, np.zeros_like(probe.actions))
    trained = _deterministic_actions(model)
    assert np.any(trained != 0)  # 64 steps of learning moved the policy away from the base
    # A second learn() continues the trained policy: the callback must not reset it to the base.
    again, probe = ZeroLastLayerCallback(), _Probe()
    model.learn(1, callback=CallbackList([again, probe]), reset_num_timesteps=False)
    assert not again.applied
    np.testing.assert_array_equal(probe.actions, trained[:5])


def test_a_model_without_an_actor_head_is_refused():
    with pytest.raises(TypeError, match="stable-baselines3 model"):
        zero_last_layer(object())

    class NoHead(torch.nn.Module):
        pass

    class Model:
        policy = NoHead()

    with pytest.raises(TypeError, match="neither actor.mu .* nor action_net"):
        zero_last_layer(Model())
