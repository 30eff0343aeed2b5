"""FJMVectorEnv: ``num_envs`` copies of FJM-v0 stepped together in one compiled call."""

from __future__ import annotations

import copy
import math
import types as pytypes
from collections.abc import Mapping
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from numba import prange

from fjm_gym import EPISODE_STEPS
from fjm_gym._jit import inlined, njit, njit_parallel
from fjm_gym._views import borrow, borrow_block, borrow_row
from fjm_gym.disturbances import disturbance_state_part, is_random_disturbance
from fjm_gym.dynamics import (
    fill_time_terms, lumped_from_parts, plant_step_from_terms, step_time_terms, time_terms_width,
)
from fjm_gym.env import FJMEnv, actions_to_array
from fjm_gym.references import is_random_reference
from fjm_gym.step_kernel import (
    NOISE_BLOCK, OUT_D1, OUT_D2, OUT_E1, OUT_REWARD, OUT_SIZE, is_diverged, measure, observe, reward,
)

__all__ = ["FJMVectorEnv"]

# The env's own step kernels, inlined into the loop over copies.
_is_diverged, _measure, _reward = inlined(is_diverged), inlined(measure), inlined(reward)

#: Upper bound of ``num_envs``: each copy keeps an FJM-v0 env for its resets and its own noise
#: block (about 70 kB), so 16 384 copies take about 1 GB.
MAX_NUM_ENVS = 16_384

#: Steps of time-only terms computed ahead when the copies share them (10.4 MB per 100 000 steps).
_MAX_SHARED_STEPS = 1_000_000
#: ... and at most this many bytes of them (many RK4 substeps make each step's row longer).
_MAX_SHARED_BYTES = 128 * 2**20


# Layout of the per-copy parameter rows and of the shared constants of the step kernels.
PAR_P = slice(0, 6)  # [M, g, L, K, I, J] of the copy's true plant
PAR_W2_IN, PAR_SCALE, PAR_SIZE = 6, 7, 8
C_DT, C_U_MAX, C_EFFORT, C_MAX_STEPS, C_NOISY, C_N_SUB, C_N_SHARED, C_SIZE = range(8)
# Columns of the per-copy info block the step kernel writes.
I_STATE, I_REFERENCE = slice(0, 4), slice(4, 9)
I_TIME, I_TORQUE, I_D1, I_D2, I_SIZE = 9, 10, 11, 12, 13
_INFO_KEYS = ("time", "state", "reference", "torque", "d1", "d2", "diverged")


def _step_copies(actions, skip, x, out, k, elapsed, par, dist, n_dist, ref, n_ref, noise, noise_i, b_cache,
                 shared, scratch, bound, noise_std, consts, obs, rew, info, terminated, truncated):
    """One FJM-v0 step of every copy ``i`` with ``skip[i]`` False: the operations of
    ``FJMEnv.step`` (:func:`step_kernel.env_step` and the measurement), with the time-only terms
    read from ``shared`` when the copies share them.

    The loop body is written here, not in a function called (even inlined) per copy, and the
    copies' rows are borrowed views (:mod:`fjm_gym._views`): numba counts references to array
    arguments and slices with atomic operations, and two dozen of them per copy cost more than
    the copy's RK4 step. Compiled twice below, for one core (``prange`` is then ``range``) and
    for all cores.

    Returns −1, or the first copy whose action is not finite (then nothing was changed).
    """
    for i in range(x.shape[0]):
        if not skip[i] and not math.isfinite(actions[i]):
            return i
    bound_b, noise_std_b = borrow(bound), borrow(noise_std)
    for i in prange(x.shape[0]):
        if not skip[i]:
            dt, u_max, effort = consts[C_DT], consts[C_U_MAX], consts[C_EFFORT]
            n_sub = int(consts[C_N_SUB])
            noisy = consts[C_NOISY] != 0.0
            dist_i = borrow_block(dist, i, n_dist[i])
            ref_i = borrow_block(ref, i, n_ref[i])
            p = borrow_row(par, i)  # [M, g, L, K, I, J] first: what the plant kernels read
            w2_in = par[i, PAR_W2_IN]
            scale = par[i, PAR_SCALE]
            xi = borrow_row(x, i)
            oi = borrow_row(out, i)
            ki = k[i]
            a = actions[i]
            if a < -1.0:
                a = -1.0
            elif a > 1.0:
                a = 1.0
            u = a * u_max
            if ki < consts[C_N_SHARED]:
                row = borrow_row(shared, ki)
            else:
                row = borrow_row(scratch, i)
                step_time_terms(ki, dt, n_sub, dist_i, ref_i, row)
            x0, x1, x2, x3 = xi[0], xi[1], xi[2], xi[3]
            plant_step_from_terms(xi, u, dt, n_sub, p, w2_in, dist_i, scale, row, math.sin(x0),
                                  b_cache[i, 0], b_cache[i, 1])
            diverged = _is_diverged(xi, bound_b)
            if diverged:  # as env_step: the state and the observation stay those before the step
                xi[0], xi[1], xi[2], xi[3] = x0, x1, x2, x3
                oi[OUT_REWARD] = -math.pi * math.pi - effort
            else:  # observe(t + dt, ...) from its parts: the reference and time part are in ``row``
                j = 6 * n_sub
                for m in range(4):
                    oi[m] = xi[m]
                for m in range(5):
                    oi[4 + m] = row[j + 2 + m]
                b1, b2 = disturbance_state_part(xi[1], xi[3], dist_i, scale)
                b_cache[i, 0] = b1  # the next step's first RK4 stage is at this state
                b_cache[i, 1] = b2
                oi[OUT_D1], oi[OUT_D2] = lumped_from_parts(row[j] * scale, row[j + 1] * scale, b1, b2, p, w2_in)
                oi[OUT_E1] = xi[0] - oi[4]
                oi[OUT_REWARD] = _reward(oi[OUT_E1], a, effort)
                k[i] = ki + 1
            _measure(oi, borrow_block(noise, i, noise.shape[1]), noise_i[i], noisy, noise_std_b, bound_b,
                     borrow_row(obs, i))
            if noisy:
                noise_i[i] += 1
            elapsed[i] += 1
            rew[i] = oi[OUT_REWARD]
            for m in range(9):
                info[i, m] = oi[m]  # state and reference (I_STATE, I_REFERENCE)
            info[i, I_TIME] = k[i] * dt
            info[i, I_TORQUE] = u
            info[i, I_D1] = oi[OUT_D1]
            info[i, I_D2] = oi[OUT_D2]
            terminated[i] = diverged
            truncated[i] = consts[C_MAX_STEPS] >= 0.0 and elapsed[i] >= consts[C_MAX_STEPS]
    return -1


def _renamed(function, name):
    """A copy of ``function`` under another name, so that numba caches its two compilations apart."""
    clone = pytypes.FunctionType(function.__code__, function.__globals__, name, function.__defaults__,
                                 function.__closure__)
    clone.__qualname__ = name
    clone.__doc__ = function.__doc__
    return clone


_step_serial = njit(_renamed(_step_copies, "_step_copies_serial"))
_step_parallel = njit_parallel(_renamed(_step_copies, "_step_copies_parallel"))


@njit
def _observe_reset(x, p, w2_in, dist_terms, dist_scale, ref_terms, out, b_cache):
    """``out`` at t = 0 as ``FJMEnv.reset`` computes it, and the state parts at ``x``."""
    observe(0.0, x, p, w2_in, dist_terms, dist_scale, ref_terms, out)
    b_cache[0], b_cache[1] = disturbance_state_part(x[1], x[3], dist_terms, dist_scale)


class FJMVectorEnv(VectorEnv):
    r"""
    ## Description

    ``num_envs`` independent copies of :class:`fjm_gym.env.FJMEnv` (FJM-v0) stepped together by
    one compiled call. Each copy has its own configurator — an ``FJMEnv`` built with the same
    arguments — which does every reset (its own RNG, seeding, randomisation of parameters,
    disturbance, reference and initial state, and the measurement-noise blocks), so copy ``i``
    reset with seed ``s`` is the env ``gym.make("FJM-v0", ...)`` reset with seed ``s``. The
    steps of all copies run in one call of a compiled loop made of the env's own kernels; the
    observations, rewards, terminations, truncations and infos equal those of ``num_envs``
    ``gym.make("FJM-v0", ...)`` envs in a :class:`gymnasium.vector.SyncVectorEnv`, bit for bit
    (``tests/test_vector_env.py``).

    When the disturbance and reference are not randomised, the copies share the time-only terms
    of every step (disturbance sinusoids at the RK4 stage times, the reference), computed once
    ahead for the first ``min(max_episode_steps, 10⁶)`` steps (at most 128 MB of them) by the same kernel and arguments
    as the env's step; beyond, and for randomised ones, each copy computes its own.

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
    :class:`fjm_gym.params.FJMParams`, None for the copies not reset, mask ``_params``).

    ## Arguments

    ``gym.make_vec("FJM-v0", num_envs=N, vectorization_mode="vector_entry_point", scenario=...,
    **overrides)`` with FJM-v0's keyword arguments, or ``FJMVectorEnv(num_envs, scenario="paper",
    max_episode_steps=100000, parallel=False, **overrides)``. ``parallel=True`` steps the copies
    on all cores (numba ``prange``, OpenMP): about twice as fast with 1024 copies on two idle
    cores, but GNU OpenMP's spin-waiting makes it far slower when the cores are busy with other
    work (set ``OMP_WAIT_POLICY=passive`` there), so it is not the default.
    """

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, scenario: str = "paper", max_episode_steps: int | None = EPISODE_STEPS,
                 parallel: bool = False, render_mode: str | None = None, **overrides: Any) -> None:
        if (isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer))
                or not 1 <= num_envs <= MAX_NUM_ENVS):
            raise ValueError(f"num_envs must be an integer >= 1 and <= {MAX_NUM_ENVS}, got {num_envs!r}")
        if max_episode_steps is not None and (isinstance(max_episode_steps, bool)
                                              or not isinstance(max_episode_steps, (int, np.integer))
                                              or max_episode_steps < 1):
            raise ValueError(f"max_episode_steps must be None or an integer >= 1, got {max_episode_steps!r}")
        if not isinstance(parallel, (bool, np.bool_)):
            raise TypeError(f"parallel must be True or False, got {parallel!r}")
        if render_mode is not None:
            raise ValueError(f"FJMVectorEnv does not render; render_mode must be None, got {render_mode!r}")
        n = int(num_envs)
        self.num_envs = n
        self.render_mode = None
        self.max_episode_steps = None if max_episode_steps is None else int(max_episode_steps)
        # One FJMEnv per copy does its resets (never stepped: the kernel steps the copies).
        self._configurators = [FJMEnv(scenario, **overrides) for _ in range(n)]
        first = self._configurators[0]
        cfg = first.config
        self.config = cfg
        self.single_observation_space = first.observation_space
        self.single_action_space = first.action_space
        self.observation_space = batch_space(self.single_observation_space, n)
        self.action_space = batch_space(self.single_action_space, n)
        self._parallel = bool(parallel)

        ki = first.kernel_inputs()
        self._bound = np.array(cfg.state_bound, dtype=np.float64)
        self._noise_std = np.array(cfg.noise_std, dtype=np.float64)
        self._noisy = bool(np.any(self._noise_std > 0))
        n_sub = int(cfg.substeps)
        width = time_terms_width(n_sub)
        shared_ok = not is_random_disturbance(cfg.disturbance) and not is_random_reference(cfg.reference)
        n_shared = min(self.max_episode_steps or EPISODE_STEPS, _MAX_SHARED_STEPS,
                       _MAX_SHARED_BYTES // (8 * width)) if shared_ok else 0
        self._shared = np.zeros((max(1, n_shared), width))
        if n_shared:
            fill_time_terms(cfg.dt, n_sub, ki["dist_terms"], ki["ref_terms"], self._shared)
        self._consts = np.zeros(C_SIZE)
        self._consts[[C_DT, C_U_MAX, C_EFFORT, C_NOISY, C_N_SUB, C_N_SHARED]] = (
            cfg.dt, cfg.u_max, cfg.effort_weight, float(self._noisy), n_sub, n_shared)
        self._consts[C_MAX_STEPS] = -1.0 if self.max_episode_steps is None else self.max_episode_steps

        # The copies' episodes, one row each, advanced in place by the step kernel.
        self._x = np.zeros((n, 4))
        self._out = np.zeros((n, OUT_SIZE))  # the env's observation buffer (state, reference, d1, d2, e1, reward)
        self._k = np.zeros(n, dtype=np.int64)  # step index of the current state
        self._elapsed = np.zeros(n, dtype=np.int64)  # steps since the reset, as TimeLimit counts them
        self._par = np.zeros((n, PAR_SIZE))
        self._dist = np.zeros((n, max(1, ki["dist_terms"].shape[0]), 5))
        self._n_dist = np.zeros(n, dtype=np.int64)
        self._ref = np.zeros((n, max(1, ki["ref_terms"].shape[0]), 4))
        self._n_ref = np.zeros(n, dtype=np.int64)
        self._noise = np.zeros((n, NOISE_BLOCK, 4) if self._noisy else (n, 1, 4))
        self._noise_i = np.zeros(n, dtype=np.int64)
        self._b_cache = np.zeros((n, 2))  # state parts of (w1, w2) at the current state
        self._scratch = np.zeros((n, width))
        self._autoreset = np.zeros(n, dtype=bool)
        self._params = [first.true_params] * n
        self._obs = np.zeros((n, 9))
        self._has_reset = False

    # -- resets ----------------------------------------------------------------------------------
    def _seeds(self, seed: Any) -> list:
        if seed is None:
            return [None] * self.num_envs
        if isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
            return [int(seed) + i for i in range(self.num_envs)]
        seeds = list(seed)
        if len(seeds) != self.num_envs:
            raise ValueError(f"seed must be None, an int or a list of {self.num_envs} seeds, got {len(seeds)} seeds")
        return seeds

    def _load_copy(self, i: int, seed: Any, options: dict | None) -> tuple[np.ndarray, dict]:
        """Reset copy ``i`` with its configurator and copy its episode into the arrays."""
        env = self._configurators[i]
        obs, info = env.reset(seed=seed, options=options)
        ki = env.kernel_inputs()
        dist, ref = ki["dist_terms"], ki["ref_terms"]
        if dist.shape[0] > self._dist.shape[1]:  # a drawn disturbance with more terms: widen the table
            self._dist = np.concatenate([self._dist, np.zeros((self.num_envs, dist.shape[0] - self._dist.shape[1], 5))],
                                        axis=1)
        if ref.shape[0] > self._ref.shape[1]:
            self._ref = np.concatenate([self._ref, np.zeros((self.num_envs, ref.shape[0] - self._ref.shape[1], 4))],
                                       axis=1)
        self._dist[i, :dist.shape[0]] = dist
        self._n_dist[i] = dist.shape[0]
        self._ref[i, :ref.shape[0]] = ref
        self._n_ref[i] = ref.shape[0]
        self._x[i] = ki["x"]
        self._par[i, PAR_P] = ki["p"]
        self._par[i, PAR_W2_IN] = ki["w2_in"]
        self._par[i, PAR_SCALE] = ki["dist_scale"]
        self._k[i] = 0
        self._elapsed[i] = 0
        if self._noisy:
            self._noise[i] = env.draw_noise(NOISE_BLOCK)  # row 0 was the reset observation's
            self._noise_i[i] = 1
        _observe_reset(self._x[i], self._par[i, PAR_P], ki["w2_in"], self._dist[i, :dist.shape[0]], ki["dist_scale"],
                       self._ref[i, :ref.shape[0]], self._out[i], self._b_cache[i])
        self._params[i] = info["params"]
        return obs, info

    def reset(self, *, seed: int | list | None = None, options: dict[str, Any] | None = None):
        """Reset all copies (or those of ``options["reset_mask"]``); ``seed``: None, an int
        (copy ``i`` gets ``seed + i``) or a list of one seed per copy. Other ``options`` are
        passed to every copy's reset (``x0``, ``x0_spread``)."""
        seeds = self._seeds(seed)
        if options is not None and not isinstance(options, Mapping):
            raise TypeError(f"options must be a dict (keys 'reset_mask', 'x0', 'x0_spread') or None, got {options!r}")
        options = dict(options) if options else {}
        mask = options.pop("reset_mask", None)
        if mask is None:
            mask = np.ones(self.num_envs, dtype=bool)
        else:
            mask = np.asarray(mask)
            if mask.shape != (self.num_envs,) or mask.dtype != np.bool_ or not mask.any():
                raise ValueError(f"options['reset_mask'] must be a bool array of shape ({self.num_envs},) with a True")
            if not self._has_reset and not mask.all():
                raise ValueError("the first reset must reset every copy (no reset_mask)")
        obs = self._obs.copy()  # copies not reset keep their last observation
        infos: dict[str, Any] = {}
        for i in np.flatnonzero(mask):
            obs[i], info = self._load_copy(int(i), seeds[i], options or None)
            infos = self._add_info(infos, info, int(i))
        self._autoreset[mask] = False
        self._has_reset = True
        self._obs = obs
        return obs, infos

    # -- stepping --------------------------------------------------------------------------------
    def step(self, actions):
        if not self._has_reset:
            raise RuntimeError("call reset() before step()")
        n = self.num_envs
        a = actions_to_array(actions, n)  # FJM-v0's rules for each action (types, shapes)
        skip = self._autoreset
        if self._noisy:  # a copy whose noise block is used up draws the next one, as FJMEnv.step does
            for i in np.flatnonzero((self._noise_i >= NOISE_BLOCK) & ~skip):
                self._noise[i] = self._configurators[i].draw_noise(NOISE_BLOCK)
                self._noise_i[i] = 0
        obs = np.empty((n, 9))
        rew = np.empty(n)
        info = np.empty((n, I_SIZE))
        terminated = np.empty(n, dtype=bool)
        truncated = np.empty(n, dtype=bool)
        bad = (_step_parallel if self._parallel else _step_serial)(
            a, skip, self._x, self._out, self._k, self._elapsed, self._par, self._dist, self._n_dist, self._ref,
            self._n_ref, self._noise, self._noise_i, self._b_cache, self._shared, self._scratch, self._bound,
            self._noise_std, self._consts, obs, rew, info, terminated, truncated)
        if bad >= 0:
            raise ValueError(f"actions must be finite, in [-1, 1]; copy {bad} got {a[bad]!r}")
        resetting = np.flatnonzero(skip)
        if resetting.size:
            params = np.full(n, None, dtype=object)
            for i in resetting:
                obs[i], reset_info = self._load_copy(int(i), None, None)
                rew[i] = 0.0
                terminated[i] = truncated[i] = False
                info[i, I_STATE] = reset_info["state"]
                info[i, I_REFERENCE] = reset_info["reference"]
                info[i, [I_TIME, I_TORQUE, I_D1, I_D2]] = (reset_info["time"], reset_info["torque"],
                                                         reset_info["d1"], reset_info["d2"])
                params[i] = reset_info["params"]
        everyone = np.ones(n, dtype=bool)
        infos: dict[str, Any] = {
            "time": info[:, I_TIME], "state": info[:, I_STATE], "reference": info[:, I_REFERENCE],
            "torque": info[:, I_TORQUE], "d1": info[:, I_D1], "d2": info[:, I_D2], "diverged": terminated.copy(),
        }
        for key in _INFO_KEYS:
            infos["_" + key] = everyone
        if resetting.size:
            infos["params"], infos["_params"] = params, skip.copy()
        self._autoreset = terminated | truncated
        self._obs = obs
        return obs, rew, terminated, truncated, infos

    def close_extras(self, **kwargs: Any) -> None:
        for env in self._configurators:
            env.close()

    def __copy__(self) -> FJMVectorEnv:
        """An independent vector env in the same state, as :func:`copy.deepcopy` makes (which,
        like ``pickle``, copies every array and configurator): a shallow copy would share the
        arrays the step kernel advances."""
        return copy.deepcopy(self)

    @property
    def true_params(self) -> list:
        """The true :class:`FJMParams` of each copy's current episode."""
        return list(self._params)
