"""Physical parameters of the single-link flexible-joint manipulator (paper Section 5)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

__all__ = ["FJMParams", "PAPER_PARAMS", "param_differences"]


@dataclass(frozen=True)
class FJMParams:
    """Parameters of model (1) of the paper.

    ``I q̈ + K (q − θ) + M g L sin q = w1`` and ``J θ̈ − K (q − θ) = u + w2``.

    :param M: link mass (kg)
    :param g: gravitational acceleration (m/s²)
    :param L: distance from the joint to the link's centre of mass (m)
    :param K: joint stiffness (N·m/rad)
    :param I: link inertia about the joint (kg·m²; the paper misprints the unit, reading note 4)
    :param J: motor rotor inertia (kg·m²)
    """

    M: float = 0.25
    g: float = 9.8
    L: float = 0.45
    K: float = 5.0
    I: float = 0.05
    J: float = 0.0005

    def __post_init__(self) -> None:
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
                raise TypeError(f"FJMParams.{field.name} must be a real number, got {value!r}")
            if not np.isfinite(value) or value <= 0.0:
                raise ValueError(f"FJMParams.{field.name} must be finite and > 0, got {value!r}")
            object.__setattr__(self, field.name, float(value))

    def as_array(self) -> np.ndarray:
        """Return ``[M, g, L, K, I, J]`` as float64, the layout the compiled kernels read."""
        return np.array([self.M, self.g, self.L, self.K, self.I, self.J], dtype=np.float64)

    def fastest_mode(self) -> float:
        """The angular frequency ω (rad/s) of the plant's fastest mode: the largest ``|λ|`` of the
        4×4 system matrix of eq. (1) linearised at the origin (no torque, no disturbance),

        ``q̈ = (−(K + MgL) q + K θ)/I``, ``θ̈ = (K q − K θ)/J``,

        whose eigenvalues are two pairs ``±iω`` (the link and motor inertias on the spring; the
        gravity term ``MgL cos q`` is at its stiffest at ``q = 0``). The integrator's step must
        resolve it (:data:`fjm_gym.scenarios.MAX_STEP_OMEGA`)."""
        mgl = self.M * self.g * self.L
        a = np.array([[0.0, 1.0, 0.0, 0.0], [-(self.K + mgl) / self.I, 0.0, self.K / self.I, 0.0],
                      [0.0, 0.0, 0.0, 1.0], [self.K / self.J, 0.0, -self.K / self.J, 0.0]])
        return float(np.max(np.abs(np.linalg.eigvals(a))))

    def replace(self, **changes: float) -> "FJMParams":
        """Copy with some fields changed (validated)."""
        unknown = set(changes) - {f.name for f in dataclasses.fields(self)}
        if unknown:
            raise ValueError(
                f"unknown FJMParams field(s) {sorted(unknown)}; allowed: M, g, L, K, I, J"
            )
        return dataclasses.replace(self, **changes)

    @classmethod
    def coerce(cls, value: "FJMParams | dict | None", name: str = "params") -> "FJMParams":
        """Accept an ``FJMParams``, a dict of fields, or None (the paper's values)."""
        if value is None:
            return PAPER_PARAMS
        if isinstance(value, FJMParams):
            return value
        if isinstance(value, dict):
            try:
                return PAPER_PARAMS.replace(**value)
            except (TypeError, ValueError) as exc:  # say which argument: params or nominal_params
                raise type(exc)(f"{name}: {exc}") from None
        raise TypeError(f"{name} must be an FJMParams, a dict of its fields, or None; got {type(value).__name__}")


#: Section 5 of the paper.
PAPER_PARAMS = FJMParams()


def param_differences(a: FJMParams, b: FJMParams, a_name: str, b_name: str) -> str:
    """The fields in which ``a`` and ``b`` differ, for a message: ``K 5 (a_name) vs 0.05 (b_name)``."""
    return ", ".join(f"{f.name} {getattr(a, f.name):g} ({a_name}) vs {getattr(b, f.name):g} ({b_name})"
                     for f in dataclasses.fields(FJMParams) if getattr(a, f.name) != getattr(b, f.name))
