"""Base class of the reference controllers: the stable-baselines3 ``predict`` interface."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from agents.signals import SIG_ACTION, SIGNALS, new_state
from fjm_gym.params import PAPER_PARAMS, FJMParams

__all__ = ["ReferencePolicy"]

OBS_SIZE = 9  # FJM-v0 observation: measured [q, q̇, θ, θ̇] then y_d … y_d⁽⁴⁾


class ReferencePolicy:
    """A classic controller that acts like a stable-baselines3 model.

    ``predict(obs, state=None, episode_start=None, deterministic=True) -> (action, None)`` takes
    one FJM-v0 observation ``(9,)`` or a batch ``(n_envs, 9)`` (as a ``VecEnv`` gives) and keeps
    one controller state per environment; ``episode_start[i]`` (as passed by
    :func:`stable_baselines3.common.evaluation.evaluate_policy`) restarts environment ``i``'s
    controller. Call :meth:`reset` (or pass ``episode_start``) at every new episode.

    The controller runs once per env step (the env's ``dt``), integrates its internal dynamics
    over that period with the torque actually applied, and returns ``float32(u / u_max)``.

    :param env: an FJM env or a wrapper of one: its ``nominal_params``, ``dt`` and ``u_max``
        are read from ``env.unwrapped``.
    :param nominal: nominal model (overrides the env's).
    :param dt: control period in s (overrides the env's).
    :param u_max: torque of the action 1.0 in N·m (overrides the env's).
    """

    kind: str = ""

    def __init__(self, env: Any = None, *, nominal: FJMParams | dict | None = None,
                 dt: float | None = None, u_max: float | None = None) -> None:
        base = env.unwrapped if env is not None else None
        if base is not None and not all(hasattr(base, a) for a in ("nominal_params", "dt", "u_max")):
            raise TypeError(f"env must be an FJM-v0 environment (or a wrapper of one), got {type(base).__name__}")
        self.nominal: FJMParams = (
            FJMParams.coerce(nominal, "nominal") if nominal is not None
            else (base.nominal_params if base is not None else PAPER_PARAMS)
        )
        self.dt = float(dt if dt is not None else (base.dt if base is not None else 1e-4))
        self.u_max = float(u_max if u_max is not None else (base.u_max if base is not None else 2.0e4))
        self._check_positive(dt=self.dt, u_max=self.u_max)
        from agents import controller_kernels  # imported here: it imports every controller module

        self._kernels = controller_kernels
        self.kind_id = controller_kernels.KIND_IDS[self.kind]
        self.constants = np.zeros(0)
        self._state: np.ndarray | None = None

    @staticmethod
    def _check_positive(**values: float) -> None:
        for name, v in values.items():
            if isinstance(v, bool) or not isinstance(v, (int, float, np.number)) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")

    def reset(self) -> None:
        """Forget the internal states; the next ``predict`` starts a new episode."""
        self._state = None

    def new_state(self, n: int = 1) -> np.ndarray:
        """Initial controller states for ``n`` environments (for compiled loops)."""
        return new_state(n)

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, None]:
        obs = np.asarray(observation, dtype=np.float64)
        single = obs.ndim == 1
        if obs.shape[-1:] != (OBS_SIZE,) or obs.ndim > 2:
            raise ValueError(f"observation must have shape (9,) or (n_envs, 9), got {obs.shape}")
        obs = obs.reshape(-1, OBS_SIZE)
        if not np.all(np.isfinite(obs)):
            raise ValueError("observation must be finite")
        n = obs.shape[0]
        if self._state is None or self._state.shape[0] != n:
            self._state = new_state(n)
        if episode_start is not None:
            starts = np.asarray(episode_start, dtype=bool).reshape(-1)
            if starts.shape[0] != n:
                raise ValueError(f"episode_start must have {n} entries, got {starts.shape[0]}")
            if starts.any():
                self._state[starts] = new_state(int(starts.sum()))
        actions = np.empty((n, 1), dtype=np.float32)
        self._kernels.act_batch(self.kind_id, self._state, self.constants, obs, self.u_max, actions)
        return (actions[0] if single else actions), None

    @property
    def signals(self) -> dict[str, float]:
        """The signals of the last control step (first environment), by name (:data:`SIGNALS`)."""
        if self._state is None:
            raise RuntimeError("no control step yet: call predict() first")
        return {name: float(self._state[0, i]) for i, name in enumerate(SIGNALS)}

    @property
    def state(self) -> np.ndarray | None:
        """The controller state vectors ``(n_envs, STATE_SIZE)`` (signals first)."""
        return self._state

    def __repr__(self) -> str:
        gains = getattr(self, "gains", {})
        return f"{type(self).__name__}({', '.join(f'{k}={v}' for k, v in gains.items())})"

    # torque of the last action, for convenience
    @property
    def last_action(self) -> float:
        return float(self._state[0, SIG_ACTION]) if self._state is not None else 0.0
