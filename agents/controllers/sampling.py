"""The sampling limit of a reference controller: the longest control period it is stable at.

The paper's controllers are continuous-time designs; FJM-v0 runs them sampled, the torque held
over each control period ``dt`` (zero-order hold). Fast inner loops then go unstable once ``dt``
is too long: the RBCFC's motor loop feeds back the motor speed with gain ``k4/J = 16000 1/s``
(Section 5 gains), and the held loop ``x4 ← (1 − dt·k4/J)·x4`` is stable only for
``dt < 2J/k4 = 1.25e-4 s`` (reading note 14). Beyond the limit the closed loop either diverges
within milliseconds or chatters between ±``u_max`` at every step, which is never what the
paper's controller does.

:func:`sampling_limit` finds each controller's limit from its own gains and nominal model, so it
holds for any gains (and for the CBC and AFCFC, whose fastest loops are not the motor loop
alone): it linearises one control period of the sampled closed loop — the nominal plant
(disturbance-free, zero-order-hold exact) and the controller's compiled step with all its
internal states (observers, command filters, compensation, adaptation) — at the origin with a
zero reference, and returns the largest ``dt`` at which every eigenvalue of that map lies inside
the unit circle. With the Section 5 gains: RBCFC 1.2500e-4 s, CBC 1.2110e-4 s (its motor loop
also feeds back ``J(k1 + k2/I + k3)·x4`` through the analytic α̇3), AFCFC 1.153e-3 s (its motor
loop is slow, ``k4 = 8 1/s``; its command filters' loop through α3 sets the limit).

Constructing a controller whose ``dt`` exceeds its limit emits a :class:`SamplingWarning`
(``sampling_check="warn"``, the default: the run is legitimate for studying the failure, but
never silent); ``sampling_check="error"`` refuses with ``ValueError`` and ``"ignore"`` skips the
check.

The same linearisation with the env's *true* plant in place of the nominal one
(:func:`true_plant_radius`) tells whether a controller can hold a plant that differs from its
model. When a controller meets an env whose true plant differs from its nominal model (a
robustness study: ``nominal_params`` other than ``params``, a load-mass or stiffness sweep), a
spectral radius ≥ 1 there emits a :class:`ModelMismatchWarning`
(:meth:`fjm_agents.controllers.policy.ReferencePolicy.check_env`): the episode is expected to diverge,
because of the mismatch and not of the integrator (``tests/test_controller_env.py``: a true
stiffness far below the nominal is warned of and diverges, a heavier load within the gains'
margin is not and does not; the load-mass sweep of the compiled core's page shows the same).
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
import warnings
from pathlib import Path
from typing import Any

import numpy as np
from scipy.linalg import expm

from fjm_gym.params import param_differences

__all__ = ["SamplingWarning", "ModelMismatchWarning", "SAMPLING_CHECKS", "sampling_limit", "sampled_spectral_radius",
           "check_sampling", "true_plant_radius", "check_true_plant"]

#: Values of a controller's ``sampling_check`` argument.
SAMPLING_CHECKS = ("warn", "error", "ignore")

#: Range searched for the limit (s): from 1 µs to 1 s.
_DT_MIN, _DT_MAX = 1e-6, 1.0


class SamplingWarning(UserWarning):
    """A controller was built for a control period beyond its sampling limit (:func:`sampling_limit`)."""


class ModelMismatchWarning(UserWarning):
    """A controller's sampled closed loop with an env's true plant is unstable at the origin
    (:func:`true_plant_radius` ≥ 1): its nominal model differs from that plant beyond what its gains
    tolerate, so the episode is expected to diverge."""


def _plant_a(p: Any) -> np.ndarray:
    """The plant (1) linearised at the origin, no disturbance, with the held torque as a fifth
    state: ``[A B; 0 0]`` (5×5)."""
    mgl = p.M * p.g * p.L
    a = np.zeros((5, 5))
    a[0, 1] = 1.0
    a[1, 0], a[1, 2] = -(p.K + mgl) / p.I, p.K / p.I
    a[2, 3] = 1.0
    a[3, 0], a[3, 2], a[3, 4] = p.K / p.J, -p.K / p.J, 1.0 / p.J
    return a


def _plant_zoh(p: Any, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold matrices of the nominal plant (1) linearised at the origin, no disturbance."""
    e = expm(_plant_a(p) * dt)
    return e[:4, :4], e[:4, 4]


def _radius(cls: type, constants: np.ndarray, u_max: float, nominal: Any, dt: float) -> float:
    """Spectral radius of one period of the sampled closed loop of controller class ``cls``
    (its compiled step, through its ``batch_kernel()``), linearised at the origin."""
    from fjm_agents.controllers.registry import spec_of

    records = spec_of(cls.kind).records
    ad, bd = _plant_zoh(nominal, dt)
    act_batch = cls.batch_kernel()
    obs = np.zeros((1, 9))  # the state, then a zero reference
    action = np.empty((1, 1), dtype=np.float32)
    n_int = records.internal_states(records.new_state(1)).shape[1]  # (the signals are outputs only)
    n = 4 + n_int

    def period(z: np.ndarray) -> np.ndarray:
        s = records.new_state(1)
        records.set_internal_states(s, z[None, 4:])
        s["fresh"] = 0  # a running controller, not its first step
        x = z[:4]
        obs[0, :4] = x
        act_batch(s, constants, obs, u_max, action)
        u = s[0]["sig"]["torque"]  # the torque the step returns
        return np.concatenate([ad @ x + bd * u, records.internal_states(s)[0]])

    # Central differences: the loop is linear near the origin up to float32 action rounding,
    # a relative 6e-8 of each column, far below what decides stability.
    eps = 1e-6
    jac = np.empty((n, n))
    for j in range(n):
        e = np.zeros(n)
        e[j] = eps
        jac[:, j] = (period(e) - period(-e)) / (2 * eps)
    # A state the controller does not use (e.g. the AFCFC's θ̂ in the RBCFC) only holds itself:
    # its eigenvalue 1 says nothing about the loop.
    eye = np.eye(n)
    keep = [j for j in range(n) if j < 4 or not np.array_equal(jac[:, j], eye[j])]
    return float(np.max(np.abs(np.linalg.eigvals(jac[np.ix_(keep, keep)]))))


def _rebuild(policy: Any, dt: float) -> Any:
    """The same controller (gains, nominal model, u_max) built for period ``dt``."""
    return type(policy)(nominal=policy.nominal, dt=dt, u_max=policy.u_max, sampling_check="ignore", **policy.gains)


def sampled_spectral_radius(policy: Any, dt: float | None = None) -> float:
    """Spectral radius of one control period of ``policy``'s sampled closed loop with its nominal
    plant, linearised at the origin (< 1: stable).

    :param policy: an :class:`fjm_agents.controllers.policy.ReferencePolicy` (any registered controller).
    :param dt: control period (s); None: the policy's own.
    """
    if dt is not None and dt != policy.dt:
        policy = _rebuild(policy, dt)
    return _cached_radius(type(policy), policy.constants.tobytes(), policy.u_max, policy.nominal, policy.dt)


#: The radii of the package's controllers with their default gains and each shipped preset on
#: FJM-v0's defaults, computed ahead (``python -m fjm_agents.controllers.sampling`` writes them;
#: ``tests/test_sampling.py`` recomputes each): a first construction then needs no compiled
#: ``predict``, which would add seconds to a first ``simulate`` (``python benchmarks/bench_compile.py``).
RADII_FILE = Path(__file__).with_name("sampling_radii.json")


def _radius_key(kind: str, constants: bytes, u_max: float, nominal: Any, dt: float) -> str:
    """What a radius depends on: the controller, its constants record (gains and their derived
    coefficients, bit for bit), its torque scale, its nominal model and its period."""
    h = hashlib.sha256()
    for part in (kind.encode(), constants, np.float64(u_max).tobytes(), nominal.as_array().tobytes(),
                 np.float64(dt).tobytes()):
        h.update(len(part).to_bytes(8, "little") + part)
    return h.hexdigest()[:32]


@functools.lru_cache(maxsize=1)
def _shipped_radii() -> dict[str, float]:
    try:
        return {key: entry["radius"] for key, entry in json.loads(RADII_FILE.read_text())["radii"].items()}
    except (OSError, ValueError, KeyError, TypeError):
        return {}


@functools.lru_cache(maxsize=1024)
def _cached_radius(cls: type, constants: bytes, u_max: float, nominal: Any, dt: float) -> float:
    # Every construction checks its controller: a vector env or a sweep builds the same one often.
    from fjm_agents.controllers.registry import spec_of

    shipped = _shipped_radii().get(_radius_key(cls.kind, constants, u_max, nominal, dt))
    if shipped is not None:
        return shipped
    dtype = spec_of(cls.kind).records.constants
    return _radius(cls, np.frombuffer(constants, dtype=dtype).copy(), u_max, nominal, dt)


def shipped_radius_entries() -> dict[str, dict[str, Any]]:
    """The entries of :data:`RADII_FILE`, computed: every registered controller with its default
    gains and with each of its presets, built for ``gym.make("fjm_gym:FJM-v0")``."""
    import gymnasium as gym

    from fjm_agents.controllers.presets import available_presets
    from fjm_agents.controllers.registry import POLICIES

    env = gym.make("fjm_gym:FJM-v0")
    entries = {}
    for name, cls in POLICIES.items():
        for preset in (None, *available_presets(name)):
            policy = cls(env, preset=preset, sampling_check="ignore")
            key = _radius_key(name, policy.constants.tobytes(), policy.u_max, policy.nominal, policy.dt)
            entries[key] = {"controller": name, "preset": preset,
                            "radius": _radius(cls, policy.constants, policy.u_max, policy.nominal, policy.dt)}
    return entries


def main() -> None:
    """Write :data:`RADII_FILE` (``python -m fjm_agents.controllers.sampling``)."""
    entries = shipped_radius_entries()
    RADII_FILE.write_text(json.dumps({"command": "python -m fjm_agents.controllers.sampling", "radii": entries},
                                     indent=1) + "\n")
    print(f"wrote {len(entries)} radii to {RADII_FILE}")


@functools.lru_cache(maxsize=256)
def _limit(cls: type, gains: tuple, nominal: Any, u_max: float) -> float:
    def stable(dt: float) -> bool:
        pol = cls(nominal=nominal, dt=dt, u_max=u_max, sampling_check="ignore", **dict(gains))
        return _radius(cls, pol.constants, u_max, nominal, dt) < 1.0

    grid = np.geomspace(_DT_MIN, _DT_MAX, 61)  # 10 points per decade
    if not stable(grid[0]):
        return 0.0
    lo = grid[0]
    for hi in grid[1:]:
        if not stable(hi):
            break
        lo = hi
    else:
        return math.inf
    for _ in range(24):  # bisection in log dt: relative precision 1e-7
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if stable(mid) else (lo, mid)
    return float(lo)


def sampling_limit(policy: Any) -> float:
    """The longest control period (s) at which ``policy``'s sampled closed loop is stable.

    Derived from the controller's gains and nominal model (not from its current ``dt``): the
    largest ``dt`` in [1e-6, 1] s for which one zero-order-hold period of controller + nominal
    plant, linearised at the origin (zero reference, no disturbance), has all eigenvalues inside
    the unit circle; found on a logarithmic grid (10 points per decade) refined by bisection to a
    relative 1e-7. ``0.0`` means unstable even at 1 µs (the gains do not stabilise the nominal
    plant), ``inf`` stable up to 1 s. For the RBCFC's Section 5 gains it equals the motor-loop
    bound ``2J/k4`` = 1.25e-4 s of reading note 14 to 0.01 %.

    :param policy: an :class:`fjm_agents.controllers.policy.ReferencePolicy` (any registered controller).
    """
    gains = tuple(sorted(policy.gains.items()))
    return _limit(type(policy), gains, policy.nominal, float(policy.u_max))


def check_sampling(policy: Any, mode: str, stacklevel: int = 3) -> None:
    """Warn (``mode="warn"``), raise ``ValueError`` (``"error"``) or do nothing (``"ignore"``)
    when ``policy.dt`` exceeds its :func:`sampling_limit`."""
    if mode == "ignore" or sampled_spectral_radius(policy) < 1.0:
        return
    limit = sampling_limit(policy)
    name = type(policy).__name__
    if limit > 0:
        where, fix = f"beyond its sampling limit {limit:.4g} s", f"use dt < {limit:.4g} s or lower the gains"
    else:
        where, fix = "but its gains do not stabilise the nominal plant at any control period", "change the gains"
    msg = (f"{name} built for dt={policy.dt:g} s, {where}: its sampled closed loop is unstable "
           f"(it diverges or chatters at ±u_max); {fix}. sampling_check='ignore' runs it anyway, "
           f"'error' refuses.")
    if mode == "error":
        raise ValueError(msg)
    warnings.warn(msg, SamplingWarning, stacklevel=stacklevel)


def _plant_zoh_series(p: Any, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_plant_zoh` by a Taylor series with scaling and squaring in NumPy (the same matrices
    to ~1e-14): scipy's ``expm`` of a 5×5 goes through OpenBLAS, whose threads on a busy machine
    make it far too slow for a check made at every reset."""
    a = _plant_a(p) * dt
    squarings = max(0, math.ceil(math.log2(max(np.abs(a).sum(axis=1).max(), 1e-300) / 0.25)))
    a /= 2.0 ** squarings
    term, e = np.eye(5), np.eye(5)
    for k in range(1, 18):  # |a| <= 1/4: the remainder is below 1e-16 of e
        term = term @ a / k
        e += term
    for _ in range(squarings):
        e = e @ e
    return e[:4, :4], e[:4, 4]


@functools.lru_cache(maxsize=256)
def _step_jacobian(cls: type, constants: bytes, u_max: float) -> tuple[np.ndarray, np.ndarray]:
    """The Jacobian of one control step of controller class ``cls`` (its compiled step) at the
    origin with a zero reference: rows the torque and the internal states after the step,
    columns the state ``x`` then the internal states before it; and the indices of the columns
    kept (as :func:`_radius`: a state that only holds itself says nothing about the loop). It does
    not depend on the plant, so one serves every true plant."""
    from fjm_agents.controllers.registry import spec_of

    records = spec_of(cls.kind).records
    c = np.frombuffer(constants, dtype=records.constants).copy()
    act_batch = cls.batch_kernel()
    obs = np.zeros((1, 9))
    action = np.empty((1, 1), dtype=np.float32)
    n_int = records.internal_states(records.new_state(1)).shape[1]
    n = 4 + n_int

    def step(z: np.ndarray) -> np.ndarray:
        s = records.new_state(1)
        records.set_internal_states(s, z[None, 4:])
        s["fresh"] = 0
        obs[0, :4] = z[:4]
        act_batch(s, c, obs, u_max, action)
        return np.concatenate([[s[0]["sig"]["torque"]], records.internal_states(s)[0]])

    eps = 1e-6  # as _radius
    jac = np.empty((1 + n_int, n))
    for j in range(n):
        e = np.zeros(n)
        e[j] = eps
        jac[:, j] = (step(e) - step(-e)) / (2 * eps)
    eye = np.eye(n_int)
    keep = np.array([j for j in range(n) if j < 4 or jac[0, j] != 0.0 or not np.array_equal(jac[1:, j], eye[j - 4])])
    return jac, keep


def true_plant_radius(policy: Any, params: Any, dt: float | None = None) -> float:
    """Spectral radius of one control period of ``policy``'s sampled closed loop with the plant
    ``params`` (an :class:`fjm_gym.params.FJMParams`, e.g. an env's ``true_params``) in place of
    its nominal model, linearised at the origin with a zero reference (< 1: stable). With
    ``params`` equal to the nominal model it is :func:`sampled_spectral_radius` (to rounding: the
    controller's step is differentiated apart from the plant's, once for every plant).

    :param policy: an :class:`fjm_agents.controllers.policy.ReferencePolicy`.
    :param params: the plant.
    :param dt: control period (s); None: the policy's (another: the same controller built for it,
        as :func:`sampled_spectral_radius` does).
    """
    if dt is not None and dt != policy.dt:
        policy = _rebuild(policy, dt)
    dt = policy.dt
    jac, keep = _step_jacobian(type(policy), policy.constants.tobytes(), float(policy.u_max))
    ad, bd = _plant_zoh_series(params, dt)
    n = jac.shape[1]
    loop = np.zeros((n, n))
    loop[:4, :4] = ad
    loop[:4] += np.outer(bd, jac[0])  # x+ = Ad x + Bd u(x, s)
    loop[4:] = jac[1:]
    return float(np.max(np.abs(np.linalg.eigvals(loop[np.ix_(keep, keep)]))))


def check_true_plant(policy: Any, params: Any, dt: float | None = None, stacklevel: int = 2) -> float:
    """Emit a :class:`ModelMismatchWarning` when ``policy``'s sampled closed loop with the true
    plant ``params`` is unstable (:func:`true_plant_radius` ≥ 1, as :func:`check_sampling`
    judges the nominal loop); returns the radius."""
    radius = true_plant_radius(policy, params, dt)
    if radius >= 1.0:
        warnings.warn(
            f"{type(policy).__name__}'s sampled closed loop with the env's true plant is unstable (spectral radius "
            f"{radius:.6g} >= 1, linearised at the origin): its nominal model differs from the true plant in "
            f"{param_differences(policy.nominal, params, 'nominal', 'true')}, beyond what its gains tolerate, so "
            f"the episode is expected to diverge, because of that model mismatch (not of the integrator). "
            f"env_check='ignore' skips this check.", ModelMismatchWarning, stacklevel=stacklevel + 1)
    return radius


if __name__ == "__main__":
    main()
