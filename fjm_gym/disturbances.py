"""Lumped disturbances w1 (link side, mismatched) and w2 (motor side, matched).

A disturbance is a *spec* (a preset name or a dict) compiled to a float64 table of terms that
the plant kernel evaluates. Each row is ``[channel, kind, a, b, c]`` with ``channel`` 0 for w1
(torque on the link, velocity = q̇) and 1 for w2 (torque on the motor, velocity = θ̇):

=====================  ===============================  ===================================
spec ``kind``          keys (defaults)                  torque (N·m)
=====================  ===============================  ===================================
``constant``           ``value``                        ``value``
``sine``               ``amplitude``, ``frequency``     ``amplitude·sin(2π·frequency·t + phase)``
                       (Hz), ``phase`` (rad, 0)
``cosine``             as ``sine``                      ``amplitude·cos(2π·frequency·t + phase)``
``step``               ``amplitude``, ``time`` (s)      ``amplitude`` for ``t ≥ time``, else 0
``velocity``           ``gain``                         ``gain·v`` (paper's ``0.1 θ̇``; > 0 feeds energy)
``viscous``            ``coefficient`` (≥ 0)            ``−coefficient·v`` (viscous friction)
``coulomb``            ``level`` (≥ 0),                 ``−level·tanh(v / smoothing)`` (smoothed
                       ``smoothing`` (rad/s, 1e-3)      Coulomb friction, keeps RK4 accurate)
``cos_velocity``       ``gain``                         ``gain·cos(v)`` (paper's ``0.005 cos q̇``)
=====================  ===============================  ===================================

A full spec is ``{"w1": [term, ...], "w2": [term, ...], "scale": 1.0}``; ``scale`` multiplies both
channels. Presets: ``"paper"`` (eq. (51)), ``"none"``. A random family
``{"kind": "random", ...}`` (see :func:`draw_random_disturbance`) is drawn per reset from the
env's RNG, or from its own ``seed`` when one is given, so a held-out disturbance is fixed.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from fjm_gym._jit import njit, njit_inline

__all__ = [
    "DISTURBANCE_PRESETS",
    "compile_disturbance",
    "draw_random_disturbance",
    "is_random_disturbance",
    "evaluate_disturbance",
    "disturbance_time_part",
    "state_dependent_rows",
    "disturbance_time_sums",
    "disturbance_state_part",
]

KIND_CONSTANT, KIND_SINE, KIND_STEP, KIND_VELOCITY, KIND_COULOMB, KIND_COS_VELOCITY = 0, 1, 2, 3, 4, 5

_TERM_KEYS: dict[str, dict[str, Any]] = {
    # kind -> {key: default or None when required}
    "constant": {"value": None},
    "sine": {"amplitude": None, "frequency": None, "phase": 0.0},
    "cosine": {"amplitude": None, "frequency": None, "phase": 0.0},
    "step": {"amplitude": None, "time": None},
    "velocity": {"gain": None},
    "viscous": {"coefficient": None},
    "coulomb": {"level": None, "smoothing": 1e-3},
    "cos_velocity": {"gain": None},
}

#: Eq. (51): w1 = 0.005 cos q̇ + 0.3 sin 2πt, w2 = 0.1 θ̇ + 0.3 cos 2πt (kept as printed, reading note 6).
PAPER_DISTURBANCE: dict[str, Any] = {
    "w1": [{"kind": "cos_velocity", "gain": 0.005}, {"kind": "sine", "amplitude": 0.3, "frequency": 1.0}],
    "w2": [{"kind": "velocity", "gain": 0.1}, {"kind": "cosine", "amplitude": 0.3, "frequency": 1.0}],
    "scale": 1.0,
}

DISTURBANCE_PRESETS: dict[str, dict[str, Any]] = {
    "paper": PAPER_DISTURBANCE,
    "none": {"w1": [], "w2": [], "scale": 1.0},
}

_RANDOM_KEYS = {
    "kind": "random",
    "n_sines": 3,  # sinusoids per channel
    "w1_amplitude": 0.3,  # N·m, upper bound of each sinusoid's amplitude on the link
    "w2_amplitude": 0.3,  # N·m, on the motor
    "frequency": (0.2, 3.0),  # Hz, range of the sinusoids' frequencies
    "velocity_gain": (-0.1, 0.1),  # range of the w2 velocity gain (paper: +0.1)
    "cos_velocity_gain": (0.0, 0.01),  # range of the w1 cos(q̇) gain (paper: 0.005)
    "scale": 1.0,
    "seed": None,  # None: drawn from the env's RNG at every reset; an int: fixed disturbance
}


#: Upper bound of the number of terms a spec or a random family may have (``n_sines``, a
#: reference's ``n``): every term is evaluated at every RK4 stage.
MAX_TERMS = 1000


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TypeError(f"{where} must be a real number, got {value!r}")
    try:
        value = float(value)
    except OverflowError:
        raise ValueError(f"{where} must be finite, got {value!r}") from None
    if not math.isfinite(value):
        raise ValueError(f"{where} must be finite, got {value!r}")
    return value


def is_random_disturbance(spec: Any) -> bool:
    return isinstance(spec, Mapping) and spec.get("kind") == "random"


def _range(value: Any, where: str, low_bound: float | None = None) -> tuple[float, float]:
    """``value`` as a pair ``(low, high)`` of finite numbers with ``low <= high`` (and
    ``low >= low_bound`` when given), or an error naming ``where``."""
    bound = "" if low_bound is None else f"{low_bound:g} <= "
    what = f"{where} must be (low, high) with {bound}low <= high, got {value!r}"
    if isinstance(value, (str, bytes, Mapping)) or not isinstance(value, (Sequence, np.ndarray)) or len(value) != 2:
        raise TypeError(what)
    lo, hi = (_number(v, where) for v in value)
    if lo > hi or (low_bound is not None and lo < low_bound):
        raise ValueError(what)
    return lo, hi


def _seed(value: Any, where: str) -> int | None:
    if value is not None and (isinstance(value, bool) or not isinstance(value, (int, np.integer))):
        raise TypeError(f"{where} must be an int or None (an int >= 0), got {value!r}")
    if value is not None and value < 0:
        raise ValueError(f"{where} must be an int or None (an int >= 0), got {value!r}")
    return None if value is None else int(value)


def _check_keys(spec: Mapping, allowed: Sequence[str], where: str) -> None:
    unknown = set(spec) - set(allowed)
    if unknown:
        raise ValueError(f"unknown key(s) {sorted(unknown)} in {where}; allowed: {sorted(allowed)}")


def _term_row(channel: int, term: Any, where: str) -> list[float]:
    if not isinstance(term, Mapping) or "kind" not in term:
        raise ValueError(f"{where} must be a dict with a 'kind'; got {term!r}")
    kind = term["kind"]
    if kind not in _TERM_KEYS:
        raise ValueError(f"{where}: unknown disturbance kind {kind!r}; allowed: {sorted(_TERM_KEYS)}")
    keys = _TERM_KEYS[kind]
    _check_keys(term, ["kind", *keys], f"{where} (kind {kind!r})")
    v: dict[str, float] = {}
    for key, default in keys.items():
        if key not in term and default is None:
            raise ValueError(f"{where} (kind {kind!r}) needs key {key!r}; keys: {sorted(keys)}")
        v[key] = _number(term.get(key, default), f"{where}[{key!r}]")
    if kind == "constant":
        return [channel, KIND_CONSTANT, v["value"], 0.0, 0.0]
    if kind in ("sine", "cosine"):
        if v["frequency"] < 0:
            raise ValueError(f"{where}['frequency'] must be >= 0 Hz, got {v['frequency']}")
        phase = v["phase"] + (0.5 * math.pi if kind == "cosine" else 0.0)
        return [channel, KIND_SINE, v["amplitude"], 2.0 * math.pi * v["frequency"], phase]
    if kind == "step":
        return [channel, KIND_STEP, v["amplitude"], v["time"], 0.0]
    if kind == "velocity":
        return [channel, KIND_VELOCITY, v["gain"], 0.0, 0.0]
    if kind == "viscous":
        if v["coefficient"] < 0:
            raise ValueError(f"{where}['coefficient'] must be >= 0 (friction), got {v['coefficient']}")
        return [channel, KIND_VELOCITY, -v["coefficient"], 0.0, 0.0]
    if kind == "coulomb":
        if v["level"] < 0 or v["smoothing"] <= 0:
            raise ValueError(f"{where}: 'level' must be >= 0 and 'smoothing' > 0, got {dict(term)}")
        return [channel, KIND_COULOMB, v["level"], v["smoothing"], 0.0]
    return [channel, KIND_COS_VELOCITY, v["gain"], 0.0, 0.0]


def compile_disturbance(spec: Any, name: str = "disturbance") -> tuple[np.ndarray, float]:
    """Validate ``spec`` and return ``(terms, scale)`` for the plant kernel.

    :param spec: a preset name, or a dict ``{"w1": [...], "w2": [...], "scale": s}``.
    :param name: the argument name used in error messages.
    """
    if isinstance(spec, str):
        if spec not in DISTURBANCE_PRESETS:
            raise ValueError(f"unknown {name} preset {spec!r}; allowed: {sorted(DISTURBANCE_PRESETS)} or a dict")
        spec = DISTURBANCE_PRESETS[spec]
    if not isinstance(spec, Mapping):
        raise TypeError(f"{name} must be a preset name or a dict, got {type(spec).__name__}")
    if is_random_disturbance(spec):
        raise ValueError(f"{name} of kind 'random' must be drawn first (draw_random_disturbance)")
    _check_keys(spec, ["w1", "w2", "scale"], name)
    rows: list[list[float]] = []
    for channel, key in enumerate(("w1", "w2")):
        terms = spec.get(key, [])
        if isinstance(terms, Mapping):
            terms = [terms]
        if not isinstance(terms, Sequence) or isinstance(terms, str):
            raise TypeError(f"{name}[{key!r}] must be a list of term dicts, got {terms!r}")
        if len(terms) > MAX_TERMS:
            raise ValueError(f"{name}[{key!r}] may have at most {MAX_TERMS} terms, got {len(terms)}")
        rows += [_term_row(channel, term, f"{name}[{key!r}][{i}]") for i, term in enumerate(terms)]
    scale = _number(spec.get("scale", 1.0), f"{name}['scale']")
    table = np.array(rows, dtype=np.float64).reshape(-1, 5)
    return table, scale


def check_random_disturbance(spec: Mapping, name: str = "disturbance") -> dict[str, Any]:
    """Validate a random-family spec and fill in defaults."""
    _check_keys(spec, list(_RANDOM_KEYS), f"{name} (kind 'random')")
    full = {**_RANDOM_KEYS, **spec}
    n = full["n_sines"]
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or not 0 <= n <= MAX_TERMS:
        raise ValueError(f"{name}['n_sines'] must be an integer >= 0 and <= {MAX_TERMS}, got {n!r}")
    full["frequency"] = _range(full["frequency"], f"{name}['frequency']", low_bound=0.0)
    for key in ("velocity_gain", "cos_velocity_gain"):
        full[key] = _range(full[key], f"{name}[{key!r}]")
    for key in ("w1_amplitude", "w2_amplitude"):
        if _number(full[key], f"{name}[{key!r}]") < 0:
            raise ValueError(f"{name}[{key!r}] must be >= 0 N·m (the upper bound of the amplitudes), got {full[key]!r}")
    _number(full["scale"], f"{name}['scale']")
    _seed(full["seed"], f"{name}['seed']")
    return full


def draw_random_disturbance(spec: Mapping, rng: np.random.Generator) -> dict[str, Any]:
    """Draw one member of the random family as an explicit spec.

    Each channel gets ``n_sines`` sinusoids with amplitudes uniform in ``[0, *_amplitude]``,
    frequencies uniform in ``frequency`` and uniform phases, plus the paper's velocity terms
    with gains drawn from their ranges. ``rng`` is used unless the spec has its own ``seed``.
    """
    full = check_random_disturbance(spec)
    if full["seed"] is not None:
        rng = np.random.default_rng(int(full["seed"]))
    f_lo, f_hi = full["frequency"]
    out: dict[str, Any] = {"w1": [], "w2": [], "scale": float(full["scale"])}
    for key, amp in (("w1", full["w1_amplitude"]), ("w2", full["w2_amplitude"])):
        for _ in range(int(full["n_sines"])):
            out[key].append(
                {
                    "kind": "sine",
                    "amplitude": float(rng.uniform(0.0, amp)),
                    "frequency": float(rng.uniform(f_lo, f_hi)),
                    "phase": float(rng.uniform(0.0, 2.0 * math.pi)),
                }
            )
    out["w1"].append({"kind": "cos_velocity", "gain": float(rng.uniform(*full["cos_velocity_gain"]))})
    out["w2"].append({"kind": "velocity", "gain": float(rng.uniform(*full["velocity_gain"]))})
    return out


@njit_inline
def disturbance_time_part(t, terms, scale):
    """The terms of ``(w1, w2)`` that depend on time only (constant, sinusoids, steps).

    Split from the state part so an RK4 step evaluates them once per distinct stage time.
    """
    w1, w2 = disturbance_time_sums(t, terms)
    return w1 * scale, w2 * scale


@njit_inline
def disturbance_time_sums(t, terms):
    """:func:`disturbance_time_part` before the scale: a loop sharing these values across
    episodes that differ only in the scale multiplies by it exactly as that function does."""
    w1 = 0.0
    w2 = 0.0
    for i in range(terms.shape[0]):
        kind = int(terms[i, 1])
        if kind == KIND_CONSTANT:
            w = terms[i, 2]
        elif kind == KIND_SINE:
            w = terms[i, 2] * math.sin(terms[i, 3] * t + terms[i, 4])
        elif kind == KIND_STEP:
            w = terms[i, 2] if t >= terms[i, 3] else 0.0
        else:
            continue
        if terms[i, 0] == 0.0:
            w1 += w
        else:
            w2 += w
    return w1, w2


def state_dependent_rows(terms: np.ndarray) -> np.ndarray:
    """The rows of the disturbance table ``terms`` that :func:`disturbance_state_part` reads (the
    velocity-dependent kinds, after ``KIND_STEP``), in their order: from them alone it gives the
    same sums, bit for bit, without passing over the time-only rows (FJM-v0's vector env hands
    its plant step these when the time-only terms come as a precomputed row)."""
    return terms[terms[:, 1] > KIND_STEP]


@njit_inline
def disturbance_state_part(qd, thd, terms, scale):
    """The terms of ``(w1, w2)`` that depend on the velocities ``q̇`` (w1) and ``θ̇`` (w2)."""
    w1 = 0.0
    w2 = 0.0
    for i in range(terms.shape[0]):
        kind = int(terms[i, 1])
        if kind <= KIND_STEP:  # time-only (state_dependent_rows leaves these out)
            continue
        channel = terms[i, 0]
        v = qd if channel == 0.0 else thd
        a = terms[i, 2]
        if kind == KIND_VELOCITY:
            w = a * v
        elif kind == KIND_COULOMB:
            w = -a * math.tanh(v / terms[i, 3])
        else:
            w = a * math.cos(v)
        if channel == 0.0:
            w1 += w
        else:
            w2 += w
    return w1 * scale, w2 * scale


@njit
def evaluate_disturbance(t, x, terms, scale):
    """Return ``(w1, w2)`` in N·m at time ``t`` and true state ``x = [q, q̇, θ, θ̇]``."""
    a1, a2 = disturbance_time_part(t, terms, scale)
    b1, b2 = disturbance_state_part(x[1], x[3], terms, scale)
    return a1 + b1, a2 + b2
