"""Base class of the reference controllers: the stable-baselines3 ``predict`` interface."""

from __future__ import annotations

import copy
import functools
import math
import warnings
from typing import Any

import numpy as np

from fjm_agents.controllers.records import SIGNALS, copy_records
from fjm_agents.controllers.registry import ControllerSpec, spec_of
from fjm_gym._jit import Kernel, njit, placeholder, specialise
from fjm_gym.params import PAPER_PARAMS, FJMParams, param_differences
from fjm_gym.sensors import check_measure, observation_size

__all__ = ["ReferencePolicy", "ControllerDivergedError", "EnvMismatchWarning", "ENV_CHECKS", "predict_kernel"]

#: Values of a controller's ``env_check`` argument (:meth:`ReferencePolicy.check_env`).
ENV_CHECKS = ("error", "warn", "ignore")

OBS_SIZE = 9  # FJM-v0 observation: measured [q, q̇, θ, θ̇] then y_d … y_d⁽⁴⁾ (encoders: [q, θ, y_d …], 7)


#: The controller's step (:attr:`fjm_agents.controllers.registry.ControllerSpec.step`), given by :func:`predict_kernel`.
controller_step = placeholder("controller_step", "predict_kernel(kind)")


@njit
def act_rows(states, c, obs, u_max, actions):
    """``predict`` of the controller this copy is compiled for (:func:`predict_kernel`) for ``n``
    environments: rows of ``obs`` are FJM-v0 observations, 9 entries (full state) or 7 (encoders:
    ``[q, θ, y_d …]``, given to the controller as ``[q, NaN, θ, NaN]``); ``states`` the controller
    state records ``(n,)``, ``c`` the array of one constants record; ``actions`` (n, 1) float32,
    written. Each step is the controller's own (with its signals and ``sin x[0]``), as the closed
    loops call it."""
    x = np.empty(4)
    constants = c[0]
    for i in range(obs.shape[0]):
        s = states[i]
        if obs.shape[1] == 7:
            x[0], x[1], x[2], x[3] = obs[i, 0], np.nan, obs[i, 1], np.nan
            controller_step(s, constants, x, math.sin(x[0]), obs[i, 2:7], 0.0, 0.0, u_max, True)
        else:
            xi = obs[i, 0:4]
            controller_step(s, constants, xi, math.sin(xi[0]), obs[i, 4:9], 0.0, 0.0, u_max, True)
        actions[i, 0] = np.float32(s.sig.action)


@functools.cache
def predict_kernel(kind: str) -> Kernel:
    """:func:`act_rows` compiled for the controller ``kind`` (a registered name): its ``predict``."""
    return specialise(act_rows, kind, controller_step=spec_of(kind).step)


class ControllerDivergedError(RuntimeError):
    """A reference controller's torque became non-finite from a finite observation."""


class EnvMismatchWarning(UserWarning):
    """A reference controller runs on an env it was not built for (:meth:`ReferencePolicy.check_env`):
    another control period, torque scale or measurement (with ``env_check="warn"``), or a nominal
    model that differs from the env's and was not given explicitly."""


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
    :param measure: what the env measures (:mod:`fjm_gym.sensors`), ``"full"`` or ``"encoders"``
        (overrides the env's ``config.measure``; default ``"full"`` without an env). It sets the
        observation ``predict`` takes: 9 entries, or 7 with encoders.
    :param observer: the output-feedback observer (:mod:`fjm_agents.blocks.observers`) of a controller
        that has one (:attr:`observers`); with ``measure="encoders"`` one is required.
    :param sampling_check: what to do when ``dt`` exceeds the controller's sampling limit
        (:func:`fjm_agents.controllers.sampling.sampling_limit`, 1.25e-4 s for the RBCFC's Section 5 gains):
        ``"warn"`` (default: a :class:`fjm_agents.controllers.sampling.SamplingWarning`), ``"error"``
        (``ValueError``) or ``"ignore"``.
    :param env_check: what to do when the controller meets an env it was not built for
        (:meth:`check_env`: at construction with an env and an override, and in every runner,
        :func:`fjm_agents.runners.closed_loop.simulate`, :func:`fjm_agents.runners.batch.run_batch`,
        FJMResidual-v0 and its vector env): ``"error"`` (default: a ``ValueError`` for another
        ``dt``, ``u_max`` or ``measure``; an :class:`EnvMismatchWarning` for another nominal model
        that was not given explicitly), ``"warn"`` (warnings only: a mismatch studied on purpose)
        or ``"ignore"`` (no check).

    One controller drives one environment per row of the observation batch. To drive several
    separate environments with one controller object, keep one state per environment as
    stable-baselines3's recurrent policies do: ``state = policy.new_state(1)`` and then
    ``action, state = policy.predict(obs, state=state)`` for each (the internal state is then
    not used). Without ``state=`` the internal state continues from the last call, so a batch of
    another size raises ``ValueError`` (call :meth:`reset` first) rather than silently restarting.

    If the controller's torque becomes non-finite from a finite observation (its internal state
    diverged: beyond its sampling limit, or driven out of range by the measurements), ``predict``
    raises :class:`ControllerDivergedError` naming the controller, the signal and the likely
    cause, instead of handing a NaN action to ``env.step``; the compiled loops
    (:func:`fjm_agents.runners.closed_loop.simulate`, :func:`fjm_agents.runners.batch.run_batch`, FJMResidual-v0) end
    that episode as diverged.
    """

    #: The controller's name: its :class:`fjm_agents.controllers.registry.ControllerSpec` says the rest (its
    #: compiled step, its records), so this module imports no controller.
    kind: str = ""
    #: The observers this controller can run on encoder angles (``observer=``); () for none.
    observers: tuple[str, ...] = ()
    #: It reads the measured link angle alone (an output-feedback design): it runs on encoder
    #: angles without an ``observer=``.
    reads_link_angle_only: bool = False

    def __init__(self, env: Any = None, *, nominal: FJMParams | dict | None = None,
                 dt: float | None = None, u_max: float | None = None, measure: str | None = None,
                 observer: str | None = None, sampling_check: str = "warn", env_check: str = "error") -> None:
        base = getattr(env, "unwrapped", env) if env is not None else None
        if base is not None and not all(hasattr(base, a) for a in ("nominal_params", "dt", "u_max")):
            raise TypeError(f"env must be an FJM-v0 environment (or a wrapper of one), got {type(base).__name__}")
        from fjm_agents.controllers.sampling import SAMPLING_CHECKS

        if not isinstance(sampling_check, str) or sampling_check not in SAMPLING_CHECKS:
            raise ValueError(f"sampling_check must be one of {SAMPLING_CHECKS}, got {sampling_check!r}")
        self.sampling_check = sampling_check
        if not isinstance(env_check, str) or env_check not in ENV_CHECKS:
            raise ValueError(f"env_check must be one of {ENV_CHECKS}, got {env_check!r}")
        self.env_check = env_check
        #: Where the nominal model came from: ``"nominal="`` (given), ``"env"`` (the env it was
        #: built from) or ``"default"`` (the paper's, built without an env); :meth:`check_env`
        #: compares it with an env's only when it was not given.
        self.nominal_source = "nominal=" if nominal is not None else ("env" if base is not None else "default")
        self.nominal: FJMParams = (
            FJMParams.coerce(nominal, "nominal") if nominal is not None
            else (base.nominal_params if base is not None else PAPER_PARAMS)
        )
        dt = dt if dt is not None else (base.dt if base is not None else 1e-4)
        u_max = u_max if u_max is not None else (base.u_max if base is not None else 2.0e4)
        self._check_positive(dt=dt, u_max=u_max)
        self.dt = float(dt)
        self.u_max = float(u_max)
        self._check_observer(base, measure, observer)
        #: The controller's constants, an array of one record of its constants dtype
        #: (``self.spec.records.constants``; each controller fills it, e.g. ``constants["k1"]``).
        self.constants: np.ndarray = self.spec.records.new_constants()
        self._state: np.ndarray | None = None
        if base is not None:  # an override of dt, u_max or measure that does not fit this env
            self.check_env(base, true_plant=False, stacklevel=4)  # the caller of RBCFC(env, ...)

    def __copy__(self) -> ReferencePolicy:
        """An independent controller in the same state, as :func:`copy.deepcopy` makes: a shallow
        copy would share the state array that ``predict`` advances."""
        return copy.deepcopy(self)

    def _check_sampling(self) -> None:
        """Called by each controller once its constants are built (see ``sampling_check``)."""
        from fjm_agents.controllers.sampling import check_sampling

        check_sampling(self, self.sampling_check, stacklevel=5)  # the caller of RBCFC(...)

    def _check_observer(self, base: Any, measure: str | None, observer: str | None) -> None:
        """Set ``measure``, ``observer`` and the observation size; refuse a full-state controller
        on encoder angles, naming the options."""
        name = type(self).__name__
        if measure is None:
            measure = getattr(getattr(base, "config", None), "measure", "full")
        self.measure = check_measure(measure)
        if observer is not None and (not isinstance(observer, str) or observer not in self.observers):
            raise ValueError(f"observer must be None or one of {self.observers} for {name}, got {observer!r}"
                             if self.observers else
                             f"{name} has no observer (observer must be None, got {observer!r}); RBCFC(env, "
                             f"observer='eso' or 'kalman') is the output-feedback controller")
        if self.measure == "encoders" and observer is None and not self.reads_link_angle_only:
            raise ValueError(self._needs_full_state())
        self.observer = observer
        self.observation_size = observation_size(self.measure)

    def _needs_full_state(self) -> str:
        """Why a full-state controller cannot run on encoder angles, and what to use instead."""
        name = type(self).__name__
        fix = (f"pass observer= one of {self.observers}" if self.observers else
               f"{name} has no observer: use RBCFC(env, observer='eso' or 'kalman'), or measure='full'")
        return f"{name} needs q̇ and θ̇, but measure='encoders' measures only the link and motor angles: {fix}"

    def _measure_mismatch(self, measure: str, of: str = "the env measures {}") -> str:
        """The mismatch of this controller's ``measure`` with an env's (or an observation's, ``of``) ``measure``."""
        name = type(self).__name__
        what = (f"{name} was built for measure={self.measure!r} ({self.observation_size} observation entries), but "
                f"{of.format(repr(measure))} ({observation_size(measure)} entries)")
        if self.observer is None and not self.reads_link_angle_only:
            return f"{what}: {self._needs_full_state()}"
        how = f"{name}(env, observer={self.observer!r})" if self.observer is not None else f"{name}(env)"
        return f"{what}: build it from this env ({how} runs on the angles of either measurement)"

    # -- the controller against the env it runs on ---------------------------------------------------
    def _loop_mismatches(self, base: Any) -> list[str]:
        """What of the loop this controller was built for differs in env ``base``: the control period,
        the torque of the action 1.0 and the measurement (each naming both values)."""
        name = type(self).__name__
        found = []
        if not math.isclose(self.dt, base.dt, rel_tol=1e-9):
            found.append(f"{name} was built for dt={self.dt:g} s, but the env's control period is dt={base.dt:g} s: "
                         f"its discrete-time parts (command filters, observers, its sampling check) are for its own "
                         f"period, so its model of the loop is wrong")
        if not math.isclose(self.u_max, base.u_max, rel_tol=1e-9):
            found.append(f"{name} was built for u_max={self.u_max:g} N·m, but the env's action 1.0 is "
                         f"u_max={base.u_max:g} N·m: every torque it commands would be applied "
                         f"×{base.u_max / self.u_max:.4g}, while it limits to and computes with its own u_max")
        measure = getattr(getattr(base, "config", None), "measure", "full")
        if measure != self.measure:
            found.append(self._measure_mismatch(measure))
        return found

    def _nominal_mismatch(self, base: Any) -> list[str]:
        """The nominal model's difference from env ``base``'s, when it was not given explicitly."""
        env_nominal = getattr(base, "nominal_params", None)
        if self.nominal_source == "nominal=" or env_nominal is None or env_nominal == self.nominal:
            return []
        name = type(self).__name__
        source = ("the one of the env it was built from" if self.nominal_source == "env"
                  else "the paper's: it was built without an env")
        return [f"{name}'s nominal model ({source}) differs from the env's nominal_params: "
                f"{param_differences(self.nominal, env_nominal, 'controller', 'env')}. It controls this env as if "
                f"its plant were that model: build it from this env, or pass nominal= to run a model mismatch on "
                f"purpose (an explicit nominal= is not checked)"]

    def check_env(self, env: Any, *, true_plant: bool = True, stacklevel: int = 1) -> None:
        """Check that this controller was built for ``env`` (an FJM-v0 env or a wrapper of one);
        every runner calls it, and a Python loop of ``env.step(policy.predict(obs))`` can.

        What is compared, and why each is refused or only warned of (with ``env_check="error"``,
        the default):

        * ``dt`` (refused): the controller's discrete-time parts (command filters, compensation,
          RESOs, observers) are exact for its own period and its sampling check was made for it;
          on another period its model of the loop is wrong (an RBCFC built for 1e-4 s on a 5e-5 s
          env has 5× the RMS error; on 1.3e-4 s it diverges).
        * ``u_max`` (refused): the controller returns ``u/u_max`` with its own ``u_max``, the env
          applies ``action·u_max`` with its own: every torque is scaled by their ratio, while the
          controller limits to, and feeds its observers with, its own.
        * ``measure`` (refused): a full-state controller on encoder angles has no velocities (its
          torque is not finite at the first step), a controller built for encoders reads an
          observation of another layout; :meth:`predict` refuses the same pairing.
        * the nominal model (warned of, :class:`EnvMismatchWarning`): compared with the env's
          ``nominal_params`` only when the controller was not given ``nominal=``, i.e. when it
          took its model from an env or the paper's default. A controller with a model other than
          the plant's is a legitimate robustness study, but only when asked for: ``nominal=``
          asks for it (and is not checked), as does an env whose ``nominal_params`` differ from its
          ``params`` (then the controller built from it has that nominal model, and the env's
          true plant is checked instead, below).
        * ``true_plant`` (warned of, :class:`fjm_agents.controllers.sampling.ModelMismatchWarning`, when the
          loop fits): the controller's sampled closed loop with the env's *true* plant of the
          current episode, linearised at the origin (:func:`fjm_agents.controllers.sampling.true_plant_radius`),
          is unstable: that episode is expected to diverge (the model mismatch asked for is beyond
          what the gains tolerate), which a run's ``diverged`` alone does not tell apart from a
          numerical fault. :func:`fjm_agents.runners.closed_loop.simulate` checks it after its reset,
          before the run; :func:`fjm_agents.runners.batch.run_batch` after the batch, for the episodes
          that diverged (one warning for all); FJMResidual-v0 at its first reset that fails it.

        With ``env_check="warn"`` every mismatch is an :class:`EnvMismatchWarning` (the run goes
        ahead: for studying the mismatch on purpose), with ``"ignore"`` nothing is checked.

        :param env: the env (FJM-v0, a wrapper of one, or an object with its ``dt``, ``u_max``,
            ``nominal_params``, ``config.measure`` and ``true_params``).
        :param true_plant: also check the env's current true plant (after its reset).
        :param stacklevel: the warnings' stack level, counted from the caller of this method.
        :raises ValueError: another ``dt``, ``u_max`` or ``measure``, naming each with both values.
        """
        if self.env_check == "ignore":
            return
        base = getattr(env, "unwrapped", env)
        loop = self._loop_mismatches(base)
        if loop and self.env_check == "error":
            raise ValueError("; ".join(loop) + f". Build the controller from this env ({type(self).__name__}(env)), "
                                               f"or pass env_check='warn' to run it anyway")
        for message in (loop if self.env_check == "warn" else []) + self._nominal_mismatch(base):
            warnings.warn(message, EnvMismatchWarning, stacklevel=stacklevel + 1)
        if true_plant and not loop:
            self.check_true_plant(base, stacklevel=stacklevel + 1)

    def check_true_plant(self, env: Any, *, stacklevel: int = 1) -> bool:
        """The ``true_plant`` part of :meth:`check_env` alone (for a runner that checks the rest
        before the env's reset draws its true plant): a
        :class:`fjm_agents.controllers.sampling.ModelMismatchWarning` if this controller's sampled closed loop
        with ``env``'s current true plant is unstable at the origin. Nothing with
        ``env_check="ignore"``, with the true plant equal to the nominal model (the sampling check
        covers that) or with another ``dt``, ``u_max`` or ``measure``. Returns whether it warned."""
        base = getattr(env, "unwrapped", env)
        params = getattr(base, "true_params", None)
        if self.env_check == "ignore" or params is None or params == self.nominal or self._loop_mismatches(base):
            return False
        from fjm_agents.controllers.sampling import check_true_plant

        return check_true_plant(self, params, stacklevel=stacklevel + 1) >= 1.0

    @staticmethod
    def _check_positive(**values: float) -> None:
        for name, v in values.items():
            ok = not isinstance(v, bool) and isinstance(v, (int, float, np.integer, np.floating))
            try:
                ok = ok and math.isfinite(v) and v > 0
            except OverflowError:  # an int beyond float64
                ok = False
            if not ok:
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")

    def reset(self) -> None:
        """Forget the internal states; the next ``predict`` starts a new episode."""
        self._state = None

    @classmethod
    def batch_kernel(cls) -> Kernel:
        """Its compiled ``predict`` of a batch (:func:`predict_kernel`):
        ``kernel(states, constants, obs, u_max, actions)``."""
        return predict_kernel(cls.kind)

    @property
    def spec(self) -> ControllerSpec:
        """What the package knows of this controller (:class:`fjm_agents.controllers.registry.ControllerSpec`)."""
        return spec_of(self.kind)

    def new_state(self, n: int = 1) -> np.ndarray:
        """Initial controller states for ``n`` environments (for compiled loops): records of its
        state dtype (``self.spec.records.state``), shape ``(n,)``."""
        return self.spec.records.new_state(n)

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        """The action for ``observation`` ((9,) or (n_envs, 9); with encoders 7), stable-baselines3's signature.

        :param state: None (use and advance the controller's internal state; returns ``None``
            as the state, like a non-recurrent SB3 policy) or a record array ``(n_envs,)`` of
            its state dtype from :meth:`new_state` or a previous call
            (advanced and returned, like a recurrent SB3 policy's; the internal state is not touched).
        :param episode_start: bools, one per environment: restart those rows' controllers.
        :raises ValueError: bad shapes or non-finite observations, a ``state`` that is not such a
            record array; without ``state``, a batch size other than the one the internal state was
            started with.
        :raises TypeError: an observation that is not an array of real numbers.
        :raises ControllerDivergedError: the controller's torque became non-finite.
        """
        raw = observation if isinstance(observation, np.ndarray) else np.asarray(observation)
        if raw.dtype.kind not in "fiu":
            raise TypeError(f"observation must be an array of real numbers, got dtype {raw.dtype}")
        obs = raw.astype(np.float64, copy=False)
        single = obs.ndim == 1
        m = self.observation_size
        if obs.shape[-1:] != (m,) or obs.ndim > 2:
            other = "encoders" if self.measure == "full" else "full"  # an observation of the other layout: say so
            why = (f": {self._measure_mismatch(other, 'this observation is one of measure={}')}"
                   if obs.ndim <= 2 and obs.shape[-1:] == (observation_size(other),) else "")
            raise ValueError(f"observation must have shape ({m},) or (n_envs, {m}) (measure={self.measure!r}), "
                             f"got {obs.shape}{why}")
        obs = np.ascontiguousarray(obs.reshape(-1, m))
        if not np.all(np.isfinite(obs)):
            raise ValueError("observation must be finite")
        n = obs.shape[0]
        if state is not None:
            shape = np.shape(state)  # () for one record (n = 1)
            dtype = self.spec.records.state
            if getattr(state, "dtype", None) != dtype or not (shape == (n,) or (n == 1 and shape == ())):
                raise ValueError(f"state must have shape ({n}, ) and {type(self).__name__}'s state dtype (from "
                                 f"new_state({n}) or a previous predict), got shape {np.shape(state)} and dtype "
                                 f"{getattr(state, 'dtype', type(state).__name__)}")
            states = copy_records(np.asarray(state).reshape(n))  # a copy: the caller's array stays as it was
        else:
            if self._state is not None and self._state.shape[0] != n:
                raise ValueError(
                    f"this {type(self).__name__} is running {self._state.shape[0]} environment(s), got a batch of {n}: "
                    f"call reset() first, or keep one state per environment with state=")
            if self._state is None:
                self._state = self.new_state(n)
            states = self._state
        if episode_start is not None:
            starts = np.asarray(episode_start, dtype=bool).reshape(-1)
            if starts.shape[0] != n:
                raise ValueError(f"episode_start must have {n} entries, got {starts.shape[0]}")
            if starts.any():
                states[starts] = self.new_state(int(starts.sum()))
        actions = np.empty((n, 1), dtype=np.float32)
        predict_kernel(self.kind)(states, self.constants, obs, self.u_max, actions)
        if not np.all(np.isfinite(actions)):
            self._raise_diverged(int(np.flatnonzero(~np.isfinite(actions[:, 0]))[0]), states)
        action = actions[0] if single else actions
        return action, (None if state is None else states)

    def _raise_diverged(self, row: int, states: np.ndarray) -> None:
        """Raise :class:`ControllerDivergedError` for environment ``row``, naming what diverged."""
        bad = [name for name in SIGNALS if not math.isfinite(states[row]["sig"][name])]
        from fjm_agents.controllers.sampling import sampled_spectral_radius, sampling_limit

        if sampled_spectral_radius(self) >= 1.0:
            cause = (f"its control period dt={self.dt:g} s exceeds its sampling limit "
                     f"{sampling_limit(self):.4g} s (fjm_agents.controllers.sampling)")
        else:
            cause = ("dt is within its sampling limit, so the measurements drove its internal state out of range "
                     "(too much measurement noise, or a state far outside what the gains can handle)")
        raise ControllerDivergedError(
            f"{type(self).__name__} produced a non-finite torque from a finite observation (environment {row}; "
            f"non-finite signals: {', '.join(bad) or 'none'}): its closed loop diverged because {cause}. "
            f"Call reset() (or pass episode_start) before using it again.")

    @property
    def signals(self) -> dict[str, float]:
        """The signals of the last control step (first environment), by name (:data:`SIGNALS`)."""
        if self._state is None:
            raise RuntimeError("no control step yet: call predict() first")
        sig = self._state[0]["sig"]
        return {name: float(sig[name]) for name in SIGNALS}

    @property
    def state(self) -> np.ndarray | None:
        """The controller states, records ``(n_envs,)`` of its state dtype
        (``state["sig"]`` the signals)."""
        return self._state

    def __repr__(self) -> str:
        gains = getattr(self, "gains", {})
        return f"{type(self).__name__}({', '.join(f'{k}={v}' for k, v in gains.items())})"

    # torque of the last action, for convenience
    @property
    def last_action(self) -> float:
        return float(self._state[0]["sig"]["action"]) if self._state is not None else 0.0
