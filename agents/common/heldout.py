"""The held-out evaluation suite of the residual policies, and the training distribution.

Training (``TRAIN_ENV``) uses the ``randomized`` FJM-v0 scenario: three random sinusoids per
channel with frequencies in 0.2–3 Hz and amplitudes ≤ 0.3 N·m each, velocity gains of the paper's
kind, true parameters within ±5 % of the nominal ones and a payload ×1–1.5, random multi-sine references (≤ 0.5 Hz,
≤ 0.5 rad) and random initial link angles. Every held-out case lies outside that distribution
in at least one way, so a policy that memorised its training disturbances shows it here.
Episodes are 10 s from t = 0 (the transient included; metrics from 2.4 s on).
"""

from __future__ import annotations

from typing import Any

from fjm_gym.disturbances import PAPER_DISTURBANCE

__all__ = ["TRAIN_ENV", "VALIDATION_SEEDS", "HELDOUT_CASES", "case_env_kwargs"]

#: FJMResidual-v0 keywords of training (with ``start="snapshot"`` and 2 s episodes in train.py).
TRAIN_ENV: dict[str, Any] = {"scenario": "randomized"}

#: Seeds of the periodic evaluation during training (never used by the held-out suite).
VALIDATION_SEEDS = (900_001, 900_002, 900_003, 900_004)

_PAPER_W2 = PAPER_DISTURBANCE["w2"]

#: name -> (description, FJM-v0 keywords, seeds). Seeds matter only where noise is on.
HELDOUT_CASES: dict[str, tuple[str, dict[str, Any], tuple[int, ...]]] = {
    "paper": ("Section 5.2 as published", {"scenario": "paper"}, (0,)),
    "fast-disturbance": (
        "sinusoids at 5 Hz and 4 Hz (training: 0.2-3 Hz)",
        {"disturbance": {"w1": [{"kind": "sine", "amplitude": 0.3, "frequency": 5.0}],
                         "w2": [{"kind": "velocity", "gain": 0.1}, {"kind": "cosine", "amplitude": 0.3, "frequency": 4.0}]}},
        (0,),
    ),
    "strong-disturbance": (
        "a 1.5 N·m link sinusoid at 0.7 Hz (training: <= 0.9 N·m in total)",
        {"disturbance": {"w1": [{"kind": "sine", "amplitude": 1.5, "frequency": 0.7}], "w2": _PAPER_W2}},
        (0,),
    ),
    "steps-and-friction": (
        "load steps and Coulomb/viscous friction (training: sinusoids only)",
        {"disturbance": {
            "w1": [{"kind": "step", "amplitude": 0.2, "time": 3.0}, {"kind": "step", "amplitude": -0.4, "time": 6.0},
                   {"kind": "coulomb", "level": 0.05}],
            "w2": [{"kind": "viscous", "coefficient": 0.05}, {"kind": "coulomb", "level": 0.02},
                   {"kind": "step", "amplitude": 0.1, "time": 4.5}]}},
        (0,),
    ),
    "heavy-load": ("true link mass and inertia x1.8 (training: x1-x1.5)", {"scenario": "load-mass", "load_mass_ratio": (1.8, 1.8)}, (0,)),
    "light-load": ("true link mass and inertia x0.92 (training: >= x0.95; RBCFC diverges below ~x0.88)",
                   {"scenario": "load-mass", "load_mass_ratio": (0.92, 0.92)}, (0,)),
    "noise": ("1 mrad / 1 mrad/s Gaussian measurement noise (training: none)", {"noise_std": 1e-3}, (0, 1, 2)),
    "step-reference": (
        "a quintic step 0 -> 0.8 rad at 3 s over 1.5 s (training: multi-sines)",
        {"reference": {"kind": "quintic-step", "initial": 0.0, "final": 0.8, "start": 3.0, "duration": 1.5}},
        (0,),
    ),
    "fast-reference": (
        "y_d = 0.3 sin(2π·0.8 t) (training: <= 0.5 Hz)",
        {"reference": {"kind": "sine", "amplitude": 0.3, "frequency": 0.8}},
        (0,),
    ),
}


def case_env_kwargs(name: str) -> dict[str, Any]:
    """FJM-v0 keywords of a held-out case (scenario included)."""
    if name not in HELDOUT_CASES:
        raise ValueError(f"unknown held-out case {name!r}; allowed: {sorted(HELDOUT_CASES)}")
    kwargs = dict(HELDOUT_CASES[name][1])
    kwargs.setdefault("scenario", "paper")
    return kwargs
