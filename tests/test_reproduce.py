"""The reproduction command ``fjm-reproduce`` (agents/commands/reproduce.py): its outputs and options."""

from __future__ import annotations

import csv
import subprocess
import sys

import numpy as np
import pytest

from fjm_agents.runners.metrics import TABLE1
from fjm_agents.commands.plots import FIGURE_FILES, envelope
from fjm_agents.commands.reproduce import KEPT, opposite_w1, reproduce
from fjm_gym.disturbances import PAPER_DISTURBANCE

#: Signals each controller computes (the ones it leaves at zero are not saved).
SIGNALS_OF = {"rbcfc": {"d1_hat", "d2_hat", "z1", "z1d", "xi1"}, "cbc": {"alpha1_dot", "alpha3_dot"},
              "afcfc": {"z1", "z1d", "theta_hat"}}
DURATION = 6.0  # s: covers the MSE window (0.4–2.4 s) and one second of the steady stage (≥ 5 s)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    return out, reproduce(["--out", str(out), "--duration", str(DURATION)])


def test_figures_written(run):
    out, result = run
    pngs = sorted(p.name for p in out.glob("*.png"))
    assert pngs == sorted(FIGURE_FILES.values())
    assert len(pngs) == 10  # the paper's Figures 4–13
    for name in pngs:
        data = (out / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000, name


def test_trajectories_saved(run):
    out, _ = run
    for key in KEPT:
        with np.load(out / f"{key.replace('/', '_')}.npz") as z:
            controller = key.split("/")[1]
            expected = {"t", "x", "ref", "d", "meas", "u", "alpha1", "torque", "e1", "stride", "dt"} | SIGNALS_OF[controller]
            assert expected <= set(z.files), (key, expected - set(z.files))
            stride = int(z["stride"])
            assert stride == 10 and float(z["dt"]) == pytest.approx(1e-4)
            n_steps = int(round(DURATION / 1e-4))
            assert z["t"].shape == (len(range(0, n_steps + 1, stride)),)
            assert z["x"].shape == (z["t"].size, 4) and z["ref"].shape == (z["t"].size, 5)
            assert z["u"].shape == (len(range(0, n_steps, stride)),)
            assert z["t"][-1] == pytest.approx(DURATION)
            assert str(z["controller"]) == controller
            assert not bool(z["diverged"])


def test_table1_files(run):
    out, result = run
    text = (out / "table1.md").read_text()
    for method in ("RBCFC", "CBC", "AFCFC"):
        assert f"| {method} |" in text
    assert "t_s = first time" in text and "MSE over 0.4-2.4 s" in text  # the definitions used
    assert "diverged" in text  # the AFCFC under d2 = w2/J (NOTES.md §2)
    with (out / "table1.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [r["method"] for r in rows] == ["rbcfc", "cbc", "afcfc"]
    for r in rows:
        assert float(r["mse_paper"]) == TABLE1[r["method"]][1]
        assert float(r["mse_ours"]) > 0 and float(r["mse_ratio"]) == pytest.approx(
            float(r["mse_ours"]) / float(r["mse_paper"]))
    for name in ("d2_reading", "w1_sign", "afcfc_sensitivity"):
        assert (out / f"{name}.csv").exists()
    records = {r["method"]: r for r in result["tables"]["d2_reading"]}
    assert records["afcfc"]["variant_diverged"] and not records["rbcfc"]["variant_diverged"]
    assert len(result["tables"]["afcfc_sensitivity"]) >= 6  # default + a handful of variations


def test_results_do_not_depend_on_workers(run, tmp_path):
    # Each episode is independent and deterministic: one thread or two, the same numbers.
    _, first = run
    again = reproduce(["--out", str(tmp_path), "--duration", str(DURATION), "--no-figures", "--no-sensitivity",
                       "--workers", "1"])
    assert again["tables"]["table1"] == first["tables"]["table1"]
    assert not list(tmp_path.glob("*.png"))


def test_opposite_w1_negates_only_w1():
    spec = opposite_w1(PAPER_DISTURBANCE)
    assert [t.get("gain", t.get("amplitude")) for t in spec["w1"]] == [-0.005, -0.3]
    assert spec["w2"] == PAPER_DISTURBANCE["w2"]
    assert PAPER_DISTURBANCE["w1"][1]["amplitude"] == 0.3  # the preset is not modified
    with pytest.raises(ValueError, match="friction"):
        opposite_w1({"w1": [{"kind": "viscous", "coefficient": 0.1}], "w2": []})


def test_envelope_keeps_extremes():
    t = np.arange(100_001) * 1e-4
    y = np.sin(t) + (t == 3.0) * 5.0  # one spike
    te, ye = envelope(t, y, 5000)
    assert te.size <= 5000 and np.all(np.diff(te) >= 0)
    assert ye.max() == y.max() and ye.min() == y.min()
    assert envelope(t[:10], y[:10], 5000)[0].size == 10


@pytest.mark.parametrize("argv", [["--duration", "-1"], ["--duration", "nan"], ["--workers", "0"], ["--npz-stride", "0"]])
def test_bad_arguments(argv, tmp_path):
    with pytest.raises(SystemExit) as exc:
        reproduce(["--out", str(tmp_path), *argv])
    assert exc.value.code == 2


def test_module_entry_point_help():
    done = subprocess.run([sys.executable, "-m", "fjm_agents.commands.reproduce", "--help"], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0 and "--out" in done.stdout and "--duration" in done.stdout
