"""The plant layer's records (fjm_gym.records) and the float64 buffer beside FJM-v0's episode header:
what Python writes into them is what the kernels read."""

from __future__ import annotations

import numpy as np
import pytest

from fjm_gym import records
from fjm_gym.dynamics import time_terms_width
from fjm_gym.env import FJMEnv
from fjm_gym.step_kernel import NOISE_BLOCK, episode_buffer_size, episode_tables

DTYPES = {name: getattr(records, name) for name in records.__all__}


@pytest.mark.parametrize("name", sorted(DTYPES))
def test_fields_are_aligned_float64_int64_or_bool(name):
    """Float fields are float64 (the arithmetic of the packed vectors they replaced, bit for bit),
    counts int64, flags bool; every record is aligned (numba reads an aligned record in place)."""
    dtype = DTYPES[name]
    assert dtype.isalignedstruct, name

    def leaves(dt, path):
        for field, (sub, _) in dt.fields.items():
            if sub.fields is not None:
                yield from leaves(sub, f"{path}.{field}")
            else:
                yield f"{path}.{field}", sub.base

    for field, base in leaves(dtype, name):
        assert base in (np.dtype(np.float64), np.dtype(np.int64), np.dtype(np.bool_)), (field, base)


@pytest.mark.parametrize("scenario, kwargs", [("paper", {}), ("paper-noise", {}), ("hardware", {}),
                                              ("randomized", {}), ("paper", {"substeps": 3})])
def test_episode_buffer_holds_the_env_tables_where_the_kernel_reads_them(scenario, kwargs):
    """episode_tables reads the noise block, the disturbance and reference tables and the
    time-terms row at the offsets FJMEnv writes them to; together they fill the buffer exactly."""
    env = FJMEnv(scenario, **kwargs)
    env.reset(seed=3)
    h, buf = env._h[0], env._buf
    noise, dist, ref, row = episode_tables(h, buf)
    np.testing.assert_array_equal(dist, env._dist_terms)
    np.testing.assert_array_equal(ref, env._ref_terms)
    assert noise.shape == (NOISE_BLOCK, 4) and row.shape == (time_terms_width(env.config.substeps),)
    assert buf.shape == (episode_buffer_size(dist.shape[0], ref.shape[0], env.config.substeps),)
    assert noise.size + dist.size + ref.size + row.size == buf.size
    if env._noisy:  # the reset's noise block is the stream draw_noise hands out, row 0 first
        np.testing.assert_array_equal(noise, env.draw_noise(NOISE_BLOCK))


@pytest.mark.parametrize("scenario", ["paper", "hardware", "randomized", "saturation"])
def test_kernel_inputs_records_equal_the_env_constants(scenario):
    """The records the compiled loops receive name the same numbers as the env's constants."""
    env = FJMEnv(scenario, effort_weight=0.5)
    env.reset(seed=1)
    ki = env.kernel_inputs()
    cfg = env.config
    plant, sensor, act = ki["plant"][0], ki["sensor"][0], ki["act"][0]
    np.testing.assert_array_equal(plant["p"], env.true_params.as_array())
    assert plant["w2_in"] == ki["w2_in"] and plant["dist_scale"] == ki["dist_scale"]
    assert plant["dt"] == cfg.dt and plant["n_sub"] == cfg.substeps and plant["u_max"] == cfg.u_max
    np.testing.assert_array_equal(plant["bound"], cfg.state_bound)
    assert plant["effort_weight"] == 0.5
    np.testing.assert_array_equal(sensor["noise_std"], cfg.noise_std)
    assert sensor["noisy"] == bool(np.any(np.asarray(cfg.noise_std) > 0))
    assert sensor["encoders"] == (cfg.measure == "encoders")
    assert (sensor["step_q"] > 0) == (cfg.link_encoder_counts is not None)
    assert (sensor["step_theta"] > 0) == (cfg.motor_encoder_counts is not None)
    assert act["u"] == 0.0 and (act["rate"] < np.inf) == (cfg.torque_rate_limit is not None)
    assert (act["tau"] > 0) == (cfg.torque_lag is not None)
