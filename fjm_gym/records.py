"""Record dtypes (structured NumPy dtypes) of the plant layer's compiled kernels: named fields over
flat memory, read in numba as ``r = arr[i]`` then ``r.dt``, ``r.x[0]``.

A record dtype is part of every compiled signature that takes it: a change of a field recompiles
those kernels. Float fields are float64 (the kernels' arithmetic is float64 throughout), counters
and sizes int64, flags bool.
"""

from __future__ import annotations

import numpy as np

from fjm_gym.actuator import ACT_SIZE
from fjm_gym.sensors import SENSOR_SIZE

__all__ = ["VECTOR_COPY", "VECTOR_CONSTANTS", "VECTOR_INFO"]

# -- FJM-v0 vector env (fjm_gym.vector_env) --

#: One copy of :class:`fjm_gym.vector_env.FJMVectorEnv`: its episode, advanced in place by the
#: kernels (one contiguous record per copy, so a copy's step touches one block of memory).
VECTOR_COPY = np.dtype([
    ("x", np.float64, 4),  # true state [q, q̇, θ, θ̇] (rad, rad/s)
    ("b1", np.float64),  # state parts of (w1, w2) at x (N·m): the next step's first RK4 stage
    ("b2", np.float64),
    ("act", np.float64, ACT_SIZE),  # the actuator vector (fjm_gym.actuator), reset with the copy
    ("out", np.float64, 13),  # true values at x (fjm_gym.step_kernel OUT_*: state, reference, d1, d2, e1, reward)
    ("meas", np.float64, 9),  # scratch: the measurement behind the observation (state, reference)
    ("p", np.float64, 6),  # [M, g, L, K, I, J] of the copy's true plant (kg, m/s², m, N·m/rad, kg·m², kg·m²)
    ("w2_in", np.float64),  # the inertia dividing w2 in d2 (kg·m²; fjm_gym.dynamics.w2_inertia)
    ("dist_scale", np.float64),  # the disturbance's scale of this episode
    ("x0", np.float64, 4),  # x(0) of the next reset (rad, rad/s) ...
    ("x0_spread", np.float64, 4),  # ... and the half-width of its uniform spread
    ("k", np.int64),  # step index of x (time k·dt; stays when a step diverges)
    ("elapsed", np.int64),  # steps since the reset, as gymnasium.wrappers.TimeLimit counts them
    ("noise_i", np.int64),  # row of the copy's noise block the next observation uses
    ("draw_i", np.int64),  # next unused uniform number of the copy's row of drawn numbers
    ("n_dist", np.int64),  # rows of the copy's disturbance table ...
    ("n_ref", np.int64),  # ... and of its reference table
])

#: What every copy of one :class:`fjm_gym.vector_env.FJMVectorEnv` shares (one record).
VECTOR_CONSTANTS = np.dtype([
    ("dt", np.float64),  # control period (s)
    ("u_max", np.float64),  # torque of the action 1 (N·m)
    ("effort_weight", np.float64),  # weight of (u/u_max)² in the reward
    ("n_sub", np.int64),  # RK4 sub-steps per control period
    ("n_shared", np.int64),  # rows of the shared table of time-only terms (0: each copy computes its own)
    ("max_steps", np.int64),  # truncation after this many steps; -1: none
    ("noisy", np.bool_),  # measurement noise on (the copies' noise blocks are read)
    ("draw_resets", np.bool_),  # the kernel draws a reset's randomisation from the copy's drawn numbers ...
    ("draws_per_reset", np.int64),  # ... this many of them per reset
    ("random_mass", np.bool_),  # a load-mass ratio is drawn from [ratio_lo, ratio_hi] at each reset
    ("ratio_lo", np.float64),
    ("ratio_hi", np.float64),
    ("param_spread", np.float64),  # the plant parameters' relative uniform spread (0: none)
    ("w2_in_is_j", np.bool_),  # d2 divides w2 by J (the physical reading), else by I
    ("base_p", np.float64, 6),  # the true plant before the randomisation, as VECTOR_COPY's p
    ("bound", np.float64, 4),  # state_bound (also the observations' bounds of entries 0–3)
    ("noise_std", np.float64, 4),  # measurement noise's standard deviation per state
    ("sensor", np.float64, SENSOR_SIZE),  # the sensor constants (fjm_gym.sensors.sensor_constants)
], align=True)

#: The info of one copy after a step or reset of :class:`fjm_gym.vector_env.FJMVectorEnv`; the
#: env's info dict returns the fields of a record array of these as views.
VECTOR_INFO = np.dtype([
    ("time", np.float64),  # time of the state (s)
    ("state", np.float64, 4),  # true state (the last finite one if the step diverged)
    ("reference", np.float64, 5),  # y_d … y_d⁽⁴⁾ at that time
    ("torque", np.float64),  # torque applied over the step (N·m; 0 at a reset)
    ("d1", np.float64),  # true lumped disturbances d1, d2 at that state (rad/s²)
    ("d2", np.float64),
    ("diverged", np.bool_),  # the step left state_bound (terminated)
], align=True)
