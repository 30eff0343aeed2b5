"""FJMResidual-v0: learn a residual on top of a classic controller of the FJM."""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from fjm_gym.dynamics import time_terms_width
from fjm_gym.env import FJMEnv, action_to_float, check_seed
from fjm_agents.controllers.records import copy_records
from fjm_agents.controllers.registry import controller_names, spec_of
from fjm_agents.runners.residual_channels import CHANNEL_NONE
from fjm_agents.residual.residual_kernel import CHANNEL_ALPHA1, CHANNEL_K1_SCALE, CHANNEL_TORQUE, agent_step_for
from fjm_gym.step_kernel import NOISE_BLOCK, observe

__all__ = ["FJMResidualEnv", "RESIDUAL_MODES", "BASES", "OBSERVATION_NAMES"]

RESIDUAL_MODES = ("alpha1", "torque", "k1-scale")


def __getattr__(name: str):
    """``BASES`` (the base controllers: every registered one and ``"none"``) and ``K1_SCALE_BASES``
    (those with an α1 = −k1 e1 + ẏ_d law), read from :mod:`fjm_agents.controllers.registry` at each use."""
    if name == "BASES":
        return controller_names(base_none=True)
    if name == "K1_SCALE_BASES":
        return controller_names(k1_law=True)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

#: Upper bound of ``action_every`` (control steps per agent step; 100 s at 10 kHz).
MAX_ACTION_EVERY = 1_000_000
#: Upper bound (s) of ``start_time_max`` and of the reset option ``start_time``: a reset runs the
#: base controller up to it (10⁷ control steps at 10 kHz, a few seconds).
MAX_START_TIME = 1000.0
#: Keys of ``reset(options=...)``: FJM-v0's and the start time.
RESET_OPTIONS = ("x0", "x0_spread", "start_time")
#: ``reward_baseline`` values: the plain reward, or the reward relative to a shadow base-only run.
REWARD_BASELINES = ("none", "base")


def _finite(value: Any) -> bool:
    try:
        return math.isfinite(value)
    except OverflowError:  # an int beyond float64
        return False

#: Entries of the agent's observation (all measured or computed by the base; no clock).
OBSERVATION_NAMES = (
    "slog(e1 / 1e-4 rad)",  # e1 = measured q − y_d
    "slog(ė1 / 1e-3 rad/s)",  # measured q̇ − ẏ_d (with measure="encoders": the base observer's q̂̇)
    "slog((q − θ) / 1e-2 rad)",  # joint deflection (spring torque / K)
    "slog((θ̇ − ẏ_d) / 1e-2 rad/s)",  # (with encoders: θ̂̇)
    "y_d (rad)", "ẏ_d (rad/s)", "ÿ_d (rad/s²)",
    "sin q",
    "d̂1 / 10 rad/s²", "d̂2 / 100 rad/s²",  # base observer estimates (0 for CBC and none)
    "slog(Δd̂1 / 1e-2)", "slog(Δd̂2 / 1e-1)",  # change of the estimates over the last agent step
    "slog(u_base / 1 N·m)",  # the base controller's own torque at the last control step
    "previous action",  # with action_filter > 0: the applied (filtered) action, in action units
)

#: Entries of the observation with ``observation="reference"``: the reference and the previous
#: action only, i.e. a policy that can learn a feed-forward and nothing that reacts to the plant.
REFERENCE_OBSERVATION_NAMES = ("y_d (rad)", "ẏ_d (rad/s)", "ÿ_d (rad/s²)", "y_d⁽³⁾ / 10 rad/s³", "y_d⁽⁴⁾ / 100 rad/s⁴",
                               "previous action")
OBSERVATIONS = ("full", "reference")


class FJMResidualEnv(gym.Env):
    r"""
    ## Description

    A classic controller (``base``: RBCFC by default, or CBC, AFCFC, or ``none`` to learn from
    scratch) runs FJM-v0 at every control step (1e-4 s); an agent adds a residual every
    ``action_every`` control steps (default 10, i.e. 1 kHz), held in between. Each agent step
    runs the ``action_every`` control steps in one compiled call
    (:mod:`fjm_agents.residual.residual_kernel`), exactly as ``env.step(base.predict(obs))`` would, so a zero
    action reproduces the base controller's trajectory bit for bit.

    It wraps an FJM-v0 env (``env=``), or builds one from ``scenario`` and keyword overrides.

    ## Action Space

    ``Box(-1, 1, (1,), float32)``, scaled by ``residual_scale``. With ``residual="alpha1"``
    (default) the residual is added to the base's first virtual control α1 (a velocity
    correction, rad/s; default scale 0.01 rad/s, i.e. up to ≈ 0.01/k1 = 1.4e-3 rad of tracking
    correction); with ``residual="torque"`` it is added to the torque (N·m; default scale 0.1 N·m,
    5 N·m with ``base="none"``) and the base's observer is fed the total torque applied
    (reading note 16). ``base="none"`` needs ``residual="torque"``. With ``residual="k1-scale"``
    (learned gain scheduling; RBCFC or AFCFC base) the scaled action is the natural log of a
    factor on the base's k1: its α1 law becomes ``α1 = −exp(a·residual_scale)·k1·e1 + ẏ_d``,
    with the measured e1 of every control step (default scale ln 2: k1 between k1/2 and 2·k1).
    ``k1_scale_limit`` (rad/s, default ∞) clips the change this makes to α1, ``−(m − 1)·k1·e1``,
    so that the schedule acts only where |e1| is small (not over the start-up transient).

    ``action_filter`` (τ, s; default 0: the action is held over the agent step) passes the scaled
    action through a first-order lag ``τ ḟ = a − f`` discretised exactly for the held input
    (``f ← f + (1 − e^{−dt/τ})(a − f)`` at every control step), so a new action enters as a
    smooth exponential instead of a step; ``f`` is carried over agent steps and starts at 0.

    ## Observation Space

    ``Box(-10, 10, (14,), float32)``, entries :data:`OBSERVATION_NAMES`, clipped to ±10;
    ``slog(x) = sign(x)·ln(1 + |x|)``. All entries come from the measured state, the reference
    and the base controller's signals; no clock and no disturbance phase is observed, so a
    policy cannot memorise the training disturbance's timing.

    ``observation="reference"`` (default ``"full"``) observes only the reference and the previous
    action (``Box(-10, 10, (6,), float32)``, :data:`REFERENCE_OBSERVATION_NAMES`): the residual is
    then a learned feed-forward of the reference, which measurement noise cannot reach.

    ## Rewards

    ``r = −log10(1 + e_rms/ε) − effort_weight·a² − chatter_weight·(a − a_prev)²`` where
    ``e_rms`` is the RMS of the true ``e1`` over the agent step's control steps and ``ε =
    error_floor`` (1e-6 rad). The log keeps rewarding precision at every scale (a quadratic
    reward stops teaching once |e1| ≈ 1e-5). ``r ∈ [−log10(1 + π/ε) − effort_weight −
    4·chatter_weight, 0]``. The base RBCFC alone earns about −2.1 per step in the paper scenario's
    steady stage (e_rms ≈ 1.3e-4 rad).

    ``torque_weight`` (default 0) adds ``− torque_weight·log10(1 + u_rms/(1 N·m))``, with ``u_rms``
    the RMS torque applied over the agent step: scale-free like the error term, so neither a
    10³ N·m start-up nor a 0.2 N·m steady state dominates it (a quadratic torque penalty is
    dominated by the start-up and drives a learner to a constant action). The lower bound then
    also subtracts ``torque_weight·log10(1 + u_max/(1 N·m))``.

    ``reward_baseline="base"`` (default ``"none"``) pays the reward *relative to the base alone*:
    the env also runs a shadow copy of the episode with the base controller only (same plant,
    reference, disturbance and noise rows, from the episode's start state) and adds the
    shadow's error and torque terms back, ``r = log10(1 + e_base/ε) − log10(1 + e_rms/ε) −
    penalties − torque_weight·(log10(1 + u_rms) − log10(1 + u_base))``: 0 for a zero action,
    positive where the agent beats the base. The part of the reward that only the reference and
    disturbance decide cancels, which the critic would otherwise have to learn. (If the shadow
    diverges, its terms are dropped from then on.) Bounds: ``[lower bound, log10(1 + π/ε) +
    torque_weight·log10(1 + u_max)]``.

    ## Starting State

    ``start="zero"``: the FJM-v0 episode from t = 0. ``start="snapshot"``: the episode starts at a
    random time, a multiple of the agent period uniform in ``[0, start_time_max]``, from the
    state of a base-only run up to it (plant and controller state), so training sees the steady
    regime and not only the start-up transient.

    ## Episode End

    Terminated when the plant diverges (``info["diverged"]``; observation finite, reward the lower
    bound, or ``divergence_reward`` when given). Truncated by the time limit: 10 000 agent steps
    (10 s) for ``FJMResidual-v0``. Every step's reward is negative, so with the default a
    divergence early in a long episode earns *more* than surviving it; an agent that can cause
    divergences (a large residual, ``residual="k1-scale"``) should be trained with
    ``divergence_reward`` ≈ lower bound / (1 − γ), the return of staying at the lower bound.

    ## Arguments

    ``env`` (an FJM-v0 env to wrap), ``scenario``, ``base``, ``residual``, ``action_every``,
    ``residual_scale``, ``start``, ``start_time_max`` (s), ``error_floor`` (rad),
    ``effort_weight``, ``chatter_weight``, ``base_kwargs`` (gains for the base controller),
    ``action_filter`` (s), ``divergence_reward``, ``k1_scale_limit`` (rad/s), ``torque_weight``,
    ``reward_baseline``, ``observation``, and any FJM-v0 keyword. The base controller is built
    from the FJM-v0 env with ``base_kwargs``, and checked against it as every runner checks
    (:meth:`fjm_agents.controllers.policy.ReferencePolicy.check_env`): a ``dt``, ``u_max`` or ``measure`` in
    ``base_kwargs`` other than the env's is a ``ValueError`` unless ``base_kwargs`` has
    ``env_check="warn"`` (the base then runs as built, with its own ``u_max``), and the first
    reset whose true plant the base's loop cannot hold emits a
    :class:`fjm_agents.controllers.sampling.ModelMismatchWarning` (once per env). Bounds:
    ``action_every`` ≤ 10⁶, ``start_time_max`` in [0, 1000] s, the weights ≥ 0.
    ``reset(options=...)`` takes FJM-v0's ``x0`` and ``x0_spread`` and ``start_time`` (s, in
    [0, 1000]; default: by ``start``). Measurement noise is kept in a ring of
    max(1024, ``action_every``) rows (one without noise): memory does not grow with the episode.

    ## Version History

    * v0: initial version.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 30}

    def __init__(self, env: gym.Env | None = None, *, scenario: str = "paper", base: str = "rbcfc",
                 residual: str = "alpha1", action_every: int = 10, residual_scale: float | None = None,
                 start: str = "zero", start_time_max: float = 8.0, error_floor: float = 1e-6,
                 effort_weight: float = 0.01, chatter_weight: float = 3.0, base_kwargs: dict | None = None,
                 action_filter: float = 0.0, divergence_reward: float | None = None, k1_scale_limit: float = math.inf,
                 torque_weight: float = 0.0, reward_baseline: str = "none", observation: str = "full",
                 render_mode: str | None = None, **env_kwargs: Any) -> None:
        if env is None:
            env = FJMEnv(scenario, render_mode=render_mode, **env_kwargs)
        elif env_kwargs:
            raise ValueError(f"FJM-v0 keywords {sorted(env_kwargs)} cannot be given with env=; configure the env itself")
        inner = getattr(env, "unwrapped", env)
        if not isinstance(inner, FJMEnv):
            raise TypeError(f"env must be an FJM-v0 environment (or a wrapper of one), got {type(inner).__name__}")
        self.fjm: FJMEnv = inner
        self.render_mode = inner.render_mode
        bases = controller_names(base_none=True)
        if base not in bases:
            raise ValueError(f"base must be one of {bases}, got {base!r}")
        if residual not in RESIDUAL_MODES:
            raise ValueError(f"residual must be one of {RESIDUAL_MODES}, got {residual!r}")
        if base == "none" and residual != "torque":
            raise ValueError("base='none' has no α1: use residual='torque'")
        if residual == "k1-scale" and base not in controller_names(k1_law=True):
            raise ValueError(f"residual='k1-scale' needs a base in {controller_names(k1_law=True)} (an α1 = −k1 e1 + "
                             f"ẏ_d law), got {base!r}")
        for name, v, what in (("action_filter", action_filter, "a finite number >= 0 (s; 0: held action)"),
                              ("k1_scale_limit", k1_scale_limit, "a number > 0 (rad/s; inf: no limit)")):
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
                raise TypeError(f"{name} must be {what}, got {v!r}")
        if not math.isfinite(action_filter) or action_filter < 0:
            raise ValueError(f"action_filter must be a finite number >= 0 (s; 0: held action), got {action_filter!r}")
        if math.isnan(k1_scale_limit) or k1_scale_limit <= 0:
            raise ValueError(f"k1_scale_limit must be a number > 0 (rad/s; inf: no limit), got {k1_scale_limit!r}")
        if k1_scale_limit != math.inf and residual != "k1-scale":
            raise ValueError("k1_scale_limit applies to residual='k1-scale' only")
        self.k1_scale_limit = float(k1_scale_limit)
        if (isinstance(action_every, bool) or not isinstance(action_every, (int, np.integer))
                or not 1 <= action_every <= MAX_ACTION_EVERY):
            raise ValueError(f"action_every must be an integer >= 1 and <= {MAX_ACTION_EVERY}, got {action_every!r}")
        if observation not in OBSERVATIONS:
            raise ValueError(f"observation must be one of {OBSERVATIONS}, got {observation!r}")
        self.observation = observation
        if reward_baseline not in REWARD_BASELINES:
            raise ValueError(f"reward_baseline must be one of {REWARD_BASELINES}, got {reward_baseline!r}")
        if reward_baseline == "base" and base == "none":
            raise ValueError("reward_baseline='base' needs a base controller to compare with")
        self.reward_baseline = reward_baseline
        if start not in ("zero", "snapshot"):
            raise ValueError(f"start must be 'zero' or 'snapshot', got {start!r}")
        if start == "snapshot" and base == "none":
            raise ValueError("start='snapshot' needs a base controller to run up to the start time; use start='zero'")
        if residual_scale is None:
            residual_scale = {"alpha1": 0.01, "k1-scale": math.log(2.0)}.get(residual, 5.0 if base == "none" else 0.1)
        for name, v, low in (("residual_scale", residual_scale, "> 0"), ("error_floor", error_floor, "> 0"),
                             ("start_time_max", start_time_max, ">= 0"), ("effort_weight", effort_weight, ">= 0"),
                             ("chatter_weight", chatter_weight, ">= 0"), ("torque_weight", torque_weight, ">= 0")):
            what = f"{name} must be a finite number {low}, got {v!r}"
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
                raise TypeError(what)
            if not _finite(v) or (v <= 0 if low == "> 0" else v < 0):
                raise ValueError(what)
        if start_time_max > MAX_START_TIME:
            raise ValueError(f"start_time_max must be <= {MAX_START_TIME:g} s (a reset runs the base up to it), "
                             f"got {start_time_max!r}")
        self.base_name = base
        self.residual = residual
        self.action_every = int(action_every)
        self.residual_scale = float(residual_scale)
        self.start = start
        self.start_time_max = float(start_time_max)
        self.error_floor = float(error_floor)
        self.effort_weight = float(effort_weight)
        self.chatter_weight = float(chatter_weight)
        self.dt = inner.dt * self.action_every  # agent period (s)
        self.action_filter = float(action_filter)
        #: The action filter's per-control-step coefficient ``1 − exp(−dt/τ)`` (1: the action is held).
        self.action_filter_coef = -math.expm1(-inner.dt / self.action_filter) if self.action_filter > 0 else 1.0

        from fjm_agents.controllers import make_policy

        #: The base controller as the package knows it (its records: :mod:`fjm_agents.controllers.registry`).
        self.base_spec = spec_of(base)
        records = self.base_spec.records
        if base == "none":
            if base_kwargs:
                raise ValueError("base_kwargs must be empty with base='none'")
            self.base_policy = None
            base_constants = records.new_constants()
        else:
            if base_kwargs is not None and not isinstance(base_kwargs, Mapping):
                raise TypeError(f"base_kwargs must be a dict of the {base} controller's keywords or None, got {base_kwargs!r}")
            self.base_policy = make_policy(base, inner, **(base_kwargs or {}))
            base_constants = self.base_policy.constants
        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        n_obs = len(OBSERVATION_NAMES if observation == "full" else REFERENCE_OBSERVATION_NAMES)
        self.observation_space = spaces.Box(-10.0, 10.0, shape=(n_obs,), dtype=np.float32)
        self.torque_weight = float(torque_weight)
        step_floor = (-math.log10(1 + math.pi / self.error_floor) - self.effort_weight - 4 * self.chatter_weight
                      - self.torque_weight * math.log10(1 + inner.u_max))
        if divergence_reward is not None and (isinstance(divergence_reward, bool) or not isinstance(
                divergence_reward, (int, float, np.integer, np.floating))):
            raise TypeError(f"divergence_reward must be None or a finite number <= the per-step lower bound "
                            f"{step_floor:.4g}, got {divergence_reward!r}")
        if divergence_reward is not None and (not math.isfinite(divergence_reward) or divergence_reward > step_floor):
            raise ValueError(f"divergence_reward must be None or a finite number <= the per-step lower bound "
                             f"{step_floor:.4g}, got {divergence_reward!r}")
        self.divergence_reward = step_floor if divergence_reward is None else float(divergence_reward)
        top = 0.0 if reward_baseline == "none" else (math.log10(1 + math.pi / self.error_floor)
                                                     + self.torque_weight * math.log10(1 + inner.u_max))
        self.reward_range = (self.divergence_reward, top)
        # What the compiled agent step reads by name (fjm_agents.controllers.records): the constants, and the
        # episode, made again at each reset; the tables beside it are set by reset.
        consts = np.zeros(1, records.residual_constants)
        channel = {"alpha1": CHANNEL_ALPHA1, "torque": CHANNEL_TORQUE, "k1-scale": CHANNEL_K1_SCALE}[residual]
        k1 = float(self.base_policy.gains["k1"]) if residual == "k1-scale" else 0.0
        for name, value in (
                # the base's own u_max: the env's, unless it was built with env_check="warn" for another
                ("c", base_constants), ("kind", self.base_spec.id),
                ("u_max", inner.u_max if self.base_policy is None else self.base_policy.u_max),
                ("action_every", self.action_every),
                # the residual's settings and those of none, each in RESIDUAL_SETTINGS_DTYPE's order
                # (channel, filt_coef, k1, k1_limit)
                ("residual", (channel, self.action_filter_coef, k1, self.k1_scale_limit)),
                ("base_only_residual", (CHANNEL_NONE, 1.0, 0.0, math.inf)),
                ("residual_scale", self.residual_scale), ("effort_weight", self.effort_weight),
                ("chatter_weight", self.chatter_weight), ("torque_weight", self.torque_weight),
                ("error_floor", self.error_floor), ("divergence_reward", self.divergence_reward),
                ("reward_baseline", int(reward_baseline == "base")), ("max_steps", -1),
                ("dt", inner.dt), ("full_observation", int(observation == "full")), ("chatter_exponent", 2.0)):
            consts[name] = value
        self._consts = consts
        self._ep = np.zeros(1, records.residual_episode)
        self._ep["s"] = records.new_state(1)
        # reward_baseline='base': the shadow base-only run's episode, a copy of the episode at each
        # reset ("alive" 0 until then, and once it diverged; with 'none' never read)
        self._shadow = np.zeros(1, records.residual_episode)
        self._warned_true_plant = False  # the base's ModelMismatchWarning was emitted (see reset)

    # -- the episode's records (views: never kept, so that a copy of the env keeps them its own) --
    @property
    def _x(self) -> np.ndarray:
        """The true state ``[q, q̇, θ, θ̇]`` (a view of the episode record's ``x``)."""
        return self._ep["x"][0]

    @property
    def _k(self) -> int:
        """The control step index of the state (time ``k·dt``)."""
        return int(self._ep["k"][0])

    @property
    def _s(self) -> np.ndarray:
        """The base controller's state (its state dtype, a view of length 1)."""
        return self._ep["s"]

    @property
    def _out(self) -> np.ndarray:
        """The true values at the state (:data:`fjm_gym.records.TRUE_VALUES`, a view of length 1)."""
        return self._ep["out"]

    @property
    def _c(self) -> np.ndarray:
        """The base controller's constants (its constants dtype, a view of
        length 1 of the env's constants: an edit changes the run)."""
        return self._consts["c"]

    # -- helpers --------------------------------------------------------------------------------
    def _fill_noise(self, ring: np.ndarray, k: int, noise_end: int, k_end: int) -> int:
        """Make the noise ring ``ring`` hold the rows of control steps ``k … k_end − 1`` (``k`` the
        current step, ``noise_end`` the step after the last row it holds): the env's own stream
        continued (:meth:`FJMEnv.draw_noise`), written over the rows of steps already taken; returns
        the new ``noise_end``. The kernels read step ``k``'s row at ``k % len(ring)``, so the
        table's size is fixed (one row when noise is off) however long the episode runs. The
        vector env calls it with its copy's ring."""
        size = ring.shape[0]
        if not self._noisy or k_end <= noise_end:
            return noise_end
        if k_end - k > size:
            raise RuntimeError(f"internal: {k_end - k} noise rows needed, the ring holds {size}")
        rows = self.fjm.draw_noise(k_end - noise_end)
        ring[np.arange(noise_end, k_end) % size] = rows
        return k_end

    def _ensure_noise(self, k_end: int) -> None:
        """:meth:`_fill_noise` on the env's own ring and episode."""
        if self._noisy:
            ep = self._ep
            ep["noise_end"] = self._fill_noise(self._noise, self._k, int(ep["noise_end"][0]), k_end)

    def _new_noise_ring(self) -> None:
        """The noise ring of a new episode: rows of steps 0 … size − 1 (the reset observation's row 0 first)."""
        self._noisy = bool(np.any(self._noise_std > 0))
        size = max(NOISE_BLOCK, self.action_every) if self._noisy else 1
        self._noise = np.zeros((size, 4))
        self._ep["noise_end"] = 0
        self._ensure_noise(size)

    def _run(self, n: int, action: float, obs: np.ndarray, base_only: bool = False) -> tuple:
        """Advance ``n`` control steps with the agent's ``action`` held (its residual through the
        action filter and the channel of :func:`fjm_agents.residual.residual_kernel.residual_inputs`), and
        write the observation into ``obs`` (float32, shape ``(1, observation size)``), in one
        compiled call (:func:`fjm_agents.residual.residual_kernel.residual_agent_step`, compiled for the base
        controller by :func:`~fjm_agents.residual.residual_kernel.agent_step_for`, which also advances
        the shadow run of ``reward_baseline="base"`` and computes the reward and the info values:
        its tuple is returned). ``base_only``: no residual at all (the run up to a snapshot start,
        a reset's observation with ``n`` 0), leaving the action filter's state, the previous action
        and the shadow alone."""
        if self._noisy:  # (without noise the ring is one row of zeros, and reading k costs a numpy call)
            self._ensure_noise(self._k + n)
        return agent_step_for(self.base_name)(self._consts, self._ep, self._shadow, 0, *self._tables, self._noise,
                                              self._no_terms, self._scratch, n, action, base_only, obs)

    # -- Gymnasium API --------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        seed = check_seed(seed)  # FJM-v0's rule, before anything is drawn
        if options is not None and not isinstance(options, Mapping):
            raise TypeError(f"options must be a dict (keys {list(RESET_OPTIONS)}) or None, got {options!r}")
        options = dict(options or {})
        unknown = set(options) - set(RESET_OPTIONS)
        if unknown:
            raise ValueError(f"unknown reset option(s) {sorted(unknown)}; allowed: {list(RESET_OPTIONS)}")
        start_time = options.pop("start_time", None)
        if start_time is not None:
            what = f"options['start_time'] must be None or a number of seconds in [0, {MAX_START_TIME:g}], got {start_time!r}"
            if isinstance(start_time, bool) or not isinstance(start_time, (int, float, np.integer, np.floating)):
                raise TypeError(what)
            if not _finite(start_time) or not 0 <= start_time <= MAX_START_TIME:
                raise ValueError(what)
        super().reset(seed=seed)
        _, info = self.fjm.reset(seed=seed, options=options or None)
        if self.base_policy is not None and not self._warned_true_plant:  # once: a randomised plant would repeat it
            self._warned_true_plant = self.base_policy.check_true_plant(self.fjm, stacklevel=2)
        ki = self.fjm.kernel_inputs()
        dist, ref = ki["dist_terms"], ki["ref_terms"]
        records = self.base_spec.records
        ep = np.zeros(1, records.residual_episode)
        ep["s"] = records.new_state(1)
        ep["plant"] = ki["plant"]  # the records of the plant and the actuator (fjm_gym.records), at rest
        ep["act"] = ki["act"]
        ep["x"] = ki["x"]
        ep["n_dist"], ep["n_ref"] = dist.shape[0], ref.shape[0]
        self._ep = ep
        self._consts["sensor"] = ki["sensor"]
        self._noise_std = ki["noise_std"]
        self._tables = (dist, ref)
        self._new_noise_ring()
        width = time_terms_width(ki["substeps"])
        self._no_terms = np.zeros((0, width))  # no shared time-only terms: each control step computes its own ...
        self._scratch = np.zeros(width)  # ... here
        observe(ep["plant"][0], 0.0, ep["x"][0], dist, ref, ep["out"][0])
        ep["meas"]["x"] = ep["out"]["x"]
        ep["meas"]["ref"] = ep["out"]["ref"]
        obs = np.empty((1, self.observation_space.shape[0]), dtype=np.float32)
        if start_time is None and self.start == "snapshot":
            n_max = int(round(self.start_time_max / self.dt))
            start_time = self.np_random.integers(0, n_max + 1) * self.dt
        if start_time:
            n = int(round(float(start_time) / self.fjm.dt))
            chunk = self._noise.shape[0] if self._noisy else n  # the ring covers one chunk at a time
            while n > 0:
                done, diverged, *_ = self._run(min(n, chunk), 0.0, obs, base_only=True)
                n -= done
                if diverged:
                    raise RuntimeError(f"the base controller alone diverged before the start time {start_time} s")
        sig = ep["s"]["sig"]
        ep["d_prev"] = np.concatenate([sig["d1_hat"], sig["d2_hat"]])
        if self.reward_baseline == "base":  # the shadow base-only run starts from this state
            self._shadow = copy_records(ep)
            self._shadow["alive"] = 1
        self._run(0, 0.0, obs, base_only=True)  # the observation, with the previous action 0
        info = {"time": self._k * self.fjm.dt, "params": self.fjm.true_params}
        if self.render_mode == "human":  # the episode's first frame (at the snapshot's time), as FJM-v0's reset shows it
            self.fjm.restart_rendering()
            self.render()
        return obs[0], info

    def step(self, action):
        obs = np.empty((1, self.observation_space.shape[0]), dtype=np.float32)
        _, reward, time, e_rms, e_max, e1, torque, torque_rms, residual, diverged = self._run(
            self.action_every, action_to_float(action), obs)
        info = {"time": time, "e1_rms": e_rms, "e1_max": e_max, "e1": e1, "torque": torque, "torque_rms": torque_rms,
                "residual": residual, "diverged": diverged}
        if self.render_mode == "human":
            self.render()
        return obs[0], reward, diverged, False, info

    @property
    def time(self) -> float:
        """Simulated time (s) at the current state (a snapshot start begins later than 0)."""
        return self._k * self.fjm.dt

    def render(self):
        """The inner FJM-v0's drawing of this env's plant: in ``"human"`` mode one frame per
        ``1/render_fps`` s of simulated time, in real time; see :class:`fjm_gym.env.FJMEnv`."""
        return self.fjm.render_state(self._x, self._k)

    def close(self) -> None:
        self.fjm.close()

    def __copy__(self) -> FJMResidualEnv:
        """An independent env in the same state (plant, base controller, noise table, inner
        FJM-v0 env and RNGs), as :func:`copy.deepcopy` makes: a shallow copy would share the
        arrays the compiled agent step advances."""
        return copy.deepcopy(self)
