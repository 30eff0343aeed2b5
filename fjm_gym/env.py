"""FJM-v0: the disturbed single-link flexible-joint manipulator as a Gymnasium environment."""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping
from typing import Any, NamedTuple

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from fjm_gym.actuator import new_actuator
from fjm_gym.disturbances import compile_disturbance, draw_random_disturbance, is_random_disturbance
from fjm_gym.dynamics import w2_inertia
from fjm_gym.params import FJMParams
from fjm_gym.records import RESET_DRAW
from fjm_gym.references import compile_reference, draw_random_reference, is_random_reference, reference_bound
from fjm_gym.scenarios import FJMConfig, make_config
from fjm_gym.sensors import new_sensor, observation_size
from fjm_gym.references import evaluate_reference
from fjm_gym.step_kernel import (
    NOISE_BLOCK, STEP_BAD_ACTION, STEP_DIVERGED, STEP_NEED_NOISE, episode_buffer_size, new_episode, packed_observe,
    packed_reset, packed_step,
)

__all__ = ["EpisodeDraw", "EpisodeTables", "FJMEnv", "REFERENCE_BOUND", "action_to_float", "actions_to_array",
           "check_seed"]

#: Observation bounds of ``y_d, ẏ_d, ÿ_d, y_d⁽³⁾, y_d⁽⁴⁾``; a reference exceeding them is refused.
REFERENCE_BOUND = np.array([1e2, 1e3, 1e4, 1e5, 1e6])
_NOISE_BLOCK = NOISE_BLOCK  # noise samples are drawn from the env's RNG this many steps at a time
_F32, _F64 = np.dtype(np.float32), np.dtype(np.float64)  # action dtypes the compiled step reads directly


def _real_array(value: Any, name: str, shape_hint: str) -> np.ndarray:
    """``value`` as a float64 array, or ``TypeError`` (not real numbers) / ``ValueError``
    (too large for float64) naming ``name``. Accepts numpy arrays, numbers, nested sequences and
    anything with ``__array__`` of a real dtype (e.g. a CPU torch tensor); refuses bools,
    strings, bytes, complex numbers, None and other objects, which numpy would convert."""
    what = f"{name} must be a real number or an array {shape_hint} of real numbers"
    if value is None or isinstance(value, (str, bytes, bool, np.bool_, complex, np.complexfloating)):
        raise TypeError(f"{what}, got {value!r}")
    try:
        raw = value if isinstance(value, np.ndarray) else np.asarray(value)
    except OverflowError:
        raise ValueError(f"{name} must be finite, in [-1, 1] (it is clipped to it); got {value!r}") from None
    except Exception as exc:  # e.g. a ragged list, a tensor that requires grad
        raise TypeError(f"{what}, got {value!r} ({exc})") from None
    kind = raw.dtype.kind
    if kind == "O":  # Python objects: accept only real numbers (ints may exceed float64)
        flat = raw.ravel().tolist()
        if any(v is None or isinstance(v, (str, bytes, bool, np.bool_, complex, np.complexfloating))
               or not isinstance(v, (int, float, np.integer, np.floating)) for v in flat):
            raise TypeError(f"{what}, got {value!r}")
        try:
            return raw.astype(np.float64)
        except OverflowError:
            raise ValueError(f"{name} must be finite, in [-1, 1] (it is clipped to it); got {value!r}") from None
    if kind not in "fiu":
        raise TypeError(f"{what}, got {value!r} (dtype {raw.dtype})")
    return raw.astype(np.float64, copy=False)


def check_seed(seed: Any, name: str = "seed") -> int | None:
    """A reset's ``seed`` as Gymnasium takes it: None or an int >= 0 (a NumPy integer is taken
    as the same int); ``TypeError`` for anything else (a bool, a float, a string, bytes, a
    container), ``ValueError`` for a negative int, naming ``name``. Gymnasium's own check
    (:func:`gymnasium.utils.seeding.np_random`) takes ``True`` as the seed 1 and raises its own
    ``gymnasium.error.Error`` otherwise; every reset of the package's envs checks here first."""
    if seed is None:
        return None
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)):
        raise TypeError(f"{name} must be None or an int >= 0, got {seed!r} ({type(seed).__name__})")
    if seed < 0:
        raise ValueError(f"{name} must be None or an int >= 0, got {seed!r}")
    return int(seed)


def action_to_float(action: Any) -> float:
    """Validate one normalised action and return it as a float in [-1, 1] (clipped).

    :param action: a real number or an array of one real number (shape (1,) or any shape of
        size 1), e.g. ``action_space.sample()``; also a CPU tensor or anything with
        ``__array__`` of a real dtype.
    :raises TypeError: if it is not a real number (a bool, a string, None, a complex number, an
        object).
    :raises ValueError: if it has more than one element, is NaN or infinite, or is too large
        for a float64 (e.g. ``10**400``).
    """
    if action.__class__ is np.ndarray and action.shape == (1,) and action.dtype.kind in "fiu":
        a = float(action[0])
    else:
        arr = _real_array(action, "action", "of shape (1,)")
        if arr.size != 1:
            raise ValueError(f"action must have shape (1,) (one normalised torque), got shape {arr.shape}")
        a = float(arr.reshape(()))
    if not math.isfinite(a):
        raise ValueError(f"action must be finite, in [-1, 1]; got {a}")
    return -1.0 if a < -1.0 else (1.0 if a > 1.0 else a)


def actions_to_array(actions: Any, num_envs: int) -> np.ndarray:
    """Validate the actions of ``num_envs`` copies (shape ``(num_envs, 1)`` or ``(num_envs,)``)
    and return them as a float64 array of shape ``(num_envs,)``, by the rules of
    :func:`action_to_float` (the vector env's counterpart; NaN and infinity are checked by the
    step kernel, only for the copies stepped)."""
    if actions.__class__ is np.ndarray and actions.dtype.kind in "f":
        a = actions.astype(np.float64, copy=False)
    else:
        a = _real_array(actions, "actions", f"of shape ({num_envs}, 1)")
    if a.shape != (num_envs,):
        if a.shape != (num_envs, 1):
            raise ValueError(f"actions must have shape ({num_envs}, 1) or ({num_envs},), got {a.shape}")
        a = a.reshape(num_envs)
    return np.ascontiguousarray(a)


class EpisodeTables(NamedTuple):
    """One episode's disturbance and reference: the specs (a random family's drawn member) and
    their compiled tables (:func:`fjm_gym.disturbances.compile_disturbance`,
    :func:`fjm_gym.references.compile_reference`)."""

    disturbance: Any
    dist_terms: np.ndarray
    dist_scale: float
    reference: Any
    ref_terms: np.ndarray


class EpisodeDraw:
    """How a reset of FJM-v0 draws its episode from the env's RNG: the one draw of
    :meth:`FJMEnv.reset` and of every reset of :class:`fjm_gym.vector_env.FJMVectorEnv`.

    The RNG's stream, in this order: the uniform numbers of the load-mass ratio and of the five
    parameter factors (``n_before`` of them, as the configuration randomises), the random
    disturbance and reference families (drawn as specs in Python and compiled into tables), the
    four uniform numbers of ``x(0)``, then the first block of measurement noise when noise is on
    (:meth:`draw_noise`, after the initial state was checked). :meth:`draw` makes the Python part;
    the compiled :func:`fjm_gym.step_kernel.draw_episode` turns the uniform numbers into the
    parameters and ``x(0)`` with the record :attr:`record`. A change of the draw (a new randomised
    field) is made there, in these two and the record, for both envs at once.

    :param config: the env's configuration.
    """

    def __init__(self, config: FJMConfig) -> None:
        self.config = config
        random_mass = config.load_mass_ratio is not None
        spread = float(config.param_spread)
        #: uniform numbers drawn before the disturbance and reference, and those of one reset
        self.n_before = int(random_mass) + (5 if spread > 0 else 0)
        self.n_draws = self.n_before + 4
        self.random_params = random_mass or spread > 0
        self.random_disturbance = is_random_disturbance(config.disturbance)
        self.random_reference = is_random_reference(config.reference)
        #: a table is drawn by Python code at each reset (else the numbers of consecutive resets
        #: are consecutive in the stream, and the vector env draws them ahead)
        self.random_tables = self.random_disturbance or self.random_reference
        #: the draw's constants (:data:`fjm_gym.records.RESET_DRAW`, an array of one record)
        self.record = np.zeros(1, RESET_DRAW)
        r = self.record
        r["n_before"], r["n_draws"], r["random_mass"] = self.n_before, self.n_draws, random_mass
        if random_mass:
            r["ratio_lo"], r["ratio_hi"] = config.load_mass_ratio
        r["param_spread"] = spread
        r["w2_in_is_j"] = config.d2_reading == "physical"
        r["base_p"] = config.params.as_array()  # the true plant before the randomisation
        #: the tables before any reset (a random family's member drawn with the seed 0)
        self.first: EpisodeTables = self._tables(None, None)

    def _tables(self, rng: np.random.Generator | None, first: EpisodeTables | None) -> EpisodeTables:
        """The episode's tables: the random families drawn from ``rng`` (None: each from a new
        RNG of seed 0), the others those of ``first`` (None: compiled from the configuration)."""
        cfg = self.config
        if first is None or self.random_disturbance:
            dist = cfg.disturbance
            if self.random_disturbance:
                dist = draw_random_disturbance(dist, rng if rng is not None else np.random.default_rng(0))
            dist_terms, dist_scale = compile_disturbance(dist)
        else:
            dist, dist_terms, dist_scale = first.disturbance, first.dist_terms, first.dist_scale
        if first is None or self.random_reference:
            ref = cfg.reference
            if self.random_reference:
                ref = draw_random_reference(ref, rng if rng is not None else np.random.default_rng(0))
            ref_terms = compile_reference(ref)
            bound = reference_bound(ref_terms)
            if np.any(bound > REFERENCE_BOUND):
                raise ValueError(
                    f"reference {ref!r} has derivative bounds {bound.tolist()}, beyond the observation bounds "
                    f"{REFERENCE_BOUND.tolist()}; use smaller amplitudes or frequencies"
                )
        else:
            ref, ref_terms = first.reference, first.ref_terms
        return EpisodeTables(dist, dist_terms, dist_scale, ref, ref_terms)

    def draw(self, rng: np.random.Generator, numbers: np.ndarray) -> EpisodeTables | None:
        """Draw the part of a reset made in Python from ``rng``: the reset's uniform numbers into
        ``numbers`` (float64, length :attr:`n_draws`; what :func:`fjm_gym.step_kernel.draw_episode`
        reads) and, when the disturbance or reference is random, this episode's tables (else None:
        those of :attr:`first`).

        :param rng: the env's (or the copy's) RNG, advanced.
        :param numbers: a contiguous float64 array of :attr:`n_draws` entries, overwritten.
        """
        if not self.random_tables:
            rng.random(out=numbers)
            return None
        n = self.n_before
        if n:
            rng.random(out=numbers[:n])
        tables = self._tables(rng, self.first)
        rng.random(out=numbers[n:])
        return tables

    def draw_ahead(self, rng: np.random.Generator, out: np.ndarray) -> None:
        """The uniform numbers of as many consecutive resets as fill ``out`` (contiguous float64),
        in one call: what :meth:`draw` draws reset after reset when the disturbance and reference
        are not random (then a reset draws nothing else and the numbers of one follow those of
        the last in the stream). The vector env draws them so when noise is off too."""
        if self.random_tables:
            raise ValueError("a random disturbance or reference is drawn between a reset's numbers; use draw()")
        rng.random(out=out)

    @staticmethod
    def draw_noise(rng: np.random.Generator, out: np.ndarray) -> None:
        """The next block of measurement noise from ``rng``: standard-normal numbers filling
        ``out`` (contiguous float64, ``NOISE_BLOCK`` rows of four) row by row."""
        rng.standard_normal(out=out)


class FJMEnv(gym.Env):
    r"""
    ## Description

    A single-link flexible-joint manipulator (Pan et al., *Appl. Sci.* 2022, 12, 8511, eq. (1)):
    a rigid link on an elastic joint driven by a motor,

    ``I q̈ + K (q − θ) + M g L sin q = w1``,   ``J θ̈ − K (q − θ) = u + w2``,

    with a mismatched disturbance ``w1`` on the link and a matched one ``w2`` on the motor.
    The goal is to make the link angle ``y = q`` track a reference ``y_d(t)``. The plant is
    integrated over each control period ``dt`` (default 1e-4 s, 10 kHz: the paper's gains need it,
    reading note 14) by fixed-step 4th-order Runge–Kutta (``substeps`` per period) with the torque
    held. The model, the integrator and the disturbances are compiled kernels
    (:mod:`fjm_gym.dynamics`) shared with the controllers' compiled loops and the tests; one
    ``step`` is a single compiled call (:func:`fjm_gym.step_kernel.packed_step`), so
    :func:`fjm_agents.runners.closed_loop.simulate` reproduces a Python ``step`` loop bit for bit.

    Physical constants (Section 5): ``M = 0.25 kg``, ``g = 9.8 m/s²``, ``L = 0.45 m``,
    ``K = 5 N·m/rad``, ``I = 0.05 kg·m²``, ``J = 0.0005 kg·m²``.

    ## Action Space

    ``Box(-1, 1, (1,), float32)``: the motor torque ``u = action · u_max`` (N·m). Actions
    outside [-1, 1] are clipped. Any real number or array of one (shape ``(1,)`` or any shape
    of size 1) is accepted (also a CPU tensor); NaN, infinite, beyond float64 (``10**400``) or
    several values raise ``ValueError``, anything that is not a real number (a bool, a string,
    None, a complex number) ``TypeError``; the vector env applies the same rules. ``u_max`` is
    2e4 N·m by default, large enough that the paper's controllers, which ask for torques of
    order 10³ N·m in the first milliseconds, are never clipped (reading note 15); the
    ``saturation`` scenario sets 5 N·m. With ``torque_rate_limit`` (N·m/s) and/or ``torque_lag``
    (s) the motor's torque follows ``action · u_max`` through a slew-rate limit and a first-order
    lag instead (:mod:`fjm_gym.actuator`, off by default; at rest at each reset), and the plant
    receives the torque's exact mean over the period; the ``hardware`` scenario sets both.

    ## Observation Space

    ``Box(float64, (9,))`` with finite bounds:

    | index | observation | unit | bound |
    |---|---|---|---|
    | 0 | measured link angle q | rad | ``state_bound[0]`` (100) |
    | 1 | measured link speed q̇ | rad/s | ``state_bound[1]`` (1e4) |
    | 2 | measured motor angle θ | rad | ``state_bound[2]`` (100) |
    | 3 | measured motor speed θ̇ | rad/s | ``state_bound[3]`` (1e5) |
    | 4–8 | ``y_d, ẏ_d, ÿ_d, y_d⁽³⁾, y_d⁽⁴⁾`` | rad, rad/sᵏ | 1e2, 1e3, 1e4, 1e5, 1e6 |

    With ``measure="encoders"`` (the ``hardware`` scenario) only the two angles are measured and
    the observation is ``Box(float64, (7,))``:

    | index | observation | unit | bound |
    |---|---|---|---|
    | 0 | measured link angle q (link encoder) | rad | ``state_bound[0]`` (100) |
    | 1 | measured motor angle θ (motor encoder) | rad | ``state_bound[2]`` (100) |
    | 2–6 | ``y_d, ẏ_d, ÿ_d, y_d⁽³⁾, y_d⁽⁴⁾`` | rad, rad/sᵏ | 1e2, 1e3, 1e4, 1e5, 1e6 |

    Measurements are the true state plus Gaussian noise of standard deviation ``noise_std``
    (per state; 0 by default, 0.1 in ``paper-noise``; with encoders only the angles' entries
    are used) drawn from the env's seeded RNG; an encoder of ``link_encoder_counts`` /
    ``motor_encoder_counts`` counts per revolution ``N`` then reports the nearest count,
    ``round(angle·N/2π)·2π/N`` (off by default; 17 and 13 bits in ``hardware``); the result is
    clipped to the bounds (:mod:`fjm_gym.sensors`). The reference entries are exact. A reference
    whose derivative bounds exceed those of the table is refused at construction. The paper's
    controllers need the full state; on encoders use ``RBCFC(env, observer="eso"|"kalman")``.

    ## Rewards

    ``r = −min(e1², π²) − effort_weight · (u/u_max)²`` with ``e1 = q − y_d`` (true, noise-free)
    after the step; ``r ∈ [−π² − effort_weight, 0]``. ``effort_weight`` is 0 by default.

    ## Starting State

    ``x(0) = x0 = [0.5, 0, 0, 0]`` (Section 5) plus, per reset, a uniform perturbation of
    half-width ``x0_spread`` (0 by default) drawn from the env's RNG.
    ``reset(options={"x0": [...]})`` sets the initial state of that episode and
    ``options={"x0_spread": ...}`` (a number or four) its perturbation; other options raise
    ``ValueError``. Scenarios that randomise draw the true parameters, the disturbance and the
    reference at every reset, in that order, then ``x(0)``.

    ## Episode End

    Terminated when the true state leaves ``state_bound`` (``|x_i| > state_bound[i]``) or becomes
    non-finite: that step returns ``terminated=True``, ``info["diverged"] = True``, the reward's
    lower bound ``−π² − effort_weight``, and an observation and ``info`` of the last finite state
    (time does not advance). Truncated by the registered time limit: 100 000 steps (10 s) for
    ``FJM-v0`` (``gym.make(..., max_episode_steps=n)`` changes it).

    ## Info

    ``time`` (s, ``k·dt`` after ``k`` steps), ``state`` (true ``[q, q̇, θ, θ̇]``, a new array),
    ``reference`` (``y_d … y_d⁽⁴⁾``), ``torque`` (N·m applied during the step, ``action·u_max``
    after clipping; with a slew limit or lag the mean torque the plant received over the step), ``d1`` and ``d2`` (the true lumped disturbances ``w1/I`` and ``w2/I`` or
    ``w2/J`` of eq. (3), rad/s², at the new state and time), ``diverged``. ``reset`` returns the
    same keys (torque 0) plus ``params`` (this episode's true :class:`FJMParams`).

    ## Arguments

    ``gym.make("FJM-v0", scenario="paper", render_mode=None, **overrides)``. ``scenario``
    (:data:`fjm_gym.scenarios.SCENARIOS`):

    * ``paper`` (default): Section 5.2, eq. (51) disturbances, printed ``d2 = w2/I``, no noise;
    * ``paper-noise``: Section 5.1, the same plus noise of standard deviation 0.1 on all states;
    * ``load-mass``: the true link mass and inertia scaled by one ratio drawn per reset
      (``load_mass_ratio``), the nominal model the paper's;
    * ``saturation``: ``u_max = 5`` N·m, a realistic motor;
    * ``randomized``: true parameters (``param_spread``, ``load_mass_ratio``), a random
      disturbance family, a random multi-sine reference and ``q(0)``, drawn per reset.

    Every field of :class:`fjm_gym.scenarios.FJMConfig` can be overridden by keyword (``params``,
    ``nominal_params``, ``disturbance``, ``d2_reading``, ``reference``, ``noise_std``, ``dt``,
    ``substeps``, ``x0``, ``x0_spread``, ``u_max``, ``effort_weight``, ``load_mass_ratio``,
    ``param_spread``, ``state_bound``); an unknown keyword, scenario or spec key, or a value out
    of range (``substeps`` ≤ 10 000, an RK4 step ``dt/substeps`` that does not resolve the true
    plant's fastest mode, :data:`fjm_gym.scenarios.MAX_STEP_OMEGA`, at most 1000 terms in a spec)
    raises ``ValueError``, a value of
    the wrong type (a bool or a string for a number) ``TypeError``, naming the argument. ``render_mode`` is ``"rgb_array"`` (400×400×3 uint8 frames: the link red, the
    reference green, the motor disc with a mark at θ) or ``"human"``; pygame (the ``render``
    extra) is imported only when rendering. Frames follow simulated time: a ``"human"`` window
    shows one frame per ``1/render_fps`` s of simulated time and keeps pace with the wall clock
    (a 10 s episode plays in 10 s, not one frame per 0.1 ms step); ``render()`` in ``"rgb_array"``
    mode returns the current frame at any step, and :class:`fjm_gym.wrappers.SimTimeRecordVideo`
    records a video with one frame per ``1/render_fps`` s (``floor(T·fps) + 1`` frames, ``T`` s of
    video, for an episode of ``T`` s).

    ## Copies

    ``copy.deepcopy``, ``copy.copy``, ``pickle`` and ``cloudpickle`` of the env give an independent
    env in the same state (plant, time, tables, RNG and its noise stream): it continues bit for bit
    like the original, also after a reset with a seed. Through ``gym.make``'s wrappers
    ``copy.deepcopy``, ``pickle`` and ``cloudpickle`` do the same (with the wrappers' step count),
    but ``copy.copy`` of the wrapper is Gymnasium's shallow copy: a new outer wrapper around the
    *same* inner wrappers and env, so the two step one plant. Use ``copy.deepcopy``. That shallow
    copy can neither be made deep nor warned of from here: ``copy.copy`` of a
    :class:`gymnasium.wrappers.TimeLimit` calls no method of any wrapper or of this env (the env's
    own ``__copy__`` is never reached), so only Gymnasium's wrapper classes could change it (a
    change for every env in the process), or an outer wrapper of this package (which would change
    the type ``gym.make`` returns); neither is done. A copy of an env that has rendered draws with
    a renderer of its own, made at its first ``render`` (``"human"``: pygame's one window per
    process, reopened if another env closed it).

    ## Version History

    * v0: initial version.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 30}

    def __init__(self, scenario: str = "paper", render_mode: str | None = None, **overrides: Any) -> None:
        self.config: FJMConfig = make_config(scenario, **overrides)
        self.scenario = scenario
        self._noise_tail: np.ndarray | None = None  # see draw_noise()
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.render_mode = render_mode
        cfg = self.config
        self.dt: float = cfg.dt
        self.u_max: float = cfg.u_max
        self.nominal_params: FJMParams = cfg.nominal
        self.true_params: FJMParams = cfg.params

        self._bound = np.array(cfg.state_bound, dtype=np.float64)
        self._obs_size = observation_size(cfg.measure)
        measured = self._bound if cfg.measure == "full" else self._bound[[0, 2]]
        high = np.concatenate([measured, REFERENCE_BOUND])
        self.observation_space = spaces.Box(-high, high, dtype=np.float64)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)

        # Everything the compiled step reads or advances, in two arrays: one array argument
        # instead of a dozen is what makes a step cheap. The header ``_h`` (records.EPISODE) holds
        # what has a fixed size, the float64 buffer ``_buf`` the noise block and the tables
        # (step_kernel.episode_tables), added by _configure_episode, which also reallocates the
        # buffer if their sizes change. No attribute holds a view into them: a copy (deepcopy,
        # pickle) copies every array on its own, and a view would then belong to another array
        # than the one the copy's kernel advances.
        self._h = new_episode()
        self._buf = np.zeros(episode_buffer_size(0, 0, cfg.substeps))
        plant = self._h["plant"]
        plant["dt"] = cfg.dt
        plant["n_sub"] = cfg.substeps
        plant["u_max"] = cfg.u_max
        plant["effort_weight"] = cfg.effort_weight
        plant["bound"] = self._bound
        # What is measured (fjm_gym.sensors): all four states, or the two encoder angles.
        self._h["sensor"] = new_sensor(cfg.measure, cfg.link_encoder_counts, cfg.motor_encoder_counts, cfg.noise_std)
        # The actuator (fjm_gym.actuator: torque slew limit, lag) at rest; each reset starts from it.
        self._actuator_at_rest = new_actuator(cfg.torque_rate_limit, cfg.torque_lag, cfg.dt)
        self._h["act"] = self._actuator_at_rest
        self._noise_std = np.array(cfg.noise_std, dtype=np.float64)
        self._noisy = bool(np.any(self._noise_std > 0))
        self._h["noise_i"] = _NOISE_BLOCK
        self._x0 = np.array(cfg.x0, dtype=np.float64)
        self._x0_spread = np.array(cfg.x0_spread, dtype=np.float64)
        self._h["x"] = cfg.x0
        # How a reset draws the episode (EpisodeDraw: shared with the vector env), its record in
        # the header, and the reset's uniform numbers drawn from the RNG for the compiled reset.
        self._draw = EpisodeDraw(cfg)
        self._h["draw"] = self._draw.record
        self._h["x0"], self._h["x0_spread"] = self._x0, self._x0_spread
        self._drawn = np.zeros(self._draw.n_draws)
        self._k = 0
        self._action = np.zeros(1)  # holds a validated action that is not a float32/float64 (1,) array
        self._renderer = None
        self._configure_episode(None)

    # -- episode set-up -----------------------------------------------------------------------
    def _configure_episode(self, rng: np.random.Generator | None) -> None:
        """Draw the part of this episode made in Python (:meth:`EpisodeDraw.draw`): the reset's
        uniform numbers into ``_drawn``, from which :func:`fjm_gym.step_kernel.packed_reset` draws
        the parameters and ``x(0)``, and a random disturbance or reference into the buffer.
        ``rng`` None (from ``__init__``): the plant before the randomisation and the tables before
        any reset.

        What is not randomised is compiled once and reused: a reset then costs little, which
        matters when random actions end episodes every few hundred steps.
        """
        if rng is None:
            cfg = self.config
            self.true_params = cfg.params
            self._p = cfg.params.as_array()
            self._w2_in = w2_inertia(cfg.d2_reading, self._p)
            self._h["plant"]["p"] = self._p
            self._h["plant"]["w2_in"] = self._w2_in
            tables = self._draw.first
        else:
            tables = self._draw.draw(rng, self._drawn)
            if tables is None:
                return
        self.disturbance_spec, self.reference_spec = tables.disturbance, tables.reference
        self._dist_terms, self._dist_scale, self._ref_terms = tables.dist_terms, tables.dist_scale, tables.ref_terms
        self._h["plant"]["dist_scale"] = self._dist_scale
        self._pack_tables()

    def _pack_tables(self) -> None:
        """Store the disturbance and reference tables in the buffer (reallocated if their sizes
        changed, keeping the noise block)."""
        n_dist, n_ref = self._dist_terms.shape[0], self._ref_terms.shape[0]
        size = episode_buffer_size(n_dist, n_ref, self.config.substeps)
        start = 4 * _NOISE_BLOCK
        if self._buf.shape[0] != size:
            buf = np.zeros(size)
            buf[:start] = self._buf[:start]
            self._buf = buf
        buf = self._buf
        self._h["n_dist"] = n_dist
        self._h["n_ref"] = n_ref
        buf[start:start + 5 * n_dist] = self._dist_terms.ravel()
        buf[start + 5 * n_dist:start + 5 * n_dist + 4 * n_ref] = self._ref_terms.ravel()

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if options is not None and not isinstance(options, Mapping):
            raise TypeError(f"options must be a dict (keys 'x0', 'x0_spread') or None, got {options!r}")
        super().reset(seed=check_seed(seed))
        self._noise_tail = None  # draw_noise() starts the stream anew
        options = {} if options is None else dict(options)
        unknown = set(options) - {"x0", "x0_spread"}
        if unknown:
            raise ValueError(f"unknown reset option(s) {sorted(unknown)}; allowed: ['x0', 'x0_spread']")
        self._configure_episode(self.np_random)
        h = self._h
        if options:
            x0, spread = self._x0, self._x0_spread
            if "x0" in options:
                x0 = FJMConfig._vector("options['x0']", options["x0"], nonneg=False, broadcast=False)
            if "x0_spread" in options:
                spread = FJMConfig._vector("options['x0_spread']", options["x0_spread"], nonneg=True)
            h["x0"], h["x0_spread"] = x0, spread
        obs = np.empty(self._obs_size)
        inside = packed_reset(h, self._buf, self._drawn, obs)
        if options:  # they hold for this reset only
            h["x0"], h["x0_spread"] = self._x0, self._x0_spread
        if self._draw.random_params:
            plant = h["plant"]
            self._p = plant["p"][0].copy()
            self._w2_in = float(plant["w2_in"][0])
            self.true_params = FJMParams(*self._p.tolist())
        if not inside:
            raise ValueError(f"initial state {h['x'][0].tolist()} lies outside state_bound {self._bound.tolist()}")
        self._k = 0
        if self._noisy:
            self._new_noise_block()
            packed_observe(h, self._buf, 0, obs)
        out = h[0]["out"]
        info = {
            "time": 0.0, "state": out["x"].copy(), "reference": out["ref"].copy(), "torque": 0.0,
            "d1": float(out["d1"]), "d2": float(out["d2"]), "diverged": False, "params": self.true_params,
        }
        if self.render_mode == "human":
            self.render()
        return obs, info

    # -- stepping ------------------------------------------------------------------------------
    def _new_noise_block(self) -> None:
        self._draw.draw_noise(self.np_random, self._buf[:4 * _NOISE_BLOCK])  # row by row
        self._h["noise_i"] = 0

    def step(self, action):
        # Fast path: a float32/float64 array of shape (1,) (what agents and action_space.sample()
        # give) goes to the compiled step as it is; the kernel checks finiteness and clips.
        if action.__class__ is np.ndarray and action.shape == (1,) and (action.dtype is _F32 or action.dtype is _F64):
            act = action
        else:
            act = self._action
            act[0] = action_to_float(action)
        obs = np.empty(self._obs_size)
        state = np.empty(4)
        ref = np.empty(5)
        status, k, time, reward, torque, d1, d2 = packed_step(self._h, self._buf, self._k, act, obs, state, ref)
        while status >= STEP_NEED_NOISE:
            if status == STEP_BAD_ACTION:
                action_to_float(action)  # raises the error that names the problem
                raise ValueError(f"action must be finite, in [-1, 1]; got {action!r}")
            self._new_noise_block()
            status, k, time, reward, torque, d1, d2 = packed_step(self._h, self._buf, self._k, act, obs, state, ref)
        self._k = k
        if self.render_mode == "human":
            self.render()
        diverged = status == STEP_DIVERGED
        info = {"time": time, "state": state, "reference": ref, "torque": torque, "d1": d1, "d2": d2,
                "diverged": diverged}
        return obs, reward, diverged, False, info

    # -- compiled loops --------------------------------------------------------------------------
    def kernel_inputs(self) -> dict[str, Any]:
        """The arrays and constants the compiled kernels need for the current episode.

        :func:`fjm_agents.runners.closed_loop.simulate` and the vector env run the same kernels as
        :meth:`step` with these, so their trajectories equal the env's. ``"plant"``, ``"sensor"``
        and ``"act"`` are record arrays of length 1 (:data:`fjm_gym.records.PLANT`,
        :data:`~fjm_gym.records.SENSOR`, :data:`~fjm_gym.records.ACTUATOR`), copies of the env's;
        the other entries are the plant's constants one by one (``p``, ``w2_in``, ... equal
        ``plant``'s fields), the state ``x`` (a copy), the tables and the step index.
        """
        cfg = self.config
        h = self._h
        return {
            "x": h["x"][0].copy(), "p": self._p, "w2_in": self._w2_in, "dist_terms": self._dist_terms,
            "dist_scale": self._dist_scale, "ref_terms": self._ref_terms, "bound": self._bound, "dt": self.dt,
            "substeps": cfg.substeps, "effort_weight": cfg.effort_weight, "u_max": self.u_max,
            "noise_std": self._noise_std.copy(), "plant": h["plant"].copy(), "sensor": h["sensor"].copy(),
            "act": h["act"].copy(), "step": self._k,
        }

    def draw_noise(self, n: int) -> np.ndarray:
        """The next ``n`` standardised noise rows of this episode's measurement stream.

        The first call after ``reset`` starts with row 0 (the one the reset observation used);
        each further call continues where the last one stopped. The rows are exactly those
        :meth:`step` would use, so a compiled loop fed with them observes what the env would;
        the env's own stream is handed out by it (do not mix with :meth:`step`). Zeros when noise
        is off.
        """
        if not self._noisy:
            return np.zeros((n, 4))
        if self._noise_tail is None:
            if self._k != 0 or self._h[0]["noise_i"] != 1:
                raise RuntimeError("the first draw_noise() of an episode must come right after reset()")
            self._noise_tail = self._buf[:4 * _NOISE_BLOCK].reshape(_NOISE_BLOCK, 4).copy()
            self._h["noise_i"] = _NOISE_BLOCK  # the env's own stream has been handed out
        blocks = [self._noise_tail]
        have = blocks[0].shape[0]
        while have < n:  # whole blocks, in the order step() would draw them
            blocks.append(np.empty((_NOISE_BLOCK, 4)))
            self._draw.draw_noise(self.np_random, blocks[-1])
            have += _NOISE_BLOCK
        rows = np.concatenate(blocks) if len(blocks) > 1 else blocks[0]
        self._noise_tail = rows[n:]
        return rows[:n]

    # -- accessors -----------------------------------------------------------------------------
    @property
    def time(self) -> float:
        """Simulated time (s) at the current state."""
        return self._k * self.dt

    @property
    def state(self) -> np.ndarray:
        """A copy of the true state ``[q, q̇, θ, θ̇]``."""
        return self._h["x"][0].copy()

    def set_state(self, x: Any, t: float | None = None) -> np.ndarray:
        """Set the true state mid-episode (as Gymnasium's MuJoCo envs' ``set_state(qpos, qvel)``)
        and return the observation the next :meth:`step` acts from.

        The next ``step`` then continues from ``x`` at time ``t`` exactly as from an episode that
        reached ``x`` at ``t`` by stepping: same true states, rewards, ``info`` and, without
        measurement noise, observations, bit for bit. Nothing else changes: the episode's
        parameters, disturbance and reference, the actuator's state (a torque lag or slew limit
        remembers its torque, which ``x`` does not hold) and the RNG. The observation is measured
        as a step measures it: with noise it takes the next row of the env's noise stream, as the
        next step's observation would (drawing a new block of rows from the RNG only when the
        current one is used up, as ``step`` does), so the steps after it take the rows after that
        one; an episode that stepped to ``x`` is at another place in its stream.

        Through ``gym.make``'s wrappers call ``env.unwrapped.set_state(...)``; the
        ``TimeLimit`` wrapper still counts the steps since the reset, whatever ``t`` is.

        :param x: the true state ``[q, q̇, θ, θ̇]`` (rad, rad/s): four finite numbers with
            ``|x_i| <= state_bound[i]`` (the states an episode can be in).
        :param t: None: keep the current time; else the time (s) since this episode's reset to
            continue from, a whole number ``k`` of control periods, ``t = k·dt`` with
            ``0 <= k <= 2**53`` (within 1e-6 of a period; the env's time is then exactly
            ``k·dt``). The env itself has no horizon (the reference and the disturbance are
            defined for every ``t >= 0``; ``gym.make``'s time limit is its wrapper's).
        :returns: the observation at ``x`` and ``t`` (a new array), as ``reset`` returns it.
        :raises TypeError: if ``x`` or ``t`` is not real numbers (a bool, a string).
        :raises ValueError: if ``x`` is not four finite numbers within ``state_bound``, or ``t`` is
            negative, not finite, not a whole number of periods or beyond ``2**53`` of them.
        """
        x = FJMConfig._vector("x", x, nonneg=False, broadcast=False)
        if np.any(np.abs(x) > self._bound):
            raise ValueError(f"x must lie within state_bound (|x_i| <= {self._bound.tolist()}), got {x.tolist()}")
        k = self._k
        if t is not None:
            if isinstance(t, (bool, np.bool_)) or not isinstance(t, (int, float, np.integer, np.floating)):
                raise TypeError(f"t must be None (keep the time) or a time in s, a real number, got {t!r}")
            try:
                periods = float(t) / self.dt
            except OverflowError:  # an int beyond float64
                periods = math.inf
            if not 0 <= periods <= 2.0**53 or abs(periods - round(periods)) > 1e-6:  # (also NaN)
                raise ValueError(f"t must be None (keep the time) or a whole number k of control periods k·dt "
                                 f"(dt = {self.dt:g} s) with 0 <= k <= 2**53, got {t!r} ({periods:.9g} periods)")
            k = int(round(periods))
        self._h["x"] = x
        self._k = k
        if self._noisy and self._h[0]["noise_i"] >= _NOISE_BLOCK:
            self._new_noise_block()
        obs = np.empty(self._obs_size)
        packed_observe(self._h, self._buf, k, obs)
        return obs

    # -- rendering -----------------------------------------------------------------------------
    def render(self):
        return self.render_state(self._h["x"][0], self._k)

    def render_state(self, x: np.ndarray, k: int):
        """Draw the true state ``x`` at control step ``k`` of this episode (for
        :class:`fjm_agents.residual.residual_env.FJMResidualEnv`, which advances the plant itself)."""
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array' or 'human' to gym.make")
            return None
        if self._renderer is None:
            from fjm_gym.rendering import FJMRenderer  # pygame is imported only when rendering

            self._renderer = FJMRenderer(self.render_mode, self.metadata["render_fps"])
        ref = np.empty(5)
        evaluate_reference(k * self.dt, self._ref_terms, ref)
        return self._renderer.draw(float(x[0]), float(x[2]), float(ref[0]), k * self.dt)

    def restart_rendering(self) -> None:
        """Show the next drawn state as a new episode's first frame, paced from now (for
        :class:`fjm_agents.residual.residual_env.FJMResidualEnv`, whose snapshot starts begin later than
        the reset of this env; FJM-v0's own resets need no call: its time starts again at 0)."""
        if self._renderer is not None:
            self._renderer.restart()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # -- copies --------------------------------------------------------------------------------
    def __getstate__(self) -> dict[str, Any]:
        """Everything but the renderer (a pygame surface or window, which cannot be copied): a
        copy or an unpickled env makes a renderer of its own at its first ``render``."""
        state = self.__dict__.copy()
        state["_renderer"] = None
        return state

    def __copy__(self) -> FJMEnv:
        """An independent env in the same state, as :func:`copy.deepcopy` makes: a shallow copy
        would share the episode arrays ``step`` advances, and two envs would drive one plant."""
        return copy.deepcopy(self)
