"""The controller layer's record dtypes: its signals, its state and its constants, by name; below
them the episode runner's records and named tuples of arrays, and FJMResidual-v0's records.

Each controller keeps, per environment, one record of :data:`STATE_DTYPE`: the *signals* it
computed at the last control step (``s.sig``, :data:`SIGNALS_DTYPE`: what the paper plots) and
its *internal states* (observer, filters, compensation, adaptation), which are advanced over the
control period after the torque is computed. Its constants are one record of
:data:`CONSTANTS_DTYPE`, with a nested record per controller (``c.rbcfc.k1``, ``c.cbc.k1``,
``c.afcfc.k1``): a controller fills its own and leaves the others at zero, so every controller's
compiled step has the same argument types and one compiled loop serves all of them
(:func:`fjm_agents.controller_kernels.controller_act` dispatches on an id at run time).

In compiled code a kernel takes the record once (``s = states[i]``, ``c = constants[0]``) and
reads and writes its fields (``s.sig.e1``, ``s.xi[2]``, ``c.rbcfc.k1``); a record points into its
array, so it is valid only while the array lives and is never stored. Python hands compiled code
record *arrays* (the states ``(n,)``, the constants as an array of one record), never a single
record (``np.void``): numba types a record argument from its dtype at every call, ~10 µs, where a
record array costs 0.1 µs more than a float64 array. A block that a kernel treats as a vector
(the filters ``z``, the compensation ``ξ``, the observer's six entries, a matrix block) is a
float64 sub-array field. Every float field is float64 (the same numbers as before, bit for bit),
the flags and counts are int64, so that every field is 8-byte aligned (``align=True``, as
:mod:`fjm_gym.records`). The dtypes are part of every compiled signature that takes
them: a changed field recompiles every kernel.

Each field below is listed with its unit; "1" is dimensionless. The state is ``x = [q, q̇, θ, θ̇]``
(link angle, link speed, motor angle, motor speed; rad, rad/s).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from fjm_agents.limited_command_filter import LCF_SIZE
from fjm_agents.observers import OBS_C_SIZE, OBS_STATE_SIZE
from fjm_gym.records import ACTUATOR, MEASUREMENT, PLANT, SENSOR, TRUE_VALUES

__all__ = ["SIGNAL_FIELDS", "SIGNALS", "SIGNALS_DTYPE", "STATE_FIELDS", "STATE_DTYPE", "INTERNAL_STATES",
           "NOMINAL_FIELDS", "RBCFC_FIELDS", "RBCFC_CONSTANTS_DTYPE", "CBC_FIELDS", "CBC_CONSTANTS_DTYPE", "AFCFC_FIELDS",
           "AFCFC_CONSTANTS_DTYPE", "CONSTANTS_DTYPE", "new_signals", "new_state", "new_constants",
           "copy_records", "internal_states", "set_internal_states"]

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
    ("x1_hat", "rad", "output feedback (fjm_agents.observers): the estimate of q the laws used (0 without an observer)"),
    ("x2_hat", "rad/s", "the estimate of q̇"),
    ("x3_hat", "rad", "the estimate of θ"),
    ("x4_hat", "rad/s", "the estimate of θ̇"),
)
#: The signals' names, in the order of the fields.
SIGNALS: tuple[str, ...] = tuple(name for name, _, _ in SIGNAL_FIELDS)
#: One control step's signals, one float64 field per name of :data:`SIGNALS`.
SIGNALS_DTYPE = np.dtype([(name, np.float64) for name in SIGNALS], align=True)

#: The controller state, ``(name, dtype, shape, unit, meaning)``; the fields of :data:`STATE_DTYPE`.
STATE_FIELDS: tuple[tuple[str, object, tuple[int, ...], str, str], ...] = (
    ("sig", SIGNALS_DTYPE, (), "", "the signals of the last control step (SIGNAL_FIELDS)"),
    ("p1", np.float64, (), "rad/s²", "RESO (8)'s auxiliary state p1 (d̂1 = p1 + β1 q̇)"),
    ("p2", np.float64, (), "rad/s²", "RESO (9)'s auxiliary state p2 (d̂2 = p2 + β2 θ̇)"),
    ("z", np.float64, (6,), "rad/s, rad/s², rad, rad/s, rad/s, rad/s²",
     "the three command filters' states [z1, z1d, z2, z2d, z3, z3d]"),
    ("xi", np.float64, (4,), "rad, rad/s, rad, rad/s", "the compensation system's [ξ1, ξ2, ξ3, ξ4]"),
    ("theta_hat", np.float64, (), "1", "the AFCFC's adaptive parameter θ̂"),
    ("obs", np.float64, (OBS_STATE_SIZE,), "rad, rad/s, rad/s², rad, rad/s, rad/s²",
     "the output-feedback observer's [q̂, q̂̇, d̂1, θ̂, θ̂̇, d̂2] (fjm_agents.observers)"),
    ("fresh", np.int64, (), "", "1 until the first control step (for z_i(0) = α_i(0), Lemma 1)"),
)
#: One environment's controller state.
STATE_DTYPE = np.dtype([(name, dtype, shape) for name, dtype, shape, _, _ in STATE_FIELDS], align=True)
#: The internal states that the control period advances, in this order (:func:`internal_states`).
INTERNAL_STATES = ("p1", "p2", "z", "xi", "theta_hat", "obs")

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

#: The RBCFC's constants (:class:`fjm_agents.rbcfc.RBCFC`), ``(name, dtype, shape, unit, meaning)``.
RBCFC_FIELDS: tuple[tuple[str, object, tuple[int, ...], str, str], ...] = (
    ("k1", np.float64, (), "1/s", "backstepping gain k1"),
    ("k2", np.float64, (), "N·m·s/rad", "k2"),
    ("k3", np.float64, (), "1/s", "k3"),
    ("k4", np.float64, (), "N·m·s/rad", "k4"),
    ("beta1", np.float64, (), "1/s", "RESO (8) gain β1"),
    ("beta2", np.float64, (), "1/s", "RESO (9) gain β2"),
    *NOMINAL_FIELDS,
    ("reso_decay1", np.float64, (), "1", "e^{−β1 dt}, RESO (8)'s decay over a period"),
    ("reso_decay2", np.float64, (), "1", "e^{−β2 dt}"),
    ("lemma1", np.int64, (), "", "1: the filters start at z_i(0) = α_i(0) (scf_init='lemma1'); 0: at zero"),
    ("scf", np.float64, (6,), "", "the command filters' ZOH matrices (fjm_agents.command_filter)"),
    ("comp", np.float64, (28,), "", "the compensation system's ZOH matrices Φ (4×4), Γ (4×3) (fjm_agents.compensation)"),
    ("mgl", np.float64, (), "N·m", "MgL of the nominal model"),
    ("k_over_i", np.float64, (), "1/s²", "K/I"),
    ("mgl_over_i", np.float64, (), "1/s²", "MgL/I"),
    ("k_over_j", np.float64, (), "1/s²", "K/J"),
    ("alpha1_ff_tau", np.float64, (), "s", "τ of the α1 feed-forward τ·ÿ_d (0: the paper's law)"),
    ("observer", np.int64, (), "", "1: output feedback through fjm_agents.observers; 0: the paper's RESOs"),
    ("obs", np.float64, (OBS_C_SIZE,), "", "the observers' constants (fjm_agents.observers.fjm_observer_constants)"),
    ("aware", np.int64, (), "", "1: saturation-aware (limited filters, anti-windup); 0: the paper's filters"),
    ("lcf", np.float64, (LCF_SIZE,), "",
     "the limited command filters' matrices (fjm_agents.limited_command_filter)"),
    ("link_speed_limit", np.float64, (), "rad/s", "filter 1's magnitude limit (inf: none)"),
    ("link_accel_limit", np.float64, (), "rad/s²", "filter 1's rate limit"),
    ("deflection_limit", np.float64, (), "rad", "filter 2's window q ± deflection_limit"),
    ("motor_speed_limit", np.float64, (), "rad/s", "filter 2's rate and filter 3's magnitude limit (inf: none)"),
    ("motor_accel_limit", np.float64, (), "rad/s²", "filter 3's rate limit"),
    ("anti_windup", np.float64, (4,), "1/(N·m)·(rad, rad/s, rad, rad/s)",
     "the anti-windup input column of (16), divided by J (fjm_agents.compensation.anti_windup_column)"),
)
#: The CBC's constants (:class:`fjm_agents.cbc.CBC`).
CBC_FIELDS: tuple[tuple[str, object, tuple[int, ...], str, str], ...] = (
    *NOMINAL_FIELDS,
    ("k1", np.float64, (), "1/s", "gain k1 of (52)"),
    ("k2", np.float64, (), "N·m·s/rad", "k2"),
    ("k3", np.float64, (), "1/s", "k3"),
    ("k4", np.float64, (), "N·m·s/rad", "k4"),
)
#: The AFCFC's constants (:class:`fjm_agents.afcfc.AFCFC`).
AFCFC_FIELDS: tuple[tuple[str, object, tuple[int, ...], str, str], ...] = (
    ("k1", np.float64, (), "1/s", "gain k1 of (53)"),
    ("k2", np.float64, (), "1/s", "k2"),
    ("k3", np.float64, (), "1/s", "k3"),
    ("k4", np.float64, (), "1/s", "k4"),
    ("K", np.float64, (), "N·m/rad", "nominal joint stiffness"),
    ("I", np.float64, (), "kg·m²", "nominal link inertia (M of (53))"),
    ("J", np.float64, (), "kg·m²", "nominal motor inertia"),
    ("B", np.float64, (), "N·m·s/rad", "motor viscous damping of (53)"),
    ("l1", np.float64, (), "1", "fuzzy design constant l1"),
    ("r", np.float64, (), "1", "adaptation gain r"),
    ("r_bar", np.float64, (), "1/s", "σ-modification leakage r̄"),
    ("theta0", np.float64, (), "1", "θ̂(0)"),
    ("n_mf", np.int64, (), "", "Gaussian membership functions per input"),
    ("span1", np.float64, (), "rad", "the sets' centres on q span ±span1"),
    ("sigma1", np.float64, (), "rad", "the sets' width on q"),
    ("span2", np.float64, (), "rad/s", "the sets' centres on q̇ span ±span2"),
    ("sigma2", np.float64, (), "rad/s", "the sets' width on q̇"),
    ("dt", np.float64, (), "s", "control period"),
    ("scf", np.float64, (6,), "", "the command filters' ZOH matrices (fjm_agents.command_filter)"),
    ("comp", np.float64, (28,), "", "the compensation system's ZOH matrices (fjm_agents.compensation)"),
)


def _dtype(fields) -> np.dtype:
    return np.dtype([(name, dtype, shape) for name, dtype, shape, _, _ in fields], align=True)


RBCFC_CONSTANTS_DTYPE = _dtype(RBCFC_FIELDS)
CBC_CONSTANTS_DTYPE = _dtype(CBC_FIELDS)
AFCFC_CONSTANTS_DTYPE = _dtype(AFCFC_FIELDS)
#: A controller's constants: one nested record per controller; a controller fills only its own.
CONSTANTS_DTYPE = np.dtype([("rbcfc", RBCFC_CONSTANTS_DTYPE), ("cbc", CBC_CONSTANTS_DTYPE),
                            ("afcfc", AFCFC_CONSTANTS_DTYPE)], align=True)


def new_signals(n: int) -> np.ndarray:
    """``n`` signal records, all zero (a recording, :func:`fjm_agents.closed_loop.run_closed_loop`)."""
    return np.zeros(n, dtype=SIGNALS_DTYPE)


def new_state(n: int) -> np.ndarray:
    """``n`` controller states at their initial values: all zero, not yet started (``fresh`` 1)."""
    s = np.zeros(n, dtype=STATE_DTYPE)
    s["fresh"] = 1
    return s


def new_constants() -> np.ndarray:
    """An array of one constants record, all zero (a controller fills its nested record)."""
    return np.zeros(1, dtype=CONSTANTS_DTYPE)


def copy_records(records: np.ndarray) -> np.ndarray:
    """A writable C-contiguous copy of a record array, made from its bytes: numpy copies a nested
    structured dtype field by field (16 µs for one controller state) and even allocates one slowly
    (4 µs); this takes ~1 µs."""
    source = np.ascontiguousarray(records)
    return np.frombuffer(bytearray(source.tobytes()), dtype=source.dtype).reshape(source.shape)


def internal_states(states: np.ndarray) -> np.ndarray:
    """The :data:`INTERNAL_STATES` of ``states`` (n,) as float64 rows (n, 19), in field order."""
    return np.concatenate([states[name].reshape(states.shape[0], -1) for name in INTERNAL_STATES], axis=1)


def set_internal_states(states: np.ndarray, values: np.ndarray) -> None:
    """Write rows ``values`` (n, 19) of :func:`internal_states`'s layout into ``states`` (n,)."""
    start = 0
    for name in INTERNAL_STATES:
        width = int(np.prod(STATE_DTYPE[name].shape, dtype=np.int64))
        states[name] = values[:, start:start + width].reshape(states[name].shape)
        start += width


# -- a learned residual's settings (fjm_agents.residual_channels.residual_inputs) --
# The episode runner replays a residual (RUN_SETTINGS_DTYPE's "residual") exactly as FJMResidual-v0
# applies it (RESIDUAL_CONSTANTS_DTYPE's "residual"): both hand this one record to the closed-loop step.

__all__ += ["RESIDUAL_SETTINGS_FIELDS", "RESIDUAL_SETTINGS_DTYPE"]

#: Where a learned residual enters the base controller and how, ``(name, dtype, shape, unit,
#: meaning)``; the fields of :data:`RESIDUAL_SETTINGS_DTYPE`.
RESIDUAL_SETTINGS_FIELDS: tuple[tuple[str, object, tuple[int, ...], str, str], ...] = (
    ("channel", np.int64, (), "",
     "where the residual enters (fjm_agents.residual_channels.CHANNEL_*; CHANNEL_NONE (-1): no residual)"),
    ("filt_coef", np.float64, (), "1",
     "the action filter's coefficient 1 − exp(−dt/τ) (1: no filter, the residual is held as given)"),
    ("k1", np.float64, (), "1/s", "the base's gain k1 (channel k1-scale; else unused, 0)"),
    ("k1_limit", np.float64, (), "rad/s", "the clip of the k1-scale residual on α1 (inf: none)"),
)

RESIDUAL_SETTINGS_DTYPE = _dtype(RESIDUAL_SETTINGS_FIELDS)

# -- a closed loop's per-episode state (fjm_agents.closed_loop_step.closed_loop_step) --
# What the one closed-loop step advances, in one record: the episode runner takes an array of one
# (run_closed_loop's ``loop``); FJMResidual-v0's episode record (RESIDUAL_EPISODE_DTYPE) begins
# with its fields, at the same offsets, and adds the agent's.

__all__ += ["CLOSED_LOOP_FIELDS", "CLOSED_LOOP_DTYPE", "new_closed_loop"]

#: One closed loop's per-episode state, what :func:`fjm_agents.closed_loop_step.closed_loop_step`
#: reads and advances, ``(name, dtype, shape, unit, meaning)``; the fields of :data:`CLOSED_LOOP_DTYPE`.
CLOSED_LOOP_FIELDS: tuple[tuple[str, object, tuple[int, ...], str, str], ...] = (
    ("s", STATE_DTYPE, (), "",
     "the controller's state (STATE_DTYPE, the one record of every controller kind), advanced at every control step"),
    ("plant", PLANT, (), "", "the episode's plant and control period (fjm_gym.records.PLANT), read only"),
    ("act", ACTUATOR, (), "", "the actuator (fjm_gym.records.ACTUATOR), advanced like the state"),
    ("out", TRUE_VALUES, (), "", "the true values at x (fjm_gym.records.TRUE_VALUES)"),
    ("meas", MEASUREMENT, (), "", "the last measurement (fjm_gym.records.MEASUREMENT)"),
    ("x", np.float64, (4,), "rad, rad/s, rad, rad/s", "the true state [q, q̇, θ, θ̇], advanced in place"),
    ("b1", np.float64, (), "N·m",
     "the state part of w1 at x (fjm_gym.disturbances.disturbance_state_part): the next step's first RK4 stage"),
    ("b2", np.float64, (), "N·m", "the state part of w2 at x"),
)

CLOSED_LOOP_DTYPE = _dtype(CLOSED_LOOP_FIELDS)


def _closed_loop_at_start() -> bytes:
    loop = np.zeros(1, CLOSED_LOOP_DTYPE)
    loop["s"] = new_state(1)
    return loop.tobytes()


# new_closed_loop writes its parts as bytes into a copy of this: numpy allocates a record array of
# a nested dtype slowly and copies nested records field by field (as copy_records); 4 µs instead of 16
_CLOSED_LOOP_AT_START = _closed_loop_at_start()
_CLOSED_LOOP_PARTS = tuple((name, CLOSED_LOOP_DTYPE.fields[name][1], CLOSED_LOOP_DTYPE[name])
                           for name in ("plant", "act", "x"))


def new_closed_loop(plant: np.ndarray, act: np.ndarray, x: np.ndarray) -> np.ndarray:
    """An array of one :data:`CLOSED_LOOP_DTYPE` record at the start of an episode: the
    controller's state at its initial values (:func:`new_state`), the plant's and the actuator's
    records (``plant``, ``act``: arrays of one :data:`fjm_gym.records.PLANT`,
    :data:`~fjm_gym.records.ACTUATOR` record, as :meth:`fjm_gym.env.FJMEnv.kernel_inputs` returns
    them) and the state ``x`` (4 float64); ``out``, ``meas``, ``b1``, ``b2`` are zero until the
    runner computes them at ``x``.

    :raises ValueError: a part of another dtype or size.
    """
    raw = bytearray(_CLOSED_LOOP_AT_START)
    for (name, start, dtype), part in zip(_CLOSED_LOOP_PARTS, (plant, act, x)):
        part = np.asarray(part)
        if part.dtype != dtype.base or part.nbytes != dtype.itemsize:
            raise ValueError(f"{name} must be an array of {dtype} ({dtype.itemsize} bytes), got {part.dtype}, "
                             f"{part.nbytes} bytes")
        raw[start:start + part.nbytes] = np.ascontiguousarray(part).tobytes()
    return np.frombuffer(raw, CLOSED_LOOP_DTYPE)


# -- the episode runner (fjm_agents.closed_loop.run_closed_loop) --
# It takes an array of one record of its settings (RUN_SETTINGS_DTYPE) and one of the closed
# loop's state (CLOSED_LOOP_DTYPE), writes the episode's metrics into an array of one
# METRICS_DTYPE record and records into a Recording of arrays.

__all__ += ["RUN_SETTINGS_FIELDS", "RUN_SETTINGS_DTYPE", "METRICS_FIELDS", "METRICS_DTYPE", "Recording"]

#: One episode's settings, ``(name, dtype, shape, unit, meaning)``: the controller, the length,
#: the metric definitions (:class:`fjm_agents.metrics.MetricDefinitions`), what is recorded and
#: the learned residual replayed (as FJMResidual-v0 applies it,
#: :func:`fjm_agents.residual_channels.residual_inputs`).
RUN_SETTINGS_FIELDS: tuple[tuple[str, object, tuple[int, ...], str, str], ...] = (
    ("kind", np.int64, (), "", "the controller's id (fjm_agents.controller_ids.KIND_IDS; NONE_ID: the residual alone)"),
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
#: :data:`fjm_agents.closed_loop.METRICS`. All float64, so that an array of these records viewed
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


# -- FJMResidual-v0 (fjm_agents.residual_env, fjm_agents.residual_vector_env) --
# Its compiled agent step (fjm_agents.residual_kernel.residual_agent_step) takes an array of one
# record of the env's constants (RESIDUAL_CONSTANTS_DTYPE) and an array of episode records
# (RESIDUAL_EPISODE_DTYPE: one for FJMResidualEnv, one per copy for FJMResidualVectorEnv), which
# nest the base controller's records and the plant layer's (fjm_gym.records), and an array of
# as many shadow episodes (the base-only runs of reward_baseline="base", the same dtype); the
# vector env writes one info record per copy (RESIDUAL_VECTOR_INFO_DTYPE).
# The residual's unit is its channel's (fjm_agents.residual_channels): rad/s for "alpha1", N·m
# for "torque", 1 for "k1-scale" (ln of k1's factor), written "res" below.

__all__ += ["RESIDUAL_OBSERVATION_SIZE", "RESIDUAL_CONSTANTS_FIELDS", "RESIDUAL_CONSTANTS_DTYPE",
            "RESIDUAL_EPISODE_FIELDS", "RESIDUAL_EPISODE_DTYPE", "RESIDUAL_VECTOR_INFO_FIELDS",
            "RESIDUAL_VECTOR_INFO_DTYPE"]

#: Entries of FJMResidual-v0's float64 observation (``len(fjm_agents.residual_env.OBSERVATION_NAMES)``;
#: ``tests/test_residual_vector_env.py`` keeps the two equal).
RESIDUAL_OBSERVATION_SIZE = 14

#: What one FJMResidual-v0 env (and every copy of one
#: :class:`fjm_agents.residual_vector_env.FJMResidualVectorEnv`) holds constant over its agent
#: steps, ``(name, dtype, shape, unit, meaning)``: the base controller, the sensor, the residual's
#: settings and the reward's weights.
RESIDUAL_CONSTANTS_FIELDS: tuple[tuple[str, object, tuple[int, ...], str, str], ...] = (
    ("c", CONSTANTS_DTYPE, (), "", "the base controller's constants (CONSTANTS_DTYPE; all zero for base='none')"),
    ("sensor", SENSOR, (), "", "the measurement model (fjm_gym.records.SENSOR), set at each reset"),
    ("kind", np.int64, (), "", "the base controller's id (fjm_agents.controller_ids)"),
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
RESIDUAL_EPISODE_FIELDS: tuple[tuple[str, object, tuple[int, ...], str, str], ...] = (
    # first the closed loop's state (s, plant, act, out, meas, x, b1, b2), at CLOSED_LOOP_DTYPE's offsets:
    # the episode record is a closed-loop record that the one closed-loop step advances
    *CLOSED_LOOP_FIELDS,
    ("k", np.int64, (), "", "control step index of x (time k·dt)"),
    ("elapsed", np.int64, (), "", "the vector env's agent steps since the reset, as gymnasium.wrappers.TimeLimit counts them"),
    ("n_dist", np.int64, (), "", "rows of the episode's disturbance table"),
    ("n_ref", np.int64, (), "", "rows of the episode's reference table"),
    ("noise_end", np.int64, (), "", "control steps whose noise rows the episode's ring holds"),
    ("filt", np.float64, (), "res", "the residual applied at the last control step (the action filter's state)"),
    ("prev_action", np.float64, (), "1", "the last agent action, clipped to [-1, 1] (0 after a reset)"),
    ("d_prev", np.float64, (2,), "rad/s², rad/s²", "the base's estimates d̂1, d̂2 at the last observation"),
    ("obs64", np.float64, (RESIDUAL_OBSERVATION_SIZE,), "1",
     "the full observation in float64, before its float32 rounding (fjm_agents.residual_env.OBSERVATION_NAMES)"),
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

RESIDUAL_CONSTANTS_DTYPE = _dtype(RESIDUAL_CONSTANTS_FIELDS)
RESIDUAL_EPISODE_DTYPE = _dtype(RESIDUAL_EPISODE_FIELDS)
RESIDUAL_VECTOR_INFO_DTYPE = _dtype(RESIDUAL_VECTOR_INFO_FIELDS)
