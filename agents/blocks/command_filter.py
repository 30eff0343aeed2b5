"""Second-order command filter (SCF), eq. (4) of the paper.

``ż = z_d``, ``ż_d = −2ζω_n z_d − ω_n² (z − α)``: ``z`` follows α and ``z_d`` is the derivative
obtained by integration (Figure 2). Over one control period the input α is held, so the
filter is a linear time-invariant system with a held input, integrated *exactly* by the
zero-order-hold transition matrices computed once here (no integration error to tune).
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm

from fjm_gym._jit import njit_inline

__all__ = ["command_filter_matrices", "command_filter_step"]


def command_filter_matrices(omega_n: float, zeta: float, dt: float) -> np.ndarray:
    """``[Φ00, Φ01, Φ10, Φ11, Γ0, Γ1]`` with ``[z, z_d](t+dt) = Φ [z, z_d](t) + Γ α``.

    :param omega_n: bandwidth ω_n (rad/s), > 0.
    :param zeta: damping ratio ζ, > 0.
    :param dt: control period (s), > 0.
    """
    for name, v in (("omega_n", omega_n), ("zeta", zeta), ("dt", dt)):
        if not np.isfinite(v) or v <= 0:
            raise ValueError(f"{name} must be finite and > 0, got {v!r}")
    a = np.array([[0.0, 1.0, 0.0], [-omega_n**2, -2.0 * zeta * omega_n, omega_n**2], [0.0, 0.0, 0.0]])
    e = expm(a * dt)
    return np.array([e[0, 0], e[0, 1], e[1, 0], e[1, 1], e[0, 2], e[1, 2]])


@njit_inline
def command_filter_step(z, zd, alpha, m):
    """One control period of the filter with input ``alpha`` held; returns ``(z, z_d)``."""
    return m[0] * z + m[1] * zd + m[4] * alpha, m[2] * z + m[3] * zd + m[5] * alpha
