"""The episode runner's named inputs (fjm_agents.records: RUN_SETTINGS_DTYPE, METRICS_DTYPE,
Recording, Scratch) and a direct call of fjm_agents.closed_loop.run_closed_loop."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import fjm_gym  # noqa: F401  (registers FJM-v0)
from fjm_agents import RBCFC
from fjm_agents import records
from fjm_agents.batch import Episode, run_batch
from fjm_agents.closed_loop import METRICS, new_scratch, run_closed_loop, run_settings, simulate
from fjm_agents.controller_kernels import KIND_IDS
from fjm_agents.metrics import PAPER_DEFINITIONS
from fjm_agents.records import METRICS_DTYPE, RUN_SETTINGS_DTYPE, Recording, new_signals
from fjm_agents.residual_channels import CHANNEL_K1_SCALE, CHANNEL_NONE


@pytest.mark.parametrize("dtype, table", [(RUN_SETTINGS_DTYPE, records.RUN_SETTINGS_FIELDS),
                                          (METRICS_DTYPE, records.METRICS_FIELDS)], ids=["run", "metrics"])
def test_fields_are_documented_aligned_float64_or_int64(dtype, table):
    assert dtype.isalignedstruct and dtype.names == tuple(row[0] for row in table)
    for name, _, _, _, meaning in table:
        assert meaning.strip(), name
        if dtype[name] == records.RESIDUAL_SETTINGS_DTYPE:  # a nested record: its own fields, the same way
            test_fields_are_documented_aligned_float64_or_int64(dtype[name], records.RESIDUAL_SETTINGS_FIELDS)
        else:
            assert dtype[name] in (np.dtype(np.float64), np.dtype(np.int64)), name


def test_metrics_record_is_the_metrics_vector():
    """METRICS names the record's fields in order, all float64 without padding: an array of
    records viewed as float64 is one row of len(METRICS) numbers per episode."""
    assert METRICS == METRICS_DTYPE.names
    assert all(METRICS_DTYPE[name] == np.float64 for name in METRICS)
    assert METRICS_DTYPE.itemsize == 8 * len(METRICS)
    m = np.zeros(2, METRICS_DTYPE)
    m[1]["steps"] = 7.0
    assert m.view(np.float64).reshape(2, len(METRICS))[1, METRICS.index("steps")] == 7.0


def test_run_settings_fills_every_field_by_name():
    run = run_settings("afcfc", 2.5, 40, record_every=3, record_signals=True, res_channel=CHANNEL_K1_SCALE,
                       res_filt_coef=0.25, res_k1=7.0, res_k1_limit=4.0)
    assert run.shape == (1,) and run.dtype == RUN_SETTINGS_DTYPE
    r = run[0]
    defs = PAPER_DEFINITIONS
    expected = {"kind": KIND_IDS["afcfc"], "u_max": 2.5, "n_steps": 40, "mse_lo": defs.mse_window[0],
                "mse_hi": defs.mse_window[1], "steady_start": defs.steady_start,
                "settle_fraction": defs.settle_fraction, "record_every": 3, "record_signals": 1,
                "residual.channel": CHANNEL_K1_SCALE, "residual.filt_coef": 0.25, "residual.k1": 7.0,
                "residual.k1_limit": 4.0}

    def leaf(name):  # "residual.k1": the nested record's field
        value = r
        for part in name.split("."):
            value = value[part]
        return value.item()

    leaves = {f"{name}.{sub}" if RUN_SETTINGS_DTYPE[name].names else name
              for name in RUN_SETTINGS_DTYPE.names for sub in (RUN_SETTINGS_DTYPE[name].names or (None,))}
    assert set(expected) == leaves
    assert {name: leaf(name) for name in expected} == expected
    assert run_settings("rbcfc", 1.0, 1)[0]["residual"]["channel"] == CHANNEL_NONE
    assert math.isinf(run_settings("rbcfc", 1.0, 1)[0]["residual"]["k1_limit"])


@pytest.mark.parametrize("kwargs, match", [({"kind": "pid"}, "kind must be one of"),
                                           ({"n_steps": 0}, "n_steps must be an integer >= 1"),
                                           ({"n_steps": 2.0}, "n_steps must be an integer >= 1"),
                                           ({"record_every": -1}, "record_every must be an integer >= 0"),
                                           ({"res_channel": 5}, "res_channel must be CHANNEL_NONE")])
def test_run_settings_refuses_bad_input(kwargs, match):
    args = {"kind": "rbcfc", "u_max": 1.0, "n_steps": 10, **kwargs}
    with pytest.raises(ValueError, match=match):
        run_settings(**args)


def test_a_direct_call_records_every_nth_step_of_simulate_with_the_signals_and_run_batchs_metrics():
    """The runner called directly with every third time point recorded, the signals with them
    (neither simulate, which records every point, nor run_batch, which records no signals, asks
    for this): the rows are simulate's rows 0, 3, 6, … bit for bit, the torques and signals those
    of the same steps, and the metrics are run_batch's."""
    n, every = 2000, 3
    env = gym.make("FJM-v0")
    policy = RBCFC(env)
    full = simulate(policy, env, seed=0, n_steps=n)
    base = env.unwrapped
    base.reset(seed=0)
    k = base.kernel_inputs()
    m = n // every + 1
    recording = Recording(x=np.zeros((m, 4)), ref=np.zeros((m, 5)), d=np.zeros((m, 2)), u=np.zeros(m),
                          meas=np.zeros((m, 4)), sig=new_signals(m))
    metrics = np.empty(1, METRICS_DTYPE)
    c = np.ascontiguousarray
    done = run_closed_loop(run_settings("rbcfc", policy.u_max, n, record_every=every, record_signals=True),
                           policy.new_state(1), policy.constants, k["plant"], k["sensor"], k["act"], c(k["x"]),
                           c(k["dist_terms"]), c(k["ref_terms"]), c(base.draw_noise(n + 1)), np.zeros((0, 1)),
                           np.zeros(1), metrics, new_scratch(k["substeps"]), recording)
    assert done == n
    points, steps = np.arange(0, n + 1, every), np.arange(0, n, every)
    np.testing.assert_array_equal(recording.x, full.x[points])
    np.testing.assert_array_equal(recording.ref, full.ref[points])
    np.testing.assert_array_equal(recording.d, full.d[points])
    # the last time point (n) has no step after it: its torque, measurement and signals stay as allocated
    np.testing.assert_array_equal(recording.u[:len(steps)], full.u[steps])
    np.testing.assert_array_equal(recording.meas[:len(steps)], full.meas[steps])
    for name in records.SIGNALS:
        np.testing.assert_array_equal(recording.sig[name][:len(steps)], full.signals[name][steps], err_msg=name)
    batch = run_batch([Episode("rbcfc", 0)], n_steps=n, workers=1)
    for name in METRICS:
        np.testing.assert_array_equal(metrics[0][name], batch.metrics[name][0], err_msg=name)
