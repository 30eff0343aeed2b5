"""Second-order command filter with magnitude and rate limits (Farrell, Polycarpou, Sharma, Dong,
"Command filtered backstepping", IEEE TAC 54(6), 2009, Figure 1).

``ż = z_d``, ``ż_d = 2ζω_n ( S_R( (ω_n/(2ζ)) [S_M(α) − z] ) − z_d )``

with ``S_M`` the saturation of the input to ``[lo, hi]`` and ``S_R`` the saturation of the rate
command to ``[−R, R]``. Inside the linear range (``lo ≤ α ≤ hi`` and
``|ω_n/(2ζ)·(α − z)| ≤ R``) this is the paper's filter (4),
``ż_d = −2ζω_n z_d − ω_n²(z − α)``; the rate command ``ρ = S_R(…)`` is what ``z_d`` follows with
the time constant ``1/(2ζω_n)``, so ``|z_d| ≤ R`` at all times (from ``|z_d(0)| ≤ R``), and ``z``
follows ``S_M(α)``.

Discretisation (held input, as :mod:`fjm_agents.blocks.command_filter`): at every sample the mode is
chosen from the state and the held input. In the linear mode the step is exactly
:func:`fjm_agents.blocks.command_filter.command_filter_step` with ``S_M(α)`` held (the same floating-point
operations, so the same numbers as the unlimited filter whenever no limit acts); in the
rate-limited mode the rate command ``±R`` is held and ``z_d → ±R`` is integrated exactly (a first
order lag, ``z`` its integral). A switch of mode inside a period is taken at the next sample; the
rate output is then kept within ``±R`` at the sample (the continuous filter guarantees it; the held
discretisation could overshoot it by O(ω_n dt)).

The magnitude limit acts on the filter's *input*: the output ``z`` approaches a limit as the
linear filter's free response does and may overshoot it by at most
:func:`magnitude_overshoot_bound` (0 for ``ζ ≥ 1``).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import expm

from fjm_agents.blocks.command_filter import command_filter_matrices, command_filter_step
from fjm_gym._jit import njit_inline

__all__ = ["limited_command_filter_matrices", "limited_command_filter_step", "magnitude_overshoot_bound",
           "LCF_SIZE"]

#: Length of the vector from :func:`limited_command_filter_matrices`: the 6 linear ZOH entries of
#: :func:`fjm_agents.blocks.command_filter.command_filter_matrices`, then ``ω_n/(2ζ)`` and the 3 ZOH
#: entries of the rate-limited mode.
LCF_SIZE = 10


def limited_command_filter_matrices(omega_n: float, zeta: float, dt: float) -> np.ndarray:
    """``[Φ00, Φ01, Φ10, Φ11, Γ0, Γ1, ω_n/(2ζ), e, a0, a1]``: the linear filter's ZOH matrices
    (as :func:`fjm_agents.blocks.command_filter.command_filter_matrices`), the gain of the rate command and
    the exact step of the rate-limited mode with the rate command ``ρ`` held:
    ``z_d(t+dt) = e·z_d + (1 − e)·ρ``, ``z(t+dt) = z + a0·z_d + a1·ρ``.

    :param omega_n: bandwidth ω_n (rad/s), > 0.
    :param zeta: damping ratio ζ, > 0.
    :param dt: control period (s), > 0.
    """
    linear = command_filter_matrices(omega_n, zeta, dt)  # validates the arguments
    a = 2.0 * zeta * omega_n
    # ż = z_d, ż_d = a (ρ − z_d) with ρ held: the exact transition of [z, z_d, ρ].
    e = expm(np.array([[0.0, 1.0, 0.0], [0.0, -a, a], [0.0, 0.0, 0.0]]) * dt)
    return np.concatenate([linear, [omega_n / (2.0 * zeta), e[1, 1], e[0, 1], e[0, 2]]])


def magnitude_overshoot_bound(omega_n: float, zeta: float, rate: float) -> float:
    """Largest amount by which the continuous filter's output ``z`` can pass a magnitude limit it
    approaches (from within the rate limit ``R``): the filter enters its linear mode at the
    distance ``2ζR/ω_n`` from the limit with ``|z_d| ≤ R``, and the linear free response from there
    overshoots by at most ``(R/ω_n)·max_τ (|ψ(τ)| − 2ζφ(τ))``, φ and ψ the unit responses of
    ``ë + 2ζė + e = 0`` (time ``τ = ω_n t``) to a unit initial position and velocity.

    :param omega_n: bandwidth ω_n (rad/s), > 0.
    :param zeta: damping ratio ζ, > 0.
    :param rate: rate limit R, > 0.
    """
    if zeta >= 1.0:
        return 0.0
    wd = math.sqrt(1.0 - zeta * zeta)
    tau = np.linspace(0.0, 4.0 * math.pi / wd, 200_001)
    decay = np.exp(-zeta * tau)
    phi = decay * (np.cos(wd * tau) + zeta / wd * np.sin(wd * tau))
    psi = decay * np.sin(wd * tau) / wd
    return float(rate / omega_n * max(0.0, np.max(np.abs(psi) - 2.0 * zeta * phi)))


@njit_inline
def limited_command_filter_step(z, zd, alpha, lo, hi, rate, m):
    """One control period of the limited filter with ``alpha`` held; returns ``(z, z_d)``.

    :param lo: lower magnitude limit of the input (``-inf``: none).
    :param hi: upper magnitude limit of the input (``inf``: none), ``lo ≤ hi``.
    :param rate: rate limit R > 0 (``inf``: none).
    :param m: :func:`limited_command_filter_matrices`.
    """
    target = alpha
    if target > hi:
        target = hi
    elif target < lo:
        target = lo
    rho = m[6] * (target - z)
    if rho > rate:
        rho = rate
    elif rho < -rate:
        rho = -rate
    else:
        z1, zd1 = command_filter_step(z, zd, target, m)
        if zd1 > rate:
            zd1 = rate
        elif zd1 < -rate:
            zd1 = -rate
        return z1, zd1
    return z + m[8] * zd + m[9] * rho, m[7] * zd + (1.0 - m[7]) * rho
