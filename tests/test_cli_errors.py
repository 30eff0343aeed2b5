"""The commands' errors: every bad flag is one argparse-style line naming it (exit status 2),
checked before any work, never a traceback.

For each class of fault every command is tried: a bad output folder, a value out of range, a run
that cannot fit in memory, a bad storage or preset (fjm-tune), a bad manifest entry
(fjm-benchmark). A fixture makes any start of work fail the test, so a check that came after the
work began would show; no test here compiles or simulates anything.
"""

from __future__ import annotations

import importlib
import json
import os
import shutil
import subprocess
import zipfile
from pathlib import Path

import pytest

COMMANDS = {"fjm-sweep": "fjm_agents.commands.sweep", "fjm-reproduce": "fjm_agents.commands.reproduce",
            "fjm-benchmark": "fjm_agents.commands.benchmark", "fjm-tune": "fjm_agents.commands.tune", "fjm-train": "fjm_agents.commands.train",
            # the reports behind the hardware page (python -m ...)
            "encoder_report": "fjm_agents.commands.encoder_report", "saturation_report": "fjm_agents.commands.saturation_report"}

#: Valid arguments of a short run of each command (the case's own arguments come after them).
BASE = {
    "fjm-sweep": ["--controllers", "rbcfc", "--duration", "0.01"],
    "fjm-reproduce": ["--no-figures", "--no-sensitivity"],
    "fjm-benchmark": ["--no-plots", "--no-learned"],
    "fjm-tune": ["--n-trials", "1", "--tuning-seeds", "1", "--episode-seconds", "2.6"],
    "fjm-train": [],
    "encoder_report": ["--skip-tuning"],
    "saturation_report": ["--steps", "10", "--no-encoders"],
}

#: Where each command writes.
OUTPUT_FLAGS = [("fjm-sweep", "--out"), ("fjm-reproduce", "--out"), ("fjm-benchmark", "--out"), ("fjm-train", "--out"),
                ("fjm-tune", "--preset-dir"), ("encoder_report", "--out"), ("saturation_report", "--out")]

SHIPPED = Path(__file__).resolve().parent.parent / "agents" / "policies" / "residual-sac-seed1.zip"


class WorkStarted(AssertionError):
    pass


@pytest.fixture(autouse=True)
def no_work(monkeypatch):
    """Any episode, study or training run started fails the test."""
    from fjm_agents.runners import batch, closed_loop
    from fjm_agents.commands import benchmark, reproduce, sweep, train, tune

    def started(*args, **kwargs):
        raise WorkStarted("the command started working before it refused its arguments")

    for module, name in [(batch, "_simulate"), (closed_loop, "run_closed_loop"), (reproduce, "run_outcome"),
                         (benchmark, "evaluate_classic"), (benchmark, "evaluate_residual"), (sweep, "run_sweep"),
                         (tune, "paper_reference"), (train, "_train")]:
        monkeypatch.setattr(module, name, started)


def refused(command: str, argv: list[str], capsys) -> str:
    """Run ``command``'s ``main(argv)``, which must refuse: exit status 2 and one error line (after
    argparse's usage lines, if any), no traceback. Returns the error line."""
    main = importlib.import_module(COMMANDS[command]).main
    with pytest.raises(SystemExit) as exc:
        main(argv)
    err = capsys.readouterr().err
    assert exc.value.code == 2, err
    assert "Traceback" not in err, err
    # (a process that compiles kernels says so in a line of its own, fjm_gym._feedback: not part of the error)
    lines = [line for line in err.strip().splitlines() if not line.startswith("fjm-gym: compiling kernels")]
    assert ": error: " in lines[-1] and not any(": error: " in line for line in lines[:-1]), err
    assert all(line.startswith(("usage:", " ")) for line in lines[:-1]), err  # the rest is argparse's usage
    return lines[-1]


# -- output folders ------------------------------------------------------------------------------------

def _bad_folder(kind: str, tmp_path: Path) -> Path:
    if kind == "a file":
        (tmp_path / "file").write_text("not a folder")
        return tmp_path / "file"
    if kind == "under a file":
        (tmp_path / "file").write_text("not a folder")
        return tmp_path / "file" / "run"
    if kind == "in /proc":
        return Path("/proc") / "fjm-gym-output"
    if kind == "read-only":
        if os.geteuid() == 0:
            pytest.skip("root may write anywhere")
        (tmp_path / "locked").mkdir(mode=0o500)
        return tmp_path / "locked" / "run"
    raise AssertionError(kind)


@pytest.mark.parametrize("command, flag", OUTPUT_FLAGS)
@pytest.mark.parametrize("kind, why", [("a file", "is a file, not a folder"), ("under a file", "is a file"),
                                       ("in /proc", "cannot be created or written"), ("read-only", "is not writable")])
def test_a_bad_output_folder_is_one_line_naming_the_flag(command, flag, kind, why, tmp_path, capsys):
    folder = _bad_folder(kind, tmp_path)
    before = sorted(tmp_path.rglob("*"))
    line = refused(command, [*BASE[command], flag, str(folder)], capsys)
    assert flag in line and str(folder) in line and why in line, line
    assert sorted(tmp_path.rglob("*")) == before  # nothing made


@pytest.fixture
def immutable(tmp_path):
    """A folder even root cannot write into (``chattr +i``), where the file system allows it."""
    folder = tmp_path / "immutable"
    folder.mkdir()
    if shutil.which("chattr") is None or subprocess.run(["chattr", "+i", str(folder)], capture_output=True).returncode:
        pytest.skip("chattr +i is not available here")
    yield folder
    subprocess.run(["chattr", "-i", str(folder)], check=True)


@pytest.mark.parametrize("command, flag", OUTPUT_FLAGS)
def test_an_immutable_output_folder_is_found_before_any_work(command, flag, immutable, capsys):
    # the permission bits say writable (to root too): only writing tells
    for folder in (immutable, immutable / "run"):
        line = refused(command, [*BASE[command], flag, str(folder)], capsys)
        assert f"{flag}" in line and "not writable (Operation not permitted)" in line, line
    assert list(immutable.iterdir()) == []


def test_a_good_output_folder_is_checked_and_left_as_it_was(tmp_path):
    from fjm_agents.common._cli import folder_problem

    assert folder_problem(tmp_path / "new" / "deeper") is None
    assert list(tmp_path.iterdir()) == []  # made to check, removed again
    (tmp_path / "kept").mkdir()
    assert folder_problem(tmp_path / "kept") is None and list((tmp_path / "kept").iterdir()) == []


# -- values out of range: every flag of every command --------------------------------------------------

BAD_VALUES = [
    # fjm-sweep
    ("fjm-sweep", ["--seeds", "0"], "argument --seeds: must be an integer >= 1, got 0"),
    ("fjm-sweep", ["--seeds", "two"], "argument --seeds: must be an integer >= 1, got 'two'"),
    ("fjm-sweep", ["--sample", "-1"], "argument --sample: must be an integer >= 0"),
    ("fjm-sweep", ["--sample-seed", "-1"], "argument --sample-seed: must be an integer >= 0"),
    ("fjm-sweep", ["--duration", "nan"], "argument --duration: must be a number in (0, 1000]"),
    ("fjm-sweep", ["--duration", "0"], "argument --duration: must be a number in (0, 1000]"),
    ("fjm-sweep", ["--workers", "0"], "argument --workers: must be an integer >= 1"),
    ("fjm-sweep", ["--ray-chunk", "0"], "argument --ray-chunk: must be an integer >= 1"),
    ("fjm-sweep", ["--max-episodes", "-5"], "argument --max-episodes: must be an integer >= 1"),
    ("fjm-sweep", ["--scenario", "moon"], "argument --scenario: invalid choice: 'moon'"),
    ("fjm-sweep", ["--measure", "eyes"], "argument --measure: invalid choice: 'eyes'"),
    ("fjm-sweep", ["--load-mass", "heavy"], "--load-mass must be a comma-separated list of numbers"),
    ("fjm-sweep", ["--torque-lag", "-1"], "--torque-lag values >= 0"),
    ("fjm-sweep", ["--controllers", "pid"],
     "--controllers must be a comma-separated list of ('rbcfc', 'cbc', 'afcfc', 'ladrc'), got 'pid'"),
    ("fjm-sweep", ["--controller-kwargs", "[1]"], "--controller-kwargs must be a JSON object"),
    # options that would do nothing in that run
    ("fjm-sweep", ["--ray-chunk", "10"], "--ray-chunk: episodes per Ray task, only with --ray-address"),
    ("fjm-sweep", ["--ray-address", "auto", "--workers", "2"], "--workers: local threads; with --ray-address"),
    ("fjm-sweep", ["--sample-seed", "3"], "--sample-seed: the seed of --sample's random points, only with --sample N"),
    ("fjm-benchmark", ["--no-learned", "--manifest", "m.json"], "--manifest lists learned controllers, and --no-learned"),
    # fjm-reproduce
    ("fjm-reproduce", ["--duration", "-1"], "argument --duration: must be a number in (0, 1000]"),
    ("fjm-reproduce", ["--duration", "1e6"], "argument --duration: must be a number in (0, 1000]"),  # MAX_STEPS
    ("fjm-reproduce", ["--seed", "-1"], "argument --seed: must be an integer >= 0"),
    ("fjm-reproduce", ["--npz-stride", "0"], "argument --npz-stride: must be an integer >= 1"),
    ("fjm-reproduce", ["--max-points", "3"], "argument --max-points: must be an integer >= 4"),
    ("fjm-reproduce", ["--workers", "0"], "argument --workers: must be an integer >= 1"),
    # fjm-benchmark
    ("fjm-benchmark", ["--duration", "nan"], "argument --duration: must be a finite number > 5, got nan"),
    ("fjm-benchmark", ["--duration", "5"], "argument --duration: must be a finite number > 5"),
    ("fjm-benchmark", ["--duration", "inf"], "argument --duration: must be a finite number > 5"),
    ("fjm-benchmark", ["--workers", "0"], "argument --workers: must be an integer >= 1"),
    # fjm-tune
    ("fjm-tune", ["--budget", "0"], "argument --budget: must be a finite number > 0, got 0"),
    ("fjm-tune", ["--budget", "nan"], "argument --budget: must be a finite number > 0"),
    ("fjm-tune", ["--n-trials", "-3"], "argument --n-trials: must be an integer >= 0, got -3"),
    ("fjm-tune", ["--seed", "-1"], "argument --seed: must be an integer in [0, 4294967295], got -1"),
    ("fjm-tune", ["--seed", str(2**32)], "argument --seed: must be an integer in [0, 4294967295]"),
    ("fjm-tune", ["--tuning-seeds", "0"], "argument --tuning-seeds: must be an integer in [1, 200001], got 0"),
    ("fjm-tune", ["--tuning-seeds", "1000000000"], "argument --tuning-seeds: must be an integer in [1, 200001]"),
    ("fjm-tune", ["--episode-seconds", "2"], "argument --episode-seconds: must be a finite number > 2.5"),
    ("fjm-tune", ["--episode-seconds", "inf"], "argument --episode-seconds: must be a finite number > 2.5"),
    ("fjm-tune", ["--peak-ratio", "0"], "argument --peak-ratio: must be a finite number > 0"),
    ("fjm-tune", ["--workers", "0"], "argument --workers: must be an integer >= 1, got 0"),
    ("fjm-tune", ["--timeout", "-1"], "argument --timeout: must be a finite number > 0, got -1"),
    ("fjm-tune", ["--timeout", "0"], "argument --timeout: must be a finite number > 0"),
    ("fjm-tune", ["--timeout", "nan"], "argument --timeout: must be a finite number > 0"),
    ("fjm-tune", ["--controller", "pid"], "argument --controller: invalid choice: 'pid'"),
    ("fjm-tune", ["--sampler", "grid"], "argument --sampler: invalid choice: 'grid'"),
    ("fjm-tune", ["--start-from", "no-such-preset"], "--start-from: unknown preset 'no-such-preset'; available: "),
    ("fjm-tune", ["--start-from", "tuned-2Nm", "--controller", "cbc"], "--start-from: preset 'tuned-2Nm' is for 'rbcfc'"),
    # the reports
    ("encoder_report", ["--workers", "0"], "argument --workers: must be an integer >= 1"),
    ("saturation_report", ["--steps", "0"], "argument --steps: must be an integer in [1, 10000000]"),
    # fjm-train (the rest of its flags: tests/test_train.py)
    ("fjm-train", ["--n-envs", "0"], "argument --n-envs: must be an integer >= 1"),
    ("fjm-train", ["--device", "tpu"], "argument --device: must be cpu, cuda, cuda:N, mps or auto; got 'tpu'"),
]


@pytest.mark.parametrize("command, argv, message", BAD_VALUES, ids=[f"{c} {' '.join(a)}" for c, a, _ in BAD_VALUES])
def test_a_bad_value_is_one_line_naming_the_flag(command, argv, message, tmp_path, capsys):
    out = tmp_path / "out"
    flags = ["--preset-dir", str(out)] if command == "fjm-tune" else ["--out", str(out)]
    line = refused(command, [*BASE[command], *flags, *argv], capsys)
    assert message in line, line
    assert "n_seeds" not in line and "episode_seconds" not in line  # the flags, not the Python names
    assert not out.exists()


@pytest.mark.parametrize("command", COMMANDS)
def test_every_numeric_flag_has_a_checking_type(command, monkeypatch):
    """A numeric flag whose ``type=`` is a bare int or float takes any number silently
    (``--timeout -1`` did): each must say what it allows."""
    import argparse

    parsers = []

    def caught(self, *args, **kwargs):  # the parser the command builds, caught as it starts to parse
        parsers.append(self)
        raise SystemExit(0)

    monkeypatch.setattr(argparse.ArgumentParser, "parse_args", caught)
    with pytest.raises(SystemExit):
        importlib.import_module(COMMANDS[command]).main([])
    flags = {a.option_strings[0]: a.type for a in parsers[0]._actions if a.option_strings}
    assert "--out" in flags or "--preset-dir" in flags  # the command's parser, not another one
    assert [flag for flag, kind in flags.items() if kind in (int, float)] == []


# -- runs that cannot fit in memory --------------------------------------------------------------------

@pytest.mark.parametrize("command, argv, flags", [
    ("fjm-tune", ["--episode-seconds", "1e6"], "--tuning-seeds 1 with --episode-seconds 1e+06"),
    ("fjm-benchmark", ["--duration", "1e6"], "--duration 1e+06 (11 held-out episodes of 10000000000 steps"),
    ("fjm-sweep", ["--seeds", "100000000", "--yes"], "100000000 episodes of 100 steps (--duration 0.01)"),
    ("fjm-train", ["--n-envs", "1000000"], "--n-envs 1000000 with --net 64"),
    ("fjm-train", ["--net", "1000000"], "--n-envs 2 with --net 1000000"),
])
def test_a_run_beyond_the_memory_bound_is_refused_naming_its_flags(command, argv, flags, tmp_path, capsys):
    line = refused(command, [*BASE[command], "--out" if command != "fjm-tune" else "--preset-dir",
                             str(tmp_path / "out"), *argv], capsys)
    assert f"{flags}" in line and "needs an estimated" in line and "more than the memory bound of" in line, line


def test_reproduce_checks_its_recordings_against_the_memory_bound(monkeypatch, tmp_path, capsys):
    from fjm_agents.common import memory

    # --duration is within MAX_STEPS; on a machine of 100 MiB its recordings would not fit
    monkeypatch.setattr(memory, "_bound_and_source", lambda: (100 * 2**20, "a small machine"))
    line = refused("fjm-reproduce", ["--duration", "10", "--workers", "2", "--out", str(tmp_path / "out")], capsys)
    assert "--duration 10 with --workers 2 needs an estimated 252 MiB of memory, more than the memory bound of " \
           "100 MiB (a small machine)" in line, line


# -- fjm-tune: storage and presets, before the study ----------------------------------------------------

@pytest.mark.parametrize("url, what", [
    ("bogus://x", "NoSuchModuleError: Can't load plugin: sqlalchemy.dialects:bogus"),
    ("sqlite:////proc/fjm-gym/tune.db", "OperationalError: unable to open database file"),
    ("not a url", "Could not parse SQLAlchemy URL"),
])
def test_a_storage_that_cannot_be_opened_is_one_line_naming_it(url, what, tmp_path, capsys):
    pytest.importorskip("optuna")
    line = refused("fjm-tune", [*BASE["fjm-tune"], "--no-preset", "--storage", url], capsys)
    assert line.startswith(f"fjm-tune: error: --storage {url!r} cannot be opened and written: "), line
    assert what in line, line


def test_a_read_only_storage_is_found_by_writing(immutable, capsys):
    pytest.importorskip("optuna")
    from fjm_agents.commands.tune import open_storage

    url = f"sqlite:///{immutable / 'tune.db'}"  # a new database in a folder that cannot be written
    line = refused("fjm-tune", [*BASE["fjm-tune"], "--no-preset", "--storage", url], capsys)
    assert f"--storage {url!r} cannot be opened and written" in line, line
    subprocess.run(["chattr", "-i", str(immutable)], check=True)
    open_storage(url)  # an existing database, made read-only: reading works, writing does not
    subprocess.run(["chattr", "+i", str(immutable / "tune.db")], check=True)
    try:
        line = refused("fjm-tune", [*BASE["fjm-tune"], "--no-preset", "--storage", url], capsys)
        assert "readonly database" in line, line
    finally:
        subprocess.run(["chattr", "-i", str(immutable / "tune.db")], check=True)
        subprocess.run(["chattr", "+i", str(immutable)], check=True)


@pytest.mark.parametrize("argv, message", [
    (["--preset", "bad/name"], "--preset: preset name must match"),
    (["--preset", ".hidden"], "--preset: preset name must match"),
    (["--preset", "x", "--no-preset"], "--preset names the preset to write, and --no-preset writes none"),
    (["--preset", "x", "--no-robustness"], "--preset: a study with --no-robustness writes no preset"),
])
def test_the_preset_to_write_is_checked_before_the_study(argv, message, tmp_path, capsys):
    line = refused("fjm-tune", [*BASE["fjm-tune"], "--preset-dir", str(tmp_path), *argv], capsys)
    assert message in line, line


@pytest.mark.parametrize("flag", ["--no-preset", "--no-robustness"])
def test_a_run_that_writes_no_preset_does_not_check_its_folder(flag):
    # no preset is written, so a folder that could not take one does not stop the run
    pytest.importorskip("optuna")
    with pytest.raises(WorkStarted):
        importlib.import_module("fjm_agents.commands.tune").main([*BASE["fjm-tune"], flag, "--preset-dir", "/proc/fjm-gym"])


# -- fjm-benchmark: manifest entries named with what is wrong ---------------------------------------------

def _manifest(tmp_path: Path, entry: dict) -> Path:
    path = tmp_path / "manifest.json"
    path.write_text(json.dumps({"policies": [{"kind": "residual", "algo": "sac", **entry}]}))
    return path


def _zip(path: Path, members: dict[str, bytes]) -> None:
    with zipfile.ZipFile(path, "w") as zf:
        for name, data in members.items():
            zf.writestr(name, data)


@pytest.mark.parametrize("case, message", [
    ("algo", "holds a SAC model (policy class from stable_baselines3.sac.policies), but its entry says algo 'td3'"),
    ("not sb3", "is a zip but not an SB3 model (it has no 'data' member"),
    ("bad data", "is not an SB3 model (its 'data' member is not SB3's JSON)"),
    ("no weights", "cannot be loaded as an SB3 SAC model"),
    ("observation", "the model observes (14,) and acts (1,), but FJMResidual-v0 with the entry's settings"),
    ("kind", "kind must be one of ('residual', 'scratch'), got 'magic'"),
    ("missing", "does not exist"),
])
def test_a_bad_manifest_entry_is_named_with_what_is_wrong(case, message, tmp_path, capsys):
    pytest.importorskip("stable_baselines3")
    entry: dict = {"file": "policy.zip"}
    zip_path = tmp_path / "policy.zip"
    if case == "algo":
        shutil.copy(SHIPPED, zip_path)
        entry["algo"] = "td3"
    elif case == "not sb3":
        _zip(zip_path, {"notes.txt": b"hello"})
    elif case == "bad data":
        _zip(zip_path, {"data": b"not json"})
    elif case == "no weights":
        with zipfile.ZipFile(SHIPPED) as zf:
            _zip(zip_path, {"data": zf.read("data")})
    elif case == "observation":
        shutil.copy(SHIPPED, zip_path)
        entry["env_kwargs"] = {"observation": "reference"}
    elif case == "kind":
        shutil.copy(SHIPPED, zip_path)
        entry["kind"] = "magic"
    manifest = _manifest(tmp_path, entry)
    line = refused("fjm-benchmark", ["--no-plots", "--manifest", str(manifest), "--out", str(tmp_path / "out")], capsys)
    assert line.startswith(f"fjm-benchmark: error: policy manifest {manifest}, entry 0 ('policy.zip'): "), line
    assert message in line, line
    assert not (tmp_path / "out").exists()


def test_a_list_of_options_that_grows_is_read_at_each_check():
    # fjm-train's --base: a controller registered after the command's module was imported counts
    import argparse

    from fjm_agents.common._cli import one_of

    names = ["rbcfc"]
    check = one_of(lambda: names)
    names.append("motor_pd")
    assert check("motor_pd") == "motor_pd"
    with pytest.raises(argparse.ArgumentTypeError, match="must be one of rbcfc, motor_pd; got 'pid'"):
        check("pid")
