"""FJMVectorEnv: ``num_envs`` copies of FJM-v0 stepped together in one compiled call."""

from __future__ import annotations

import copy
import math
import types as pytypes
from collections.abc import Mapping
from typing import Any

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from llvmlite import ir
from numba import prange, types
from numba.extending import intrinsic

from fjm_gym import EPISODE_STEPS
from fjm_gym._jit import njit, njit_inline, njit_parallel
from fjm_gym._views import borrow, borrow_block, borrow_row
from fjm_gym.actuator import reset_actuator
from fjm_gym.disturbances import disturbance_state_part, state_dependent_rows
from fjm_gym.dynamics import fill_time_terms, step_time_terms, time_terms_width
from fjm_gym.env import EpisodeDraw, EpisodeTables, FJMEnv, actions_to_array, check_seed
from fjm_gym.params import FJMParams
from fjm_gym.records import VECTOR_CONSTANTS, VECTOR_COPY, VECTOR_INFO
from fjm_gym.scenarios import FJMConfig
from fjm_gym.step_kernel import NOISE_BLOCK, draw_episode, fjm_step, observation, observe

__all__ = ["FJMVectorEnv", "MAX_NUM_ENVS", "NativeVectorEnv", "check_vector_arguments", "copy_seeds", "reset_mask",
           "serial_and_parallel"]

#: Upper bound of ``num_envs`` (a copy's arrays take about 40 kB, most of it its noise block when
#: noise is on).
MAX_NUM_ENVS = 16_384

#: Steps of time-only terms computed ahead when the copies share them (10.4 MB per 100 000 steps).
_MAX_SHARED_STEPS = 1_000_000
#: ... and at most this many bytes of them (many RK4 substeps make each step's row longer).
_MAX_SHARED_BYTES = 128 * 2**20
#: Uniform numbers drawn ahead from each copy's RNG for its resets when a reset draws nothing else
#: (no noise, no random disturbance or reference; see ``FJMVectorEnv``, "Resets"): one vectorised
#: draw per ``DRAW_AHEAD / draws per reset`` resets.
DRAW_AHEAD = 256
#: A copy's step prefetches the row of shared time-only terms of the copy this many places ahead
#: (see :func:`_prefetch_row`).
PREFETCH_AHEAD = 4
#: The keys of a step's info (the fields of :data:`fjm_gym.records.VECTOR_INFO`), each with its mask ``"_" + key``.
_INFO_KEYS = VECTOR_INFO.names


@intrinsic
def _prefetch(typingctx, address):
    """Ask the CPU to load the cache line at the integer ``address`` (LLVM's ``llvm.prefetch``:
    a read, kept in all cache levels); a hint only, it changes no number."""
    def codegen(context, builder, signature, args):
        byte_pointer, i32 = ir.IntType(8).as_pointer(), ir.IntType(32)
        prefetch = builder.module.declare_intrinsic(
            "llvm.prefetch", [byte_pointer], ir.FunctionType(ir.VoidType(), [byte_pointer, i32, i32, i32]))
        builder.call(prefetch, [builder.inttoptr(args[0], byte_pointer), i32(0), i32(3), i32(1)])
        return context.get_dummy_value()
    return types.void(types.intp), codegen


@njit_inline
def _prefetch_row(table, k):
    """Prefetch the cache lines of row ``k`` of the C-contiguous 2-D float64 ``table``.

    The copies step at their own step index ``k`` (random actions make them reset at different
    times), so each copy reads a different row of the shared table of time-only terms, ~10 MB
    for an episode of 10⁵ steps: without a prefetch most rows miss the L2 cache and a copy waits
    for them (``python benchmarks/bench_vector_parallel.py``, copies at spread step indices).
    Prefetched while the copies before it step, the row has arrived when it is read.
    """
    start = table.ctypes.data + 8 * k * table.shape[1]
    last = start + 8 * table.shape[1] - 1
    line = start - start % 64
    while line <= last:
        _prefetch(line)
        line += 64


@njit_inline
def _write_info(inf, out, time, torque, diverged):
    """A copy's info record ``inf`` from its true values ``out`` (a :data:`fjm_gym.records.TRUE_VALUES`
    record) at ``time``.

    Everything is read before anything is written: ``inf`` and ``out`` lie in different arrays,
    which LLVM cannot prove apart, so value by value (read, write, read, ...) each read must wait
    for the write before it; read first, the copy compiles to fewer instructions (as in
    :func:`fjm_gym.step_kernel.plant_period`).
    """
    x0, x1, x2, x3 = out.x[0], out.x[1], out.x[2], out.x[3]
    r = out.ref
    r0, r1, r2, r3, r4 = r[0], r[1], r[2], r[3], r[4]
    d1, d2 = out.d1, out.d2
    inf.time = time
    state = inf.state
    state[0], state[1], state[2], state[3] = x0, x1, x2, x3
    ref = inf.reference
    ref[0], ref[1], ref[2], ref[3], ref[4] = r0, r1, r2, r3, r4
    inf.torque = torque
    inf.d1 = d1
    inf.d2 = d2
    inf.diverged = diverged


@njit_inline
def _reset_copy(c, g, drawn, dist, ref, noise, obs):
    """Reset the copy of record ``c`` (:data:`fjm_gym.records.VECTOR_COPY`) as ``FJMEnv.reset``
    does, and write its reset observation ``obs`` (its info: :func:`_write_info` of ``c.out``).

    The episode is drawn by FJMEnv's own draw, :func:`fjm_gym.step_kernel.draw_episode` with the
    record ``g.draw`` (``g``: the shared :data:`fjm_gym.records.VECTOR_CONSTANTS`), from ``drawn``
    (the copy's uniform numbers, in its RNG's stream order, from ``c.draw_i`` on). The caller has
    drawn the rest with :meth:`fjm_gym.env.EpisodeDraw.draw` as FJMEnv does: a random disturbance
    or reference into the copy's tables ``dist``, ``ref``, and with noise the copy's ``noise``
    block, whose row 0 is the reset observation's.

    Returns False if ``x(0)`` lies outside the bounds (the copy is then not usable: the caller
    raises ``ValueError``, as ``FJMEnv.reset`` does).
    """
    plant = c.plant
    x = c.x
    j = c.draw_i
    c.draw_i = j + g.draw.n_draws
    if not draw_episode(g.draw, drawn, j, c.x0, c.x0_spread, plant, x):
        return False
    reset_actuator(c.act)  # the motor starts without torque
    c.k = 0
    c.elapsed = 0
    observe(plant, 0.0, borrow(x), dist, ref, c.out)
    c.b1, c.b2 = disturbance_state_part(x[1], x[3], dist, plant.dist_scale)  # the first step's first RK4 stage
    observation(g.sensor, plant.bound, c.out, noise, 0, c.meas, obs)
    c.noise_i = 1 if g.sensor.noisy else 0
    return True


@njit
def _reset_copies(mask, copies, consts, dist, ref, drawn, noise, obs, info):
    """:func:`_reset_copy` of every copy ``i`` with ``mask[i]`` (the arrays as
    :func:`_step_copies`'); returns the first whose ``x(0)`` lies outside the bounds, or −1."""
    g = consts[0]
    for i in range(mask.shape[0]):
        if mask[i]:
            c = copies[i]
            if not _reset_copy(c, g, borrow_row(drawn, i), borrow_block(dist, i, c.n_dist),
                               borrow_block(ref, i, c.n_ref), borrow_block(noise, i, noise.shape[1]),
                               borrow_row(obs, i)):
                return i
            _write_info(info[i], c.out, 0.0, 0.0, False)
    return -1


def _step_copies(actions, autoreset, copies, consts, dist, dist_state, ref, drawn, noise, shared, scratch, obs, rew,
                 info, terminated, truncated):
    """One FJM-v0 step of every copy ``i`` with ``autoreset[i]`` False: FJM-v0's one step
    (:func:`fjm_gym.step_kernel.fjm_step`) with the time-only terms read from ``shared`` when the
    copies share them; the copies with ``autoreset[i]`` (their episode ended at the last step:
    Gymnasium's next-step autoreset) are reset by :func:`_reset_copy`. ``autoreset[i]`` is then
    set to whether copy ``i``'s episode ended at this step (each copy reads and writes only its
    own entry).

    :param actions: one float64 action per copy (read for the copies stepped).
    :param autoreset: bool per copy: reset it instead of stepping it; overwritten as said above.
    :param copies: the copies' records (:data:`fjm_gym.records.VECTOR_COPY`), advanced in place.
    :param consts: one :data:`fjm_gym.records.VECTOR_CONSTANTS` record.
    :param dist, ref: the copies' disturbance and reference tables ``(n, rows, 5)``, ``(n, rows, 4)``.
    :param dist_state: the copies' velocity-dependent rows of ``dist``
        (:func:`fjm_gym.disturbances.state_dependent_rows`, ``c.n_dist_state`` of them), what the
        plant's step reads (``dist`` serves the resets and the time-only terms a copy computes itself).
    :param drawn: each copy's uniform numbers for its resets; ``noise`` its noise block.
    :param shared, scratch: the shared time-only terms, one row per step; a row per copy.
    :param obs, rew, info, terminated, truncated: outputs, one entry per copy (``info``:
        :data:`fjm_gym.records.VECTOR_INFO` records).

    The tables' rows are borrowed views (:mod:`fjm_gym._views`): numba counts references to
    array arguments and slices with atomic operations, which per copy would cost more than its
    RK4 step (a record and its array fields are plain pointers into their array, without one).
    Each copy first prefetches the row of shared time-only terms of the copy
    :data:`PREFETCH_AHEAD` places on (:func:`_prefetch_row`). Compiled twice below, for one core
    (``prange`` is then ``range``) and for all cores.

    Returns ``(first copy whose action is not finite or −1, copies whose reset failed, copies
    reset with fewer than a reset's numbers left in ``drawn``, episodes ended, copies stepped
    whose noise block is used up)``; with a bad action nothing was changed.
    """
    n = copies.shape[0]
    n_bad_actions = 0
    for i in range(n):  # without a branch, so that it is vectorised: it runs on one core, before the prange
        n_bad_actions += not (math.isfinite(actions[i]) | autoreset[i])
    if n_bad_actions:
        for i in range(n):
            if not autoreset[i] and not math.isfinite(actions[i]):
                return i, 0, 0, 0, 0
    n_bad = 0
    n_low = 0
    n_ends = 0
    n_noise_used = 0
    for i in prange(n):
        g = consts[0]
        if i + PREFETCH_AHEAD < n:
            k_ahead = copies[i + PREFETCH_AHEAD].k
            if k_ahead < g.n_shared:
                _prefetch_row(shared, k_ahead)
        c = copies[i]
        dist_i = borrow_block(dist, i, c.n_dist)
        dist_state_i = borrow_block(dist_state, i, c.n_dist_state)
        ref_i = borrow_block(ref, i, c.n_ref)
        noise_i = borrow_block(noise, i, noise.shape[1])
        # (the info is written at one place below: numba's parallel lowering lost writes to the
        # info record's array fields made in the inlined reset)
        if autoreset[i]:
            if not _reset_copy(c, g, borrow_row(drawn, i), dist_i, ref_i, noise_i, borrow_row(obs, i)):
                n_bad += 1
            elif g.draw_resets and c.draw_i > drawn.shape[1] - g.draws_per_reset:
                n_low += 1
            rew[i] = 0.0
            time, u, diverged, ended = 0.0, 0.0, False, False
        else:
            ki = c.k
            if ki < g.n_shared:
                row = borrow_row(shared, ki)
            else:
                row = borrow_row(scratch, i)
                step_time_terms(ki, c.plant.dt, c.plant.n_sub, dist_i, ref_i, row)
            diverged, u, b1, b2 = fjm_step(c.plant, g.sensor, borrow(c.x), actions[i], c.act, dist_state_i, row, c.b1, c.b2,
                                           noise_i, c.noise_i, c.out, c.meas, borrow_row(obs, i))
            c.b1 = b1  # the next step's first RK4 stage is at the new state
            c.b2 = b2
            if not diverged:
                c.k = ki + 1
            if g.sensor.noisy:
                c.noise_i += 1
                if c.noise_i >= noise.shape[1]:
                    n_noise_used += 1
            c.elapsed += 1
            rew[i] = c.out.reward
            time = c.k * c.plant.dt
            ended = g.max_steps >= 0 and c.elapsed >= g.max_steps
        _write_info(info[i], c.out, time, u, diverged)
        terminated[i] = diverged
        truncated[i] = ended
        autoreset[i] = diverged or ended
        if diverged or ended:
            n_ends += 1
    return -1, n_bad, n_low, n_ends, n_noise_used


def serial_and_parallel(function: Any) -> tuple[Any, Any]:
    """``function`` (a loop over copies with ``prange``) compiled for one core (``prange`` is then
    ``range``) and for all cores, under two names so that numba caches the two apart."""
    compiled = []
    for suffix, decorate in (("serial", njit), ("parallel", njit_parallel)):
        name = f"{function.__name__}_{suffix}"
        clone = pytypes.FunctionType(function.__code__, function.__globals__, name, function.__defaults__,
                                     function.__closure__)
        clone.__qualname__ = name
        clone.__doc__ = function.__doc__
        compiled.append(decorate(clone))
    return compiled[0], compiled[1]


_step_serial, _step_parallel = serial_and_parallel(_step_copies)


def copy_seeds(seed: Any, num_envs: int) -> list:
    """The seeds of ``num_envs`` copies from a vector env's ``reset(seed=...)``, each by FJM-v0's
    rule (:func:`fjm_gym.env.check_seed`: None or an int >= 0): None (none), an int ``s`` (copy
    ``i`` gets ``s + i``, as :class:`gymnasium.vector.SyncVectorEnv`), or a list, tuple or 1-D
    integer array of one seed per copy (each None or an int >= 0). ``TypeError`` for anything
    else (a float, bytes, a string, a dict, a set, an array of floats), ``ValueError`` for a
    negative seed or a sequence of another length, naming ``seed``."""
    if seed is None:
        return [None] * num_envs
    if isinstance(seed, (int, np.integer)) and not isinstance(seed, (bool, np.bool_)):
        first = check_seed(seed)
        return [first + i for i in range(num_envs)]
    what = (f"seed must be None, an int >= 0 (copy i gets seed + i) or a list, tuple or 1-D integer array of "
            f"{num_envs} seeds (each None or an int >= 0)")
    if isinstance(seed, np.ndarray):
        if seed.ndim != 1 or seed.dtype.kind not in "iuO":
            raise TypeError(f"{what}, got an array of shape {seed.shape} and dtype {seed.dtype}")
        seed = seed.tolist()
    if not isinstance(seed, (list, tuple)):
        raise TypeError(f"{what}, got {seed!r} ({type(seed).__name__})")
    if len(seed) != num_envs:
        raise ValueError(f"{what}, got {len(seed)} seeds")
    return [check_seed(s, f"seed[{i}]") for i, s in enumerate(seed)]


def check_vector_arguments(name: str, num_envs: Any, max_episode_steps: Any, parallel: Any, render_mode: Any) -> None:
    """The checks of the vector envs' common arguments, naming the argument (``name``: the class)."""
    if (isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer))
            or not 1 <= num_envs <= MAX_NUM_ENVS):
        raise ValueError(f"num_envs must be an integer >= 1 and <= {MAX_NUM_ENVS}, got {num_envs!r}")
    if max_episode_steps is not None and (isinstance(max_episode_steps, bool)
                                          or not isinstance(max_episode_steps, (int, np.integer))
                                          or max_episode_steps < 1):
        raise ValueError(f"max_episode_steps must be None or an integer >= 1, got {max_episode_steps!r}")
    if not isinstance(parallel, (bool, np.bool_)):
        raise TypeError(f"parallel must be True or False, got {parallel!r}")
    if render_mode is not None and render_mode != "rgb_array":
        raise ValueError(f"{name} renders its first copy as an rgb_array only; render_mode must be None or "
                         f"'rgb_array', got {render_mode!r}")


def reset_mask(mask: Any, num_envs: int, has_reset: bool) -> np.ndarray:
    """The copies a vector env's ``reset(options={"reset_mask": mask})`` resets: all for None,
    else ``mask`` checked (a bool array of shape ``(num_envs,)`` with a True; the first reset
    must reset every copy)."""
    if mask is None:
        return np.ones(num_envs, dtype=bool)
    mask = np.asarray(mask)
    if mask.shape != (num_envs,) or mask.dtype != np.bool_ or not mask.any():
        raise ValueError(f"options['reset_mask'] must be a bool array of shape ({num_envs},) with a True")
    if not has_reset and not mask.all():
        raise ValueError("the first reset must reset every copy (no reset_mask)")
    return mask


class NativeVectorEnv(VectorEnv):
    """What the vector envs that step their copies in one compiled call share (FJM-v0's and
    FJMResidual-v0's): the checks at the start of ``step``.

    A subclass keeps ``num_envs``, ``_has_reset`` (set by its ``reset``) and ``_autoreset`` (a
    bool array: the copies whose episode ended at the last step, which the next step resets).
    """

    num_envs: int
    _has_reset: bool
    _autoreset: np.ndarray

    def _step_actions(self, actions: Any) -> tuple[np.ndarray, np.ndarray]:
        """The start of ``step(actions)``: ``RuntimeError`` before the first ``reset``, then the
        actions checked by FJM-v0's rules (:func:`fjm_gym.env.actions_to_array`: a float64 array
        of shape ``(num_envs,)``) and the autoreset mask of this step (``_autoreset``)."""
        if not self._has_reset:
            raise RuntimeError("call reset() before step()")
        return actions_to_array(actions, self.num_envs), self._autoreset


class FJMVectorEnv(NativeVectorEnv):
    r"""
    ## Description

    ``num_envs`` independent copies of :class:`fjm_gym.env.FJMEnv` (FJM-v0) stepped and reset
    together by one compiled call. The steps run the env's own kernels; the observations,
    rewards, terminations, truncations and infos equal those of ``num_envs``
    ``gym.make("FJM-v0", ...)`` envs in a :class:`gymnasium.vector.SyncVectorEnv` reset with the
    same seeds, bit for bit (``tests/test_vector_env.py``).

    When the disturbance and reference are not randomised, the copies share the time-only terms
    of every step (disturbance sinusoids at the RK4 stage times, the reference), computed once
    ahead for the first ``min(max_episode_steps, 10⁶)`` steps (at most 128 MB of them) by the same kernel and arguments
    as the env's step; beyond, and for randomised ones, each copy computes its own.

    ## Resets

    Each copy has its own RNG (a :class:`numpy.random.Generator` made by Gymnasium's
    ``seeding.np_random`` as ``FJMEnv.reset(seed=...)`` makes it), and its resets draw from it with
    FJM-v0's own draw, in the same order: :class:`fjm_gym.env.EpisodeDraw` in Python (the reset's
    uniform numbers, a random disturbance or reference family, the first block of measurement
    noise) and the compiled :func:`fjm_gym.step_kernel.draw_episode` (the load-mass ratio, the
    parameter factors and ``x(0)`` from those numbers). The resets run in the compiled call with
    the steps (the autoresets) or in one compiled call (``reset``). When a reset draws nothing but
    its uniform numbers (no noise, no random disturbance or reference), those of many resets are
    drawn ahead into a per-copy buffer in one vectorised call (``DRAW_AHEAD`` numbers, refilled
    right after the reset that leaves less than one reset's worth), so an autoreset needs no
    Python; otherwise the Python part of each copy's reset is drawn just before it.

    ## Spaces

    ``single_observation_space`` and ``single_action_space`` are FJM-v0's (``Box(9,)`` float64,
    ``Box(-1, 1, (1,))`` float32); ``observation_space`` is ``(num_envs, 9)``, ``action_space``
    ``(num_envs, 1)``. Actions of shape ``(num_envs,)`` are accepted too; each action follows
    FJM-v0's rules (:func:`fjm_gym.env.actions_to_array`: bools, strings, complex numbers and
    None raise ``TypeError``), and a NaN or infinite action of a copy that is stepped raises
    ``ValueError``.

    ## Episode end and autoreset

    A copy terminates when its state leaves ``state_bound`` (``info["diverged"]``) and is
    truncated after ``max_episode_steps`` steps (100 000 = 10 s, FJM-v0's time limit; None: no
    limit), counted as ``gymnasium.wrappers.TimeLimit`` counts them.
    ``metadata["autoreset_mode"]`` is ``AutoresetMode.NEXT_STEP`` (Gymnasium 1.x's default): the
    ``step`` after the one in which copy ``i`` terminated or was truncated ignores its action and
    resets it (no seed: its RNG continues); for that copy it returns the reset observation,
    reward 0, ``terminated = truncated = False`` and the reset's info (with ``"params"``).

    ## Info

    A dict of arrays, one entry per copy, with Gymnasium's masks ``"_key"``: ``time`` (s),
    ``state`` ``(num_envs, 4)``, ``reference`` ``(num_envs, 5)``, ``torque`` (N·m), ``d1``,
    ``d2``, ``diverged``; after a reset also ``params`` (an object array of
    :class:`fjm_gym.params.FJMParams`, None for the copies not reset, mask ``_params``). The
    per-copy entries are views of the fields of one record array per step
    (:data:`fjm_gym.records.VECTOR_INFO`), never overwritten by a later step; the masks of the
    keys every step has are one shared read-only array.

    ## State

    Each copy's episode is one record of :data:`fjm_gym.records.VECTOR_COPY` (state, actuator,
    true values, plant parameters, step counters), the constants all copies share one record of
    :data:`fjm_gym.records.VECTOR_CONSTANTS`; the kernels read them by name.

    ## Rendering

    ``render_mode="rgb_array"`` draws the **first copy** (copy 0) as FJM-v0 draws itself (a
    400×400×3 uint8 frame; pygame is imported at the first ``render``); ``render()`` returns that
    one frame, not one per copy. ``"human"`` is not supported (``ValueError``): wrap a single
    FJM-v0 env to watch an episode.

    ## Arguments

    ``gym.make_vec("FJM-v0", num_envs=N, vectorization_mode="vector_entry_point", scenario=...,
    **overrides)`` with FJM-v0's keyword arguments, or ``FJMVectorEnv(num_envs, scenario="paper",
    max_episode_steps=100000, parallel=False, render_mode=None, **overrides)``. ``reset(seed=s)``
    seeds copy ``i`` with ``s + i`` (as ``SyncVectorEnv``), ``seed=[s0, s1, ...]`` one seed per
    copy; ``options`` takes FJM-v0's ``x0`` and ``x0_spread`` (for that reset of every copy
    reset) and ``reset_mask`` (a bool array: reset only those copies; the others keep their last
    observation). ``parallel=True`` steps the copies on all cores (numba ``prange``, OpenMP):
    about twice as fast with 1024 copies on two idle cores, but GNU OpenMP's spin-waiting makes
    it far slower when the cores are busy with other work (ten times slower on this machine's
    two cores with other jobs running; ``OMP_WAIT_POLICY=passive`` helps), so it is not the
    default.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 30, "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, scenario: str = "paper", max_episode_steps: int | None = EPISODE_STEPS,
                 parallel: bool = False, render_mode: str | None = None, **overrides: Any) -> None:
        check_vector_arguments(type(self).__name__, num_envs, max_episode_steps, parallel, render_mode)
        n = int(num_envs)
        self.num_envs = n
        self.render_mode = render_mode
        self._renderer = None
        self.max_episode_steps = None if max_episode_steps is None else int(max_episode_steps)
        first = FJMEnv(scenario, **overrides)  # validates the arguments; its tables serve every copy
        cfg = first.config
        self.config = cfg
        self.single_observation_space = first.observation_space
        self.single_action_space = first.action_space
        self.observation_space = batch_space(self.single_observation_space, n)
        self.action_space = batch_space(self.single_action_space, n)
        self._parallel = bool(parallel)
        self._draw = first._draw  # how a reset draws an episode: FJMEnv.reset's draw, built once
        random_tables = self._draw.random_tables
        self._rngs: list[np.random.Generator | None] = [None] * n

        ki = first.kernel_inputs()
        self._obs_size = self.single_observation_space.shape[0]
        self._noisy = bool(ki["sensor"]["noisy"][0])
        n_sub = int(cfg.substeps)
        width = time_terms_width(n_sub)
        n_shared = min(self.max_episode_steps or EPISODE_STEPS, _MAX_SHARED_STEPS,
                       _MAX_SHARED_BYTES // (8 * width)) if not random_tables else 0
        self._shared = np.zeros((max(1, n_shared), width))
        if n_shared:
            fill_time_terms(cfg.dt, n_sub, ki["dist_terms"], ki["ref_terms"], self._shared)
        self._random_params = self._draw.random_params
        #: uniform numbers one reset draws: the load-mass ratio, five parameter factors, x(0)
        self._draws_per_reset = self._draw.n_draws
        #: a reset draws nothing but its uniform numbers: those of many resets are drawn ahead
        self._ahead = not (random_tables or self._noisy)
        self._consts = np.zeros(1, dtype=VECTOR_CONSTANTS)
        g = self._consts[0]
        g["sensor"] = ki["sensor"][0]  # what is measured (fjm_gym.sensors)
        g["n_shared"] = n_shared
        g["max_steps"] = -1 if self.max_episode_steps is None else self.max_episode_steps
        g["draw_resets"], g["draws_per_reset"] = self._ahead, self._draws_per_reset
        self._consts["draw"] = self._draw.record

        # The copies' episodes, one record each, advanced in place by the kernels.
        self._copies = np.zeros(n, dtype=VECTOR_COPY)
        c = self._copies
        c["plant"], c["act"] = ki["plant"][0], ki["act"][0]
        c["x0"], c["x0_spread"] = cfg.x0, cfg.x0_spread
        c["n_dist"], c["n_ref"] = ki["dist_terms"].shape[0], ki["ref_terms"].shape[0]
        self._dist = np.zeros((n, max(1, ki["dist_terms"].shape[0]), 5))
        self._dist[:, :ki["dist_terms"].shape[0]] = ki["dist_terms"]
        self._dist_state = np.zeros_like(self._dist)
        self._set_state_rows(slice(None), ki["dist_terms"])
        self._ref = np.zeros((n, max(1, ki["ref_terms"].shape[0]), 4))
        self._ref[:, :ki["ref_terms"].shape[0]] = ki["ref_terms"]
        ahead = DRAW_AHEAD if self._ahead else self._draws_per_reset
        self._draws = np.zeros((n, ahead))  # each copy's stream of uniform numbers for its resets, from draw_i on
        c["draw_i"] = ahead  # (all used: none drawn yet)
        self._noise = np.zeros((n, NOISE_BLOCK, 4) if self._noisy else (n, 1, 4))
        self._scratch = np.zeros((n, width))
        self._autoreset = np.zeros(n, dtype=bool)  # copies whose episode ended at the last step
        self._ended = 0  # how many
        self._noise_used = 0  # copies stepped last whose noise block is used up
        #: FJMParams of each copy's episode; None: make it from its record's p when asked for
        self._params = np.full(n, cfg.params, dtype=object)
        self._obs = np.zeros((n, self._obs_size))
        self._all = np.ones(n, dtype=bool)
        self._all.flags.writeable = False
        self._all_masks = {"_" + key: self._all for key in _INFO_KEYS}
        self._has_reset = False

    # -- resets ----------------------------------------------------------------------------------
    def _rng(self, i: int) -> np.random.Generator:
        """Copy ``i``'s RNG (made unseeded at first use, as ``gymnasium.Env.np_random`` is)."""
        rng = self._rngs[i]
        if rng is None:
            rng = self._rngs[i] = seeding.np_random()[0]
        return rng

    def _load_tables(self, i: int, tables: EpisodeTables) -> None:
        """Give copy ``i`` the disturbance and reference ``tables`` of its next episode (widening
        every copy's tables if they have more rows)."""
        dist, ref = tables.dist_terms, tables.ref_terms
        if dist.shape[0] > self._dist.shape[1]:  # a drawn disturbance with more terms: widen the tables
            more = np.zeros((self.num_envs, dist.shape[0] - self._dist.shape[1], 5))
            self._dist = np.concatenate([self._dist, more], axis=1)
            self._dist_state = np.concatenate([self._dist_state, more], axis=1)
        if ref.shape[0] > self._ref.shape[1]:
            self._ref = np.concatenate([self._ref, np.zeros((self.num_envs, ref.shape[0] - self._ref.shape[1], 4))],
                                       axis=1)
        self._dist[i, :dist.shape[0]] = dist
        self._set_state_rows(i, dist)
        self._ref[i, :ref.shape[0]] = ref
        c = self._copies[i]
        c["n_dist"], c["n_ref"] = dist.shape[0], ref.shape[0]
        self._copies["plant"]["dist_scale"][i] = tables.dist_scale

    def _set_state_rows(self, copies: Any, dist_terms: np.ndarray) -> None:
        """Give ``copies`` (an index or a slice) the velocity-dependent rows of ``dist_terms``
        (:func:`fjm_gym.disturbances.state_dependent_rows`) as their table for the plant's step."""
        rows = state_dependent_rows(dist_terms)
        self._dist_state[copies, :rows.shape[0]] = rows
        self._copies["n_dist_state"][copies] = rows.shape[0]

    def _prepare_resets(self, copies: np.ndarray) -> None:
        """Draw, from each copy's RNG, what its next reset needs before the compiled reset runs:
        FJMEnv.reset's draw (:meth:`fjm_gym.env.EpisodeDraw.draw`, then the noise block), or,
        when a reset draws nothing but its uniform numbers, those drawn ahead (:meth:`_draw_ahead`)."""
        if self._ahead:
            self._draw_ahead(copies)
        else:
            draw, draw_i = self._draw, self._copies["draw_i"]
            for i in copies:
                i = int(i)
                rng = self._rng(i)
                tables = draw.draw(rng, self._draws[i])
                draw_i[i] = 0
                if tables is not None:
                    self._load_tables(i, tables)
                if self._noisy:
                    draw.draw_noise(rng, self._noise[i])  # row 0 is the reset observation's
        if self._random_params:
            self._params[copies] = None  # made from the drawn row when asked for

    def _draw_ahead(self, copies: np.ndarray) -> None:
        """Without noise and random tables: refill the drawn numbers of those of ``copies`` that
        have less than a reset's worth left (the rest of the buffer first, then the next numbers
        of the copy's stream). Done after each reset that leaves a copy short (the step kernel
        counts them), so that the compiled autoresets never wait for Python."""
        ahead, need = self._draws.shape[1], self._draws_per_reset
        draw_i = self._copies["draw_i"]
        for i in copies[draw_i[copies] > ahead - need]:
            left = ahead - draw_i[i]
            self._draws[i, :left] = self._draws[i, ahead - left:]
            self._draw.draw_ahead(self._rng(int(i)), self._draws[i, left:])
            draw_i[i] = 0

    def _reset_options(self, options: dict) -> tuple[np.ndarray | None, np.ndarray | None]:
        """``x0`` and ``x0_spread`` of ``reset(options=...)``, checked as ``FJMEnv.reset`` checks them."""
        unknown = set(options) - {"x0", "x0_spread"}
        if unknown:
            raise ValueError(f"unknown reset option(s) {sorted(unknown)}; allowed: ['x0', 'x0_spread', 'reset_mask']")
        x0 = spread = None
        if "x0" in options:
            x0 = FJMConfig._vector("options['x0']", options["x0"], nonneg=False, broadcast=False)
        if "x0_spread" in options:
            spread = FJMConfig._vector("options['x0_spread']", options["x0_spread"], nonneg=True)
        return x0, spread

    def _copy_params(self, i: int) -> FJMParams:
        if self._params[i] is None:
            self._params[i] = FJMParams(*self._copies[i]["plant"]["p"].tolist())
        return self._params[i]

    def _infos(self, info: np.ndarray, masks: dict, reset: np.ndarray | None) -> dict:
        """The info dict of a step or reset: views of the fields of the kernels' info records,
        the masks ``masks`` (``"_" + key`` of each), and for the copies ``reset`` their ``params``."""
        infos: dict[str, Any] = {key: info[key] for key in _INFO_KEYS}
        infos.update(masks)
        if reset is not None:
            params = np.empty(self.num_envs, dtype=object)  # None everywhere (faster than np.full)
            copies = reset.nonzero()[0]  # (np.flatnonzero's Python wrapper costs more per step)
            if self._random_params:
                for i in copies:
                    params[i] = self._copy_params(int(i))
            else:
                params[copies] = self._params[copies]
            infos["params"], infos["_params"] = params, reset
        return infos

    def reset(self, *, seed: int | list | None = None, options: dict[str, Any] | None = None):
        """Reset all copies (or those of ``options["reset_mask"]``); ``seed``: None, an int >= 0
        (copy ``i`` gets ``seed + i``) or one seed per copy (:func:`copy_seeds`). Other
        ``options`` are FJM-v0's (``x0``, ``x0_spread``), for this reset of every copy reset."""
        seeds = copy_seeds(seed, self.num_envs)
        if options is not None and not isinstance(options, Mapping):
            raise TypeError(f"options must be a dict (keys 'reset_mask', 'x0', 'x0_spread') or None, got {options!r}")
        options = dict(options) if options else {}
        mask = reset_mask(options.pop("reset_mask", None), self.num_envs, self._has_reset)
        copies = np.flatnonzero(mask)
        c = self._copies
        x0, spread = self._reset_options(options)
        for i in copies:
            if seeds[i] is not None:
                self._rngs[i] = seeding.np_random(seeds[i])[0]  # as gymnasium.Env.reset(seed=...)
                c["draw_i"][i] = self._draws.shape[1]  # the numbers drawn ahead belong to the old stream
        self._prepare_resets(copies)
        if x0 is not None:
            c["x0"][copies] = x0
        if spread is not None:
            c["x0_spread"][copies] = spread
        obs = self._obs.copy()  # copies not reset keep their last observation
        info = np.zeros(self.num_envs, dtype=VECTOR_INFO)
        bad = _reset_copies(mask, c, self._consts, self._dist, self._ref, self._draws, self._noise, obs, info)
        c["x0"][copies] = self.config.x0  # the options hold for this reset only
        c["x0_spread"][copies] = self.config.x0_spread
        if bad >= 0:
            self._has_reset = False
            raise ValueError(f"initial state of copy {bad} lies outside state_bound {list(self.config.state_bound)}")
        if self._ahead:
            self._draw_ahead(copies)  # the autoresets of the steps find their numbers drawn
        self._autoreset[mask] = False
        self._ended = int(self._autoreset.sum())
        self._noise_used = int((c["noise_i"] >= NOISE_BLOCK).sum()) if self._noisy else 0
        self._has_reset = True
        self._obs = obs
        entries = mask.copy()
        return obs, self._infos(info, {"_" + key: entries for key in _INFO_KEYS}, mask.copy())

    # -- stepping --------------------------------------------------------------------------------
    def step(self, actions):
        a, autoreset = self._step_actions(actions)
        n = self.num_envs
        reset = None
        if self._ended:
            reset = autoreset.copy()  # the kernel overwrites autoreset with this step's episode ends
            if not self._ahead:
                self._prepare_resets(np.flatnonzero(reset))
            elif self._random_params:
                self._params[reset] = None  # made from the drawn row when asked for
        if self._noise_used:  # a copy whose noise block is used up draws the next one, as FJMEnv.step does
            for i in np.flatnonzero((self._copies["noise_i"] >= NOISE_BLOCK) & ~autoreset):
                self._draw.draw_noise(self._rng(int(i)), self._noise[i])
                self._copies[i]["noise_i"] = 0
        obs = np.empty((n, self._obs_size))
        rew = np.empty(n)
        info = np.empty(n, dtype=VECTOR_INFO)
        terminated = np.empty(n, dtype=bool)
        truncated = np.empty(n, dtype=bool)
        bad, n_bad, n_low, ended, noise_used = (_step_parallel if self._parallel else _step_serial)(
            a, autoreset, self._copies, self._consts, self._dist, self._dist_state, self._ref, self._draws, self._noise,
            self._shared, self._scratch, obs, rew, info, terminated, truncated)
        if bad >= 0:
            raise ValueError(f"actions must be finite, in [-1, 1]; copy {bad} got {a[bad]!r}")
        if n_bad:
            self._has_reset = False
            raise ValueError(f"the initial state of {n_bad} copies lies outside state_bound "
                             f"{list(self.config.state_bound)}")
        if n_low:
            self._draw_ahead(np.flatnonzero(reset))
        self._ended, self._noise_used = ended, noise_used
        self._obs = obs
        return obs, rew, terminated, truncated, self._infos(info, self._all_masks, reset)

    # -- rendering -------------------------------------------------------------------------------
    def render(self):
        """A frame (400×400×3 uint8) of the first copy, or None (with Gymnasium's warning) without
        ``render_mode="rgb_array"``."""
        if self.render_mode is None:
            from gymnasium import logger

            logger.warn("render() called without a render_mode; pass render_mode='rgb_array' to FJMVectorEnv")
            return None
        if self._renderer is None:
            from fjm_gym.rendering import FJMRenderer  # pygame is imported only when rendering

            self._renderer = FJMRenderer(self.render_mode, self.metadata["render_fps"])
        first = self._copies[0]
        return self._renderer.draw(float(first["x"][0]), float(first["x"][2]), float(first["out"]["ref"][0]),
                                   float(first["k"] * self.config.dt))

    def close_extras(self, **kwargs: Any) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # -- copies ----------------------------------------------------------------------------------
    def __getstate__(self) -> dict[str, Any]:
        """Everything but the renderer (a pygame surface): a copy makes one of its own."""
        state = self.__dict__.copy()
        state["_renderer"] = None
        return state

    def __copy__(self) -> FJMVectorEnv:
        """An independent vector env in the same state, as :func:`copy.deepcopy` makes (which,
        like ``pickle``, copies every array and RNG): a shallow copy would share the arrays the
        kernels advance."""
        return copy.deepcopy(self)

    @property
    def true_params(self) -> list:
        """The true :class:`FJMParams` of each copy's current episode."""
        return [self._copy_params(i) for i in range(self.num_envs)]
