"""fjm-benchmark: the torque-spectrum column, the equal-torque rule, the learned-episode replay
and the manifest checks."""

from __future__ import annotations

import json
import math
import shutil

import numpy as np
import pytest

from fjm_agents.commands import benchmark
from fjm_agents.commands.benchmark import EpisodeResult, best_classic_at_or_below, equal_torque_ratios, torque_power_above

DT = 1e-4


def test_torque_power_above_50_hz_on_a_known_signal():
    """u = a·sin(2π·10 t) + b·sin(2π·200 t) (+ c): the power above 50 Hz is b²/2 of a mean square
    c² + a²/2 + b²/2. Welch with 0.82 s Hann segments puts each line's power within a few bins of
    it (the 10 Hz line's leakage 40 Hz away is < 1e-6 of it), and a segment spanning ≥ 8 periods
    keeps each line's estimated power within ~1e-3 of a²/2, so 2e-3 on the fraction is ample."""
    t = np.arange(76_000) * DT  # 7.6 s, as after the transient of a 10 s episode
    a, b = 1.0, 0.5
    u = a * np.sin(2 * np.pi * 10 * t) + b * np.sin(2 * np.pi * 200 * t)
    assert torque_power_above(u, DT) == pytest.approx(b**2 / (a**2 + b**2), abs=2e-3)
    c = 2.0  # a mean torque counts as power at 0 Hz
    assert torque_power_above(u + c, DT) == pytest.approx(b**2 / 2 / (c**2 + a**2 / 2 + b**2 / 2), abs=2e-3)
    assert torque_power_above(a * np.sin(2 * np.pi * 10 * t), DT) < 1e-6
    assert torque_power_above(b * np.sin(2 * np.pi * 200 * t), DT) > 1 - 1e-6
    with pytest.raises(ValueError, match="finite"):
        torque_power_above(np.full(100, np.nan), DT)


def test_best_classic_at_equal_or_lower_torque_on_a_synthetic_table():
    classic = {
        "A": {"rms_e1": 1.0, "rms_torque": 1.0, "failures": 0},
        "B": {"rms_e1": 0.5, "rms_torque": 2.0, "failures": 0},
        "C": {"rms_e1": 0.3, "rms_torque": 5.0, "failures": 0},
        "D": {"rms_e1": 0.1, "rms_torque": 1.5, "failures": 1},  # lowest error, but it failed somewhere
        "E": {"rms_e1": 0.6, "rms_torque": 3.0, "failures": 0},  # dominated by B
    }
    assert best_classic_at_or_below(0.5, classic) is None  # nothing classic spends that little
    assert best_classic_at_or_below(1.0, classic) == "A"  # equal torque counts
    assert best_classic_at_or_below(1.9, classic) == "A"  # D is never a reference
    assert best_classic_at_or_below(2.0, classic) == "B"
    assert best_classic_at_or_below(4.9, classic) == "B"
    assert best_classic_at_or_below(100.0, classic) == "C"
    front = benchmark.classic_front([(v["rms_torque"], v["rms_e1"], k) for k, v in classic.items() if not v["failures"]])
    assert [p[2] for p in front] == ["A", "B", "C"]


def _run(values: dict[str, list[float]]) -> dict[str, list[EpisodeResult]]:
    return {c: [EpisodeResult(v, v, 1.0, math.isnan(v)) for v in vs] for c, vs in values.items()}


def test_equal_torque_ratios_mean_and_worst_case():
    ref = _run({"a": [2.0], "b": [4.0, 4.0]})
    ours = _run({"a": [1.0], "b": [6.0, 2.0]})  # case means 1 and 4: suite mean 2.5 against 3
    mean, worst = equal_torque_ratios(ours, ref)
    assert mean == pytest.approx(2.5 / 3.0) and worst == pytest.approx(1.0)
    failed = _run({"a": [1.0], "b": [2.0, float("nan")]})
    assert equal_torque_ratios(failed, ref)[1] == math.inf


class ConstantPolicy:
    """A deterministic policy that always takes the same action (enough to exercise the replay)."""

    def __init__(self, action: float) -> None:
        self.action = action

    def predict(self, obs, deterministic=True):
        return np.full((obs.shape[0], 1), self.action, dtype=np.float32), None


@pytest.mark.parametrize("kwargs", [
    {"base": "rbcfc", "residual": "alpha1"},
    {"base": "rbcfc", "residual": "alpha1", "action_filter": 0.005},
    {"base": "rbcfc", "residual": "k1-scale"},
    {"base": "cbc", "residual": "torque"},
    {"base": "none", "residual": "torque"},
], ids=lambda k: "-".join(f"{v}" for v in k.values()))
def test_learned_episodes_replay_bit_for_bit(kwargs):
    """evaluate_residual replays every FJMResidual-v0 episode through the batch simulator and
    raises unless the two trajectories agree exactly at every agent step (noise case included)."""
    pytest.importorskip("fjm_agents.residual.residual_env")
    from fjm_agents.residual.residual_env import FJMResidualEnv, RESIDUAL_MODES
    import inspect

    if kwargs["residual"] not in RESIDUAL_MODES or any(
            k not in inspect.signature(FJMResidualEnv.__init__).parameters for k in kwargs):
        pytest.skip(f"this FJMResidual-v0 has no {kwargs}")
    res, trace = benchmark.evaluate_residual(ConstantPolicy(0.3), duration=2.6, workers=1, **kwargs)
    assert set(res) == set(benchmark.HELDOUT_CASES) and trace is not None and trace.shape == (2600,)
    ok = [r for rs in res.values() for r in rs if not r.failed]
    assert ok and all(math.isfinite(r.hf_fraction) and r.startup_peak > 0 for r in ok)


def _manifest(tmp_path, entries, name="manifest.json"):
    path = tmp_path / name
    path.write_text(json.dumps({"policies": entries}))
    return path


def test_manifest_problems_are_errors_with_the_right_names(tmp_path, capsys):
    with pytest.raises(FileNotFoundError, match="no policy manifest.*--no-learned"):
        benchmark.read_manifest(tmp_path / "manifest.json")
    entry = {"file": "residual-sac-seed3.zip", "kind": "residual", "algo": "sac", "base": "rbcfc", "residual": "alpha1"}
    manifest = _manifest(tmp_path, [entry])
    with pytest.raises(FileNotFoundError) as info:
        benchmark.read_manifest(manifest)
    assert str(tmp_path / "residual-sac-seed3.zip") + " " in str(info.value) and ".zip.zip" not in str(info.value)
    shipped = benchmark.POLICY_DIR / "residual-sac-seed1.zip"
    (tmp_path / "residual-sac-seed3.zip").write_bytes(shipped.read_bytes()[:2000])  # truncated
    with pytest.raises(ValueError, match="truncated or corrupt"):
        benchmark.load_shipped("residual", manifest)
    with pytest.raises(ValueError, match="kind must be one of"):
        benchmark.read_manifest(_manifest(tmp_path, [{**entry, "kind": "magic"}], "bad.json"))
    # the command refuses before any work, naming the problem
    with pytest.raises(SystemExit) as exit_info:
        benchmark.main(["--manifest", str(tmp_path / "missing.json"), "--out", str(tmp_path / "out")])
    assert exit_info.value.code == 2 and "no policy manifest" in capsys.readouterr().err
    shutil.copy(shipped, tmp_path / "residual-sac-seed3.zip")
    assert [e["file"] for e in benchmark.read_manifest(manifest)] == ["residual-sac-seed3.zip"]


def test_manifest_entries_give_their_env_and_row():
    entries = benchmark.read_manifest()
    for entry in entries:
        kw = benchmark.policy_env_kwargs(entry)
        assert kw["base"] == entry.get("base", kw["base"]) and "noise_std" not in kw and "scenario" not in kw
    paper = {"file": "x.zip", "kind": "residual", "algo": "sac", "base": "rbcfc", "residual": "alpha1",
             "args": {"action_every": 10, "residual_scale": 0.0, "base_kwargs": "{}", "noise_std": 0.001}}
    assert benchmark.policy_env_kwargs(paper) == {"base": "rbcfc", "residual": "alpha1", "action_every": 10}
    assert benchmark.learned_label(paper) == "RBCFC (paper gains) + SAC residual on alpha1"
    assert benchmark.learned_label({**paper, "args": {"action_every": 50}}).endswith("alpha1 (action_every=50)")
    tuned = {**paper, "base_kwargs": {"preset": "tuned-2Nm"}}
    assert benchmark.policy_env_kwargs(tuned)["base_kwargs"] == {"preset": "tuned-2Nm"}
    assert benchmark.learned_label(tuned).startswith("RBCFC tuned-2Nm + SAC residual")
