"""The sweep command: its episodes, its CSV and plots, its errors, and the Ray path's glue."""

from __future__ import annotations

import csv
import json
import sys
import types

import numpy as np
import pytest

from fjm_agents.runners.batch import Episode, run_batch
from fjm_agents.commands.sweep import CSV_COLUMNS, build_episodes, main, parse_values, sweep_points
from fjm_gym.params import PAPER_PARAMS


def read_csv(path):
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        return reader.fieldnames, list(reader)


def test_grid_sweep_writes_csv_and_plots(tmp_path, capsys):
    out = tmp_path / "sweep"
    code = main(["--load-mass", "0.9,1.2", "--dist-scale", "0.5,1", "--controllers", "rbcfc,cbc", "--seeds", "2",
                 "--duration", "0.5", "--out", str(out)])
    assert code == 0
    columns, rows = read_csv(out / "sweep.csv")
    assert tuple(columns) == CSV_COLUMNS
    assert len(rows) == 2 * 2 * 2 * 2  # load mass × scale × controllers × seeds
    assert {r["load_mass_ratio"] for r in rows} == {"0.9", "1.2"}
    assert {r["disturbance_scale"] for r in rows} == {"0.5", "1.0"}
    assert {r["controller"] for r in rows} == {"rbcfc", "cbc"} and {r["seed"] for r in rows} == {"0", "1"}
    assert all(r["steps"] == "5000" and r["diverged"] == "0" for r in rows)
    assert all(np.isfinite(float(r["mse"])) for r in rows)  # 0.5 s reaches into the MSE window
    assert all(r["steady_max"] == "nan" for r in rows)  # but not the steady stage (from 5 s)
    for name in ("steady_max_vs_load_mass_ratio.png", "mse_vs_load_mass_ratio.png",
                 "steady_max_vs_disturbance_scale.png", "mse_vs_disturbance_scale.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    assert "16 episodes" in capsys.readouterr().out


def test_random_sample(tmp_path):
    out = tmp_path / "mc"
    assert main(["--sample", "5", "--stiffness", "0.9:1.1", "--noise", "0,0.05", "--controllers", "afcfc",
                 "--duration", "0.05", "--out", str(out)]) == 0
    _, rows = read_csv(out / "sweep.csv")
    assert len(rows) == 5
    k = np.array([float(r["stiffness_ratio"]) for r in rows])
    assert np.all((k >= 0.9) & (k <= 1.1)) and len(set(k)) == 5
    assert {r["noise_std"] for r in rows} <= {"0.0", "0.05"}
    assert (out / "steady_max_vs_stiffness_ratio.png").exists()


def test_episodes_change_the_true_plant_only():
    values = {"load_mass_ratio": [2.0], "stiffness_ratio": [0.5], "disturbance_frequency": [3.0],
              "disturbance_scale": [0.25], "noise_std": [0.01]}
    (ep,) = build_episodes(sweep_points(values), ["rbcfc"], [4], swept=list(values))
    p = ep.config["params"]
    assert (p.M, p.I, p.K) == (2 * PAPER_PARAMS.M, 2 * PAPER_PARAMS.I, 0.5 * PAPER_PARAMS.K)
    assert ep.config["nominal_params"] == PAPER_PARAMS and ep.seed == 4
    dist = ep.config["disturbance"]
    assert dist["scale"] == 0.25
    assert [t["frequency"] for t in dist["w1"] + dist["w2"] if "frequency" in t] == [3.0, 3.0]
    assert ep.config["noise_std"] == 0.01 and ep.labels["load_mass_ratio"] == 2.0


def test_encoder_resolution_sweep_with_the_kalman_rbcfc_is_the_batch_simulators(tmp_path):
    """A sweep over the link encoder's resolution with the output-feedback RBCFC: finite metrics,
    different for each resolution, and each row the batch simulator's numbers for the same episode
    written by hand (bit for bit: the CSV holds each float's repr)."""
    counts = [2**12, 2**14, 2**17]
    kwargs = {"observer": "kalman"}
    out = tmp_path / "encoders"
    assert main(["--measure", "encoders", "--link-counts", ",".join(map(str, counts)), "--motor-counts", "8192",
                 "--controllers", "rbcfc", "--controller-kwargs", json.dumps(kwargs), "--duration", "3",
                 "--out", str(out)]) == 0
    columns, rows = read_csv(out / "sweep.csv")
    assert tuple(columns) == CSV_COLUMNS
    assert [int(r["link_encoder_counts"]) for r in rows] == counts
    assert {r["motor_encoder_counts"] for r in rows} == {"8192"} and {r["diverged"] for r in rows} == {"0"}
    finite = ("mse", "rms_after", "max_abs_u")  # 3 s: the MSE window (0.4–2.4 s) and 2.4–3 s after it
    for metric in finite:
        values = [float(r[metric]) for r in rows]
        assert np.all(np.isfinite(values)) and len(set(values)) == len(counts), (metric, values)
    # a 12-bit link encoder (Δ = 1.5e-3 rad) reads coarser than the full-state RBCFC's ~1.3e-4 rad
    # error; at 17 bits (Δ = 4.8e-5 rad) quantisation is below it
    assert float(rows[0]["rms_after"]) > float(rows[-1]["rms_after"])
    episodes = [Episode("rbcfc", seed=0, config={"measure": "encoders", "link_encoder_counts": n,
                                                  "motor_encoder_counts": 8192}, controller_kwargs=kwargs)
                for n in counts]
    by_hand = run_batch(episodes, 30_000, workers=1).metrics
    for metric in ("t_s", "mse", "steady_max", "rms_steady", "rms_after", "max_abs_u", "steps"):
        np.testing.assert_array_equal([float(r[metric]) for r in rows], by_hand[metric], err_msg=metric)


def test_hardware_scenario_labels_its_own_sensors_and_actuator():
    """Parameters not swept keep the scenario's value and the rows say so; a swept 0 turns
    quantisation off (None), a swept count is an integer."""
    (ep,) = build_episodes(sweep_points({}), ["rbcfc"], [0], scenario="hardware",
                           controller_kwargs={"observer": "eso", "saturation": "aware"})
    assert ep.labels["link_encoder_counts"] == 2**17 and ep.labels["motor_encoder_counts"] == 2**13
    assert ep.labels["torque_rate_limit"] == 2.0e4 and ep.labels["torque_lag"] == 1.0e-4
    assert not {"link_encoder_counts", "torque_lag", "measure"} & set(ep.config)  # the scenario's own
    assert ep.controller_kwargs == {"observer": "eso", "saturation": "aware"}
    swept = {"link_encoder_counts": [0.0, 4096.0]}
    off, on = build_episodes(sweep_points(swept), ["rbcfc"], [0], scenario="hardware", swept=list(swept),
                             measure="full")
    assert off.config["link_encoder_counts"] is None and off.labels["link_encoder_counts"] == 0
    assert on.config["link_encoder_counts"] == 4096 and type(on.config["link_encoder_counts"]) is int
    assert on.config["measure"] == "full"


def test_points():
    grid = sweep_points({"load_mass_ratio": [1.0, 2.0], "noise_std": [0.0, 0.1, 0.2]})
    assert len(grid) == 6 and {p["stiffness_ratio"] for p in grid} == {1.0}
    assert parse_values("0.5:2", "x") == (0.5, 2.0) and parse_values("1,2", "x") == [1.0, 2.0]


@pytest.mark.parametrize("argv, message", [
    (["--load-mass", "a,b"], "--load-mass"),
    (["--load-mass", "0.5:2"], "--sample"),
    (["--load-mass", "-1"], "--load-mass"),
    (["--controllers", "pid"], "controllers"),
    (["--duration", "0"], "--duration"),
])
def test_bad_arguments(argv, message, tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main([*argv, "--out", str(tmp_path)])
    assert exc.value.code == 2
    assert message in capsys.readouterr().err


@pytest.mark.parametrize("argv, message", [
    (["--link-counts", "1.5"], "--link-counts values must be whole numbers of counts per revolution >= 2"),
    (["--motor-counts", "1"], "--motor-counts values must be whole numbers"),
    (["--sample", "2", "--link-counts", "100:200"], "--link-counts values must be whole numbers"),
    (["--controller-kwargs", "observer=kalman"], "--controller-kwargs must be a JSON object"),
    (["--controller-kwargs", "[1]"], "--controller-kwargs must be a JSON object"),
    (["--controller-kwargs", '{"observer": "kalmann"}'], "rbcfc: observer must be None or one of ('eso', 'kalman')"),
    (["--controller-kwargs", '{"k1": 7, "obsrever": "eso"}'], "'obsrever'"),
    (["--controller-kwargs", '{"saturation": "on"}'], "saturation must be one of"),
    # a full-state controller on encoders: the controller's own error, naming the option to give
    (["--measure", "encoders"], "rbcfc: RBCFC needs q̇ and θ̇, but measure='encoders'"),
    (["--measure", "encoders", "--controllers", "afcfc"], "afcfc: AFCFC needs q̇ and θ̇"),
    (["--measure", "encoders", "--controllers", "rbcfc,cbc", "--controller-kwargs", '{"observer": "eso"}'],
     "cbc: CBC has no observer"),  # the options go to every controller
    # every sensor setting is checked, not only the first point's: 0 counts and no noise is an exact reading
    (["--measure", "encoders", "--link-counts", "4096,0", "--motor-counts", "8192",
      "--controller-kwargs", '{"observer": "kalman"}'], "rbcfc: observer='kalman' needs a measurement variance"),
])
def test_bad_hardware_options(argv, message, tmp_path, capsys):
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as exc:
        main(["--controllers", "rbcfc", *argv, "--duration", "0.01", "--out", str(out)])  # the last wins
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not out.exists()  # refused before anything ran or was written


def test_bad_measure(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["--measure", "bogus", "--out", str(tmp_path)])
    assert "argument --measure: invalid choice: 'bogus'" in capsys.readouterr().err


def test_ray_missing_is_a_clear_error(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # makes `import ray` fail
    with pytest.raises(SystemExit) as exc:
        main(["--ray-address", "auto", "--duration", "0.01", "--controllers", "rbcfc", "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "needs the 'ray' extra" in err and 'pip install -e ".[ray]"' in err
    assert len(err.strip().splitlines()) == 1 and not (tmp_path / "out").exists()


def test_ray_path_runs_chunks_as_tasks(tmp_path, monkeypatch):
    """A stand-in for Ray that runs each task when it is submitted: the sweep must split the
    episodes into tasks and put the chunks' metrics back in order."""
    calls = {"init": [], "tasks": 0}

    class Ref:
        def __init__(self, value):
            self.value = value

    def remote(**options):
        def wrap(function):
            def submit(*args):
                calls["tasks"] += 1
                return Ref(function(*args))
            return types.SimpleNamespace(remote=submit)
        return wrap

    fake = types.SimpleNamespace(
        init=lambda address, ignore_reinit_error: calls["init"].append(address),
        remote=remote,
        wait=lambda pending, num_returns: (pending[-1:], pending[:-1]),  # out of order on purpose
        get=lambda ref: ref.value,
    )
    monkeypatch.setitem(sys.modules, "ray", fake)
    argv = ["--load-mass", "0.9,1,1.1", "--controllers", "rbcfc,afcfc", "--duration", "0.5"]
    assert main([*argv, "--ray-address", "ray://head:10001", "--ray-chunk", "4", "--out", str(tmp_path / "r")]) == 0
    # connected before any work, then again (a no-op for Ray) by the run
    assert set(calls["init"]) == {"ray://head:10001"} and calls["tasks"] == 2  # 6 episodes in chunks of 4
    assert main([*argv, "--out", str(tmp_path / "local")]) == 0
    _, on_ray = read_csv(tmp_path / "r" / "sweep.csv")
    _, local = read_csv(tmp_path / "local" / "sweep.csv")
    assert on_ray == local
