"""Fuzzy basis functions ψ1 of the AFCFC (53), reconstructed (reading note 13).

Two inputs, the measured link angle x1 and link speed x2; on each, ``n`` Gaussian
membership functions ``μ_j(s) = exp(−(s − c_j)² / (2σ²))`` with centres ``c_j`` evenly
spaced over ``[−span, span]``; the rule base is their full product (``n²`` rules), normalised:
``ψ_ab = μ_a(x1) μ_b(x2) / Σ μ_a(x1) μ_b(x2)``. Only ``ψᵀψ`` enters (53); it is separable:
``ψᵀψ = (Σ μ_a²)(Σ μ_b²) / ((Σ μ_a)(Σ μ_b))²``, so it costs 2n exponentials, not n².
"""

from __future__ import annotations

import math

from fjm_gym._jit import njit

__all__ = ["psi_squared_norm"]


@njit
def _sums(s, n, span, sigma):
    total = 0.0
    total_sq = 0.0
    for j in range(n):
        c = -span + 2.0 * span * j / (n - 1) if n > 1 else 0.0
        mu = math.exp(-((s - c) ** 2) / (2.0 * sigma * sigma))
        total += mu
        total_sq += mu * mu
    return total, total_sq


@njit
def psi_squared_norm(x1, x2, n, span1, sigma1, span2, sigma2):
    """``ψ1ᵀψ1`` for inputs ``(x1, x2)``; in ``[1/n², 1]``."""
    a, a2 = _sums(x1, n, span1, sigma1)
    b, b2 = _sums(x2, n, span2, sigma2)
    den = a * b
    if den < 1e-300:  # both inputs far outside the rule base: one rule dominates
        return 1.0
    return a2 * b2 / (den * den)
