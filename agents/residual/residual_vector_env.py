"""FJMResidualVectorEnv: ``num_envs`` copies of FJMResidual-v0 stepped together in one compiled call."""

from __future__ import annotations

import copy
import functools
import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space
from numba import prange

from fjm_agents.controllers.records import RESIDUAL_VECTOR_INFO_DTYPE
from fjm_agents.residual.residual_env import FJMResidualEnv
from fjm_agents.residual.residual_kernel import agent_step_for, residual_agent_step
from fjm_gym._jit import njit, njit_parallel, specialise
from fjm_gym import EPISODE_STEPS
from fjm_gym._views import borrow_block, borrow_matrix, borrow_row
from fjm_gym.disturbances import is_random_disturbance
from fjm_gym.dynamics import fill_time_terms, time_terms_width
from fjm_gym.references import is_random_reference
from fjm_gym.vector_env import (
    _MAX_SHARED_BYTES, _MAX_SHARED_STEPS, NativeVectorEnv, check_vector_arguments, copy_seeds, reset_mask,

)

__all__ = ["FJMResidualVectorEnv", "UNSUPPORTED_OPTIONS"]

#: Options of FJMResidual-v0 the vector env refuses (``ValueError``), with the reason.
UNSUPPORTED_OPTIONS = {
    "env": "one FJM-v0 env to wrap cannot serve several copies; pass scenario= and FJM-v0's keywords",
}

#: The keys of a step's info (the fields of :data:`fjm_agents.controllers.records.RESIDUAL_VECTOR_INFO_DTYPE`), each with
#: its mask ``"_" + key``.
_INFO_KEYS = RESIDUAL_VECTOR_INFO_DTYPE.names


def _agent_steps(actions, skip, copies, shadows, consts, dist, ref, noise, shared, scratch, obs, rew, info,
                 terminated, truncated):
    """One FJMResidual-v0 agent step of every copy ``i`` with ``skip[i]`` False: the env's own
    agent step (:func:`fjm_agents.residual.residual_kernel.residual_agent_step`: ``action_every`` control
    steps of the one closed-loop step, the shadow base-only run of ``reward_baseline="base"``,
    the observation, the reward and the info values) on the copy's records and rows, and the
    time limit. Compiled for one core and for all cores
    (:func:`fjm_gym.vector_env.serial_and_parallel`).

    :param actions: one float64 action per copy (read for the copies stepped).
    :param skip: bool per copy: not stepped (the copies Gymnasium's next-step autoreset resets).
    :param copies: the copies' episodes (the base's ``records.residual_episode``: the
        base controller's state, the plant's records, the state, step counters, action filter,
        last estimates and observation), advanced in place.
    :param shadows: the copies' shadow base-only runs (the same dtype; read only with
        ``reward_baseline="base"``), advanced in place.
    :param consts: one record of the base's ``records.residual_constants`` (the base
        controller's constants, the sensor, the residual's settings and the reward's weights).
    :param dist, ref, noise: the copies' disturbance and reference tables ``(n, rows, 5)``,
        ``(n, rows, 4)`` and noise rings ``(n, rows, 4)``.
    :param shared, scratch: the time-only terms of the first ``len(shared)`` control steps,
        common to all copies (zero rows when the copies' disturbances or references differ);
        a row per copy for the later ones.
    :param obs, rew, info, terminated, truncated: outputs, one entry per copy (``info``:
        :data:`fjm_agents.controllers.records.RESIDUAL_VECTOR_INFO_DTYPE` records).

    The copies' rows of the plain arrays are passed as borrowed views (:mod:`fjm_gym._views`),
    the record arrays whole with the copy's index: a slice per copy would cost reference
    counting (atomic operations) for each of them. The record fields are written in this body
    or in ``residual_agent_step``, a call, not inlined (numba's parallel lowering lost writes to
    a record's array fields made in an inlined callee, :func:`fjm_gym.vector_env._step_copies`).

    Returns the first copy whose action is not finite (then nothing was changed), or −1.
    """
    for i in range(copies.shape[0]):
        if not skip[i] and not math.isfinite(actions[i]):
            return i
    shared_b = borrow_matrix(shared)
    for i in prange(copies.shape[0]):
        if skip[i]:
            continue
        g = consts[0]
        r = copies[i]
        a = actions[i]
        if a < -1.0:
            a = -1.0
        elif a > 1.0:
            a = 1.0
        # np.int64(i) and skip[i] (False here), not prange's unsigned index and a literal False: the
        # call then has FJMResidualEnv's argument types (int64, bool), so residual_agent_step is
        # compiled once for the single env and both vector kernels, not three times (cold: 177 s of
        # CPU instead of 523 s)
        _, reward, time, e_rms, e_max, e1, torque, torque_rms, residual, diverged = residual_agent_step(
            consts, copies, shadows, np.int64(i), borrow_block(dist, i, r.n_dist), borrow_block(ref, i, r.n_ref),
            borrow_block(noise, i, noise.shape[1]), shared_b, borrow_row(scratch, i), g.action_every, a, skip[i], obs)
        rew[i] = reward
        inf = info[i]
        inf.time = time
        inf.e1_rms = e_rms
        inf.e1_max = e_max
        inf.e1 = e1
        inf.torque = torque
        inf.torque_rms = torque_rms
        inf.residual = residual
        inf.diverged = diverged
        r.elapsed += 1
        terminated[i] = diverged
        truncated[i] = g.max_steps >= 0 and r.elapsed >= g.max_steps
    return -1


@functools.cache
def agent_steps_for(kind: str, parallel: bool) -> Any:
    """:func:`_agent_steps` for the base controller ``kind`` (its agent step,
    :func:`fjm_agents.residual.residual_kernel.agent_step_for`), for one core or for all (``parallel``)."""
    return specialise(_agent_steps, f"{kind}_{'parallel' if parallel else 'serial'}",
                      njit_parallel if parallel else njit, residual_agent_step=agent_step_for(kind))


def _shared_time_terms(env: FJMResidualEnv, max_episode_steps: int | None) -> np.ndarray:
    """The time-only terms (:func:`fjm_gym.dynamics.fill_time_terms`) of the control steps an
    episode of ``env``'s configuration reaches (a snapshot start's run-up included; 10 s
    without a time limit), common to all copies, bounded as FJM-v0's vector env bounds its own;
    zero rows when each episode draws its disturbance or reference (the copies then differ)."""
    cfg = env.fjm.config
    width = time_terms_width(cfg.substeps)
    if is_random_disturbance(cfg.disturbance) or is_random_reference(cfg.reference):
        return np.zeros((0, width))
    run_up = math.ceil(env.start_time_max / cfg.dt) + env.action_every if env.start == "snapshot" else 0
    episode = EPISODE_STEPS if max_episode_steps is None else max_episode_steps * env.action_every
    table = np.zeros((min(run_up + episode, _MAX_SHARED_STEPS, _MAX_SHARED_BYTES // (8 * width)), width))
    ki = env.fjm.kernel_inputs()
    fill_time_terms(cfg.dt, cfg.substeps, ki["dist_terms"], ki["ref_terms"], table)
    return table


class FJMResidualVectorEnv(NativeVectorEnv):
    r"""
    ## Description

    ``num_envs`` independent copies of :class:`fjm_agents.residual.residual_env.FJMResidualEnv`
    (FJMResidual-v0) whose agent steps run together in one compiled call: each copy's
    ``action_every`` control steps (base controller, residual, plant), the shadow base-only run of
    ``reward_baseline="base"``, the observation, the reward and the info values are the env's own
    compiled agent step (:func:`fjm_agents.residual.residual_kernel.residual_agent_step`, the one place
    the reward is written). So copy ``i`` gives the observations, rewards, terminations,
    truncations and infos of ``gym.make("FJMResidual-v0", ...)`` reset with the same seed, bit for
    bit (``tests/test_residual_vector_env.py``).

    Each copy keeps an ``FJMResidualEnv`` that does its resets in Python (its RNGs, the FJM-v0
    reset, the base controller's state, a snapshot start's base-only run up to the start time)
    and draws its measurement noise as its episode advances; between resets, the episode lives
    in the vector env's arrays. Resets are rare in training (an episode is hundreds of agent
    steps), so they are left in Python.

    When the disturbance and reference are not randomised, the copies share the time-only terms
    of their control steps (disturbance sinusoids at the RK4 stage times, the reference),
    computed once at construction for the steps an episode reaches (``max_episode_steps ×
    action_every``, plus a snapshot start's run-up; at most 10⁶ steps and 128 MB, as FJM-v0's
    vector env), by the same kernel and arguments as the env's own control step; beyond them,
    and with a randomised disturbance or reference (``FJMResidualTrain-v0``), each copy computes
    its own. 64 copies make about 600 k agent steps/s on one core
    (``python benchmarks/bench_residual_vector.py``).

    ## Spaces

    FJMResidual-v0's, batched: ``observation_space`` ``Box(-10, 10, (num_envs, 14), float32)``
    (``(num_envs, 6)`` with ``observation="reference"``), ``action_space``
    ``Box(-1, 1, (num_envs, 1), float32)``. Actions of shape ``(num_envs,)`` are accepted;
    FJM-v0's rules apply to each (bools, strings, None → ``TypeError``; NaN or infinite for a
    copy that is stepped → ``ValueError``).

    ## Episode end and autoreset

    As FJMResidual-v0: terminated when the plant diverges, truncated after
    ``max_episode_steps`` agent steps (10 000 = 10 s for FJMResidual-v0, 2 000 for
    FJMResidualTrain-v0; None: no limit). ``metadata["autoreset_mode"]`` is
    ``AutoresetMode.NEXT_STEP``: the step after copy ``i``'s episode ended ignores its action and
    resets it, returning its reset observation, reward 0, ``terminated = truncated = False`` and
    its reset info (``time``, ``params``).

    ## Info

    Gymnasium's dict of arrays with masks ``"_key"``: ``time``, ``e1_rms``, ``e1_max``, ``e1``,
    ``torque``, ``torque_rms``, ``residual``, ``diverged`` (those of FJMResidual-v0's ``step``,
    masked out for copies that were reset), and after a reset ``params``.

    ## State

    Each copy's episode is one record of the base controller's ``records.residual_episode``, the
    record FJMResidual-v0 keeps of its own episode (the base controller's state, the plant's records
    of :mod:`fjm_gym.records`, the state, step counters, action filter, last estimates and
    observation), copied from the copy's ``FJMResidualEnv`` at each reset, and with
    ``reward_baseline="base"`` a second such record, the copy's shadow base-only run, copied with
    it (its ``alive`` 0 once it diverged); the constants all copies
    share are one record of the base's ``records.residual_constants`` (the first copy's,
    with the vector env's time limit), the infos one record per copy of
    :data:`fjm_agents.controllers.records.RESIDUAL_VECTOR_INFO_DTYPE` (the info dict's entries are views of
    its fields). The compiled step reads them by name.

    ## Rendering

    ``render_mode="rgb_array"`` draws the **first copy** (copy 0), as FJMResidual-v0 draws
    itself; ``render()`` returns that one frame. ``"human"`` is not supported (``ValueError``).

    ## Arguments

    ``gym.make_vec("FJMResidual-v0", num_envs=N, vectorization_mode="vector_entry_point",
    **kwargs)`` (also ``"FJMResidualTrain-v0"``) or ``FJMResidualVectorEnv(num_envs,
    max_episode_steps=10000, parallel=False, render_mode=None, **kwargs)``, with FJMResidual-v0's
    keyword arguments (``scenario``, ``base``, ``residual``, ``action_every``, ..., FJM-v0's
    keywords). Not supported, with a ``ValueError``: ``env=`` (:data:`UNSUPPORTED_OPTIONS`). ``reset(seed=s)`` seeds copy ``i`` with ``s + i``, or one seed
    per copy from a list; ``options`` takes FJMResidual-v0's (``x0``, ``x0_spread``,
    ``start_time``) and ``reset_mask``. ``parallel=True`` runs the copies on all cores (numba
    ``prange``): faster on idle cores, far slower when other work keeps them busy (GNU OpenMP
    spin-waits), so not the default.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 30, "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, max_episode_steps: int | None = EPISODE_STEPS // 10, parallel: bool = False,
                 render_mode: str | None = None, **kwargs: Any) -> None:
        check_vector_arguments(type(self).__name__, num_envs, max_episode_steps, parallel, render_mode)
        for name, why in UNSUPPORTED_OPTIONS.items():
            if name in kwargs:
                raise ValueError(f"FJMResidualVectorEnv does not support {name}={kwargs[name]!r}: {why}")
        n = int(num_envs)
        self.num_envs = n
        self.render_mode = render_mode
        self.max_episode_steps = None if max_episode_steps is None else int(max_episode_steps)
        self._parallel = bool(parallel)
        # One FJMResidualEnv per copy does its resets and draws its noise (never stepped).
        self._copies = [FJMResidualEnv(render_mode=render_mode if i == 0 else None, **kwargs) for i in range(n)]
        first = self._copies[0]
        self.single_observation_space = first.observation_space
        self.single_action_space = first.action_space
        self.observation_space = batch_space(self.single_observation_space, n)
        self.action_space = batch_space(self.single_action_space, n)
        self.reward_range = first.reward_range

        # The first copy's constants serve all (the same base controller, residual and reward;
        # its sensor is set at the first reset), with the vector env's time limit.
        self._consts = first._consts.copy()
        self._consts["max_steps"] = -1 if self.max_episode_steps is None else self.max_episode_steps
        self._shared = _shared_time_terms(first, self.max_episode_steps)
        self._arrays: dict[str, np.ndarray] | None = None  # the copies' episodes, made at the first reset
        self._autoreset = np.zeros(n, dtype=bool)
        self._obs = np.zeros(self.observation_space.shape, dtype=np.float32)
        self._has_reset = False

    # -- resets ----------------------------------------------------------------------------------
    def _allocate(self, env: FJMResidualEnv) -> None:
        """The arrays of all copies, shaped after a reset copy ``env``."""
        n = self.num_envs
        dist, ref = env._tables
        self._consts["sensor"] = env._consts["sensor"]  # the same measurement model in every copy
        self._arrays = {
            "copy": np.zeros(n, env.base_spec.records.residual_episode),
            "shadow": np.zeros(n, env.base_spec.records.residual_episode),  # reward_baseline="base": base-only runs
            "dist": np.zeros((n, max(1, dist.shape[0]), 5)), "ref": np.zeros((n, max(1, ref.shape[0]), 4)),
            "noise": np.zeros((n, *env._noise.shape)),
            "scratch": np.zeros((n, self._shared.shape[1])),  # each copy's time-only terms beyond the shared ones
        }

    def _load(self, i: int) -> None:
        """Copy the episode that copy ``i``'s ``FJMResidualEnv`` has just reset into row ``i``."""
        env = self._copies[i]
        if self._arrays is None:
            self._allocate(env)
        arr = self._arrays
        dist, ref = env._tables
        for name, table, width in (("dist", dist, 5), ("ref", ref, 4)):
            if table.shape[0] > arr[name].shape[1]:  # a drawn disturbance or reference with more terms: widen
                arr[name] = np.concatenate([arr[name], np.zeros((self.num_envs, table.shape[0] - arr[name].shape[1],
                                                                 width))], axis=1)
            arr[name][i, :table.shape[0]] = table
        arr["noise"][i] = env._noise
        # the whole episode record (its n_dist, n_ref; prev_action, elapsed 0 after a reset), as bytes:
        # numpy copies a nested record field by field, slowly
        arr["copy"][i:i + 1].view(np.uint8)[:] = env._ep.view(np.uint8)
        if env.reward_baseline == "base":  # the shadow run, reset with the copy
            arr["shadow"][i:i + 1].view(np.uint8)[:] = env._shadow.view(np.uint8)

    def _ensure_noise(self, copies: np.ndarray) -> None:
        """Give each of ``copies`` the noise rows of its next agent step, drawn by its env
        (:meth:`FJMResidualEnv._ensure_noise`, writing into the copy's row of the ring)."""
        arr = self._arrays
        records = arr["copy"]
        n = self.action_every
        for i in copies[records["noise_end"][copies] < records["k"][copies] + n]:
            k = int(records["k"][i])
            records["noise_end"][i] = self._copies[i]._fill_noise(arr["noise"][i], k, int(records["noise_end"][i]), k + n)

    @property
    def action_every(self) -> int:
        """Control steps per agent step."""
        return self._copies[0].action_every

    def reset(self, *, seed: int | list | None = None, options: dict[str, Any] | None = None):
        """Reset all copies (or those of ``options["reset_mask"]``); ``seed``: None, an int >= 0
        (copy ``i`` gets ``seed + i``) or one seed per copy (:func:`fjm_gym.vector_env.copy_seeds`). Other ``options`` (FJMResidual-v0's
        ``x0``, ``x0_spread``, ``start_time``) are passed to every copy reset."""
        seeds = copy_seeds(seed, self.num_envs)
        if options is not None and not isinstance(options, Mapping):
            raise TypeError(f"options must be a dict (keys 'reset_mask', 'x0', 'x0_spread', 'start_time') or None, "
                            f"got {options!r}")
        options = dict(options) if options else {}
        mask = reset_mask(options.pop("reset_mask", None), self.num_envs, self._has_reset)
        obs = self._obs.copy()  # copies not reset keep their last observation
        infos: dict[str, Any] = {}
        for i in np.flatnonzero(mask):
            obs[i], info = self._copies[i].reset(seed=seeds[i], options=options or None)
            self._load(int(i))
            infos = self._add_info(infos, info, int(i))
        self._autoreset[mask] = False
        self._has_reset = True
        self._obs = obs
        return obs, infos

    # -- stepping --------------------------------------------------------------------------------
    def _agent_steps(self, actions: np.ndarray, skip: np.ndarray, obs: np.ndarray, rew: np.ndarray, info: np.ndarray,
                     terminated: np.ndarray, truncated: np.ndarray) -> int:
        """The compiled agent step (:func:`_agent_steps`) of every copy not in ``skip``, on one
        core or all (``parallel``), writing ``obs``, ``rew``, ``info`` (one
        :data:`fjm_agents.controllers.records.RESIDUAL_VECTOR_INFO_DTYPE` record per copy),
        ``terminated``, ``truncated``; returns the first copy whose action is not finite, or −1.
        (``benchmarks/bench_residual_vector.py`` times it apart from ``step``.)"""
        arr = self._arrays
        return agent_steps_for(self._copies[0].base_name, self._parallel)(
            actions, skip, arr["copy"], arr["shadow"], self._consts, arr["dist"], arr["ref"], arr["noise"], self._shared,
            arr["scratch"], obs, rew, info, terminated, truncated)

    def step(self, actions):
        a, skip = self._step_actions(actions)  # FJM-v0's rules for each action (types, shapes)
        n = self.num_envs
        if self._copies[0]._noisy:
            self._ensure_noise(np.flatnonzero(~skip))
        obs = np.empty(self.observation_space.shape, dtype=np.float32)
        rew = np.zeros(n)
        info = np.zeros(n, RESIDUAL_VECTOR_INFO_DTYPE)
        terminated = np.zeros(n, dtype=bool)
        truncated = np.zeros(n, dtype=bool)
        bad = self._agent_steps(a, skip, obs, rew, info, terminated, truncated)
        if bad >= 0:
            raise ValueError(f"actions must be finite, in [-1, 1]; copy {bad} got {a[bad]!r}")
        stepped = ~skip
        infos: dict[str, Any] = {}
        if stepped.any():
            infos = {key: info[key] for key in _INFO_KEYS}
            for key in _INFO_KEYS:
                infos["_" + key] = stepped
        if skip.any():  # Gymnasium's next-step autoreset, in Python (rare)
            reset_infos: dict[str, Any] = {}
            for i in np.flatnonzero(skip):
                obs[i], reset_info = self._copies[i].reset()
                self._load(int(i))
                reset_info = dict(reset_info)
                info["time"][i] = reset_info.pop("time")  # the reset's time (a snapshot start's)
                reset_infos = self._add_info(reset_infos, reset_info, int(i))
            infos["time"], infos["_time"] = info["time"], np.ones(n, dtype=bool)
            infos.update(reset_infos)
        self._autoreset = terminated | truncated
        self._obs = obs
        return obs, rew, terminated, truncated, infos

    # -- rendering -------------------------------------------------------------------------------
    def render(self):
        """A frame of the first copy (``render_mode="rgb_array"``), or None with Gymnasium's warning."""
        first = self._copies[0]
        if self._arrays is None or self.render_mode is None:
            return first.render()  # warns without a render mode
        copy0 = self._arrays["copy"][0]
        return first.fjm.render_state(copy0["x"], int(copy0["k"]))

    def close_extras(self, **kwargs: Any) -> None:
        for env in self._copies:
            env.close()

    # -- copies ----------------------------------------------------------------------------------
    def __copy__(self) -> FJMResidualVectorEnv:
        """An independent vector env in the same state, as :func:`copy.deepcopy` makes: a shallow
        copy would share the arrays the compiled step advances."""
        return copy.deepcopy(self)
