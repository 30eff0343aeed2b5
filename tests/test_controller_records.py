"""The controller layer's records (fjm_agents.controllers.records, fjm_agents.controllers.registry): each controller's own
state and constants, the records built on them, and what the controllers write into them."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import fjm_gym  # noqa: F401  (registers FJM-v0)
from fjm_agents import AFCFC, CBC, RBCFC, POLICIES, make_policy
from fjm_agents.controllers import records
from fjm_agents.controllers.records import SIGNALS, SIGNALS_DTYPE, ControllerRecords, copy_records
from fjm_agents.controllers.registry import NONE, REGISTRY, ControllerSpec, controller_names, register, spec_by_id, spec_of

SPECS = [REGISTRY[name] for name in REGISTRY]


def _leaves(dtype, path=""):
    for field, (sub, _) in dtype.fields.items():
        if sub.fields is not None:
            yield from _leaves(sub, f"{path}.{field}")
        else:
            yield f"{path}.{field}", sub.base


@pytest.mark.parametrize("spec", SPECS, ids=[s.name for s in SPECS])
def test_fields_are_aligned_float64_or_int64_and_documented(spec):
    """Float fields float64 (the arithmetic of the packed vectors they replaced, bit for bit), flags
    and counts int64: every field 8-byte aligned, no padding; each declared with its meaning."""
    r = spec.records
    for dtype in (SIGNALS_DTYPE, r.state, r.constants, r.closed_loop, r.residual_episode):
        assert dtype.isalignedstruct
        for field, base in _leaves(dtype):
            assert base in (np.dtype(np.float64), np.dtype(np.int64)), (spec.name, field)
    assert all(len(row) == 3 and row[-1].strip() for row in records.SIGNAL_FIELDS)  # (name, unit, meaning)
    for table in (r.state_fields, r.constants_fields, r.closed_loop_fields, r.residual_episode_fields,
                  r.residual_constants_fields):
        for row in table:
            assert len(row) == 5 and row[-1].strip(), (spec.name, row[0])  # the meaning
    assert SIGNALS_DTYPE.names == SIGNALS
    assert r.state.names == ("sig", *r.internal_names, "fresh")
    assert r.constants.names == tuple(row[0] for row in r.constants_fields)


def test_the_registry_knows_each_controller_once_with_its_class():
    assert list(controller_names()) == ["rbcfc", "cbc", "afcfc", "ladrc"] == [s for s in POLICIES]
    assert controller_names(paper=True) == ("rbcfc", "cbc", "afcfc")
    assert controller_names(k1_law=True) == ("rbcfc", "afcfc")  # the CBC's α1 is analytic, not filtered
    assert controller_names(base_none=True)[-1] == "none" and spec_of("none") is NONE and NONE.policy is None
    for spec in SPECS:
        assert spec_by_id(spec.id) is spec and spec_of(spec.name) is spec
        if spec.policy is not None:
            assert POLICIES[spec.name] is spec.policy and spec.policy.kind == spec.name
    assert len({s.id for s in SPECS}) == len(SPECS)
    with pytest.raises(ValueError, match=r"unknown controller 'pid'; allowed: \['afcfc', 'cbc', 'ladrc', 'none', 'rbcfc'\]"):
        spec_of("pid")
    with pytest.raises(ValueError, match="has its name or id already"):
        register(ControllerSpec(name="other", id=0, label="?", step=NONE.step))
    with pytest.raises(ValueError, match="lower-case identifier"):
        register(ControllerSpec(name="My PID", id=99, label="?", step=NONE.step))
    with pytest.raises(TypeError, match="ReferencePolicy subclass with kind = 'pid'"):
        register(ControllerSpec(name="pid", id=99, label="?", step=NONE.step, policy=RBCFC))
    for bad in (True, -1, 2**31, "4", 4.0):  # the id goes into an int64 field of every record: an int, not a bool
        with pytest.raises(ValueError, match=r"pid: a controller's id must be an int in \[0, 2\*\*31\)"):
            register(ControllerSpec(name="pid", id=bad, label="?", step=NONE.step))
    assert "pid" not in REGISTRY and 99 not in {s.id for s in REGISTRY.values()}  # a refused spec is not kept
    with pytest.raises(TypeError):  # read-only: register() is the way in, with its checks
        REGISTRY["pid"] = NONE


@pytest.mark.parametrize("spec", SPECS, ids=[s.name for s in SPECS])
def test_new_state_is_fresh_and_zero(spec):
    r = spec.records
    s = r.new_state(3)
    assert s.shape == (3,) and s.dtype == r.state
    assert np.all(s["fresh"] == 1)
    assert not r.internal_states(s).any() and not any(s["sig"][name].any() for name in SIGNALS)


def test_each_controller_keeps_only_its_own_internal_states():
    widths = {name: REGISTRY[name].records.internal_states(REGISTRY[name].records.new_state(1)).shape[1]
              for name in REGISTRY}
    # the RBCFC: p1, p2, z (6), ξ (4), the observer (6); the AFCFC: z, ξ, θ̂; the CBC none
    assert widths == {"rbcfc": 18, "cbc": 0, "afcfc": 11, "ladrc": 5, "none": 0}
    assert "theta_hat" not in spec_of("rbcfc").records.state.names and "obs" not in spec_of("afcfc").records.state.names


def test_internal_states_round_trip_in_field_order():
    r = spec_of("rbcfc").records
    s = r.new_state(2)
    width = r.internal_states(s).shape[1]
    values = np.arange(2 * width, dtype=float).reshape(2, width)
    r.set_internal_states(s, values)
    np.testing.assert_array_equal(r.internal_states(s), values)
    assert s[1]["p1"] == width and list(s[0]["xi"]) == [8.0, 9.0, 10.0, 11.0]  # p1, p2, z (6), then ξ
    assert np.all(s["fresh"] == 1)  # not an internal state


def test_copy_records_is_an_independent_equal_copy():
    s = spec_of("rbcfc").records.new_state(2)
    s["sig"]["e1"] = [1.5, -2.0]
    s["obs"][1, 3] = 4.0
    c = copy_records(s)
    assert c.dtype == s.dtype and np.array_equal(c, s) and c.flags.c_contiguous and c.flags.writeable
    c["xi"][0, 0] = 7.0
    assert s["xi"][0, 0] == 0.0


def test_the_records_of_a_controller_nest_its_state_and_constants():
    r = ControllerRecords((("q_hat", np.float64, (3,), "rad", "an estimate"),),
                          (("gain", np.float64, (), "1/s", "a gain"),))
    assert r.state.names == ("sig", "q_hat", "fresh") and r.constants.names == ("gain",)
    assert r.closed_loop["s"] == r.state and r.residual_constants["c"] == r.constants
    n = len(r.closed_loop.names)  # the episode begins with the closed loop's fields, at their offsets
    assert r.residual_episode.names[:n] == r.closed_loop.names
    assert all(r.residual_episode.fields[f] == r.closed_loop.fields[f] for f in r.closed_loop.names)


@pytest.mark.parametrize("cls", [RBCFC, CBC, AFCFC])
def test_a_controller_fills_its_own_constants(cls):
    policy = cls(gym.make("FJM-v0"))
    c = policy.constants
    assert c.shape == (1,) and c.dtype == policy.spec.records.constants
    assert c[0]["k1"] == policy.gains["k1"] == 7.0
    assert make_policy(cls.kind, gym.make("FJM-v0")).constants.tobytes() == c.tobytes()


def test_predict_writes_the_signals_by_name_and_refuses_a_foreign_state():
    env = gym.make("FJM-v0")
    obs, _ = env.reset(seed=0)
    policy = RBCFC(env)
    action, _ = policy.predict(obs)
    sig = policy.state[0]["sig"]
    assert sig["action"] == action[0] and sig["torque"] == float(action[0]) * env.unwrapped.u_max
    assert policy.signals["e1"] == sig["e1"] == float(obs[0]) - float(obs[4])
    with pytest.raises(ValueError, match="RBCFC's state dtype"):
        policy.predict(obs, state=np.zeros(3))
    with pytest.raises(ValueError, match="RBCFC's state dtype"):  # another controller's state
        policy.predict(obs, state=AFCFC(env).new_state(1))


@pytest.mark.parametrize("spec", [s for s in SPECS if s.search_space], ids=[s.name for s in SPECS if s.search_space])
def test_the_search_space_holds_the_controllers_own_gains(spec):
    # fjm-tune starts every study from them (its trial 0)
    defaults = spec.policy().gains
    for gain, allowed in spec.search_space.items():
        if isinstance(allowed, list):
            assert defaults[gain] in allowed, gain
        else:
            assert allowed[0] <= defaults[gain] <= allowed[1], gain
