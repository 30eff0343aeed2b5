# RL Baselines3 Zoo hyperparameters: a SAC residual on FJMResidualTrain-v0, starting from the base
# controller (the hyperparameters of fjm-train / train.py). From the repository's top folder:
#
#   python -m rl_zoo3.train --algo sac --env FJMResidualTrain-v0 --gym-packages fjm_gym -conf examples/zoo/fjm_residual.yml --num-threads 1 --eval-env-kwargs scenario:"'randomized'" start:"'snapshot'" chatter_weight:3.0 --eval-freq 20000 --eval-episodes 4 --seed 1 -f runs/zoo
#
# Why each part:
# * --gym-packages fjm_gym: the Zoo imports it, which registers the ids (the Zoo checks the id
#   against the registry, so the "fjm_gym:" prefix does not work here).
# * --num-threads 1: one torch thread. Two on a two-core machine were far slower (RecurrentPPO:
#   3 min 10 s for 2 048 steps against 10.8 s with one).
# * --eval-env-kwargs: the Zoo builds its evaluation env from --eval-env-kwargs alone and drops
#   this file's env_kwargs, so they are repeated there (keep the two equal when you edit them).
# * the callback zeroes the actor's output layer when training starts: the untrained policy is
#   the base controller (a random one is worse than the base).
FJMResidualTrain-v0:
  n_timesteps: !!float 1.5e5
  policy: MlpPolicy
  n_envs: 2
  learning_rate: !!float 3e-4
  buffer_size: 300000
  batch_size: 256
  learning_starts: 2000
  gamma: 0.99
  policy_kwargs: "dict(net_arch=[64, 64])"
  env_kwargs:  # FJMResidualTrain-v0's own values, written out to be edited
    scenario: randomized
    start: snapshot
    chatter_weight: 3.0
  callback:
    - fjm_agents.residual.residual_init.ZeroLastLayerCallback:
        verbose: 1
