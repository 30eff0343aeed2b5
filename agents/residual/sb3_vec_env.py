"""SB3VecEnv: a Gymnasium 1.x vector env (native, one compiled call per step) as a stable-baselines3 VecEnv."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv

from fjm_gym._extras import require

_vec_env = require("train", "stable_baselines3.common.vec_env")

__all__ = ["SB3VecEnv"]


def _split_infos(infos: dict[str, Any], num_envs: int) -> list[dict[str, Any]]:
    """Gymnasium's dict of arrays with masks ``"_key"`` as one dict per copy (SB3's layout):
    copy ``i`` gets ``key`` where ``infos["_key"][i]``."""
    entries = []  # (key, one item per copy, the copies that have it or None for all)
    selected: dict[int, list[int] | None] = {}  # by the mask's id: the vector envs give many keys one mask array
    for key, value in infos.items():
        if key.startswith("_") and key[1:] in infos:
            continue
        mask = infos.get("_" + key)
        if mask is None:
            copies = None
        elif id(mask) in selected:
            copies = selected[id(mask)]
        else:
            flags = np.asarray(mask).tolist()
            copies = selected[id(mask)] = None if all(flags) else [i for i, flag in enumerate(flags) if flag]
        if isinstance(value, dict):  # nested infos: split them too
            items = _split_infos(value, num_envs)
        elif isinstance(value, np.ndarray) and value.ndim == 1 and value.dtype != object:
            items = value.tolist()
        else:
            items = value
        entries.append((key, items, copies))
    if all(copies is None for _, _, copies in entries):  # every key for every copy (most steps): one dict per copy at once
        keys = [key for key, _, _ in entries]
        return [dict(zip(keys, row)) for row in zip(*(items for _, items, _ in entries))] if keys else [
            {} for _ in range(num_envs)]
    split: list[dict[str, Any]] = [{} for _ in range(num_envs)]
    for key, items, copies in entries:
        for i in range(num_envs) if copies is None else copies:
            split[i][key] = items[i]
    return split


class SB3VecEnv(_vec_env.VecEnv):
    """A Gymnasium 1.x :class:`gymnasium.vector.VectorEnv` as a stable-baselines3
    :class:`~stable_baselines3.common.vec_env.VecEnv`, so that SB3's algorithms step all copies
    in one call of a native vector env (:class:`fjm_gym.vector_env.FJMVectorEnv`,
    :class:`fjm_agents.residual.residual_vector_env.FJMResidualVectorEnv`, or any vector env with
    next-step autoreset or none) instead of one Python ``step`` per copy (``DummyVecEnv``).

    SB3's conventions are kept as :class:`~stable_baselines3.common.vec_env.DummyVecEnv` keeps
    them, so an algorithm sees what it would see from a ``DummyVecEnv`` of the single envs with
    the same seeds (bit for bit for FJM-v0 and FJMResidual-v0, ``tests/test_residual_vector_env.py``):

    * ``step`` returns ``(obs, rewards, dones, infos)``: ``dones = terminated | truncated``, the
      rewards as float32 (``DummyVecEnv``'s buffer), ``infos`` a list of one dict per copy (the
      vector env's entries of that copy, from Gymnasium's dict of arrays and its masks) with
      ``"TimeLimit.truncated"`` (truncated and not terminated) for every copy.
    * A copy whose episode ended is reset at once, as SB3 expects (Gymnasium's next-step autoreset
      would reset it one step later): its ``obs`` row is the new episode's first observation, its
      info has the last one as ``"terminal_observation"``, and its reset info goes to
      ``reset_infos``. The reset is the vector env's ``reset(options={"reset_mask": dones})``
      without a seed: each copy's RNG continues, as in ``DummyVecEnv``.
    * ``seed(s)`` makes the next ``reset()`` seed copy ``i`` with ``s + i``; ``set_options``
      gives the next ``reset()`` its options (one dict for all copies: per-copy options differing
      from each other raise ``ValueError``).
    * ``get_attr(name)`` returns the vector env's attribute, once per index (its copies share one
      configuration); ``set_attr``, ``env_method`` raise ``NotImplementedError`` (there are no
      separate env objects to reach); ``env_is_wrapped`` is False for every copy (wrap the SB3
      side instead, e.g. :class:`~stable_baselines3.common.vec_env.VecMonitor` for episode
      statistics, :class:`~stable_baselines3.common.vec_env.VecNormalize`).
    * ``get_images`` / ``render`` give the vector env's ``render()``: for the FJM vector envs
      the first copy's frame.

    :param env: a Gymnasium vector env whose ``metadata["autoreset_mode"]`` is
        ``AutoresetMode.NEXT_STEP`` or ``DISABLED`` and whose ``reset`` takes
        ``options={"reset_mask": ...}``.
    """

    def __init__(self, env: VectorEnv) -> None:
        if not isinstance(env, VectorEnv):
            raise TypeError(f"env must be a gymnasium.vector.VectorEnv, got {type(env).__name__}")
        mode = env.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP)
        if mode not in (AutoresetMode.NEXT_STEP, AutoresetMode.DISABLED):
            raise ValueError(f"env's autoreset_mode must be AutoresetMode.NEXT_STEP or DISABLED (SB3VecEnv resets "
                             f"ended copies itself), got {mode!r}")
        self.env = env
        self._actions: np.ndarray | None = None
        super().__init__(env.num_envs, env.single_observation_space, env.single_action_space)

    # -- SB3's VecEnv API ----------------------------------------------------------------------------
    def reset(self) -> np.ndarray:
        seeds = None if all(s is None for s in self._seeds) else list(self._seeds)
        options = self._options[0] if self._options else {}
        if any(o != options for o in self._options):
            raise ValueError("SB3VecEnv passes one options dict to all copies of the vector env; got different "
                             "options per copy")
        obs, infos = self.env.reset(seed=seeds, options=dict(options) or None)
        self.reset_infos = _split_infos(infos, self.num_envs)
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self):
        if self._actions is None:
            raise RuntimeError("step_wait() without a step_async(actions)")
        actions, self._actions = self._actions, None
        obs, rewards, terminated, truncated, infos = self.env.step(actions)
        dones = terminated | truncated
        split = _split_infos(infos, self.num_envs)
        for info, term, trunc in zip(split, terminated.tolist(), truncated.tolist()):
            info["TimeLimit.truncated"] = trunc and not term
        if dones.any():
            ended = np.flatnonzero(dones)
            for i in ended:
                split[i]["terminal_observation"] = obs[i]
            obs, reset_infos = self.env.reset(options={"reset_mask": dones})
            reset_split = _split_infos(reset_infos, self.num_envs)
            for i in ended:
                self.reset_infos[i] = reset_split[i]
        return obs, rewards.astype(np.float32), dones, split

    def close(self) -> None:
        self.env.close()

    def _indices(self, indices: None | int | Iterable[int]) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        if isinstance(indices, (int, np.integer)):
            return [int(indices)]
        return [int(i) for i in indices]

    def get_attr(self, attr_name: str, indices: None | int | Iterable[int] = None) -> list[Any]:
        """The vector env's attribute ``attr_name``, once per index (``AttributeError`` if it has none)."""
        value = getattr(self.env, attr_name)
        return [value for _ in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: None | int | Iterable[int] = None) -> None:
        raise NotImplementedError(f"SB3VecEnv cannot set {attr_name!r} per copy: its copies are one vector env "
                                  f"({type(self.env).__name__}); configure that env instead")

    def env_method(self, method_name: str, *method_args: Any, indices: None | int | Iterable[int] = None,
                   **method_kwargs: Any) -> list[Any]:
        raise NotImplementedError(f"SB3VecEnv cannot call {method_name!r} per copy: its copies are one vector env "
                                  f"({type(self.env).__name__}); call it on SB3VecEnv.env")

    def env_is_wrapped(self, wrapper_class: type, indices: None | int | Iterable[int] = None) -> list[bool]:
        return [False for _ in self._indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [self.env.render()]
