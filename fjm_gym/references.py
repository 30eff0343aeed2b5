"""Reference trajectories y_d with analytic derivatives up to the 4th order.

A reference spec compiles to a float64 table of terms ``[kind, a, b, c]`` summed by
:func:`evaluate_reference`:

* ``kind 0`` sinusoid ``a·sin(b·t + c)`` (``b`` in rad/s),
* ``kind 1`` constant ``a``,
* ``kind 2`` quintic step of height ``a`` starting at ``b`` and lasting ``c`` seconds:
  ``a·s(τ)``, ``s = 10τ³ − 15τ⁴ + 6τ⁵``, ``τ = (t − b)/c`` clipped to [0, 1]
  (continuous to the 2nd derivative; the 3rd and 4th jump at the ends, which is what a smooth
  step of a finite order means).

Spec forms (dicts are validated; unknown keys are errors):

* ``"paper"``: ``y_d = 0.5 (sin t + sin 0.5 t)`` (Section 5).
* ``{"kind": "sine", "amplitude", "frequency" (Hz), "phase" (0), "offset" (0)}``
* ``{"kind": "multisine", "amplitudes", "frequencies" (Hz), "phases" (zeros), "offset" (0)}``
* ``{"kind": "random-multisine", "n" (3), "amplitude" (0.5), "frequency" ((0.05, 0.5) Hz),
  "seed" (None)}``: amplitudes uniform in ``[0, amplitude/n]``, drawn per reset from the env's
  RNG (or once from ``seed``).
* ``{"kind": "quintic-step", "initial" (0), "final", "start" (s), "duration" (s)}``
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from fjm_gym._jit import njit_inline
from fjm_gym.disturbances import MAX_TERMS, _check_keys, _number, _range, _seed

__all__ = [
    "REFERENCE_PRESETS",
    "compile_reference",
    "draw_random_reference",
    "is_random_reference",
    "evaluate_reference",
    "reference_bound",
]

REF_SINE, REF_CONSTANT, REF_QUINTIC = 0, 1, 2

REFERENCE_PRESETS: dict[str, Any] = {
    "paper": {"kind": "multisine", "amplitudes": [0.5, 0.5], "frequencies": [1 / (2 * math.pi), 0.5 / (2 * math.pi)]},
}

_REQUIRED = object()
_KEYS = {
    "sine": {"kind": _REQUIRED, "amplitude": _REQUIRED, "frequency": _REQUIRED, "phase": 0.0, "offset": 0.0},
    "multisine": {"kind": _REQUIRED, "amplitudes": _REQUIRED, "frequencies": _REQUIRED, "phases": None, "offset": 0.0},
    "random-multisine": {"kind": _REQUIRED, "n": 3, "amplitude": 0.5, "frequency": (0.05, 0.5), "seed": None},
    "quintic-step": {"kind": _REQUIRED, "initial": 0.0, "final": _REQUIRED, "start": _REQUIRED, "duration": _REQUIRED},
}


def _numbers(value: Any, where: str) -> np.ndarray:
    """A number or a list of real numbers as a 1-D float64 array (numpy would read "1" or True)."""
    items = list(value) if isinstance(value, (list, tuple, np.ndarray)) else [value]
    for v in items:
        _number(v, where)
    return np.atleast_1d(np.asarray(value, dtype=np.float64))


def is_random_reference(spec: Any) -> bool:
    return isinstance(spec, Mapping) and spec.get("kind") == "random-multisine"


def _resolve(spec: Any, name: str) -> Mapping:
    if isinstance(spec, str):
        if spec not in REFERENCE_PRESETS:
            raise ValueError(f"unknown {name} preset {spec!r}; allowed: {sorted(REFERENCE_PRESETS)} or a dict")
        spec = REFERENCE_PRESETS[spec]
    if not isinstance(spec, Mapping):
        raise TypeError(f"{name} must be a preset name or a dict, got {type(spec).__name__}")
    kind = spec.get("kind")
    if kind not in _KEYS:
        raise ValueError(f"{name}: unknown reference kind {kind!r}; allowed: {sorted(_KEYS)}")
    _check_keys(spec, list(_KEYS[kind]), f"{name} (kind {kind!r})")
    for key, default in _KEYS[kind].items():
        if default is _REQUIRED and key not in spec:
            raise ValueError(f"{name} (kind {kind!r}) needs key {key!r}")
    return spec


def draw_random_reference(spec: Any, rng: np.random.Generator, name: str = "reference") -> dict[str, Any]:
    """Draw one random multi-sine as an explicit ``multisine`` spec."""
    spec = {**_KEYS["random-multisine"], **_resolve(spec, name)}
    n = spec["n"]
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or not 1 <= n <= MAX_TERMS:
        raise ValueError(f"{name}['n'] must be an integer >= 1 and <= {MAX_TERMS}, got {n!r}")
    amp = _number(spec["amplitude"], f"{name}['amplitude']")
    if amp < 0:
        raise ValueError(f"{name}['amplitude'] must be >= 0 rad (the sum of the amplitudes' upper bounds), got {amp!r}")
    f_lo, f_hi = _range(spec["frequency"], f"{name}['frequency']", low_bound=0.0)
    seed = _seed(spec["seed"], f"{name}['seed']")
    if seed is not None:
        rng = np.random.default_rng(seed)
    return {
        "kind": "multisine",
        "amplitudes": rng.uniform(0.0, amp / n, size=n).tolist(),
        "frequencies": rng.uniform(f_lo, f_hi, size=n).tolist(),
        "phases": rng.uniform(0.0, 2 * math.pi, size=n).tolist(),
    }


def compile_reference(spec: Any, name: str = "reference") -> np.ndarray:
    """Validate ``spec`` and return its term table for :func:`evaluate_reference`."""
    spec = _resolve(spec, name)
    kind = spec["kind"]
    if kind == "random-multisine":
        raise ValueError(f"{name} of kind 'random-multisine' must be drawn first (draw_random_reference)")
    rows: list[list[float]] = []
    if kind == "sine":
        f = _number(spec["frequency"], f"{name}['frequency']")
        if f < 0:
            raise ValueError(f"{name}['frequency'] must be >= 0 Hz, got {f}")
        rows.append([REF_SINE, _number(spec["amplitude"], f"{name}['amplitude']"), 2 * math.pi * f,
                     _number(spec.get("phase", 0.0), f"{name}['phase']")])
        rows.append([REF_CONSTANT, _number(spec.get("offset", 0.0), f"{name}['offset']"), 0.0, 0.0])
    elif kind == "multisine":
        amps = _numbers(spec["amplitudes"], f"{name}['amplitudes']")
        freqs = _numbers(spec["frequencies"], f"{name}['frequencies']")
        phases = spec.get("phases")
        phases = np.zeros_like(amps) if phases is None else _numbers(phases, f"{name}['phases']")
        if amps.ndim != 1 or amps.shape != freqs.shape or amps.shape != phases.shape:
            raise ValueError(f"{name}: 'amplitudes', 'frequencies' and 'phases' must be 1-D of equal length")
        if amps.shape[0] > MAX_TERMS:
            raise ValueError(f"{name}: at most {MAX_TERMS} sinusoids, got {amps.shape[0]}")
        if not (np.all(np.isfinite(amps)) and np.all(np.isfinite(freqs)) and np.all(np.isfinite(phases))):
            raise ValueError(f"{name}: amplitudes, frequencies and phases must be finite")
        if np.any(freqs < 0):
            raise ValueError(f"{name}['frequencies'] must be >= 0 Hz")
        rows += [[REF_SINE, a, 2 * math.pi * f, p] for a, f, p in zip(amps, freqs, phases)]
        rows.append([REF_CONSTANT, _number(spec.get("offset", 0.0), f"{name}['offset']"), 0.0, 0.0])
    else:  # quintic-step
        initial = _number(spec.get("initial", 0.0), f"{name}['initial']")
        final = _number(spec["final"], f"{name}['final']")
        start = _number(spec["start"], f"{name}['start']")
        duration = _number(spec["duration"], f"{name}['duration']")
        if duration <= 0:
            raise ValueError(f"{name}['duration'] must be > 0 s, got {duration}")
        rows.append([REF_CONSTANT, initial, 0.0, 0.0])
        rows.append([REF_QUINTIC, final - initial, start, duration])
    return np.array(rows, dtype=np.float64).reshape(-1, 4)


def reference_bound(terms: np.ndarray) -> np.ndarray:
    """Upper bounds of ``|y_d|, |ẏ_d|, …, |y_d⁽⁴⁾|`` over all t (for the observation space)."""
    bound = np.zeros(5)
    # max over τ of |s^(k)(τ)| for s = 10τ³ − 15τ⁴ + 6τ⁵: 1, 1.875, 5.7735, 60, 360
    quintic = np.array([1.0, 1.875, 10.0 / math.sqrt(3.0), 60.0, 360.0])
    for kind, a, b, c in terms:
        if kind == REF_SINE:
            bound += abs(a) * b ** np.arange(5)
        elif kind == REF_CONSTANT:
            bound[0] += abs(a)
        else:
            bound += abs(a) * quintic / c ** np.arange(5)
    return bound


@njit_inline
def evaluate_reference(t, terms, out):
    """Write ``[y_d, ẏ_d, ÿ_d, y_d⁽³⁾, y_d⁽⁴⁾]`` at time ``t`` into ``out[0:5]``."""
    for k in range(5):
        out[k] = 0.0
    for i in range(terms.shape[0]):
        kind = int(terms[i, 0])
        a = terms[i, 1]
        if kind == REF_SINE:
            w = terms[i, 2]
            s = math.sin(w * t + terms[i, 3])
            c = math.cos(w * t + terms[i, 3])
            w2 = w * w
            out[0] += a * s
            out[1] += a * w * c
            out[2] -= a * w2 * s
            out[3] -= a * w2 * w * c
            out[4] += a * w2 * w2 * s
        elif kind == REF_CONSTANT:
            out[0] += a
        else:
            T = terms[i, 3]
            tau = (t - terms[i, 2]) / T
            if tau <= 0.0:
                continue
            if tau >= 1.0:
                out[0] += a
                continue
            t2 = tau * tau
            t3 = t2 * tau
            out[0] += a * (10.0 * t3 - 15.0 * t2 * t2 + 6.0 * t3 * t2)
            out[1] += a * (30.0 * t2 - 60.0 * t3 + 30.0 * t2 * t2) / T
            out[2] += a * (60.0 * tau - 180.0 * t2 + 120.0 * t3) / (T * T)
            out[3] += a * (60.0 - 360.0 * tau + 360.0 * t2) / (T * T * T)
            out[4] += a * (-360.0 + 720.0 * tau) / (T * T * T * T)
