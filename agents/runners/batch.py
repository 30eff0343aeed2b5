"""Batch simulator: many closed-loop episodes (controller × configuration × seed) in compiled code.

Each episode runs in one call of the episode runner :func:`fjm_agents.runners.closed_loop.run_closed_loop`,
which computes the tracking metrics online (no 100 000-row recording) and, when asked, records a
decimated trajectory. Its step is the one closed-loop step
(:func:`fjm_agents.runners.closed_loop_step.closed_loop_step`), whose plant side is ``env.step``'s, with
two kinds of sharing that do not change a bit:

* the time-only terms of every step (the disturbance's time part at the RK4 stage times and
  the reference at the step's end) are computed once per distinct (disturbance, reference,
  ``dt``) by :func:`fjm_gym.dynamics.step_time_terms` — with the same arguments the env's step
  uses — and read by every episode that has them (a sweep over load mass, stiffness, noise,
  disturbance scale, controllers and seeds shares one table);
* when the measured ``q`` is the true one (no noise), the RBCFC's ``sin x1`` and the plant's
  first-stage ``sin q`` are the same number and are computed once.

So the trajectories are bit for bit those of ``env.step(policy.predict(obs))``
(``tests/test_compiled.py``); the metrics equal :func:`fjm_agents.runners.metrics.tracking_metrics` of
those trajectories to rounding of the mean (a running sum here, numpy's pairwise sum there).

Parallelism: a thread pool over episodes. The kernel releases the GIL (``nogil``), so the
threads run on all cores; the per-episode set-up (an FJMEnv reset, which draws the episode's
randomisation and noise from the env's own RNG exactly as ``env.reset`` does) stays in Python
and takes a small fraction of an episode's time. Threads share the time-only tables and need no
pickling or per-process JIT loading, which a process pool would.
"""

from __future__ import annotations

import math
import os
import threading
import time
import warnings
from collections import OrderedDict
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fjm_agents.controllers import POLICIES, make_policy
from fjm_agents.runners.closed_loop import METRICS, closed_loop_kernel, new_work, run_closed_loop, run_settings
from fjm_agents.common.memory import check_memory
from fjm_agents.runners.metrics import PAPER_DEFINITIONS, MetricDefinitions
from fjm_agents.controllers.records import METRICS_DTYPE, Recording, new_signals
from fjm_agents.controllers.registry import NONE
from fjm_agents.runners.residual_channels import CHANNEL_ALPHA1, CHANNEL_K1_SCALE, CHANNEL_TORQUE
from fjm_agents.controllers.sampling import ModelMismatchWarning, true_plant_radius
from fjm_gym.dynamics import fill_time_terms, time_terms_width
from fjm_gym.env import FJMEnv
from fjm_gym.params import param_differences
from fjm_gym.scenarios import MAX_SUBSTEPS

__all__ = ["Episode", "ResidualReplay", "RESIDUAL_CHANNELS", "BatchResult", "run_batch", "batch_memory", "episode_grid",
           "METRICS", "default_workers", "EPISODE_BYTES"]

_NO_RESIDUAL = np.zeros(1)  # the runner's residual input when there is none
_NO_MEAS, _NO_SIGNALS = np.zeros((1, 4)), new_signals(1)  # the runner's measurement/signal recordings: not asked for


# -- the Python side: episodes, set-up, the thread pool ------------------------------------------

@dataclass(frozen=True)
class Episode:
    """One closed-loop episode of the batch simulator.

    :param controller: a registered controller's name: ``"rbcfc"``, ``"cbc"``, ``"afcfc"``, …
        (:data:`fjm_agents.POLICIES`).
    :param seed: the env's reset seed (None: a random one, not reproducible).
    :param scenario: FJM-v0 scenario (:data:`fjm_gym.scenarios.SCENARIOS`).
    :param config: keyword overrides of the scenario, as for ``gym.make("FJM-v0", ...)``.
    :param controller_kwargs: keyword arguments of the controller (its gains and options).
    :param labels: free-form values carried to :meth:`BatchResult.rows` (e.g. sweep parameters).
    :param residual: a learned residual to replay (:class:`ResidualReplay`); ``controller`` may
        then be ``"none"`` (FJMResidual-v0's ``base="none"``: the torque is the residual alone).
    """

    controller: str = "rbcfc"
    seed: int | None = 0
    scenario: str = "paper"
    config: Mapping[str, Any] = field(default_factory=dict)
    controller_kwargs: Mapping[str, Any] = field(default_factory=dict)
    labels: Mapping[str, Any] = field(default_factory=dict)
    residual: ResidualReplay | None = None

    def __post_init__(self) -> None:
        if self.residual is not None and not isinstance(self.residual, ResidualReplay):
            raise TypeError(f"residual must be a ResidualReplay or None, got {type(self.residual).__name__}")
        allowed = sorted(POLICIES) + (["none"] if self.residual is not None else [])
        if self.controller not in allowed:
            raise ValueError(f"controller must be one of {allowed}, got {self.controller!r}")
        if self.controller == "none" and (self.residual.channel != "torque" or self.controller_kwargs):
            raise ValueError("controller='none' needs a torque residual and no controller_kwargs")
        if not isinstance(self.scenario, str):
            raise TypeError(f"scenario must be a scenario name (a str), got {type(self.scenario).__name__}")
        if self.seed is not None and (isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer))):
            raise TypeError(f"seed must be an int or None, got {self.seed!r}")
        for name in ("config", "controller_kwargs", "labels"):
            if not isinstance(getattr(self, name), Mapping):
                raise TypeError(f"{name} must be a dict, got {type(getattr(self, name)).__name__}")


#: :class:`ResidualReplay` channels, as FJMResidual-v0's ``residual`` option names them.
RESIDUAL_CHANNELS = {"alpha1": CHANNEL_ALPHA1, "torque": CHANNEL_TORQUE, "k1-scale": CHANNEL_K1_SCALE}


@dataclass(frozen=True)
class ResidualReplay:
    """A learned residual, replayed into an episode exactly as FJMResidual-v0 applies it.

    :param channel: ``"alpha1"``, ``"torque"`` or ``"k1-scale"`` (:data:`RESIDUAL_CHANNELS`).
    :param target: the residual the agent set, per control step (``n_steps`` values: each
        agent step's ``action·residual_scale`` repeated over its control steps).
    :param filter_coef: 1: the target is applied as it is (held); a number in (0, 1): the
        first-order lag ``f += filter_coef·(target − f)`` from f = 0 (FJMResidual-v0's
        ``action_filter_coef``).
    :param k1: the base's k1 (``k1-scale`` only).
    :param k1_limit: the clip (rad/s) of the change ``k1-scale`` makes to α1 (FJMResidual-v0's
        ``k1_scale_limit``; ∞: none).
    """

    channel: str
    target: np.ndarray
    filter_coef: float = 1.0
    k1: float = 0.0
    k1_limit: float = math.inf

    def __post_init__(self) -> None:
        if self.channel not in RESIDUAL_CHANNELS:
            raise ValueError(f"channel must be one of {sorted(RESIDUAL_CHANNELS)}, got {self.channel!r}")
        target = np.ascontiguousarray(self.target, dtype=np.float64)
        if target.ndim != 1 or not np.all(np.isfinite(target)):
            raise ValueError("target must be a 1-D array of finite numbers")
        object.__setattr__(self, "target", target)
        if not 0.0 < self.filter_coef <= 1.0:
            raise ValueError(f"filter_coef must be in (0, 1] (1: held), got {self.filter_coef!r}")
        if not self.k1_limit > 0.0:
            raise ValueError(f"k1_limit must be a number > 0 (rad/s; inf: no limit), got {self.k1_limit!r}")


@dataclass
class BatchResult:
    """What :func:`run_batch` returns.

    :param episodes: the episodes, in the order given.
    :param metrics: one array per name of :data:`METRICS`, one entry per episode
        (``diverged`` bool, ``steps`` int; the others float, NaN where a window was not reached).
    :param trajectories: per episode, when ``record_every`` > 0: ``t`` (s), ``x`` ``(m, 4)``,
        ``y_d``, ``d`` ``(m, 2)`` (true d1, d2) at every ``record_every``-th step, and ``u``, the
        torque applied from that time on (NaN at the end). Rows after a divergence are NaN. An
        episode's arrays are views of one block (each keeps all of it alive; copy one to keep it alone).
    :param wall_time: seconds.
    """

    episodes: list[Episode]
    metrics: dict[str, np.ndarray]
    trajectories: list[dict[str, np.ndarray]] | None
    wall_time: float

    @property
    def steps(self) -> int:
        """Closed-loop steps simulated."""
        return int(self.metrics["steps"].sum())

    def rows(self) -> list[dict[str, Any]]:
        """One dict per episode: controller, seed, scenario, the labels, then the metrics."""
        out = []
        for i, ep in enumerate(self.episodes):
            row: dict[str, Any] = {"controller": ep.controller, "seed": ep.seed, "scenario": ep.scenario, **ep.labels}
            row.update({name: self.metrics[name][i].item() for name in METRICS})
            out.append(row)
        return out


def _freeze(value: Any) -> Any:
    """A hashable stand-in for a configuration value (dicts, lists and arrays become tuples)."""
    if isinstance(value, Mapping):
        return tuple(sorted((k, _freeze(v)) for k, v in value.items()))
    if isinstance(value, (list, tuple)):
        return tuple(_freeze(v) for v in value)
    if isinstance(value, np.ndarray):
        return tuple(value.ravel().tolist()) + (value.shape,)
    return value


class _TimeTermsCache:
    """The time-only tables (:func:`fill_time_terms`) by (disturbance, reference, dt, substeps,
    n_steps), shared by the worker threads; the least recently used go beyond ``max_bytes``."""

    def __init__(self, max_bytes: int = 256 * 2**20) -> None:
        self.max_bytes = max_bytes
        self._tables: OrderedDict[tuple, np.ndarray] = OrderedDict()
        self._pending: dict[tuple, threading.Event] = {}
        self._lock = threading.Lock()

    def get(self, dist_terms: np.ndarray, ref_terms: np.ndarray, dt: float, n_sub: int, n_steps: int) -> np.ndarray:
        key = (dist_terms.tobytes(), dist_terms.shape, ref_terms.tobytes(), ref_terms.shape, dt, n_sub, n_steps)
        while True:
            with self._lock:
                if key in self._tables:
                    self._tables.move_to_end(key)
                    return self._tables[key]
                event = self._pending.get(key)
                if event is None:
                    event = self._pending[key] = threading.Event()
                    break
            event.wait()  # another thread is computing this table
        try:
            table = np.empty((n_steps, time_terms_width(n_sub)))
            fill_time_terms(dt, n_sub, dist_terms, ref_terms, table)  # releases the GIL
            with self._lock:
                self._tables[key] = table
                total = sum(t.nbytes for t in self._tables.values())
                while total > self.max_bytes and len(self._tables) > 1:
                    _, old = self._tables.popitem(last=False)
                    total -= old.nbytes
        finally:
            with self._lock:
                self._pending.pop(key).set()
        return table


_TIME_TERMS = _TimeTermsCache()
_LOCAL = threading.local()  # per worker thread: its configurator envs by configuration
_NO_NOISE = np.zeros((1, 4))


_POLICIES: dict[tuple, Any] = {}
_POLICIES_LOCK = threading.Lock()


@dataclass(frozen=True)
class _NoBase:
    """No base controller (FJMResidual-v0's ``base="none"``): what the kernel reads of a policy."""

    u_max: float
    kind: str = "none"
    spec: Any = NONE
    constants: np.ndarray = field(default_factory=NONE.records.new_constants)


def _setup(ep: Episode) -> tuple[FJMEnv, Any]:
    """This thread's FJMEnv for the episode's configuration, and the controller for it (shared
    by all threads and configurations with the same nominal model, ``dt`` and ``u_max``: its
    constants are all it holds, and they are read-only)."""
    if not hasattr(_LOCAL, "envs"):
        _LOCAL.envs = {}
    env_key = (ep.scenario, _freeze(ep.config))
    env = _LOCAL.envs.get(env_key)
    if env is None:
        if len(_LOCAL.envs) > 64:  # a random sample makes every configuration new
            _LOCAL.envs.clear()
        env = _LOCAL.envs[env_key] = FJMEnv(ep.scenario, **ep.config)
    if ep.controller == "none":
        return env, _NoBase(env.u_max)
    # what a controller reads from its env: the nominal model, dt, u_max and the sensors (an
    # observer's measurement variance comes from the encoders and the noise)
    cfg = env.config
    policy_key = (ep.controller, _freeze(ep.controller_kwargs), env.nominal_params, env.dt, env.u_max, cfg.measure,
                  cfg.link_encoder_counts, cfg.motor_encoder_counts, _freeze(cfg.noise_std))
    with _POLICIES_LOCK:
        policy = _POLICIES.get(policy_key)
    if policy is None:
        policy = make_policy(ep.controller, env, **ep.controller_kwargs)
        with _POLICIES_LOCK:
            policy = _POLICIES.setdefault(policy_key, policy)
    return env, policy


# -- the controller against its env (fjm_agents.controllers.policy.ReferencePolicy.check_env) ------------------

#: Controller keywords that can make a controller built from its env not fit it.
_LOOP_KEYWORDS = frozenset({"dt", "u_max", "measure"})


def _check_controllers(episodes: Sequence[Episode]) -> None:
    """Build, before any episode runs, the controllers of the episodes whose ``controller_kwargs``
    override ``dt``, ``u_max`` or ``measure``: a controller built from its env with another one
    raises its ``ValueError`` here (:meth:`fjm_agents.controllers.policy.ReferencePolicy.check_env`), not
    from a worker thread after the other episodes ran."""
    seen = set()
    for ep in episodes:
        if ep.controller == "none" or not _LOOP_KEYWORDS & set(ep.controller_kwargs):
            continue
        key = (ep.controller, _freeze(ep.controller_kwargs), ep.scenario, _freeze(ep.config))
        if key not in seen:
            seen.add(key)
            _setup(ep)


def _warn_true_plants(episodes: Sequence[Episode], results: Sequence[Any], diverged: np.ndarray) -> None:
    """One :class:`fjm_agents.controllers.sampling.ModelMismatchWarning` for the diverged episodes whose true
    plant their controller's sampled loop, linearised at the origin, cannot hold: their divergence
    is the model mismatch's, not a numerical fault (a sweep would otherwise repeat it for every
    such point). Only diverged episodes are looked at, so a batch that holds costs nothing."""
    bad = []
    for i in np.flatnonzero(diverged):
        policy, params = results[i][2]
        if policy.kind == "none" or policy.env_check == "ignore" or params == policy.nominal:
            continue
        radius = true_plant_radius(policy, params)
        if radius >= 1.0:
            bad.append((int(i), radius, policy.nominal, params))
    if not bad:
        return
    first, radius, nominal, params = bad[0]
    ep = episodes[first]
    warnings.warn(
        f"{len(bad)} of the {int(diverged.sum())} diverged episodes (of {len(episodes)}) have a true plant that "
        f"their controller's sampled closed loop cannot hold (spectral radius >= 1, linearised at the origin): "
        f"they diverged because the controller's nominal model differs from the true plant (the env's "
        f"nominal_params from its params) beyond what its gains tolerate, not because of the integrator. The "
        f"first, episode {first} ({ep.controller}, seed {ep.seed}): radius {radius:.6g}, "
        f"{param_differences(nominal, params, 'nominal', 'true')}. controller_kwargs env_check='ignore' skips "
        f"this check.", ModelMismatchWarning, stacklevel=3)


def _simulate(ep: Episode, n_steps: int, record_every: int, defs: MetricDefinitions):
    env, policy = _setup(ep)
    env.reset(seed=ep.seed)
    ki = env.kernel_inputs()
    noisy = bool(np.any(ki["noise_std"] > 0))
    noise = env.draw_noise(n_steps + 1) if noisy else _NO_NOISE
    terms = _TIME_TERMS.get(ki["dist_terms"], ki["ref_terms"], ki["dt"], ki["substeps"], n_steps)
    m = n_steps // record_every + 1 if record_every else 1
    # Left empty: the runner writes every row up to the end or the divergence, the rest is set to NaN
    # after it (one pass over the memory fewer). y_d alone (as a one-column rec_ref): 4 fewer MB per 10 s episode.
    # One block for the five arrays: glibc's trim threshold follows the largest block freed, so a
    # freed block of this size stays in its heap for the next call, where the separate arrays
    # together exceeded it, went back to the system and were faulted in afresh at most calls (1 600-1 900
    # page faults, 2-3 ms, per 10 s episode recorded at 10 kHz; 0-250 with the block: bench_batch.py).
    block = np.empty(9 * m)
    rec_x, rec_yd = block[:4 * m].reshape(m, 4), block[4 * m:5 * m]
    rec_d, rec_u, rec_t = block[5 * m:7 * m].reshape(m, 2), block[7 * m:8 * m], block[8 * m:]
    metrics = np.empty(1, METRICS_DTYPE)
    c = np.ascontiguousarray
    res = ep.residual
    if res is not None and res.target.shape != (n_steps,):
        raise ValueError(f"the residual's target must have n_steps = {n_steps} values, got {res.target.shape[0]}")
    replay = {} if res is None else {"res_channel": RESIDUAL_CHANNELS[res.channel], "res_filt_coef": res.filter_coef,
                                     "res_k1": res.k1, "res_k1_limit": res.k1_limit}
    run = run_settings(policy.kind, policy.u_max, n_steps, defs, record_every, **replay)
    recording = Recording(x=rec_x, ref=rec_yd.reshape(m, 1), d=rec_d, u=rec_u, meas=_NO_MEAS, sig=_NO_SIGNALS)
    loop = policy.spec.records.new_closed_loop(ki["plant"], ki["act"], ki["x"])
    done = run_closed_loop(run, loop, policy.constants, ki["sensor"], c(ki["dist_terms"]), c(ki["ref_terms"]), c(noise),
                           terms, _NO_RESIDUAL if res is None else res.target, metrics, new_work(ki["substeps"]),
                           recording)
    trajectory = None
    if record_every:
        # rows written: the time points up to step `done`, the torques of the steps before n_steps
        for rec, last in ((rec_x, done), (rec_yd, done), (rec_d, done), (rec_u, min(done, n_steps - 1))):
            rec[last // record_every + 1:] = np.nan
        # (j·record_every)·dt as before, into the block
        t = np.multiply(np.arange(0, m * record_every, record_every), ki["dt"], out=rec_t)
        trajectory = {"t": t, "x": rec_x, "y_d": rec_yd, "d": rec_d, "u": rec_u}
    return metrics, trajectory, (policy, env.true_params)  # the controller and plant, for _warn_true_plants


#: Bytes per episode in Python beside its arrays: its result (the metrics record, the table's row)
#: in :func:`run_batch`; with ``built=True`` in :func:`batch_memory`, the :class:`Episode` object
#: and its row of :meth:`BatchResult.rows` too (bounds above what ``sys.getsizeof`` counts for them).
EPISODE_BYTES = 512
_BUILT_EPISODE_BYTES = 2048
#: Bytes per control step: a recorded point (t, x, y_d, d, u: 9 float64), a noise row (4).
_RECORDED_POINT_BYTES, _NOISE_ROW_BYTES = 9 * 8, 4 * 8


def batch_memory(n_episodes: int, n_steps: int, record_every: int = 0, workers: int = 1, substeps: int = 1,
                 built: bool = False) -> int:
    """The memory (bytes) :func:`run_batch` allocates for ``n_episodes`` episodes, an upper estimate.

    Kept for the whole batch: each episode's recording (``n_steps // record_every + 1`` points of
    72 bytes) and metrics. Per worker thread, while its episode runs: a noise block (32 bytes per
    step, counted as if every episode were noisy) and a time-only table (``(6·substeps + 7)·8``
    bytes per step), of which the threads keep at most one more than they run.

    :param n_episodes: episodes in the batch.
    :param n_steps: control steps per episode.
    :param record_every: :func:`run_batch`'s (0: metrics only).
    :param workers: threads.
    :param substeps: the largest RK4 sub-steps per control period among the episodes.
    :param built: count the :class:`Episode` objects and their rows too (for a caller that has not
        built them yet, e.g. a sweep).
    """
    running = max(1, min(workers, n_episodes))
    tables = min(running + 1, n_episodes)
    points = n_steps // record_every + 1 if record_every else 0
    per_episode = points * _RECORDED_POINT_BYTES + EPISODE_BYTES + (_BUILT_EPISODE_BYTES if built else 0)
    per_thread = (n_steps + 1) * _NOISE_ROW_BYTES
    return (n_episodes * per_episode + running * per_thread
            + tables * n_steps * time_terms_width(substeps) * 8)


def _substeps(ep: Episode) -> int:
    value = ep.config.get("substeps", 1)
    ok = isinstance(value, (int, np.integer)) and not isinstance(value, bool) and 1 <= value <= MAX_SUBSTEPS
    return int(value) if ok else 1  # a bad value is the env's to refuse, with its own message


def default_workers() -> int:
    """The number of cores this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def run_batch(episodes: Iterable[Episode], n_steps: int = 100_000, *, record_every: int = 0,
              workers: int | None = None, progress: bool | Callable[[int], None] = False,
              definitions: MetricDefinitions = PAPER_DEFINITIONS) -> BatchResult:
    """Simulate ``episodes`` in compiled code, in parallel over ``workers`` threads.

    A batch whose memory (:func:`batch_memory`: the recordings, the time-only tables, the noise
    blocks, the metrics) would exceed the memory bound (:func:`fjm_agents.common.memory.memory_bound`,
    this machine's memory) is refused with a ``ValueError`` before any episode runs.

    :param episodes: :class:`Episode` objects, a list or any iterable of them (see :func:`episode_grid`).
    :param n_steps: control steps per episode (100 000 = 10 s at 10 kHz).
    :param record_every: record a trajectory point every this many steps (0: metrics only); a
        recorded point takes 72 bytes per episode.
    :param workers: threads (default: all cores of this process); 1 runs in the calling thread.
    :param progress: True for a tqdm bar, or a function called with 1 after each episode.
    :param definitions: the metric windows (:class:`fjm_agents.runners.metrics.MetricDefinitions`).

    Each controller is built from its episode's env and ``controller_kwargs`` and checked against
    it (:meth:`fjm_agents.controllers.policy.ReferencePolicy.check_env`): a ``dt``, ``u_max`` or ``measure``
    in ``controller_kwargs`` other than the env's is a ``ValueError`` before any episode runs
    (unless they hold ``env_check="warn"``), and the diverged episodes whose true plant their
    controller's loop cannot hold get one :class:`fjm_agents.controllers.sampling.ModelMismatchWarning` at the end.
    """
    if isinstance(episodes, Episode):
        raise TypeError("episodes must be an iterable of Episode objects, got one Episode: pass [episode]")
    if isinstance(episodes, (str, bytes, Mapping)) or not isinstance(episodes, Iterable):
        raise TypeError(f"episodes must be an iterable of Episode objects (e.g. a list), got {type(episodes).__name__}")
    episodes = list(episodes)
    for ep in episodes:
        if not isinstance(ep, Episode):
            raise TypeError(f"episodes must be Episode objects, got {type(ep).__name__}")
    if isinstance(n_steps, bool) or not isinstance(n_steps, (int, np.integer)) or n_steps < 1:
        raise ValueError(f"n_steps must be an integer >= 1, got {n_steps!r}")
    if isinstance(record_every, bool) or not isinstance(record_every, (int, np.integer)) or record_every < 0:
        raise ValueError(f"record_every must be an integer >= 0, got {record_every!r}")
    workers = default_workers() if workers is None else workers
    if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 1:
        raise ValueError(f"workers must be None or an integer >= 1, got {workers!r}")
    if not (isinstance(progress, bool) or callable(progress)):
        raise TypeError(f"progress must be True, False or a function called with 1 after each episode, "
                        f"got {type(progress).__name__}")
    if not isinstance(definitions, MetricDefinitions):
        raise TypeError(f"definitions must be a fjm_agents.runners.metrics.MetricDefinitions (e.g. PAPER_DEFINITIONS), "
                        f"got {type(definitions).__name__}")
    n_steps, record_every, workers = int(n_steps), int(record_every), int(workers)
    if episodes:
        needed = batch_memory(len(episodes), n_steps, record_every, workers, max(_substeps(ep) for ep in episodes))
        check_memory(needed, f"run_batch of {len(episodes)} episode(s) with n_steps={n_steps}, record_every={record_every}",
                     "give fewer n_steps, a larger record_every (0: metrics only) or fewer episodes per call")
    _check_controllers(episodes)
    for kind in dict.fromkeys(ep.controller for ep in episodes):
        closed_loop_kernel(kind)  # one runner per controller before the threads: functools.cache is no lock
    bar = None
    if progress is True:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(episodes), unit="episode")
        tick: Callable[[int], None] | None = bar.update
    else:
        tick = progress if callable(progress) else None
    results: list[Any] = [None] * len(episodes)
    start = time.perf_counter()
    try:
        if workers == 1 or len(episodes) <= 1:
            for i, ep in enumerate(episodes):
                results[i] = _simulate(ep, n_steps, record_every, definitions)
                if tick:
                    tick(1)
        else:
            with ThreadPoolExecutor(max_workers=min(workers, len(episodes))) as pool:
                futures = {pool.submit(_simulate, ep, n_steps, record_every, definitions): i
                           for i, ep in enumerate(episodes)}
                for future in as_completed(futures):
                    results[futures[future]] = future.result()
                    if tick:
                        tick(1)
    finally:
        if bar is not None:
            bar.close()
    wall = time.perf_counter() - start
    # the metrics records as float64 rows (METRICS_DTYPE's fields are float64, in METRICS order):
    # np.concatenate of structured records is slow
    table = np.array([r[0].view(np.float64) for r in results]).reshape(len(episodes), len(METRICS))
    metrics = {name: table[:, j] for j, name in enumerate(METRICS)}
    metrics["diverged"] = metrics["diverged"] != 0.0
    metrics["steps"] = metrics["steps"].astype(np.int64)
    _warn_true_plants(episodes, results, metrics["diverged"])
    trajectories = [r[1] for r in results] if record_every else None
    return BatchResult(episodes=episodes, metrics=metrics, trajectories=trajectories, wall_time=wall)


def episode_grid(controllers: Sequence[str] = ("rbcfc",), seeds: Sequence[int | None] = (0,),
                 configs: Sequence[Mapping[str, Any]] = ({},), scenario: str = "paper") -> list[Episode]:
    """Every configuration × controller × seed, as :class:`Episode` objects (labelled with the
    configuration's index, ``labels={"config": j}``).

    :param controllers: controller names.
    :param seeds: reset seeds.
    :param configs: FJM-v0 keyword overrides of ``scenario``, one dict per configuration.
    :param scenario: the FJM-v0 scenario they override.
    """
    return [Episode(controller=c, seed=s, scenario=scenario, config=dict(cfg), labels={"config": j})
            for j, cfg in enumerate(configs) for c in controllers for s in seeds]
