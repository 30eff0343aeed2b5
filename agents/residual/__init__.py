"""Residual reinforcement learning on a classic controller: FJMResidual-v0 and its native vector
env, their compiled step, the initialisation of a residual policy and the fault-tolerant
training run behind ``fjm-train``."""
