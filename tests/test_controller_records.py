"""The controller layer's records (fjm_agents.records): their fields, and what the controllers write into them."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import fjm_gym  # noqa: F401  (registers FJM-v0)
from fjm_agents import AFCFC, CBC, RBCFC
from fjm_agents import records
from fjm_agents.records import (
    CONSTANTS_DTYPE, INTERNAL_STATES, SIGNALS, SIGNALS_DTYPE, STATE_DTYPE, copy_records, internal_states, new_state,
    set_internal_states,
)


def _leaves(dtype, path=""):
    for field, (sub, _) in dtype.fields.items():
        if sub.fields is not None:
            yield from _leaves(sub, f"{path}.{field}")
        else:
            yield f"{path}.{field}", sub.base


@pytest.mark.parametrize("dtype", [SIGNALS_DTYPE, STATE_DTYPE, CONSTANTS_DTYPE], ids=["signals", "state", "constants"])
def test_fields_are_aligned_float64_or_int64(dtype):
    """Float fields float64 (the arithmetic of the packed vectors they replaced, bit for bit), flags
    and counts int64: every field 8-byte aligned, no padding."""
    assert dtype.isalignedstruct
    for field, base in _leaves(dtype):
        assert base in (np.dtype(np.float64), np.dtype(np.int64)), field


def test_every_field_is_documented_with_a_unit_column():
    tables = {"signals": records.SIGNAL_FIELDS, "state": records.STATE_FIELDS, "rbcfc": records.RBCFC_FIELDS,
              "cbc": records.CBC_FIELDS, "afcfc": records.AFCFC_FIELDS}
    for name, table in tables.items():
        for row in table:
            assert row[-1].strip(), (name, row[0])  # the meaning
    assert SIGNALS_DTYPE.names == SIGNALS
    assert CONSTANTS_DTYPE["rbcfc"].names == tuple(row[0] for row in records.RBCFC_FIELDS)


def test_new_state_is_fresh_and_zero():
    s = new_state(3)
    assert s.shape == (3,) and s.dtype == STATE_DTYPE
    assert np.all(s["fresh"] == 1)
    assert not internal_states(s).any() and not any(s["sig"][name].any() for name in SIGNALS)


def test_internal_states_round_trip_in_field_order():
    s = new_state(2)
    width = internal_states(s).shape[1]
    assert width == sum(int(np.prod(STATE_DTYPE[name].shape)) for name in INTERNAL_STATES) == 19  # p1, p2, z (6), ξ (4), θ̂, the observer (6)
    values = np.arange(2 * width, dtype=float).reshape(2, width)
    set_internal_states(s, values)
    np.testing.assert_array_equal(internal_states(s), values)
    assert s[1]["p1"] == width and list(s[0]["xi"]) == [8.0, 9.0, 10.0, 11.0]  # p1, p2, z (6), then ξ
    assert np.all(s["fresh"] == 1)  # not an internal state


def test_copy_records_is_an_independent_equal_copy():
    s = new_state(2)
    s["sig"]["e1"] = [1.5, -2.0]
    s["obs"][1, 3] = 4.0
    c = copy_records(s)
    assert c.dtype == s.dtype and np.array_equal(c, s) and c.flags.c_contiguous and c.flags.writeable
    c["xi"][0, 0] = 7.0
    assert s["xi"][0, 0] == 0.0


@pytest.mark.parametrize("cls, own", [(RBCFC, "rbcfc"), (CBC, "cbc"), (AFCFC, "afcfc")])
def test_a_controller_fills_only_its_own_constants(cls, own):
    policy = cls(gym.make("FJM-v0"))
    c = policy.constants
    assert c.shape == (1,) and c.dtype == CONSTANTS_DTYPE
    assert c[0][own]["k1"] == policy.gains["k1"] == 7.0
    for other in CONSTANTS_DTYPE.names:
        if other != own:
            assert not c[0][other].tobytes().strip(b"\0"), other


def test_predict_writes_the_signals_by_name_and_refuses_a_float_state():
    env = gym.make("FJM-v0")
    obs, _ = env.reset(seed=0)
    policy = RBCFC(env)
    action, _ = policy.predict(obs)
    sig = policy.state[0]["sig"]
    assert sig["action"] == action[0] and sig["torque"] == float(action[0]) * env.unwrapped.u_max
    assert policy.signals["e1"] == sig["e1"] == float(obs[0]) - float(obs[4])
    with pytest.raises(ValueError, match="STATE_DTYPE"):
        policy.predict(obs, state=np.zeros(len(STATE_DTYPE.names)))
