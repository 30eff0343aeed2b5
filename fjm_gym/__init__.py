"""fjm-gym: the flexible-joint manipulator of Pan et al. (2022) as Gymnasium environments."""

from gymnasium.envs.registration import register, registry

from fjm_gym.params import PAPER_PARAMS, FJMParams
from fjm_gym.scenarios import SCENARIOS, FJMConfig, make_config

__all__ = ["FJMParams", "PAPER_PARAMS", "FJMConfig", "SCENARIOS", "make_config"]
__version__ = "0.1.0"  # the one source of the version (pyproject.toml reads it)

#: 10 s at the default 10 kHz control rate.
EPISODE_STEPS = 100_000

if "FJM-v0" not in registry:
    register(
        id="FJM-v0",
        entry_point="fjm_gym.env:FJMEnv",
        max_episode_steps=EPISODE_STEPS,
        vector_entry_point="fjm_gym.vector_env:FJMVectorEnv",
    )

if "FJMResidual-v0" not in registry:
    register(
        id="FJMResidual-v0",
        entry_point="fjm_agents.residual.residual_env:FJMResidualEnv",
        max_episode_steps=EPISODE_STEPS // 10,  # 10 000 agent steps of 10 control steps: 10 s
        vector_entry_point="fjm_agents.residual.residual_vector_env:FJMResidualVectorEnv",
    )

#: FJMResidualTrain-v0's keywords: the training configuration of ``fjm-train`` (train.py) with its
#: default arguments, for other RL clients (RL Zoo, CleanRL, skrl): the ``randomized`` scenario,
#: episodes starting at a snapshot of a base-only run, 2 s long. Everything else is
#: FJMResidual-v0's default. tests/test_packaging.py checks that both make the same episodes.
TRAIN_KWARGS = {"scenario": "randomized", "start": "snapshot"}
#: 2 s of agent steps of 1 ms (10 control steps of 0.1 ms each).
TRAIN_EPISODE_STEPS = 2_000

if "FJMResidualTrain-v0" not in registry:
    register(
        id="FJMResidualTrain-v0",
        entry_point="fjm_agents.residual.residual_env:FJMResidualEnv",
        max_episode_steps=TRAIN_EPISODE_STEPS,
        kwargs=TRAIN_KWARGS,
        vector_entry_point="fjm_agents.residual.residual_vector_env:FJMResidualVectorEnv",
    )
