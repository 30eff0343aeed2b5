"""The measurement model of FJM-v0: what a controller or an agent sees of the plant's state.

One function, called from the one closed-loop step (:mod:`fjm_gym.step_kernel` for FJM-v0's
``step``, :func:`fjm_agents.runners.closed_loop_step.closed_loop_step` for the compiled closed loops), so a
sensor is written here once and every runner has it.

* ``measure="full"`` (the paper): the full state ``[q, q̇, θ, θ̇]`` is measured.
* ``measure="encoders"`` (a real joint): only the link angle ``q`` and the motor angle ``θ`` are
  measured, by two encoders; the velocities are not (their entries of the measurement are NaN,
  so nothing can use them by mistake, and the observation leaves them out).

Each measured entry is the true value plus Gaussian noise of standard deviation ``noise_std``
(per state; with encoders only the angles' entries are used). An encoder of ``N`` counts per
revolution then reports the nearest count, ``round(angle / Δ) · Δ`` with ``Δ = 2π/N`` (the
noise comes first: the encoder's output is always a whole count). The result is clipped to the
observation bounds ``±state_bound``. The noise rows are standard-normal draws made in Python from
the env's seeded RNG (``FJMEnv.draw_noise``), so the compiled loops observe exactly what
``env.step`` observes; they are drawn for all four states in both modes, so a seed gives the
angles the same noise with and without encoders.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from fjm_gym._jit import njit_inline
from fjm_gym.records import SENSOR

__all__ = [
    "MEASURES", "encoder_step", "new_sensor", "measurement_variance", "observation_size",
    "quantise", "measure_state", "observation_of",
]

#: Values of ``FJMConfig.measure``.
MEASURES = ("full", "encoders")
#: Observation sizes: ``[q, q̇, θ, θ̇, y_d … y_d⁽⁴⁾]`` and ``[q, θ, y_d … y_d⁽⁴⁾]``.
_OBS_SIZES = {"full": 9, "encoders": 7}


def check_counts(name: str, counts: Any) -> int | None:
    """``counts`` (encoder counts per revolution) validated: None (no quantisation) or an integer >= 2."""
    if counts is None:
        return None
    if isinstance(counts, bool) or not isinstance(counts, (int, np.integer)):
        raise TypeError(f"{name} must be None (no quantisation) or an integer number of counts per revolution "
                        f">= 2 (e.g. 2**17 for a 17-bit encoder), got {counts!r}")
    if counts < 2:
        raise ValueError(f"{name} must be None (no quantisation) or an integer number of counts per revolution "
                         f">= 2 (e.g. 2**17 for a 17-bit encoder), got {counts!r}")
    return int(counts)


def check_measure(measure: Any) -> str:
    """``measure`` validated: one of :data:`MEASURES`."""
    if not isinstance(measure, str) or measure not in MEASURES:
        raise ValueError(f"measure must be one of {MEASURES}, got {measure!r}")
    return measure


def encoder_step(counts: int | None) -> float:
    """Quantisation step ``Δ = 2π/N`` (rad) of an encoder of ``N`` counts per revolution; 0 for None."""
    counts = check_counts("counts", counts)
    return 0.0 if counts is None else 2.0 * math.pi / counts


def new_sensor(measure: str, link_encoder_counts: int | None, motor_encoder_counts: int | None,
               noise_std: Any) -> np.ndarray:
    """The measurement model's constants, a :data:`fjm_gym.records.SENSOR` array of length 1
    (:func:`measure_state` reads its record).

    :param measure: ``"full"`` or ``"encoders"``.
    :param link_encoder_counts: counts per revolution of the link encoder (None: not quantised).
    :param motor_encoder_counts: counts per revolution of the motor encoder (None: not quantised).
    :param noise_std: standard deviation of the noise per state (4 numbers >= 0: rad, rad/s).
    """
    std = np.array(noise_std, dtype=np.float64)
    if std.shape != (4,) or not np.all(np.isfinite(std)) or np.any(std < 0):
        raise ValueError(f"noise_std must be 4 finite numbers >= 0, got {noise_std!r}")
    sensor = np.zeros(1, SENSOR)
    s = sensor[0]
    s["encoders"] = check_measure(measure) == "encoders"
    s["step_q"] = encoder_step(check_counts("link_encoder_counts", link_encoder_counts))
    s["step_theta"] = encoder_step(check_counts("motor_encoder_counts", motor_encoder_counts))
    s["noise_std"] = std
    s["noisy"] = bool(np.any(std > 0))
    s["exact"] = not (s["noisy"] or s["encoders"]) and s["step_q"] == 0.0 and s["step_theta"] == 0.0
    return sensor


def measurement_variance(counts: int | None, noise_std: float) -> float:
    """Variance (rad²) of an angle reading's error: ``Δ²/12`` (quantisation, uniform over one
    count) plus ``σ²`` (the Gaussian noise), treating the two as independent.

    :param counts: counts per revolution (None: no quantisation).
    :param noise_std: σ (rad), >= 0.
    """
    step = encoder_step(counts)
    if isinstance(noise_std, bool) or not math.isfinite(noise_std) or noise_std < 0:
        raise ValueError(f"noise_std must be a finite number >= 0, got {noise_std!r}")
    return step * step / 12.0 + float(noise_std) ** 2


def observation_size(measure: str) -> int:
    """Entries of FJM-v0's observation: 9 (``"full"``) or 7 (``"encoders"``)."""
    return _OBS_SIZES[check_measure(measure)]


@njit_inline
def quantise(angle, step):
    """The nearest multiple of ``step`` (ties up); ``angle`` itself when ``step`` is 0."""
    if step == 0.0:
        return angle
    return math.floor(angle / step + 0.5) * step


@njit_inline
def measure_state(sensor, bound, x, noise, i, meas_x):
    """Write the measured ``[q, q̇, θ, θ̇]`` into ``meas_x`` (with encoders, NaN for q̇ and θ̇).

    :param sensor: the sensor's record (:data:`fjm_gym.records.SENSOR`, :func:`new_sensor`);
        without ``sensor.noisy`` the reading is the true state exactly (``noise`` is not read).
    :param bound: the observation bounds; the measurement is clipped to ``±bound``.
    :param x: the true state ``[q, q̇, θ, θ̇]``.
    :param noise: standard-normal noise rows ``(n, 4)``; row ``i`` is used when ``sensor.noisy``.
    :param i: the row of ``noise`` of this measurement.
    :param meas_x: output, 4 entries.
    """
    noisy = sensor.noisy
    noise_std = sensor.noise_std
    for j in range(4):
        m = x[j] + noise[i, j] * noise_std[j] if noisy else x[j]
        if j == 0 or j == 2:
            step = sensor.step_q if j == 0 else sensor.step_theta
            if step != 0.0:
                m = quantise(m, step)
        # (the true state is within the bounds, so a noise-free, unquantised reading is x exactly)
        if m > bound[j]:
            m = bound[j]
        elif m < -bound[j]:
            m = -bound[j]
        meas_x[j] = m
    if sensor.encoders:
        meas_x[1] = math.nan
        meas_x[3] = math.nan


@njit_inline
def observation_of(sensor, meas, obs):
    """Write FJM-v0's observation: ``[meas.x, meas.ref]`` (full state) or ``[q, θ, meas.ref]`` (encoders).

    :param sensor: the sensor's record.
    :param meas: the measurement (:data:`fjm_gym.records.MEASUREMENT`: :func:`measure_state`'s
        ``meas.x`` and the reference ``meas.ref``).
    :param obs: output, 9 or 7 entries.
    """
    mx = meas.x
    ref = meas.ref
    if sensor.encoders:
        obs[0] = mx[0]
        obs[1] = mx[2]
        for j in range(5):
            obs[2 + j] = ref[j]
    else:
        for j in range(4):
            obs[j] = mx[j]
        for j in range(5):
            obs[4 + j] = ref[j]
