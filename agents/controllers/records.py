"""The controller layer's record dtypes: the signals every controller computes, the records each
controller declares (its state and its constants), and the records built on them: the episode
runner's, the closed loop's and FJMResidual-v0's.

Each controller keeps, per environment, one record of its *state* (:attr:`ControllerRecords.state`):
the *signals* it computed at the last control step (``s.sig``, :data:`SIGNALS_DTYPE`, the same for
every controller: what the paper plots), then its own *internal states* (observer, filters,
compensation, adaptation: the fields its module declares), advanced over the control period after
the torque is computed, and ``fresh``. Its constants are one record of its own constants dtype
(:attr:`ControllerRecords.constants`, e.g. ``c.k1``). Each controller's compiled loops are compiled
for its records alone (:func:`fjm_gym._jit.specialise`): a new controller declares its records in
its own module (:class:`fjm_agents.controllers.registry.ControllerSpec`) and nothing here changes.

In compiled code a kernel takes the record once (``s = states[i]``, ``c = constants[0]``) and
reads and writes its fields (``s.sig.e1``, ``s.xi[2]``, ``c.k1``); a record points into its
array, so it is valid only while the array lives and is never stored. Python hands compiled code
record *arrays* (the states ``(n,)``, the constants as an array of one record), never a single
record (``np.void``): numba types a record argument from its dtype at every call, where a record
array costs hardly more than a float64 array (``python benchmarks/bench_env.py``). A block that a kernel treats as a vector
(the filters ``z``, the compensation ``ξ``, the observer's six entries, a matrix block) is a
float64 sub-array field. Every float field is float64 (the same numbers as before, bit for bit),
the flags and counts are int64, so that every field is 8-byte aligned (``align=True``, as
:mod:`fjm_gym.records`). The dtypes are part of every compiled signature that takes them.

Each field below is listed with its unit; "1" is dimensionless. The state is ``x = [q, q̇, θ, θ̇]``
(link angle, link speed, motor angle, motor speed; rad, rad/s).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from fjm_gym.records import ACTUATOR, MEASUREMENT, PLANT, SENSOR, TRUE_VALUES

__all__ = ["Field", "SIGNAL_FIELDS", "SIGNALS", "SIGNALS_DTYPE", "state_fields", "NOMINAL_FIELDS", "ControllerRecords",
           "new_signals", "copy_records"]

#: A record's field as declared: ``(name, dtype, shape, unit, meaning)``.
Field = tuple[str, object, tuple[int, ...], str, str]

#: The signals of a control step, ``(name, unit, meaning)``; the fields of :data:`SIGNALS_DTYPE`.
SIGNAL_FIELDS: tuple[tuple[str, str, str], ...] = (
    ("torque_command", "N·m", "the control law's torque (before residual and clipping)"),
    ("torque", "N·m", "the torque applied (after residual, clipping and float32 action rounding)"),
    ("action", "1", "the normalised action sent to the env, torque/u_max"),
    ("d1_hat", "rad/s²", "estimate of the link subsystem's lumped disturbance d1"),
    ("d2_hat", "rad/s²", "estimate of the motor subsystem's lumped disturbance d2"),
    ("alpha1", "rad/s", "virtual control of q̇"),
    ("alpha2", "rad", "virtual control of θ"),
    ("alpha3", "rad/s", "virtual control of θ̇"),
    ("alpha1_dot", "rad/s²", "dα1/dt (CBC: analytic; the others: not computed, 0)"),
    ("alpha2_dot", "rad/s", "dα2/dt (CBC only)"),
    ("alpha3_dot", "rad/s²", "dα3/dt (CBC only)"),
    ("z1", "rad/s", "command filter 1's output (follows α1)"),
    ("z1d", "rad/s²", "its derivative"),
    ("z2", "rad", "command filter 2's output (follows α2)"),
    ("z2d", "rad/s", "its derivative"),
    ("z3", "rad/s", "command filter 3's output (follows α3)"),
    ("z3d", "rad/s²", "its derivative"),
    ("xi1", "rad", "compensation state ξ1 of (16)"),
    ("xi2", "rad/s", "ξ2"),
    ("xi3", "rad", "ξ3"),
    ("xi4", "rad/s", "ξ4"),
    ("e1", "rad", "tracking error q − y_d"),
    ("e2", "rad/s", "q̇ − z1 (CBC: q̇ − α1)"),
    ("e3", "rad", "θ − z2 (CBC: θ − α2)"),
    ("e4", "rad/s", "θ̇ − z3 (CBC: θ̇ − α3)"),
    ("v1", "rad", "compensated error e1 − ξ1"),
    ("v2", "rad/s", "e2 − ξ2"),
    ("v3", "rad", "e3 − ξ3"),
    ("v4", "rad/s", "e4 − ξ4"),
    ("theta_hat", "1", "the AFCFC's adaptive parameter θ̂"),
    ("x1_hat", "rad", "output feedback (fjm_agents.blocks.observers): the estimate of q the laws used (0 without an observer)"),
    ("x2_hat", "rad/s", "the estimate of q̇"),
    ("x3_hat", "rad", "the estimate of θ"),
    ("x4_hat", "rad/s", "the estimate of θ̇"),
)
#: The signals' names, in the order of the fields.
SIGNALS: tuple[str, ...] = tuple(name for name, _, _ in SIGNAL_FIELDS)
#: One control step's signals, one float64 field per name of :data:`SIGNALS`.
SIGNALS_DTYPE = np.dtype([(name, np.float64) for name in SIGNALS], align=True)

def state_fields(internal: Sequence[Field]) -> tuple[Field, ...]:
    """A controller's state: its signals ``sig``, its ``internal`` states (the fields its module
    declares, advanced over each control period) and ``fresh``."""
    return (("sig", SIGNALS_DTYPE, (), "", "the signals of the last control step (SIGNAL_FIELDS)"), *internal,
            ("fresh", np.int64, (), "", "1 until the first control step (for z_i(0) = α_i(0), Lemma 1)"))


#: The nominal model's parameters (:class:`fjm_gym.params.FJMParams`, in its order), in the RBCFC's
#: and the CBC's constants.
NOMINAL_FIELDS: tuple[tuple[str, object, tuple[int, ...], str, str], ...] = (
    ("M", np.float64, (), "kg", "nominal link mass"),
    ("g", np.float64, (), "m/s²", "gravity"),
    ("L", np.float64, (), "m", "nominal distance to the link's centre of mass"),
    ("K", np.float64, (), "N·m/rad", "nominal joint stiffness"),
    ("I", np.float64, (), "kg·m²", "nominal link inertia"),
    ("J", np.float64, (), "kg·m²", "nominal motor inertia"),
)

def _dtype(fields) -> np.dtype:
    return np.dtype([(name, dtype, shape) for name, dtype, shape, _, _ in fields], align=True)


def new_signals(n: int) -> np.ndarray:
    """``n`` signal records, all zero (a recording, :func:`fjm_agents.runners.closed_loop.run_closed_loop`)."""
    return np.zeros(n, dtype=SIGNALS_DTYPE)


def copy_records(records: np.ndarray) -> np.ndarray:
    """A writable C-contiguous copy of a record array, made from its bytes: numpy copies a nested
    structured dtype field by field and even allocates one slowly; this copies the bytes."""
    source = np.ascontiguousarray(records)
    return np.frombuffer(bytearray(source.tobytes()), dtype=source.dtype).reshape(source.shape)


# -- a learned residual's settings (fjm_agents.runners.residual_channels.residual_inputs) --
# The episode runner replays a residual (RUN_SETTINGS_DTYPE's "residual") exactly as FJMResidual-v0
# applies it (ControllerRecords.residual_constants's "residual"): both hand this one record to the closed-loop step.

__all__ += ["RESIDUAL_SETTINGS_FIELDS", "RESIDUAL_SETTINGS_DTYPE"]

#: Where a learned residual enters the base controller and how, ``(name, dtype, shape, unit,
#: meaning)``; the fields of :data:`RESIDUAL_SETTINGS_DTYPE`.
RESIDUAL_SETTINGS_FIELDS: tuple[tuple[str, object, tuple[int, ...], str, str], ...] = (
    ("channel", np.int64, (), "",
     "where the residual enters (fjm_agents.runners.residual_channels.CHANNEL_*; CHANNEL_NONE (-1): no residual)"),
    ("filt_coef", np.float64, (), "1",
     "the action filter's coefficient 1 − exp(−dt/τ) (1: no filter, the residual is held as given)"),
    ("k1", np.float64, (), "1/s", "the base's gain k1 (channel k1-scale; else unused, 0)"),
    ("k1_limit", np.float64, (), "rad/s", "the clip of the k1-scale residual on α1 (inf: none)"),
)

RESIDUAL_SETTINGS_DTYPE = _dtype(RESIDUAL_SETTINGS_FIELDS)

# -- a closed loop's per-episode state (fjm_agents.runners.closed_loop_step.closed_loop_step) --
# What the one closed-loop step advances, in one record: the episode runner takes an array of one
# (run_closed_loop's ``loop``); FJMResidual-v0's episode record (ControllerRecords.residual_episode) begins
# with its fields, at the same offsets, and adds the agent's.

__all__ += ["closed_loop_fields"]


def closed_loop_fields(state: np.dtype) -> tuple[Field, ...]:
    """One closed loop's per-episode state for a controller of state dtype ``state``: what
    :func:`fjm_agents.runners.closed_loop_step.closed_loop_step` reads and advances (the fields of
    :attr:`ControllerRecords.closed_loop`)."""
    return (
        ("s", state, (), "", "the controller's state (its ControllerRecords.state), advanced at every control step"),
        ("plant", PLANT, (), "", "the episode's plant and control period (fjm_gym.records.PLANT), read only"),
        ("act", ACTUATOR, (), "", "the actuator (fjm_gym.records.ACTUATOR), advanced like the state"),
        ("out", TRUE_VALUES, (), "", "the true values at x (fjm_gym.records.TRUE_VALUES)"),
        ("meas", MEASUREMENT, (), "", "the last measurement (fjm_gym.records.MEASUREMENT)"),
        ("x", np.float64, (4,), "rad, rad/s, rad, rad/s", "the true state [q, q̇, θ, θ̇], advanced in place"),
        ("b1", np.float64, (), "N·m",
         "the state part of w1 at x (fjm_gym.disturbances.disturbance_state_part): the next step's first RK4 stage"),
        ("b2", np.float64, (), "N·m", "the state part of w2 at x"),
    )


# -- the episode runner (fjm_agents.runners.closed_loop.run_closed_loop) --
# It takes an array of one record of its settings (RUN_SETTINGS_DTYPE) and one of the closed
# loop's state (ControllerRecords.closed_loop), writes the episode's metrics into an array of one
# METRICS_DTYPE record and records into a Recording of arrays.

__all__ += ["RUN_SETTINGS_FIELDS", "RUN_SETTINGS_DTYPE", "METRICS_FIELDS", "METRICS_DTYPE", "Recording"]

#: One episode's settings, ``(name, dtype, shape, unit, meaning)``: the controller, the length,
#: the metric definitions (:class:`fjm_agents.runners.metrics.MetricDefinitions`), what is recorded and
#: the learned residual replayed (as FJMResidual-v0 applies it,
#: :func:`fjm_agents.runners.residual_channels.residual_inputs`).
RUN_SETTINGS_FIELDS: tuple[tuple[str, object, tuple[int, ...], str, str], ...] = (
    ("kind", np.int64, (), "", "the controller's id (fjm_agents.controllers.registry.ControllerSpec.id; 3: the residual alone)"),
    ("u_max", np.float64, (), "N·m", "the controller's torque of the action 1"),
    ("n_steps", np.int64, (), "", "control steps to run (fewer when the plant diverges)"),
    ("mse_lo", np.float64, (), "s", "start of the MSE window (MetricDefinitions.mse_window[0])"),
    ("mse_hi", np.float64, (), "s", "its end, also the transient's end for rms_after and the torque metrics"),
    ("steady_start", np.float64, (), "s", "start of the steady stage (steady_max, rms_steady)"),
    ("settle_fraction", np.float64, (), "1", "t_s is the first time |e1| <= settle_fraction·|e1(0)|"),
    ("record_every", np.int64, (), "", "record every record_every-th time point (0: no recording)"),
    ("record_signals", np.int64, (), "", "1: also record the measurement and the controller's signals; 0: not"),
    ("residual", RESIDUAL_SETTINGS_DTYPE, (), "",
     "the replayed residual's settings (RESIDUAL_SETTINGS_FIELDS; channel CHANNEL_NONE (-1): none)"),
)

#: One episode's tracking metrics, ``(name, dtype, shape, unit, meaning)``, in the order of
#: :data:`fjm_agents.runners.closed_loop.METRICS`. All float64, so that an array of these records viewed
#: as float64 (``metrics.view(np.float64)``) is one row of 10 numbers per episode. A metric whose
#: window the episode did not reach is NaN.
METRICS_FIELDS: tuple[tuple[str, object, tuple[int, ...], str, str], ...] = (
    ("t_s", np.float64, (), "s", "settling time: the first t with |e1| <= settle_fraction·|e1(0)|"),
    ("mse", np.float64, (), "rad²", "mean e1² over the MSE window [mse_lo, mse_hi] (eq. (54))"),
    ("steady_max", np.float64, (), "rad", "max |e1| from steady_start on"),
    ("rms_steady", np.float64, (), "rad", "RMS e1 from steady_start on"),
    ("rms_after", np.float64, (), "rad", "RMS e1 at t > mse_hi (after the transient)"),
    ("max_abs_u", np.float64, (), "N·m", "the largest |torque| applied"),
    ("diverged", np.float64, (), "1", "1.0: the episode ended before n_steps (the plant diverged); 0.0: not"),
    ("steps", np.float64, (), "", "control steps completed"),
    ("rms_u_after", np.float64, (), "N·m", "RMS of the torques applied from the control steps at t > mse_hi"),
    ("max_abs_u_transient", np.float64, (), "N·m", "the largest |torque| applied from a step at t <= mse_hi"),
)

RUN_SETTINGS_DTYPE = _dtype(RUN_SETTINGS_FIELDS)
METRICS_DTYPE = _dtype(METRICS_FIELDS)


class Recording(NamedTuple):
    """What the episode runner records: row ``j`` is the time point ``j·record_every`` (a
    recording the runner is not asked for may be a 1-row placeholder of the same type).

    :ivar x: ``(m, 4)`` float64, the true state ``[q, q̇, θ, θ̇]`` (rad, rad/s, rad, rad/s).
    :ivar ref: ``(m, n_ref)`` float64, the reference's first ``n_ref`` ≤ 5 entries
        ``[y_d, ẏ_d, ÿ_d, …]`` (rad, rad/s, …; one column: y_d alone).
    :ivar d: ``(m, 2)`` float64, the true lumped disturbances ``(d1, d2)`` (rad/s², rad/s²).
    :ivar u: ``(m,)`` float64, the torque the plant received from that time point on (N·m, the
        period's mean; NaN at a step that diverged).
    :ivar meas: ``(m, 4)`` float64, the measured state (with ``record_signals``).
    :ivar sig: ``(m,)`` of :data:`SIGNALS_DTYPE`, the controller's signals of that step (with
        ``record_signals``).
    """

    x: np.ndarray
    ref: np.ndarray
    d: np.ndarray
    u: np.ndarray
    meas: np.ndarray
    sig: np.ndarray


# -- FJMResidual-v0 (fjm_agents.residual.residual_env, fjm_agents.residual.residual_vector_env) --
# Its compiled agent step (fjm_agents.residual.residual_kernel.residual_agent_step) takes an array of one
# record of the env's constants (ControllerRecords.residual_constants) and an array of episode records
# (ControllerRecords.residual_episode: one for FJMResidualEnv, one per copy for FJMResidualVectorEnv), which
# nest the base controller's records and the plant layer's (fjm_gym.records), and an array of
# as many shadow episodes (the base-only runs of reward_baseline="base", the same dtype); the
# vector env writes one info record per copy (RESIDUAL_VECTOR_INFO_DTYPE).
# The residual's unit is its channel's (fjm_agents.runners.residual_channels): rad/s for "alpha1", N·m
# for "torque", 1 for "k1-scale" (ln of k1's factor), written "res" below.

__all__ += ["RESIDUAL_OBSERVATION_SIZE", "residual_constants_fields", "residual_episode_fields",
            "RESIDUAL_VECTOR_INFO_FIELDS", "RESIDUAL_VECTOR_INFO_DTYPE"]

#: Entries of FJMResidual-v0's float64 observation (``len(fjm_agents.residual.residual_env.OBSERVATION_NAMES)``;
#: ``tests/test_residual_vector_env.py`` keeps the two equal).
RESIDUAL_OBSERVATION_SIZE = 14

#: What one FJMResidual-v0 env (and every copy of one
#: :class:`fjm_agents.residual.residual_vector_env.FJMResidualVectorEnv`) holds constant over its agent
#: steps, ``(name, dtype, shape, unit, meaning)``: the base controller, the sensor, the residual's
#: settings and the reward's weights.
def residual_constants_fields(constants: np.dtype) -> tuple[Field, ...]:
    """FJMResidual-v0's constants for a base controller of constants dtype ``constants`` (the
    fields of :attr:`ControllerRecords.residual_constants`)."""
    return (
    ("c", constants, (), "", "the base controller's constants (its ControllerRecords.constants)"),
    ("sensor", SENSOR, (), "", "the measurement model (fjm_gym.records.SENSOR), set at each reset"),
    ("kind", np.int64, (), "", "the base controller's id (fjm_agents.controllers.registry.ControllerSpec.id)"),
    ("u_max", np.float64, (), "N·m", "torque of the action 1"),
    ("action_every", np.int64, (), "", "control steps per agent step"),
    ("residual", RESIDUAL_SETTINGS_DTYPE, (), "",
     "the agent's residual: its channel, action filter and k1-scale terms (RESIDUAL_SETTINGS_FIELDS)"),
    ("base_only_residual", RESIDUAL_SETTINGS_DTYPE, (), "",
     "no residual (channel CHANNEL_NONE), for the base-only runs: a reset's run-up and the shadow run of "
     "reward_baseline='base'"),
    ("residual_scale", np.float64, (), "res", "the residual of the action 1"),
    ("effort_weight", np.float64, (), "1", "weight of the action's square in the reward"),
    ("chatter_weight", np.float64, (), "1", "weight of the square of the action's change"),
    ("torque_weight", np.float64, (), "1", "weight of log10(1 + RMS torque / 1 N·m) (0: the term is not computed)"),
    ("error_floor", np.float64, (), "rad", "the RMS e1 of the reward's error term log10(1 + RMS e1 / error_floor)"),
    ("divergence_reward", np.float64, (), "1", "the reward of an agent step in which the plant diverged"),
    ("reward_baseline", np.int64, (), "",
     "1: reward_baseline='base', the reward relative to a shadow base-only run of the episode; 0: 'none'"),
    ("max_steps", np.int64, (), "",
     "the vector env's truncation after this many agent steps; -1: none (FJMResidualEnv: gymnasium's TimeLimit counts)"),
    ("dt", np.float64, (), "s", "control period"),
    ("full_observation", np.int64, (), "", "1: observation='full' (14 entries); 0: 'reference' (6)"),
    # The compiled step reads the exponent 2.0 of the chatter penalty at run time: Python's
    # (a − a_prev) ** 2 is libm's pow, which a constant exponent would let LLVM make a product.
    ("chatter_exponent", np.float64, (), "1", "2.0"),
    )

#: One FJMResidual-v0 episode, what its agent steps advance in place (``(name, dtype, shape, unit,
#: meaning)``). The parts whose length varies (the disturbance and reference tables, the noise
#: ring, the time-terms rows) stay float64 arrays beside it.
def residual_episode_fields(closed_loop: Sequence[Field]) -> tuple[Field, ...]:
    """One FJMResidual-v0 episode for the closed loop's fields ``closed_loop``
    (:func:`closed_loop_fields`): first those, at their offsets (the episode record is a
    closed-loop record that the one closed-loop step advances), then the agent's (the fields of
    :attr:`ControllerRecords.residual_episode`)."""
    return (
    *closed_loop,
    ("k", np.int64, (), "", "control step index of x (time k·dt)"),
    ("elapsed", np.int64, (), "", "the vector env's agent steps since the reset, as gymnasium.wrappers.TimeLimit counts them"),
    ("n_dist", np.int64, (), "", "rows of the episode's disturbance table"),
    ("n_ref", np.int64, (), "", "rows of the episode's reference table"),
    ("noise_end", np.int64, (), "", "control steps whose noise rows the episode's ring holds"),
    ("filt", np.float64, (), "res", "the residual applied at the last control step (the action filter's state)"),
    ("prev_action", np.float64, (), "1", "the last agent action, clipped to [-1, 1] (0 after a reset)"),
    ("d_prev", np.float64, (2,), "rad/s², rad/s²", "the base's estimates d̂1, d̂2 at the last observation"),
    ("obs64", np.float64, (RESIDUAL_OBSERVATION_SIZE,), "1",
     "the full observation in float64, before its float32 rounding (fjm_agents.residual.residual_env.OBSERVATION_NAMES)"),
    ("alive", np.int64, (), "",
     "a shadow base-only run of reward_baseline='base': 1 until it diverges, then 0 (the reward is then the plain "
     "one); not read in an agent's own episode"),
    )

#: The info of one copy after an agent step; the env's info dict returns the fields of a
#: record array of these as views (FJMResidual-v0's ``step`` info, in its order).
RESIDUAL_VECTOR_INFO_FIELDS: tuple[tuple[str, object, tuple[int, ...], str, str], ...] = (
    ("time", np.float64, (), "s", "time of the state (a reset copy: its reset's time)"),
    ("e1_rms", np.float64, (), "rad", "RMS of the true e1 over the agent step's control steps (NaN if diverged)"),
    ("e1_max", np.float64, (), "rad", "max |e1| over them"),
    ("e1", np.float64, (), "rad", "the true e1 at the step's end"),
    ("torque", np.float64, (), "N·m", "the torque applied at the last control step (the base's sig.torque)"),
    ("torque_rms", np.float64, (), "N·m", "RMS of the torque the plant received over the control steps"),
    ("residual", np.float64, (), "res", "the agent's residual, action·residual_scale"),
    # bool, not int64 as this module's flags: the info entry is FJMResidual-v0's bool
    ("diverged", np.bool_, (), "", "the plant diverged (terminated)"),
)

RESIDUAL_VECTOR_INFO_DTYPE = _dtype(RESIDUAL_VECTOR_INFO_FIELDS)


# -- one controller's records, and those built on them --

class ControllerRecords:
    """The record dtypes of one controller and of what nests it, built from what its module
    declares (:class:`fjm_agents.controllers.registry.ControllerSpec`): its state and constants, the closed
    loop's record (:func:`closed_loop_fields`), FJMResidual-v0's episode and constants
    (:func:`residual_episode_fields`, :func:`residual_constants_fields`).

    :param internal: the controller's internal states (fields), in its state between the signals
        and ``fresh`` (:func:`state_fields`).
    :param constants: its constants (fields).
    """

    def __init__(self, internal: Sequence[Field], constants: Sequence[Field]) -> None:
        self.internal_fields: tuple[Field, ...] = tuple(internal)
        #: The internal states' names, in field order (:meth:`internal_states`).
        self.internal_names: tuple[str, ...] = tuple(row[0] for row in self.internal_fields)
        self.state_fields = state_fields(self.internal_fields)
        #: One environment's controller state.
        self.state: np.dtype = _dtype(self.state_fields)
        self.constants_fields: tuple[Field, ...] = tuple(constants)
        #: The controller's constants.
        self.constants: np.dtype = _dtype(self.constants_fields)
        self.closed_loop_fields = closed_loop_fields(self.state)
        #: One closed loop's per-episode state (:func:`fjm_agents.runners.closed_loop_step.closed_loop_step`).
        self.closed_loop: np.dtype = _dtype(self.closed_loop_fields)
        self.residual_constants_fields = residual_constants_fields(self.constants)
        self.residual_constants: np.dtype = _dtype(self.residual_constants_fields)
        self.residual_episode_fields = residual_episode_fields(self.closed_loop_fields)
        self.residual_episode: np.dtype = _dtype(self.residual_episode_fields)
        loop = np.zeros(1, self.closed_loop)
        loop["s"] = self.new_state(1)
        # new_closed_loop writes its parts as bytes into a copy of this: numpy allocates a record array
        # of a nested dtype slowly and copies nested records field by field (as copy_records)
        self._loop_at_start = loop.tobytes()
        self._loop_parts = tuple((name, self.closed_loop.fields[name][1], self.closed_loop[name])
                                 for name in ("plant", "act", "x"))

    def new_state(self, n: int) -> np.ndarray:
        """``n`` controller states at their initial values: all zero, not yet started (``fresh`` 1)."""
        s = np.zeros(n, dtype=self.state)
        s["fresh"] = 1
        return s

    def new_constants(self) -> np.ndarray:
        """An array of one constants record, all zero (the controller fills it)."""
        return np.zeros(1, dtype=self.constants)

    def internal_states(self, states: np.ndarray) -> np.ndarray:
        """The internal states of ``states`` (n,) as float64 rows (n, width), in field order."""
        if not self.internal_names:
            return np.zeros((states.shape[0], 0))
        return np.concatenate([states[name].reshape(states.shape[0], -1) for name in self.internal_names], axis=1)

    def set_internal_states(self, states: np.ndarray, values: np.ndarray) -> None:
        """Write rows ``values`` (n, width) of :meth:`internal_states`'s layout into ``states`` (n,)."""
        start = 0
        for name in self.internal_names:
            width = int(np.prod(self.state[name].shape, dtype=np.int64))
            states[name] = values[:, start:start + width].reshape(states[name].shape)
            start += width

    def new_closed_loop(self, plant: np.ndarray, act: np.ndarray, x: np.ndarray) -> np.ndarray:
        """An array of one :attr:`closed_loop` record at the start of an episode: the controller's
        state at its initial values (:meth:`new_state`), the plant's and the actuator's records
        (``plant``, ``act``: arrays of one :data:`fjm_gym.records.PLANT`,
        :data:`~fjm_gym.records.ACTUATOR` record, as :meth:`fjm_gym.env.FJMEnv.kernel_inputs`
        returns them) and the state ``x`` (4 float64); ``out``, ``meas``, ``b1``, ``b2`` are zero
        until the runner computes them at ``x``.

        :raises ValueError: a part of another dtype or size.
        """
        raw = bytearray(self._loop_at_start)
        for (name, start, dtype), part in zip(self._loop_parts, (plant, act, x)):
            part = np.asarray(part)
            if part.dtype != dtype.base or part.nbytes != dtype.itemsize:
                raise ValueError(f"{name} must be an array of {dtype} ({dtype.itemsize} bytes), got {part.dtype}, "
                                 f"{part.nbytes} bytes")
            raw[start:start + part.nbytes] = np.ascontiguousarray(part).tobytes()
        return np.frombuffer(raw, self.closed_loop)
