"""Whole closed-loop episodes in compiled code: controller + FJM-v0 plant, step for step.

:func:`run_closed_loop` is the one episode runner: a loop of the one closed-loop step
(:func:`fjm_agents.runners.closed_loop_step.closed_loop_step`) that computes the tracking metrics online
and records the trajectory (every step, every n-th, or not at all) as asked. :func:`simulate`
(a full recording) and :func:`fjm_agents.runners.batch.run_batch` (metrics, a decimated recording) run
it; it performs exactly the operations of ``env.step(policy.predict(obs))`` (the same kernels,
the same noise, the same float32 action rounding), so its trajectory is bit-for-bit the
Gymnasium loop's, only without the Python overhead.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fjm_agents.runners.closed_loop_step import closed_loop_step, closed_loop_step_for
from fjm_agents.runners.metrics import PAPER_DEFINITIONS, MetricDefinitions
from fjm_agents.controllers.policy import ReferencePolicy
from fjm_agents.controllers.registry import REGISTRY, controller_names, spec_by_id
from fjm_agents.runners.residual_channels import CHANNEL_ALPHA1, CHANNEL_K1_SCALE, CHANNEL_NONE, CHANNEL_TORQUE
from fjm_agents.common.memory import check_memory
from fjm_agents.controllers.records import (
    METRICS_DTYPE, RUN_SETTINGS_DTYPE, SIGNALS, SIGNALS_DTYPE, Recording, new_signals,
)
from fjm_gym._jit import Kernel, njit, njit_inline, specialise
from fjm_gym._views import borrow, borrow_matrix, borrow_row
from fjm_gym.disturbances import disturbance_state_part
from fjm_gym.dynamics import step_time_terms, time_terms_width
from fjm_gym.step_kernel import disturbance_numerators, divide_disturbance_numerators, observe

__all__ = ["run_closed_loop", "closed_loop_kernel", "run_settings", "new_work", "simulate", "Trajectory", "MAX_STEPS",
           "METRICS", "SIMULATE_BYTES_PER_STEP"]

#: Longest episode :func:`simulate` records (10⁷ control steps: 1000 s at 10 kHz, 4.4 GB).
MAX_STEPS = 10_000_000

#: What :func:`simulate` allocates per control step (bytes): the recording's x, ref, d, u, meas
#: (16 float64 columns) and signals (a record), the noise rows (4) and the time axis (1).
SIMULATE_BYTES_PER_STEP = 8 * (4 + 5 + 2 + 1 + 4 + 4 + 1) + SIGNALS_DTYPE.itemsize

#: The per-episode metrics, the fields of :data:`fjm_agents.controllers.records.METRICS_DTYPE` in their order
#: (its table gives each one's unit and meaning). ``rms_u_after`` is the RMS of the torques
#: applied from the control steps at t > the MSE window's end (the transient's end),
#: ``max_abs_u_transient`` the largest |torque| applied from a step at t <= that time (the start-up peak).
METRICS: tuple[str, ...] = METRICS_DTYPE.names

_NO_RESIDUAL = np.zeros(1)  # the runner's residual input when there is none
_CHANNEL_IDS = (CHANNEL_ALPHA1, CHANNEL_TORQUE, CHANNEL_K1_SCALE)  # the channels a residual may replay into
_NO_TERMS = np.zeros((0, 1))  # no shared time-only terms: each step computes its own


def run_settings(kind: str, u_max: float, n_steps: int, definitions: MetricDefinitions = PAPER_DEFINITIONS,
                 record_every: int = 0, record_signals: bool = False, res_channel: int = CHANNEL_NONE,
                 res_filt_coef: float = 1.0, res_k1: float = 0.0, res_k1_limit: float = math.inf) -> np.ndarray:
    """:func:`run_closed_loop`'s ``run``: an array of one :data:`fjm_agents.controllers.records.RUN_SETTINGS_DTYPE` record.

    :param kind: the controller's name (registered, :mod:`fjm_agents.controllers.registry`:
        ``policy.kind``).
    :param u_max: its torque of the action 1 (N·m, ``policy.u_max``).
    :param n_steps: control steps to run.
    :param definitions: the metric windows (:class:`fjm_agents.runners.metrics.MetricDefinitions`).
    :param record_every: record every ``record_every``-th time point (0: none).
    :param record_signals: record the measurement and the controller's signals too.
    :param res_channel: the replayed residual's channel (``fjm_agents.runners.residual_channels.CHANNEL_*``;
        ``CHANNEL_NONE``: none), with its action filter's ``res_filt_coef``, the base's ``res_k1``
        and the k1-scale clip ``res_k1_limit`` (rad/s): the record's nested ``residual``
        (:data:`fjm_agents.controllers.records.RESIDUAL_SETTINGS_DTYPE`).
    """
    if not isinstance(kind, str) or kind not in REGISTRY:
        raise ValueError(f"kind must be one of {sorted(REGISTRY)}, got {kind!r}")
    for name, value, low in (("n_steps", n_steps, 1), ("record_every", record_every, 0)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
            raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
    if res_channel != CHANNEL_NONE and res_channel not in _CHANNEL_IDS:
        raise ValueError(f"res_channel must be CHANNEL_NONE ({CHANNEL_NONE}) or one of {_CHANNEL_IDS}, "
                         f"got {res_channel!r}")
    values = {"kind": REGISTRY[kind].id, "u_max": u_max, "n_steps": n_steps, "mse_lo": definitions.mse_window[0],
              "mse_hi": definitions.mse_window[1], "steady_start": definitions.steady_start,
              "settle_fraction": definitions.settle_fraction, "record_every": record_every,
              "record_signals": int(record_signals),
              "residual": (res_channel, res_filt_coef, res_k1, res_k1_limit)}  # RESIDUAL_SETTINGS_DTYPE's order
    run = np.zeros(1, RUN_SETTINGS_DTYPE)
    run[0] = tuple(values[name] for name in RUN_SETTINGS_DTYPE.names)  # one assignment, faster than by field
    return run


def new_work(n_sub: int) -> np.ndarray:
    """:func:`run_closed_loop`'s ``work`` for ``n_sub`` RK4 sub-steps per control period."""
    return np.zeros(time_terms_width(n_sub))


@njit_inline
def _record_time_point(rec_x, ref_rec, r, x, ref, n_ref):
    """Row ``r`` of the recording's time points: the state ``x`` and the reference's first ``n_ref`` entries."""
    for i in range(4):
        rec_x[r, i] = x[i]
    for i in range(n_ref):
        ref_rec[r, i] = ref[i]


def run_closed_loop(run: np.ndarray, loop: np.ndarray, c: np.ndarray, sensor: np.ndarray, dist_terms: np.ndarray,
                    ref_terms: np.ndarray, noise: np.ndarray, terms: np.ndarray, res_target: np.ndarray,
                    metrics: np.ndarray, work: np.ndarray, recording: Recording) -> int:
    """Run one closed-loop episode of ``run.n_steps`` FJM-v0 steps from the state ``loop.x`` at t = 0.

    :param run: an array of one :data:`fjm_agents.controllers.records.RUN_SETTINGS_DTYPE` record
        (:func:`run_settings`): the controller's id and ``u_max``, ``n_steps``, the metric
        definitions, what is recorded, the residual replayed.
    :param loop: an array of one closed-loop record of the controller's records
        (:meth:`fjm_agents.controllers.records.ControllerRecords.new_closed_loop`), advanced in place: the controller's state
        ``s`` at its start, the env's plant and actuator records and the state ``x`` at t = 0
        (``out``, ``meas``, ``b1``, ``b2`` are computed here); at the end the last finite state
        (``out.d1, out.d2`` stay those of t = 0: the recorded ones are in ``recording.d``).
        The controller's plotted signals ``loop.s.sig`` are written at every step only with
        ``run.record_signals``; without, only at the last step (``n_steps − 1``): the RBCFC's
        steps are about 5 % fewer instructions without them (its action and torques are written
        at every step), and an episode that diverges before its last step leaves them as they were.
    :param c: an array of the controller's one constants record (its constants dtype:
        ``policy.constants``).
    :param sensor: the env's measurement model, an array of one :data:`fjm_gym.records.SENSOR`
        record (:meth:`fjm_gym.env.FJMEnv.kernel_inputs`).
    :param dist_terms, ref_terms: the env's tables (:meth:`fjm_gym.env.FJMEnv.kernel_inputs`).
    :param noise: standardised noise rows (row ``k`` for the measurement at step ``k``), read
        when ``sensor.noisy``.
    :param terms: the time-only terms of the first ``terms.shape[0]`` steps
        (:func:`fjm_gym.dynamics.fill_time_terms`, shared by episodes); later steps compute their own.
    :param res_target: with ``run.residual.channel`` ≥ 0, ``res_target[k]`` is the agent's residual held
        at step ``k``, replayed into the controller exactly as FJMResidual-v0 applies it
        (:func:`fjm_agents.runners.residual_channels.residual_inputs`); else not read.
    :param metrics: output, an array of one :data:`fjm_agents.controllers.records.METRICS_DTYPE` record
        (NaN where a window was not reached).
    :param work: float64, the time-only terms of a step that ``terms`` does not hold
        (:func:`fjm_gym.dynamics.time_terms_width` ``(n_sub)`` entries: :func:`new_work`); an
        argument, not a local, so that it outlives the borrowed view the loop takes of it (numba
        frees a local array after its last use).
    :param recording: :class:`fjm_agents.controllers.records.Recording`, written with ``run.record_every`` > 0:
        row j is time ``j·record_every·dt``: ``x`` the true state, ``ref`` the reference (its first
        ``ref.shape[1]`` entries, at most 5), ``d`` the true ``(d1, d2)``, ``u`` the torque the
        plant received from then (NaN at a step that diverged), and with ``run.record_signals``
        also ``meas`` the measurement and ``sig`` the controller's signals of that step.

    It calls the runner compiled for the controller ``run.kind`` (:func:`closed_loop_kernel`).

    Every array must be C-contiguous (they are read through borrowed views).
    Returns the number of steps completed (< ``n_steps`` when the plant left its bounds, or
    when a controller output that is not finite made the state non-finite; the env would
    refuse such an action with a ValueError).
    """
    return closed_loop_kernel(spec_by_id(int(run[0]["kind"])).name)(run, loop, c, sensor, dist_terms, ref_terms, noise,
                                                                terms, res_target, metrics, work, recording)


@functools.cache
def closed_loop_kernel(kind: str) -> Kernel:
    """The episode runner (:func:`_run_closed_loop`) compiled for the controller ``kind`` (a key of
    :mod:`fjm_agents.controllers.registry`) alone: its first call compiles that controller's
    code and no other's."""
    return specialise(_run_closed_loop, kind, closed_loop_step=closed_loop_step_for(kind))


@njit
def _run_closed_loop(run, loop, c, sensor, dist_terms, ref_terms, noise, terms, res_target, metrics, work, recording):
    """The kernel of :func:`run_closed_loop`, written for any controller: :func:`closed_loop_kernel`
    compiles it for one."""
    # The settings in locals: a record field read in the loop would be a load at every use.
    run = run[0]
    u_max, n_steps = run.u_max, run.n_steps
    mse_lo, mse_hi, steady_start, settle_fraction = run.mse_lo, run.mse_hi, run.steady_start, run.settle_fraction
    rec_every, rec_signals = run.record_every, run.record_signals != 0
    residual = run.residual
    res_channel = residual.channel
    rec_x, rec_ref, rec_d, rec_u, rec_meas, rec_sig = recording
    # The records (fjm_gym.records, fjm_agents.controllers.records) and their nested fields carry no reference count.
    loop, sensor, c = loop[0], sensor[0], c[0]
    plant, out, meas, s = loop.plant, loop.out, loop.meas, loop.s
    dt = plant.dt
    n_sub = plant.n_sub
    own_terms = borrow(work)  # the time-only terms of a step beyond the shared table
    # Borrowed views (fjm_gym._views) of the arrays the step passes to inlined kernels: the same
    # numbers, without counting references at every step (`python benchmarks/bench_core.py`, figure 4).
    x, noise = borrow(loop.x), borrow_matrix(noise)
    dist_terms, ref_terms = borrow_matrix(dist_terms), borrow_matrix(ref_terms)
    observe(plant, 0.0, x, dist_terms, ref_terms, out)
    oref = out.ref
    loop.b1, loop.b2 = disturbance_state_part(x[1], x[3], dist_terms, plant.dist_scale)
    n_shared = terms.shape[0]
    band = settle_fraction * abs(x[0] - oref[0])
    t_s = math.nan
    mse_sum = 0.0
    mse_n = 0
    steady_max = math.nan
    steady_sum = 0.0
    steady_n = 0
    after_sum = 0.0
    after_n = 0
    max_u = 0.0
    max_u_transient = 0.0
    u_after_sum = 0.0
    u_after_n = 0
    done = n_steps
    applied = 0.0
    # The step whose torque is recorded next and its row: a counter, not k % rec_every (an integer
    # division per step). The time point after a step is recorded right after it, with the state
    # parts the step returned (row j holds time j·rec_every·dt); time 0 before the loop.
    rec_next = 0 if rec_every > 0 else -1
    r = -1
    last = n_steps - 1  # the step whose signals the record keeps when they are not recorded
    n_ref = min(rec_ref.shape[1], 5)
    if rec_every > 0:
        _record_time_point(rec_x, rec_ref, 0, x, oref, n_ref)
        rec_d[0, 0] = out.d1
        rec_d[0, 1] = out.d2
    for k in range(n_steps + 1):
        # -- the metrics at t_k (e1 exactly as the env's observe computes it)
        t = k * dt
        e1 = x[0] - oref[0]
        ae1 = abs(e1)
        if math.isnan(t_s) and ae1 <= band:
            t_s = t
        if t >= mse_lo and t <= mse_hi:
            mse_sum += e1 * e1
            mse_n += 1
        if t > mse_hi:
            after_sum += e1 * e1
            after_n += 1
        if t >= steady_start:
            if not (ae1 <= steady_max):
                steady_max = ae1
            steady_sum += e1 * e1
            steady_n += 1
        if k == n_steps:
            break
        # -- the step
        if k < n_shared:
            row = borrow_row(terms, k)
        else:
            row = own_terms
            step_time_terms(k, dt, n_sub, dist_terms, ref_terms, row)
        record = k == rec_next
        diverged, u, applied = closed_loop_step(loop, c, u_max, sensor, noise, k, residual,
                                                res_target[k] if res_channel >= 0 else 0.0, applied, dist_terms, row,
                                                rec_signals or k == last)
        if record:
            r += 1
            rec_next += rec_every
            rec_u[r] = math.nan if diverged else u  # a torque not followed by a state is not recorded
            if rec_signals:
                mx = meas.x
                for i in range(4):
                    rec_meas[r, i] = mx[i]
                rec_sig[r] = s.sig
        if diverged:  # the last finite state stays (as env.step)
            done = k
            break
        if k + 1 == rec_next:  # the time point t_{k+1}, recorded in row r + 1
            _record_time_point(rec_x, rec_ref, r + 1, x, oref, n_ref)
            w1, w2 = disturbance_numerators(plant, row, loop.b1, loop.b2)
            rec_d[r + 1, 0] = w1
            rec_d[r + 1, 1] = w2
        au = abs(u)
        if au > max_u:
            max_u = au
        if t > mse_hi:
            u_after_sum += u * u
            u_after_n += 1
        elif au > max_u_transient:
            max_u_transient = au
    if rec_every > 0:
        # d = w / inertia at the time points after 0, divided in one pass over the recording: the
        # divisions of true_disturbances, the same numbers, off the loop's critical path
        # (`python benchmarks/bench_batch.py`, the recorded episode)
        n_points = done // rec_every + 1
        divide_disturbance_numerators(plant, rec_d.reshape(-1)[2:2 * n_points])
    m = metrics[0]
    m.t_s = t_s
    m.mse = mse_sum / mse_n if mse_n > 0 else math.nan
    m.steady_max = steady_max
    m.rms_steady = math.sqrt(steady_sum / steady_n) if steady_n > 0 else math.nan
    m.rms_after = math.sqrt(after_sum / after_n) if after_n > 0 else math.nan
    m.max_abs_u = max_u
    m.diverged = 1.0 if done < n_steps else 0.0
    m.steps = done
    m.rms_u_after = math.sqrt(u_after_sum / u_after_n) if u_after_n > 0 else math.nan
    m.max_abs_u_transient = max_u_transient
    return done


@dataclass
class Trajectory:
    """One recorded closed-loop episode. ``t``, ``x``, ``ref``, ``d`` have ``n + 1`` rows
    (times ``t_0 … t_n``); ``meas``, ``u`` and ``signals`` have ``n`` (one per control step)."""

    controller: str
    t: np.ndarray
    x: np.ndarray
    ref: np.ndarray
    d: np.ndarray
    meas: np.ndarray
    u: np.ndarray
    signals: dict[str, np.ndarray]
    diverged: bool
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def e1(self) -> np.ndarray:
        return self.x[:, 0] - self.ref[:, 0]

    def to_arrays(self, prefix: str = "") -> dict[str, np.ndarray]:
        out = {f"{prefix}{k}": getattr(self, k) for k in ("t", "x", "ref", "d", "meas", "u")}
        out.update({f"{prefix}{k}": v for k, v in self.signals.items()})
        return out


def simulate(policy: ReferencePolicy, env: Any, seed: int | None = None, n_steps: int = 100_000,
             options: dict | None = None) -> Trajectory:
    """Reset ``env`` with ``seed`` and run ``policy`` on it for ``n_steps`` in compiled code.

    :param policy: a reference policy built for this env: checked first
        (:meth:`fjm_agents.controllers.policy.ReferencePolicy.check_env`: another ``dt``, ``u_max`` or
        ``measure`` is a ``ValueError`` unless it was built with ``env_check="warn"``; after the
        reset, a true plant its loop cannot hold is a
        :class:`fjm_agents.controllers.sampling.ModelMismatchWarning`).
    :param env: an FJM-v0 env (``gym.make`` or :class:`fjm_gym.env.FJMEnv`); its RNG is used as
        ``env.step`` would use it.
    :param seed: reset seed.
    :param n_steps: control steps (100 000 = 10 s at 10 kHz), at most :data:`MAX_STEPS`; the
        recording takes :data:`SIMULATE_BYTES_PER_STEP` bytes per step, and a run whose recording
        exceeds the memory bound (:func:`fjm_agents.common.memory.memory_bound`, this machine's memory)
        is refused before it starts.
    :param options: reset options.
    :returns: the :class:`Trajectory`; ``info["diverged_in"]`` is ``"controller"`` when the
        controller's torque became non-finite (the episode ends as diverged there, where
        ``policy.predict`` raises :class:`fjm_agents.controllers.policy.ControllerDivergedError`), ``"plant"``
        when the state left ``state_bound``, None otherwise.
    """
    if isinstance(n_steps, bool) or not isinstance(n_steps, (int, np.integer)) or not 1 <= n_steps <= MAX_STEPS:
        raise ValueError(f"n_steps must be an integer >= 1 and <= {MAX_STEPS} (the recording takes "
                         f"{SIMULATE_BYTES_PER_STEP} bytes per step), got {n_steps!r}")
    check_memory((int(n_steps) + 1) * SIMULATE_BYTES_PER_STEP, f"simulate with n_steps={int(n_steps)}",
                 f"the recording takes {SIMULATE_BYTES_PER_STEP} bytes per step: give fewer n_steps")
    if not isinstance(policy, ReferencePolicy):
        raise TypeError(f"policy must be a reference policy (one of {', '.join(controller_names())}), "
                        f"got {type(policy).__name__}")
    base = getattr(env, "unwrapped", env)
    if not hasattr(base, "kernel_inputs"):
        raise TypeError(f"env must be an FJM-v0 environment (or a wrapper of one), got {type(base).__name__}")
    n_steps = int(n_steps)
    policy.check_env(base, true_plant=False, stacklevel=2)  # before the reset changes anything
    base.reset(seed=seed, options=options)
    policy.check_true_plant(base, stacklevel=2)  # this episode's true plant, drawn by the reset
    k = base.kernel_inputs()
    noise = np.ascontiguousarray(base.draw_noise(n_steps + 1))
    loop = policy.spec.records.new_closed_loop(k["plant"], k["act"], k["x"])
    m = n_steps + 1
    recording = Recording(x=np.zeros((m, 4)), ref=np.zeros((m, 5)), d=np.zeros((m, 2)), u=np.zeros(m),
                          meas=np.zeros((m, 4)), sig=new_signals(m))
    c = np.ascontiguousarray
    run = run_settings(policy.kind, policy.u_max, n_steps, record_every=1, record_signals=True)
    done = closed_loop_kernel(policy.kind)(run, loop, policy.constants, k["sensor"], c(k["dist_terms"]), c(k["ref_terms"]), noise,
                           _NO_TERMS, _NO_RESIDUAL, np.empty(1, METRICS_DTYPE), new_work(k["substeps"]), recording)
    # What diverged: the controller (a non-finite torque, which predict() would raise as
    # ControllerDivergedError) or the plant (a state beyond state_bound); None if neither.
    finite = all(math.isfinite(loop[0]["s"]["sig"][name]) for name in SIGNALS)
    diverged_in = None if done == n_steps else ("controller" if not finite else "plant")
    m = done + 1
    t = np.arange(m) * k["dt"]
    return Trajectory(
        controller=policy.kind, t=t, x=recording.x[:m], ref=recording.ref[:m], d=recording.d[:m],
        meas=recording.meas[:done], u=recording.u[:done],
        signals={name: recording.sig[name][:done] for name in SIGNALS},
        diverged=done < n_steps, info={"params": base.true_params, "seed": seed, "diverged_in": diverged_in},
    )
