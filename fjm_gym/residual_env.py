"""FJMResidual-v0: learn a residual on top of a classic controller of the FJM."""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from fjm_gym.env import FJMEnv, action_to_float
from fjm_gym.residual_kernel import residual_agent_step, residual_observation
from fjm_gym.step_kernel import NOISE_BLOCK, OUT_E1, OUT_SIZE, observe

__all__ = ["FJMResidualEnv", "RESIDUAL_MODES", "BASES", "OBSERVATION_NAMES"]

RESIDUAL_MODES = ("alpha1", "torque")
BASES = ("rbcfc", "cbc", "afcfc", "none")

#: Entries of the agent's observation (all measured or computed by the base; no clock).
OBSERVATION_NAMES = (
    "slog(e1 / 1e-4 rad)",  # e1 = measured q − y_d
    "slog(ė1 / 1e-3 rad/s)",  # measured q̇ − ẏ_d
    "slog((q − θ) / 1e-2 rad)",  # joint deflection (spring torque / K)
    "slog((θ̇ − ẏ_d) / 1e-2 rad/s)",
    "y_d (rad)", "ẏ_d (rad/s)", "ÿ_d (rad/s²)",
    "sin q",
    "d̂1 / 10 rad/s²", "d̂2 / 100 rad/s²",  # base observer estimates (0 for CBC and none)
    "slog(Δd̂1 / 1e-2)", "slog(Δd̂2 / 1e-1)",  # change of the estimates over the last agent step
    "slog(u_base / 1 N·m)",  # the base controller's own torque at the last control step
    "previous action",
)


class FJMResidualEnv(gym.Env):
    r"""
    ## Description

    A classic controller (``base``: RBCFC by default, or CBC, AFCFC, or ``none`` to learn from
    scratch) runs FJM-v0 at every control step (1e-4 s); an agent adds a residual every
    ``action_every`` control steps (default 10, i.e. 1 kHz), held in between. Each agent step
    runs the ``action_every`` control steps in one compiled call
    (:mod:`fjm_gym.residual_kernel`), exactly as ``env.step(base.predict(obs))`` would, so a zero
    action reproduces the base controller's trajectory bit for bit.

    It wraps an FJM-v0 env (``env=``), or builds one from ``scenario`` and keyword overrides.

    ## Action Space

    ``Box(-1, 1, (1,), float32)``, scaled by ``residual_scale``. With ``residual="alpha1"``
    (default) the residual is added to the base's first virtual control α1 (a velocity
    correction, rad/s; default scale 0.01 rad/s, i.e. up to ≈ 0.01/k1 = 1.4e-3 rad of tracking
    correction); with ``residual="torque"`` it is added to the torque (N·m; default scale 0.1 N·m,
    5 N·m with ``base="none"``) and the base's observer is fed the total torque applied
    (NOTES.md §16). ``base="none"`` needs ``residual="torque"``.

    ## Observation Space

    ``Box(-10, 10, (14,), float32)``, entries :data:`OBSERVATION_NAMES`, clipped to ±10;
    ``slog(x) = sign(x)·ln(1 + |x|)``. All entries come from the measured state, the reference
    and the base controller's signals; no clock and no disturbance phase is observed, so a
    policy cannot memorise the training disturbance's timing.

    ## Rewards

    ``r = −log10(1 + e_rms/ε) − effort_weight·a² − chatter_weight·(a − a_prev)²`` where
    ``e_rms`` is the RMS of the true ``e1`` over the agent step's control steps and ``ε =
    error_floor`` (1e-6 rad). The log keeps rewarding precision at every scale (a quadratic
    reward stops teaching once |e1| ≈ 1e-5). ``r ∈ [−log10(1 + π/ε) − effort_weight −
    4·chatter_weight, 0]``. The base RBCFC alone earns about −2.1 per step in the paper scenario's
    steady stage (e_rms ≈ 1.3e-4 rad).

    ## Starting State

    ``start="zero"``: the FJM-v0 episode from t = 0. ``start="snapshot"``: the episode starts at a
    random time, a multiple of the agent period uniform in ``[0, start_time_max]``, from the
    state of a base-only run up to it (plant and controller state), so training sees the steady
    regime and not only the start-up transient.

    ## Episode End

    Terminated when the plant diverges (``info["diverged"]``; observation finite, reward the lower
    bound). Truncated by the time limit: 10 000 agent steps (10 s) for ``FJMResidual-v0``.

    ## Arguments

    ``env`` (an FJM-v0 env to wrap), ``scenario``, ``base``, ``residual``, ``action_every``,
    ``residual_scale``, ``start``, ``start_time_max`` (s), ``error_floor`` (rad),
    ``effort_weight``, ``chatter_weight``, ``base_kwargs`` (gains for the base controller),
    and any FJM-v0 keyword.

    ## Version History

    * v0: initial version.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 30}

    def __init__(self, env: gym.Env | None = None, *, scenario: str = "paper", base: str = "rbcfc",
                 residual: str = "alpha1", action_every: int = 10, residual_scale: float | None = None,
                 start: str = "zero", start_time_max: float = 8.0, error_floor: float = 1e-6,
                 effort_weight: float = 0.01, chatter_weight: float = 3.0, base_kwargs: dict | None = None,
                 render_mode: str | None = None, **env_kwargs: Any) -> None:
        if env is None:
            env = FJMEnv(scenario, render_mode=render_mode, **env_kwargs)
        elif env_kwargs:
            raise ValueError(f"FJM-v0 keywords {sorted(env_kwargs)} cannot be given with env=; configure the env itself")
        inner = env.unwrapped
        if not isinstance(inner, FJMEnv):
            raise TypeError(f"env must be an FJM-v0 environment (or a wrapper of one), got {type(inner).__name__}")
        self.fjm: FJMEnv = inner
        self.render_mode = inner.render_mode
        if base not in BASES:
            raise ValueError(f"base must be one of {BASES}, got {base!r}")
        if residual not in RESIDUAL_MODES:
            raise ValueError(f"residual must be one of {RESIDUAL_MODES}, got {residual!r}")
        if base == "none" and residual != "torque":
            raise ValueError("base='none' has no α1: use residual='torque'")
        if isinstance(action_every, bool) or not isinstance(action_every, (int, np.integer)) or action_every < 1:
            raise ValueError(f"action_every must be an integer >= 1, got {action_every!r}")
        if start not in ("zero", "snapshot"):
            raise ValueError(f"start must be 'zero' or 'snapshot', got {start!r}")
        if start == "snapshot" and base == "none":
            raise ValueError("start='snapshot' needs a base controller to run up to the start time; use start='zero'")
        if residual_scale is None:
            residual_scale = 0.01 if residual == "alpha1" else (5.0 if base == "none" else 0.1)
        for name, v in (("residual_scale", residual_scale), ("error_floor", error_floor),
                        ("start_time_max", start_time_max + 1.0), ("effort_weight", effort_weight + 1.0),
                        ("chatter_weight", chatter_weight + 1.0)):
            if isinstance(v, bool) or not isinstance(v, (int, float, np.number)) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"{name} must be a finite number {'>= 0' if name.endswith('max') or 'weight' in name else '> 0'}, got {v!r}")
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

        from agents import make_policy
        from agents.controller_kernels import KIND_IDS
        from agents.signals import new_state

        self._new_state = new_state
        self._kind = KIND_IDS[base]
        if base == "none":
            if base_kwargs:
                raise ValueError("base_kwargs must be empty with base='none'")
            self.base_policy = None
            self._c = np.zeros(1)
        else:
            self.base_policy = make_policy(base, inner, **(base_kwargs or {}))
            self._c = self.base_policy.constants
        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.observation_space = spaces.Box(-10.0, 10.0, shape=(len(OBSERVATION_NAMES),), dtype=np.float32)
        self.reward_range = (-math.log10(1 + math.pi / self.error_floor) - self.effort_weight - 4 * self.chatter_weight, 0.0)
        self._out = np.zeros(OUT_SIZE)
        self._meas = np.zeros(9)
        self._s = new_state(1)[0]
        self._k = 0
        self._prev_action = 0.0
        self._d_prev = np.zeros(2)
        self._obs64 = np.zeros(len(OBSERVATION_NAMES))

    # -- helpers --------------------------------------------------------------------------------
    def _ensure_noise(self, k_end: int) -> None:
        """Make the noise table cover control step ``k_end``: the env's own stream continued
        (:meth:`FJMEnv.draw_noise`), at least doubling the table (amortised O(1) per step)."""
        have = self._noise.shape[0]
        self._noise = np.concatenate([self._noise, self.fjm.draw_noise(max(k_end + 1 - have, have))])

    def _run(self, n: int, alpha1_res: float, torque_res: float, prev_action: float):
        """Advance ``n`` control steps and refresh the observation buffer (one compiled call)."""
        if self._noise.shape[0] <= self._k + n:
            self._ensure_noise(self._k + n)
        result = residual_agent_step(self._kind, self._s, self._c, self._u_max, self._x, self._k, *self._plant,
                                     self._noise, self._noise_std, n, alpha1_res, torque_res, self._out, self._meas,
                                     self._d_prev, prev_action, self._obs64)
        self._k += result[0]
        return result

    # -- Gymnasium API --------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        options = dict(options or {})
        start_time = options.pop("start_time", None)
        _, info = self.fjm.reset(seed=seed, options=options or None)
        ki = self.fjm.kernel_inputs()
        self._x = ki["x"]
        self._u_max = ki["u_max"]
        self._noise_std = ki["noise_std"]
        self._plant = (ki["p"], ki["w2_in"], ki["dist_terms"], ki["dist_scale"], ki["ref_terms"], ki["bound"], ki["dt"],
                       ki["substeps"])
        self._noise = self.fjm.draw_noise(NOISE_BLOCK)
        self._s = self._new_state(1)[0]
        self._k = 0
        self._prev_action = 0.0
        observe(0.0, self._x, *self._plant[:5], self._out)
        self._meas[:] = self._out[:9]
        if start_time is None and self.start == "snapshot":
            n_max = int(round(self.start_time_max / self.dt))
            start_time = self.np_random.integers(0, n_max + 1) * self.dt
        if start_time:
            n = int(round(float(start_time) / self.fjm.dt))
            done, diverged, _, _, _ = self._run(n, 0.0, 0.0, 0.0)
            if diverged:
                raise RuntimeError(f"the base controller alone diverged before the start time {start_time} s")
        from agents.signals import SIG_D1, SIG_D2

        self._d_prev[:] = self._s[SIG_D1], self._s[SIG_D2]
        residual_observation(self._meas, self._out[4:9], self._s, self._d_prev, 0.0, self._obs64)
        info = {"time": self._k * self.fjm.dt, "params": self.fjm.true_params}
        return self._obs64.astype(np.float32), info

    def step(self, action):
        a = action_to_float(action)
        res = a * self.residual_scale
        alpha1_res, torque_res = (res, 0.0) if self.residual == "alpha1" else (0.0, res)
        done, diverged, sum_e2, max_e, sum_u2 = self._run(self.action_every, alpha1_res, torque_res, a)
        penalty = self.effort_weight * a * a + self.chatter_weight * (a - self._prev_action) ** 2
        if diverged:
            reward = self.reward_range[0]
            e_rms = float("nan")
        else:
            e_rms = math.sqrt(sum_e2 / done)
            reward = -math.log10(1.0 + e_rms / self.error_floor) - penalty
        self._prev_action = a
        obs = self._obs64.astype(np.float32)
        info = {
            "time": self._k * self.fjm.dt, "e1_rms": e_rms, "e1_max": max_e, "e1": float(self._out[OUT_E1]),
            "torque": float(self._s[1]), "torque_rms": math.sqrt(sum_u2 / max(done, 1)), "residual": res,
            "diverged": diverged,
        }
        if self.render_mode == "human":
            self.render()
        return obs, float(reward), diverged, False, info

    def render(self):
        return self.fjm.render_state(self._x, self._k)

    def close(self) -> None:
        self.fjm.close()
