"""The episode runner's named inputs (fjm_agents.controllers.records: RUN_SETTINGS_DTYPE, a controller's
closed-loop record, METRICS_DTYPE, Recording) and a direct call of fjm_agents.runners.closed_loop.run_closed_loop."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import fjm_gym  # noqa: F401  (registers FJM-v0)
from fjm_agents import RBCFC
from fjm_agents.controllers import records
from fjm_agents.runners.batch import Episode, run_batch
from fjm_agents.runners.closed_loop import METRICS, new_work, run_closed_loop, run_settings, simulate
from fjm_agents.controllers.registry import spec_of
from fjm_agents.runners.metrics import PAPER_DEFINITIONS
from fjm_agents.controllers.records import METRICS_DTYPE, RUN_SETTINGS_DTYPE, Recording, new_signals

new_closed_loop = spec_of("rbcfc").records.new_closed_loop
from fjm_agents.runners.residual_channels import CHANNEL_K1_SCALE, CHANNEL_NONE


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
    expected = {"kind": spec_of("afcfc").id, "u_max": 2.5, "n_steps": 40, "mse_lo": defs.mse_window[0],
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
                           new_closed_loop(k["plant"], k["act"], k["x"]), policy.constants, k["sensor"],
                           c(k["dist_terms"]), c(k["ref_terms"]), c(base.draw_noise(n + 1)), np.zeros((0, 1)),
                           np.zeros(1), metrics, new_work(k["substeps"]), recording)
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


@pytest.mark.parametrize("scenario, kwargs", [("paper-noise", {}), ("saturation", {"saturation": "aware"}),
                                              ("hardware", {"observer": "eso"})])
def test_without_recorded_signals_the_runner_leaves_the_last_steps_signals_and_the_same_state(scenario, kwargs):
    """Not recording the signals, the runner writes the RBCFC's plotted signals at the last step
    only: the whole record at the end (controller state, signals, plant) is the same bytes as
    with every step's signals recorded, and the recorded last row is those signals."""
    n = 700
    env = gym.make("FJM-v0", scenario=scenario)
    policy = RBCFC(env, **kwargs)
    base = env.unwrapped
    loops = []
    for signals in (False, True):
        base.reset(seed=2)
        k = base.kernel_inputs()
        loop = new_closed_loop(k["plant"], k["act"], k["x"])
        recording = Recording(x=np.zeros((n + 1, 4)), ref=np.zeros((n + 1, 5)), d=np.zeros((n + 1, 2)),
                              u=np.zeros(n + 1), meas=np.zeros((n + 1, 4)), sig=new_signals(n + 1))
        c = np.ascontiguousarray
        done = run_closed_loop(run_settings("rbcfc", policy.u_max, n, record_every=1, record_signals=signals), loop,
                               policy.constants, k["sensor"], c(k["dist_terms"]), c(k["ref_terms"]),
                               c(base.draw_noise(n + 1)), np.zeros((0, 1)), np.zeros(1), np.empty(1, METRICS_DTYPE),
                               new_work(k["substeps"]), recording)
        assert done == n
        loops.append((loop, recording))
    (quiet, _), (loud, recorded) = loops
    assert quiet.tobytes() == loud.tobytes()
    assert quiet[0]["s"]["sig"].tobytes() == recorded.sig[n - 1].tobytes()
    assert recorded.sig["e1"][n - 1] != 0.0 and recorded.sig["d1_hat"][n - 1] != 0.0  # written, not left at zero


@pytest.mark.parametrize("name", ["rbcfc", "cbc", "afcfc", "none"])
def test_closed_loop_record_is_documented_and_begins_fjmresidual_v0s_episode_record(name):
    """Every field of a controller's closed-loop record documented with its unit column;
    FJMResidual-v0's episode record (on that base) begins with the same fields at the same offsets
    (the one closed-loop step reads either)."""
    r = spec_of(name).records
    loop, episode = r.closed_loop, r.residual_episode
    assert loop.isalignedstruct and loop.names == tuple(row[0] for row in r.closed_loop_fields)
    assert all(meaning.strip() for *_, meaning in r.closed_loop_fields)
    assert loop["s"] == r.state  # the controller's own state record
    assert episode.names[:len(loop.names)] == loop.names
    for field in loop.names:
        assert episode.fields[field] == loop.fields[field], field


def test_the_runner_and_fjmresidual_v0_fill_the_same_closed_loop_record():
    """What the kernels read and advance is the closed loop's record: from the same reset
    (paper-noise, seed 5), 600 control steps of the RBCFC through the episode runner and 60 agent
    steps of FJMResidual-v0 at zero action leave the same bytes in every field of the record
    (the controller's state and signals, the plant, the actuator, the true values, the last
    measurement, the state and its state parts), and the state parts are those at the state."""
    from fjm_agents.residual.residual_env import FJMResidualEnv
    from fjm_gym.disturbances import disturbance_state_part

    n = 600
    residual = FJMResidualEnv(scenario="paper-noise", residual="torque")
    residual.reset(seed=5)
    for _ in range(n // residual.action_every):
        residual.step(np.zeros(1, np.float32))
    env = gym.make("FJM-v0", scenario="paper-noise")
    policy = RBCFC(env)
    base = env.unwrapped
    base.reset(seed=5)
    k = base.kernel_inputs()
    loop = new_closed_loop(k["plant"], k["act"], k["x"])
    none2, none1 = np.zeros((1, 4)), np.zeros(1)
    c = np.ascontiguousarray
    done = run_closed_loop(run_settings("rbcfc", policy.u_max, n), loop, policy.constants, k["sensor"],
                           c(k["dist_terms"]), c(k["ref_terms"]), c(base.draw_noise(n + 1)), np.zeros((0, 1)), none1,
                           np.empty(1, METRICS_DTYPE), new_work(k["substeps"]),
                           Recording(x=none2, ref=none2, d=none2, u=none1, meas=none2, sig=new_signals(1)))
    assert done == n
    episode = residual._ep
    for name in spec_of("rbcfc").records.closed_loop.names:
        assert episode[name].tobytes() == loop[name].tobytes(), name
    x = loop["x"][0]
    assert not np.array_equal(x, k["x"]) and loop["s"]["fresh"][0] == 0  # advanced
    b1, b2 = disturbance_state_part(x[1], x[3], c(k["dist_terms"]), k["dist_scale"])
    assert (loop["b1"][0], loop["b2"][0]) == (b1, b2) and (b1, b2) != (0.0, 0.0)


@pytest.mark.parametrize("part, bad", [("plant", lambda k: k["act"]), ("act", lambda k: k["plant"]),
                                       ("x", lambda k: k["x"][:3])])
def test_new_closed_loop_refuses_a_part_of_another_dtype_or_size(part, bad):
    base = gym.make("FJM-v0").unwrapped
    base.reset(seed=0)
    k = base.kernel_inputs()
    parts = {"plant": k["plant"], "act": k["act"], "x": k["x"]}
    loop = new_closed_loop(**parts)
    assert loop[0]["plant"].tobytes() == k["plant"].tobytes() and loop[0]["act"].tobytes() == k["act"].tobytes()
    assert np.array_equal(loop[0]["x"], k["x"]) and loop[0]["s"].tobytes() == spec_of("rbcfc").records.new_state(1).tobytes()
    with pytest.raises(ValueError, match=f"{part} must be an array of"):
        new_closed_loop(**{**parts, part: bad(k)})
