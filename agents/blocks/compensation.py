"""Error compensation system, eq. (16) of the paper (and its AFCFC variant).

``ξ̇1 = −c1 ξ1 + ξ2 + (z1 − α1)``
``ξ̇2 = −c2 ξ2 + κ [ξ3 + (z2 − α2)]``
``ξ̇3 = −c3 ξ3 + ξ4 + (z3 − α3)``
``ξ̇4 = −c4 ξ4``

RBCFC (16): ``c = (k1, k2/I, k3, k4)``, ``κ = K/I``; reading note 5 (``c4 = k4/J``) is an
option (with ``ξ4(0) = 0`` it changes nothing). The filter errors ``z_i − α_i`` are held over a
control period, so the system is integrated exactly by zero-order-hold matrices.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm

from fjm_gym._jit import njit_inline

__all__ = ["compensation_matrices", "compensation_step", "anti_windup_column"]


def _compensation_system(rates, coupling: float) -> np.ndarray:
    """The 4×4 matrix of (16): ``ξ̇ = A ξ + …``."""
    c1, c2, c3, c4 = (float(r) for r in rates)
    if min(c1, c2, c3, c4) <= 0:
        raise ValueError(f"compensation rates must be > 0, got {rates!r}")
    a = np.zeros((4, 4))
    a[0, 0], a[0, 1] = -c1, 1.0
    a[1, 1], a[1, 2] = -c2, coupling
    a[2, 2], a[2, 3] = -c3, 1.0
    a[3, 3] = -c4
    return a


def compensation_matrices(rates, coupling: float, dt: float) -> np.ndarray:
    """Flattened ``[Φ (4×4), Γ (4×3)]`` with ``ξ(t+dt) = Φ ξ + Γ (z − α)``.

    :param rates: ``(c1, c2, c3, c4)``, each > 0.
    :param coupling: κ, the gain of ``ξ3 + (z2 − α2)`` in ``ξ̇2`` (``K/I``).
    :param dt: control period (s).
    """
    a = np.zeros((7, 7))
    a[:4, :4] = _compensation_system(rates, coupling)
    a[0, 4], a[1, 5], a[2, 6] = 1.0, coupling, 1.0
    e = expm(a * dt)
    return np.concatenate([e[:4, :4].ravel(), e[:4, 4:].ravel()])


def anti_windup_column(rates, coupling: float, dt: float) -> np.ndarray:
    """The ZOH input column ``γ`` (4,) of an input ``w`` held on ``ξ̇4 = −c4 ξ4 + w`` (the
    saturation-aware RBCFC's anti-windup term): ``ξ(t+dt) = Φ ξ + Γ (z − α) + γ w``.

    :param rates: ``(c1, c2, c3, c4)``, each > 0.
    :param coupling: κ as in :func:`compensation_matrices`.
    :param dt: control period (s).
    """
    a = np.zeros((5, 5))
    a[:4, :4] = _compensation_system(rates, coupling)
    a[3, 4] = 1.0
    return expm(a * dt)[:4, 4].copy()


@njit_inline
def compensation_step(xi, f1, f2, f3, m):
    """Advance ``xi`` (4,) in place over one period with filter errors ``f_i = z_i − α_i`` held."""
    x0, x1, x2, x3 = xi[0], xi[1], xi[2], xi[3]
    for r in range(4):
        xi[r] = (m[4 * r] * x0 + m[4 * r + 1] * x1 + m[4 * r + 2] * x2 + m[4 * r + 3] * x3
                 + m[16 + 3 * r] * f1 + m[17 + 3 * r] * f2 + m[18 + 3 * r] * f3)
