"""Reduced-order extended state observer (RESO), eqs. (6)–(9) of the paper.

For a measured velocity ``v`` with ``v̇ = f + d`` (``f`` known, ``d`` unknown):
``d̂ = p + β v``, ``ṗ = −β p − β² v − β f``, which gives ``d̃̇ = −β d̃ − ḋ`` (eqs. (12)–(13)).

* plain RESO (6)/(7): ``f = x3`` (link) or ``f = u/J`` (motor); d̂ then also contains g1 or g2;
* model-assisted RESO (8)/(9): ``f = x3 + g1(x)`` or ``f = u/J + g2(x)``.

Over one control period the measurement and the torque are held, so ``p`` obeys a scalar
linear ODE with a constant input, integrated exactly:
``p(t+dt) = e^{−β dt} p + (1 − e^{−β dt}) (−β v − f)``.
"""

from __future__ import annotations

import math

from fjm_gym._jit import njit_inline

__all__ = ["reso_decay", "reso_estimate", "reso_step"]


def reso_decay(beta: float, dt: float) -> float:
    """``e^{−β dt}``, the per-period decay the kernel uses.

    :param beta: observer gain β (1/s), > 0.
    :param dt: control period (s), > 0.
    """
    if not math.isfinite(beta) or beta <= 0:
        raise ValueError(f"beta must be finite and > 0, got {beta!r}")
    return math.exp(-beta * dt)


@njit_inline
def reso_estimate(p, beta, v):
    """``d̂ = p + β v``."""
    return p + beta * v


@njit_inline
def reso_step(p, beta, decay, v, f):
    """``p`` after one control period with the measured velocity ``v`` and known part ``f`` held."""
    return decay * p + (1.0 - decay) * (-beta * v - f)
