"""Named configurations of FJM-v0: the paper's two simulations and four robustness settings.

Every scenario is an :class:`FJMConfig`; any keyword given to ``gym.make("FJM-v0", ...)``
overrides the scenario's field of the same name (unknown keywords are errors).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fjm_gym.disturbances import (
    check_random_disturbance,
    compile_disturbance,
    is_random_disturbance,
)
from fjm_gym.actuator import check_actuator_option
from fjm_gym.dynamics import D2_READINGS
from fjm_gym.params import PAPER_PARAMS, FJMParams
from fjm_gym.references import compile_reference, draw_random_reference, is_random_reference
from fjm_gym.sensors import check_counts, check_measure

__all__ = ["FJMConfig", "SCENARIOS", "MAX_SUBSTEPS", "MAX_STEP_OMEGA", "RK4_STABILITY_BOUND", "make_config",
           "scenario_names"]


def _finite(value: Any) -> bool:
    """``math.isfinite`` that calls an int beyond float64 (``10**400``) not finite."""
    try:
        return math.isfinite(value)
    except OverflowError:
        return False


@dataclass(frozen=True)
class FJMConfig:
    """Everything that defines one FJM-v0 task.

    :param params: the true plant (:class:`FJMParams`, or a dict of its fields).
    :param nominal_params: the model a controller is given; None means equal to ``params``
        (the paper). Randomisation (``load_mass_ratio``, ``param_spread``) changes the true
        plant only, so nominal and true then differ.
    :param disturbance: disturbance spec (:mod:`fjm_gym.disturbances`); default eq. (51).
    :param d2_reading: ``"printed"`` (``d2 = w2/I`` as in eq. (3), default) or ``"physical"``
        (``d2 = w2/J``), reading note 2.
    :param reference: reference spec (:mod:`fjm_gym.references`); default ``0.5(sin t + sin 0.5t)``.
    :param noise_std: standard deviation of the Gaussian measurement noise on
        ``[q, q̇, θ, θ̇]`` (rad, rad/s): a number for all four or four numbers.
    :param measure: what is measured (:mod:`fjm_gym.sensors`): ``"full"`` (the paper: all four
        states, default) or ``"encoders"`` (a real joint: the link and motor angles only; the
        observation is then ``[q, θ, y_d … y_d⁽⁴⁾]`` and ``noise_std``'s velocity entries are unused).
    :param link_encoder_counts: counts per revolution of the link-angle encoder: the measured ``q``
        is rounded to a multiple of ``2π/N`` (e.g. ``2**17`` for 17 bits); None (default): not quantised.
    :param motor_encoder_counts: the same for the motor angle ``θ``.
    :param dt: control period (s); the paper's gains need ``dt ≤ 1.25e-4`` (reading note 14).
    :param substeps: RK4 sub-steps per control period (torque held), 1 … :data:`MAX_SUBSTEPS`.
        The RK4 step ``h = dt/substeps`` must resolve the true plant's fastest mode ω
        (:meth:`FJMParams.fastest_mode`; with ``load_mass_ratio`` or ``param_spread`` the fastest
        over the range drawn): ``h·ω ≤`` :data:`MAX_STEP_OMEGA`, else ``ValueError`` naming the
        smallest ``substeps`` that does.
    :param x0: initial true state ``[q, q̇, θ, θ̇]``.
    :param x0_spread: half-width of a uniform perturbation of ``x0`` drawn at every reset.
    :param u_max: torque (N·m) that the action 1.0 stands for; the action is clipped to [-1, 1],
        so ``u_max`` is also the torque limit.
    :param torque_rate_limit: slew-rate limit of the motor torque (N·m/s, > 0), a servo amplifier's
        limited current slew (:mod:`fjm_gym.actuator`); None (default, the paper): none.
    :param torque_lag: time constant (s, > 0) of a first-order lag between the commanded and the
        applied torque, a servo amplifier's current-loop bandwidth (:mod:`fjm_gym.actuator`);
        None (default, the paper): none.
    :param effort_weight: weight of ``(u/u_max)²`` in the reward.
    :param load_mass_ratio: ``(low, high)``: at every reset the true link mass M and inertia I
        are both multiplied by a ratio drawn uniformly from this range (a heavier or lighter
        load of the same shape); None: off.
    :param param_spread: at every reset the true M, L, K, I, J are each multiplied by a factor
        uniform in ``[1 − s, 1 + s]``; 0: off.
    :param state_bound: bounds on ``|q|, |q̇|, |θ|, |θ̇|``; leaving them ends the episode as
        diverged. They are also the observation bounds.
    """

    params: FJMParams = PAPER_PARAMS
    nominal_params: FJMParams | None = None
    disturbance: Any = "paper"
    d2_reading: str = "printed"
    reference: Any = "paper"
    noise_std: Any = 0.0
    measure: str = "full"
    link_encoder_counts: int | None = None
    motor_encoder_counts: int | None = None
    dt: float = 1e-4
    substeps: int = 1
    x0: tuple = (0.5, 0.0, 0.0, 0.0)
    x0_spread: Any = 0.0
    u_max: float = 2.0e4
    torque_rate_limit: float | None = None
    torque_lag: float | None = None
    effort_weight: float = 0.0
    load_mass_ratio: tuple | None = None
    param_spread: float = 0.0
    state_bound: tuple = (100.0, 1.0e4, 100.0, 1.0e5)

    def __post_init__(self) -> None:
        set_ = lambda name, value: object.__setattr__(self, name, value)  # noqa: E731
        set_("params", FJMParams.coerce(self.params, "params"))
        if self.nominal_params is not None:
            set_("nominal_params", FJMParams.coerce(self.nominal_params, "nominal_params"))
        if self.d2_reading not in D2_READINGS:
            raise ValueError(f"d2_reading must be one of {D2_READINGS}, got {self.d2_reading!r}")
        for name in ("dt", "u_max"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
                raise TypeError(f"{name} must be a real number, got {value!r}")
            if not _finite(value) or value <= 0:
                raise ValueError(f"{name} must be finite and > 0, got {value!r}")
            set_(name, float(value))
        if (isinstance(self.substeps, bool) or not isinstance(self.substeps, (int, np.integer))
                or not 1 <= self.substeps <= MAX_SUBSTEPS):
            raise ValueError(f"substeps must be an integer >= 1 and <= {MAX_SUBSTEPS}, got {self.substeps!r}")
        set_("substeps", int(self.substeps))
        for name in ("torque_rate_limit", "torque_lag"):
            set_(name, check_actuator_option(name, getattr(self, name)))
        set_("noise_std", tuple(self._vector("noise_std", self.noise_std, nonneg=True)))
        check_measure(self.measure)
        set_("link_encoder_counts", check_counts("link_encoder_counts", self.link_encoder_counts))
        set_("motor_encoder_counts", check_counts("motor_encoder_counts", self.motor_encoder_counts))
        set_("x0", tuple(self._vector("x0", self.x0, nonneg=False, broadcast=False)))
        set_("x0_spread", tuple(self._vector("x0_spread", self.x0_spread, nonneg=True)))
        bound = self._vector("state_bound", self.state_bound, nonneg=True, broadcast=False)
        if np.any(bound <= 0) or not np.all(np.isfinite(bound)):
            raise ValueError(f"state_bound must be four finite numbers > 0, got {self.state_bound!r}")
        set_("state_bound", tuple(bound))
        if np.any(np.abs(np.array(self.x0)) + np.array(self.x0_spread) >= bound):
            raise ValueError(f"x0 ± x0_spread must lie inside state_bound {tuple(bound)}, got x0={self.x0}")
        for name in ("effort_weight", "param_spread"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
                raise TypeError(f"{name} must be a finite number >= 0, got {value!r}")
            if not _finite(value) or value < 0:
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
            set_(name, float(value))
        if self.param_spread >= 1:
            raise ValueError(f"param_spread must be < 1 (parameters stay positive), got {self.param_spread}")
        if self.load_mass_ratio is not None:
            ratio = self.load_mass_ratio
            what = f"load_mass_ratio must be None or (low, high) with 0 < low <= high, got {ratio!r}"
            if (isinstance(ratio, (str, bytes)) or not hasattr(ratio, "__len__") or len(ratio) != 2
                    or any(isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating))
                           for v in ratio)):
                raise TypeError(what)
            lo, hi = (float(v) for v in ratio)
            if not (0 < lo <= hi and math.isfinite(hi)):
                raise ValueError(what)
            set_("load_mass_ratio", (lo, hi))
        self._check_integrator()
        # Validate the disturbance and reference now, so a bad spec fails at construction.
        if is_random_disturbance(self.disturbance):
            check_random_disturbance(self.disturbance)
        else:
            compile_disturbance(self.disturbance)
        if is_random_reference(self.reference):
            draw_random_reference(self.reference, np.random.default_rng(0))
        else:
            compile_reference(self.reference)

    def stiffest_params(self) -> FJMParams:
        """The true plant with the fastest mode (:meth:`FJMParams.fastest_mode`) an episode can
        have: ``params``, or with ``load_mass_ratio`` / ``param_spread`` the corner of the range
        drawn at reset where ω is largest (ω grows with K, M and L and falls with I and J; the
        load ratio scales M and I together, which leaves the gravity term ``MgL/I`` and scales
        ``K/I``, so its low end)."""
        p = self.params
        ratio = self.load_mass_ratio[0] if self.load_mass_ratio is not None else 1.0
        s = self.param_spread
        return p.replace(M=p.M * ratio * (1 + s), L=p.L * (1 + s), K=p.K * (1 + s), I=p.I * ratio * (1 - s),
                         J=p.J * (1 - s))

    def _check_integrator(self) -> None:
        """Refuse an RK4 step that does not resolve the true plant's fastest mode (:data:`MAX_STEP_OMEGA`)."""
        random = self.load_mass_ratio is not None or self.param_spread > 0
        omega = (self.stiffest_params() if random else self.params).fastest_mode()
        h = self.dt / self.substeps
        if h * omega <= MAX_STEP_OMEGA:
            return
        where = ("the true plant's fastest mode over the range drawn at reset (load_mass_ratio, param_spread)"
                 if random else "the true plant's fastest mode")
        need = math.ceil(self.dt * omega / MAX_STEP_OMEGA)
        need += self.dt / need * omega > MAX_STEP_OMEGA  # (rounding)
        fix = (f"use substeps >= {need} (or a smaller dt)" if need <= MAX_SUBSTEPS else
               f"use dt <= {MAX_SUBSTEPS * MAX_STEP_OMEGA / omega:.4g} s (substeps >= {need} is beyond {MAX_SUBSTEPS})")
        raise ValueError(
            f"substeps={self.substeps} with dt={self.dt:g} s makes the RK4 step h={h:.4g} s, but {where} "
            f"(eq. (1) linearised at the origin: ω={omega:.4g} rad/s, {omega / (2 * math.pi):.4g} Hz) needs "
            f"h <= {MAX_STEP_OMEGA / omega:.4g} s (h·ω <= {MAX_STEP_OMEGA:g}: RK4 is stable up to h·ω = 2√2 ≈ "
            f"{RK4_STABILITY_BOUND:.3g}, but damps the mode more and more on the way, fjm_gym.scenarios.MAX_STEP_OMEGA): "
            f"{fix}")

    @staticmethod
    def _vector(name: str, value: Any, nonneg: bool, broadcast: bool = True) -> np.ndarray:
        what = f"{name} must be {'a number or ' if broadcast else ''}four numbers [q, q̇, θ, θ̇], got {value!r}"
        items = value.tolist() if isinstance(value, np.ndarray) else value
        items = list(items) if isinstance(items, (list, tuple)) else [items]
        # numpy would read True as 1.0 and "0.5" as 0.5: only real numbers are numbers here
        if any(v is None or isinstance(v, (bool, np.bool_, str, bytes)) or np.iscomplexobj(v) for v in items):
            raise TypeError(what)
        try:
            arr = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError, OverflowError) as exc:
            raise TypeError(what) from exc
        if arr.ndim == 0 and broadcast:
            arr = np.full(4, float(arr))
        if arr.shape != (4,):
            raise ValueError(f"{name} must be {'a number or ' if broadcast else ''}four numbers [q, q̇, θ, θ̇], got {value!r}")
        if not np.all(np.isfinite(arr)) or (nonneg and np.any(arr < 0)):
            raise ValueError(f"{name} must be finite{' and >= 0' if nonneg else ''}, got {value!r}")
        return arr

    @property
    def nominal(self) -> FJMParams:
        """The parameters a controller is given."""
        return self.params if self.nominal_params is None else self.nominal_params

    def replace(self, **changes: Any) -> "FJMConfig":
        unknown = set(changes) - {f.name for f in dataclasses.fields(self)}
        if unknown:
            raise ValueError(f"unknown FJM-v0 argument(s) {sorted(unknown)}; allowed: {sorted(f.name for f in dataclasses.fields(self))}")
        return dataclasses.replace(self, **changes)


#: Upper bound of ``substeps``: one control step then costs up to 10⁴ RK4 steps (about a
#: millisecond), and the vector env's per-step tables grow with it.
MAX_SUBSTEPS = 10_000

#: RK4's stability bound on the imaginary axis, where the plant's modes lie (eq. (1) is
#: undamped): ``|R(iy)| ≤ 1`` for ``y = h·ω ≤ 2√2`` (on the negative real axis the bound is 2.785).
RK4_STABILITY_BOUND = 2.0 * math.sqrt(2.0)

#: Largest ``h·ω`` accepted, ``h = dt/substeps`` the RK4 step and ω the true plant's fastest
#: mode (:meth:`FJMParams.fastest_mode`): 1, a factor 2.8 inside :data:`RK4_STABILITY_BOUND`.
#: Near the bound RK4 is stable but does not integrate the plant: at ``h·ω = 2`` it removes 25 %
#: of the mode's amplitude per step, at √2 4.3 %; at 1 it removes 0.61 % and lags its phase by
#: 0.56 % per step (≥ 2π ≈ 6.3 steps per period), and the margin also covers damping that the
#: undamped linearisation leaves out (velocity-dependent disturbance terms: RK4's bound on the real
#: axis is as large). The paper's plant at 10 kHz has ``h·ω = 0.01``.
MAX_STEP_OMEGA = 1.0

#: Scenario name -> fields that differ from :class:`FJMConfig`'s defaults.
SCENARIOS: dict[str, dict[str, Any]] = {
    # Section 5.2: eq. (51) disturbances, no noise, x(0) = [0.5, 0, 0, 0].
    "paper": {},
    # Section 5.1: as above plus N(0, 0.1²) noise on all four measured states.
    "paper-noise": {"noise_std": 0.1},
    # The paper's future work: a payload makes the true link mass and inertia larger than the
    # nominal ones (×1 … ×2, drawn per reset); the controllers keep the nominal model. Lighter
    # links are left out on purpose: with the paper's gains the RBCFC diverges once the true
    # K/I exceeds the nominal one by more than about 12 % (ratio < 0.88; docs/paper.md, "Robustness of the RBCFC").
    "load-mass": {"load_mass_ratio": (1.0, 2.0), "nominal_params": PAPER_PARAMS},
    # A realistic motor: the torque is limited to 5 N·m (about 4.5 × the static gravity torque MgL).
    "saturation": {"u_max": 5.0},
    # For training: true parameters ±5 % and a payload ×1 … ×1.5, a random disturbance family,
    # a random multi-sine reference and a random initial link angle, per reset. (±5 % keeps the
    # true K/I within the RBCFC's stability margin, see "load-mass".)
    "randomized": {
        "nominal_params": PAPER_PARAMS,
        "param_spread": 0.05,
        "load_mass_ratio": (1.0, 1.5),
        "disturbance": {"kind": "random"},
        "reference": {"kind": "random-multisine"},
        "x0": (0.0, 0.0, 0.0, 0.0),
        "x0_spread": (0.5, 0.0, 0.0, 0.0),
    },
    # A joint on the bench: encoders on the link (17 bits, 131072 counts/rev: a common absolute
    # encoder class, Δ = 4.8e-5 rad) and on the motor (13 bits, 8192 counts/rev: a 2048-line
    # incremental encoder read in quadrature, Δ = 7.7e-4 rad), no velocity sensors; a 5 N·m servo
    # motor (as "saturation") on a current-controlled drive (fjm_gym.actuator): current-loop
    # bandwidth 1.6 kHz (lag τ = 1e-4 s) and torque slew 2e4 N·m/s (a 48 V bus across 1.2 mH of
    # winding inductance with K_t = 0.5 N·m/A: 0 → 5 N·m in 0.25 ms). docs/hardware.md justifies them.
    "hardware": {"measure": "encoders", "link_encoder_counts": 2**17, "motor_encoder_counts": 2**13,
                 "u_max": 5.0, "torque_rate_limit": 2.0e4, "torque_lag": 1.0e-4},
}


def scenario_names() -> list[str]:
    return list(SCENARIOS)


def make_config(scenario: str = "paper", **overrides: Any) -> FJMConfig:
    """Build the :class:`FJMConfig` of a named scenario with keyword overrides."""
    if not isinstance(scenario, str) or scenario not in SCENARIOS:
        raise ValueError(f"unknown scenario {scenario!r}; allowed: {scenario_names()}")
    fields = {f.name for f in dataclasses.fields(FJMConfig)}
    unknown = set(overrides) - fields
    if unknown:
        raise ValueError(f"unknown FJM-v0 argument(s) {sorted(unknown)}; allowed: scenario, render_mode, {sorted(fields)}")
    return FJMConfig(**{**SCENARIOS[scenario], **overrides})
