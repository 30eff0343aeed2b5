"""The plant layer's named records: structured NumPy dtypes the compiled kernels read by name.

As MuJoCo splits a simulation into ``mjModel`` (what does not change while it runs) and
``mjData`` (what advances), the plant's step takes a few records instead of two dozen
positional arguments:

* :data:`PLANT` — the constants of one episode's plant and of its control period
  (``plant.p``, ``plant.dt``, ``plant.bound``, ...): read, never written, by a step;
* :data:`SENSOR` — the constants of the measurement model (:mod:`fjm_gym.sensors`);
* :data:`ACTUATOR` — the actuator model (:mod:`fjm_gym.actuator`): its constants and its state ``u``;
* :data:`TRUE_VALUES` — what is true at the current state (the plant's output: state,
  reference, ``d1``, ``d2``, ``e1``, FJM-v0's reward), written by each step;
* :data:`MEASUREMENT` — what a controller receives (the measured state, the exact reference);
* :data:`RESET_DRAW` — how a reset draws the episode's randomisation (the load-mass ratio, the
  parameters' spread, ``x(0)``'s), read by the one compiled draw
  :func:`fjm_gym.step_kernel.draw_episode` of FJM-v0 and its vector env;
* :data:`EPISODE` — FJM-v0's episode header: the records above nested in one, with the state and
  the indices the env advances (``h.plant.dt``, ``h.out.e1``, ``h.act.u``). The parts whose length
  varies (the noise block, the disturbance and reference tables, the time-terms row) stay in a
  float64 buffer beside it (:func:`fjm_gym.step_kernel.episode_tables`).

How to use them in a kernel (measured free: the architecture page, "Names over offsets"):
a compiled function called from Python takes an *array* of records (length 1, or one per copy)
and takes the record once, ``plant = plants[i]``; inlined sub-kernels take the record itself.
A record points into its array: never store or return it. A nested float64 field
(``plant.p``) is a view of the record's memory without reference counting. Every float field is
float64, so the arithmetic is the same as with the packed vectors these records replaced, bit for
bit; a change of a dtype recompiles every kernel that takes it.

Units: rad, rad/s for the state ``[q, q̇, θ, θ̇]``; N·m for torques; s for times.
"""

from __future__ import annotations

import numpy as np

__all__ = ["PLANT", "SENSOR", "ACTUATOR", "TRUE_VALUES", "MEASUREMENT", "RESET_DRAW", "EPISODE", "VECTOR_COPY",
           "VECTOR_CONSTANTS", "VECTOR_INFO"]

_F8, _I8, _B = np.float64, np.int64, np.bool_

#: The plant of one episode and its control period: what :func:`fjm_gym.step_kernel.plant_period`
#: and :func:`~fjm_gym.step_kernel.fjm_step` read and a step does not change.
PLANT = np.dtype([
    ("p", _F8, 6),  # [M (kg), g (m/s²), L (m), K (N·m/rad), I (kg·m²), J (kg·m²)] of the true plant
    ("w2_in", _F8),  # the inertia dividing w2 in d2 (kg·m²): I (printed reading) or J (physical)
    ("dist_scale", _F8),  # factor of every disturbance term (fjm_gym.disturbances.compile_disturbance)
    ("dt", _F8),  # control period (s)
    ("n_sub", _I8),  # RK4 sub-steps per control period
    ("u_max", _F8),  # torque of the action 1 (N·m): the torque limit
    ("bound", _F8, 4),  # state_bound: |x_i| beyond it is divergence; also the observation bounds of x
    ("effort_weight", _F8),  # weight of (u/u_max)² in FJM-v0's reward
], align=True)

#: The measurement model's constants (:func:`fjm_gym.sensors.new_sensor`).
SENSOR = np.dtype([
    ("noisy", _B),  # whether any noise_std is > 0 (False: the noise rows are not read)
    ("noise_std", _F8, 4),  # standard deviation of the Gaussian noise per state (rad, rad/s)
    ("encoders", _B),  # measure="encoders": only q and θ are measured (q̇, θ̇ are NaN)
    ("step_q", _F8),  # quantisation step Δ of the link encoder (rad; 0: not quantised)
    ("step_theta", _F8),  # quantisation step Δ of the motor encoder (rad; 0: not quantised)
    ("exact", _B),  # none of the above: a state within the bounds is read as itself (step_kernel.reads_true_state)
], align=True)

#: The actuator model (:func:`fjm_gym.actuator.new_actuator`): constants, then the state ``u``.
ACTUATOR = np.dtype([
    ("rate", _F8),  # slew-rate limit R of the torque (N·m/s; inf: none)
    ("tau", _F8),  # time constant τ of the first-order lag (s; 0: none)
    ("decay", _F8),  # exp(−dt/τ) (0 without lag)
    ("mean", _F8),  # τ(1 − exp(−dt/τ))/dt: the lag's mean response over a period (0 without lag)
    ("direct", _I8),  # 1: neither limit nor lag (rate = inf, tau = 0): u = command (int: no padding bytes)
    ("u", _F8),  # state: the motor's torque at the last sample (N·m; 0 at rest)
], align=True)

#: The true values at the current state, written by every step (and by ``observe`` at a reset).
TRUE_VALUES = np.dtype([
    ("x", _F8, 4),  # the true state [q, q̇, θ, θ̇] (rad, rad/s)
    ("ref", _F8, 5),  # the reference y_d, ẏ_d, ÿ_d, y_d⁽³⁾, y_d⁽⁴⁾ (rad, rad/sᵏ)
    ("d1", _F8),  # the true lumped disturbance w1/I (rad/s²)
    ("d2", _F8),  # the true lumped disturbance w2/w2_in (rad/s²)
    ("e1", _F8),  # the tracking error q − y_d (rad)
    ("reward", _F8),  # FJM-v0's reward of the step that led here
], align=True)

#: What a controller receives (:func:`fjm_gym.step_kernel.measure`).
MEASUREMENT = np.dtype([
    ("x", _F8, 4),  # the measured state (rad, rad/s; NaN for what is not measured)
    ("ref", _F8, 5),  # the exact reference (rad, rad/sᵏ)
], align=True)

#: How a reset draws an episode's randomisation from its uniform numbers
#: (:func:`fjm_gym.step_kernel.draw_episode`, filled by :class:`fjm_gym.env.EpisodeDraw`): the same
#: record in FJMEnv's header (``h.draw``) and in the vector env's constants (``g.draw``).
RESET_DRAW = np.dtype([
    ("n_before", _I8),  # uniform numbers drawn before the disturbance and reference (the ratio's, the factors')
    ("n_draws", _I8),  # uniform numbers of one reset: n_before, then the four of x(0)
    ("random_mass", _B),  # a load-mass ratio is drawn from [ratio_lo, ratio_hi] (M and I scaled by it)
    ("ratio_lo", _F8),
    ("ratio_hi", _F8),
    ("param_spread", _F8),  # M, L, K, I, J scaled by factors drawn from [1 − spread, 1 + spread] (0: none)
    ("w2_in_is_j", _B),  # d2 divides w2 by J (the physical reading), else by I
    ("base_p", _F8, 6),  # the true plant before the randomisation, as PLANT's p
], align=True)

#: FJMEnv's episode header: everything :func:`fjm_gym.step_kernel.packed_step` and
#: :func:`~fjm_gym.step_kernel.packed_reset` read or advance that has a fixed size.
EPISODE = np.dtype([
    ("plant", PLANT),
    ("sensor", SENSOR),
    ("act", ACTUATOR),  # advanced by every step, back at rest at a reset
    ("out", TRUE_VALUES),  # the true values at the current state
    ("meas", MEASUREMENT),  # scratch: the measurement behind the last observation
    ("x", _F8, 4),  # the true state, advanced in place
    ("noise_i", _I8),  # row of the noise block the next observation uses
    ("n_dist", _I8),  # rows of the disturbance table in the buffer
    ("n_ref", _I8),  # rows of the reference table in the buffer
    ("draw", RESET_DRAW),  # how a reset draws the episode
    ("x0", _F8, 4),  # x(0) of the next reset (rad, rad/s) ...
    ("x0_spread", _F8, 4),  # ... and the half-width of its uniform spread
], align=True)

# -- FJM-v0 vector env (fjm_gym.vector_env) --

#: One copy of :class:`fjm_gym.vector_env.FJMVectorEnv`: its episode, advanced in place by the
#: kernels (one contiguous record per copy, so a copy's step touches one block of memory).
VECTOR_COPY = np.dtype([
    ("plant", PLANT),  # the copy's plant (its parameters are drawn again at each reset when randomised)
    ("act", ACTUATOR),  # advanced by every step, back at rest at a reset
    ("out", TRUE_VALUES),  # the true values at x
    ("meas", MEASUREMENT),  # scratch: the measurement behind the last observation
    ("x", _F8, 4),  # the true state, advanced in place
    ("b1", _F8),  # state parts of (w1, w2) at x (N·m): the next step's first RK4 stage
    ("b2", _F8),
    ("x0", _F8, 4),  # x(0) of the next reset (rad, rad/s) ...
    ("x0_spread", _F8, 4),  # ... and the half-width of its uniform spread
    ("k", _I8),  # step index of x (time k·dt; stays when a step diverges)
    ("elapsed", _I8),  # steps since the reset, as gymnasium.wrappers.TimeLimit counts them
    ("noise_i", _I8),  # row of the copy's noise block the next observation uses
    ("draw_i", _I8),  # next unused uniform number of the copy's row of drawn numbers
    ("n_dist", _I8),  # rows of the copy's disturbance table ...
    ("n_ref", _I8),  # ... and of its reference table
    ("n_dist_state", _I8),  # rows of its table of the velocity-dependent disturbance terms (the step's)
], align=True)

#: What every copy of one :class:`fjm_gym.vector_env.FJMVectorEnv` shares (one record).
VECTOR_CONSTANTS = np.dtype([
    ("sensor", SENSOR),  # the measurement model
    ("n_shared", _I8),  # rows of the shared table of time-only terms (0: each copy computes its own)
    ("max_steps", _I8),  # truncation after this many steps; -1: none
    ("draw_resets", _B),  # uniform numbers drawn ahead (a reset draws nothing else): a step counts copies short of ...
    ("draws_per_reset", _I8),  # ... this many, one reset's (draw.n_draws)
    ("draw", RESET_DRAW),  # how a reset draws a copy's episode
], align=True)

#: The info of one copy after a step or reset of :class:`fjm_gym.vector_env.FJMVectorEnv`; the
#: env's info dict returns the fields of a record array of these as views.
VECTOR_INFO = np.dtype([
    ("time", _F8),  # time of the state (s)
    ("state", _F8, 4),  # true state (the last finite one if the step diverged)
    ("reference", _F8, 5),  # y_d … y_d⁽⁴⁾ at that time
    ("torque", _F8),  # torque applied over the step (N·m; 0 at a reset)
    ("d1", _F8),  # true lumped disturbances d1, d2 at that state (rad/s²)
    ("d2", _F8),
    ("diverged", _B),  # the step left state_bound (terminated)
], align=True)
