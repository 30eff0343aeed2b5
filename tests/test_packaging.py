"""Packaging: a core that works without any extra, clear errors naming the extra, registration
without ``import fjm_gym``, one version, the wheel's contents, and FJMResidualTrain-v0 equal to
what ``fjm-train`` builds by default."""

from __future__ import annotations

import email.parser
import importlib
import json
import re
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import fjm_gym
from fjm_gym._extras import EXTRAS, MissingExtraError, require

ROOT = Path(__file__).resolve().parent.parent

#: Modules of the extras that a core install does not have (those of the test extra are blocked
#: too: the core must not need pytest, hypothesis or sympy either).
BLOCKED = sorted({m for ms in EXTRAS.values() for m in ms})

#: A subprocess prelude that makes every BLOCKED module (and its submodules) impossible to
#: import, as if it were not installed: a finder ahead of all others raising ModuleNotFoundError.
_BLOCKER = f"""
import importlib.abc, sys
BLOCKED = {BLOCKED!r}
class _NotInstalled(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.partition(".")[0] in BLOCKED:
            raise ModuleNotFoundError(f"No module named {{name!r}}", name=name)
        return None
sys.meta_path.insert(0, _NotInstalled())
"""


def _python(code: str, *, block: bool = True, timeout: float = 900) -> subprocess.CompletedProcess:
    source = (_BLOCKER if block else "") + textwrap.dedent(code)
    return subprocess.run([sys.executable, "-c", source], cwd=ROOT, capture_output=True, text=True, timeout=timeout)


def test_the_core_runs_without_any_extra():
    out = _python("""
        import json, sys
        import numpy as np
        import gymnasium as gym
        from gymnasium.utils.env_checker import check_env
        import fjm_gym, fjm_agents
        from fjm_agents import AFCFC, CBC, RBCFC
        from fjm_agents.runners.closed_loop import simulate
        from fjm_agents.runners.batch import Episode, run_batch

        env = gym.make("FJM-v0")
        check_env(env.unwrapped, skip_render_check=True)  # the render check opens pygame (the render extra)
        for policy in (RBCFC(env), CBC(env), AFCFC(env)):
            obs, _ = env.reset(seed=0)
            for _ in range(200):
                obs, reward, terminated, truncated, info = env.step(policy.predict(obs, deterministic=True)[0])
            assert np.isfinite(reward) and not terminated
        sim_env = gym.make("FJM-v0")
        traj = simulate(RBCFC(sim_env), sim_env, seed=0, n_steps=500)
        batch = run_batch([Episode("rbcfc")], n_steps=500)
        assert not traj.diverged and np.all(np.isfinite(traj.x)) and len(batch.rows()) == 1
        for env_id in ("FJMResidual-v0", "FJMResidualTrain-v0"):
            r = gym.make(env_id)
            check_env(r.unwrapped, skip_render_check=True)
            r.reset(seed=0)
            r.step(np.zeros(1, np.float32))
        loaded = sorted({name.partition(".")[0] for name in sys.modules} & set(BLOCKED))
        print(json.dumps({"loaded": loaded}))
    """)
    assert out.returncode == 0, out.stderr[-3000:]
    assert json.loads(out.stdout.strip().splitlines()[-1])["loaded"] == []


def test_the_blocker_does_block():
    # The test above would prove nothing if the blocked modules could still be imported.
    out = _python("import torch")
    assert out.returncode != 0 and "ModuleNotFoundError: No module named 'torch'" in out.stderr


@pytest.mark.parametrize("extra, code", [
    ("train", "import fjm_agents.residual.residual_init"),
    ("train", "from fjm_agents.commands.benchmark import load_shipped; load_shipped()"),
    ("plots", "from fjm_agents.commands.plots import _pyplot; _pyplot()"),
    ("render", "import gymnasium as gym, fjm_gym; e = gym.make('FJM-v0', render_mode='rgb_array'); e.reset(seed=0); "
               "e.render()"),
    ("video", "import gymnasium as gym, fjm_gym; from fjm_gym.wrappers import SimTimeRecordVideo; "
              "SimTimeRecordVideo(gym.make('FJM-v0', render_mode='rgb_array'), 'unused')"),
    ("tune", "from fjm_agents.commands.tune import _import_optuna; _import_optuna()"),
])
def test_a_missing_extra_names_itself_and_the_pip_command(extra, code):
    out = _python(code)
    assert out.returncode != 0
    last = out.stderr.strip().splitlines()[-1]
    assert last.startswith("fjm_gym._extras.MissingExtraError: "), out.stderr[-3000:]
    # the command works from a clone (fjm-gym is installed from its repository), torch's CPU build first
    assert f"needs the {extra!r} extra" in last and f'pip install -e ".[{extra}]"' in last, last
    cpu_torch = "pip install torch --index-url https://download.pytorch.org/whl/cpu && pip install -e"
    assert (cpu_torch in last) == (extra == "train"), last


def test_the_install_hint_names_every_missing_extra_once():
    err = MissingExtraError.combine([MissingExtraError("plots", "matplotlib"), MissingExtraError("train", "torch"),
                                     MissingExtraError("train", "stable_baselines3")])
    assert err.extras == ("plots", "train") and err.missing == ("matplotlib", "torch", "stable_baselines3")
    assert str(err).startswith("matplotlib, torch, stable_baselines3 are not installed: this needs the 'plots' and "
                               "'train' extras of fjm-gym")
    assert str(err).endswith('pip install torch --index-url https://download.pytorch.org/whl/cpu && '
                             'pip install -e ".[plots,train]"')
    assert str(MissingExtraError("tune", "optuna")).endswith('pip install -e ".[tune]"')


#: Each command with the arguments of a run that needs an extra, and the extras it must name.
_COMMANDS_NEEDING_EXTRAS = [
    ("fjm-train", "fjm_agents.commands.train", [], ["train"]),
    ("fjm-benchmark", "fjm_agents.commands.benchmark", [], ["plots", "train"]),  # every missing extra at once
    ("fjm-benchmark", "fjm_agents.commands.benchmark", ["--no-plots"], ["train"]),
    ("fjm-benchmark", "fjm_agents.commands.benchmark", ["--no-learned"], ["plots"]),
    ("fjm-reproduce", "fjm_agents.commands.reproduce", [], ["plots"]),
    ("fjm-sweep", "fjm_agents.commands.sweep", ["--duration", "0.01", "--controllers", "rbcfc"], ["plots"]),
    ("fjm-tune", "fjm_agents.commands.tune", ["--no-preset"], ["tune"]),
]


def _run_commands(calls: list[tuple[str, str, list[str]]]) -> list[dict]:
    """Run each ``(program, module, argv)``'s ``main(argv)`` in one subprocess without the extras;
    their exit statuses and outputs."""
    out = _python(f"""
        import contextlib, importlib, io, json, sys
        results = []
        for program, module, argv in {calls!r}:
            sys.argv = [program]
            stdout, stderr = io.StringIO(), io.StringIO()
            with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
                try:
                    code = importlib.import_module(module).main(argv)
                except SystemExit as exc:
                    code = exc.code
            results.append({{"code": code, "out": stdout.getvalue(), "err": stderr.getvalue()}})
        print(json.dumps(results))
    """)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_a_command_without_its_extra_says_so_in_one_line_before_any_work(tmp_path):
    calls = [(program, module, [*argv, "--out" if program != "fjm-tune" else "--preset-dir", str(tmp_path / str(j))])
             for j, (program, module, argv, _) in enumerate(_COMMANDS_NEEDING_EXTRAS)]
    for (program, _, argv, extras), result in zip(_COMMANDS_NEEDING_EXTRAS, _run_commands(calls)):
        lines = result["err"].strip().splitlines()
        assert result["code"] == 2 and len(lines) == 1, (program, argv, result)
        assert lines[0].startswith(f"{program}: error: ") and "Traceback" not in result["err"], lines
        which = f"the {extras[0]!r} extra" if len(extras) == 1 else f"the {extras[0]!r} and {extras[1]!r} extras"
        assert f"needs {which} of fjm-gym" in lines[0] and f'pip install -e ".[{",".join(extras)}]"' in lines[0], lines
        assert ("download.pytorch.org/whl/cpu" in lines[0]) == ("train" in extras), lines
    assert list(tmp_path.iterdir()) == []  # nothing written


def test_every_command_prints_its_help_without_the_extras():
    commands = sorted({(program, module) for program, module, _, _ in _COMMANDS_NEEDING_EXTRAS})
    for (program, _), result in zip(commands, _run_commands([(p, m, ["--help"]) for p, m in commands])):
        assert result["code"] == 0 and result["out"].startswith(f"usage: {program}"), (program, result)
        assert "--out" in result["out"] or "--preset-dir" in result["out"], program


def test_a_command_that_needs_an_extra_says_so_before_any_work(tmp_path):
    out = _python(f"""
        from fjm_agents.commands.sweep import main
        main(["--duration", "0.01", "--controllers", "rbcfc", "--out", {str(tmp_path / "sweep")!r}])
    """)
    assert "needs the 'plots' extra" in out.stderr.strip().splitlines()[-1], out.stderr[-3000:]
    assert not (tmp_path / "sweep").exists()  # nothing was written


def test_require_refuses_what_no_extra_installs():
    with pytest.raises(ValueError, match="unknown extra 'gpu'; allowed"):
        require("gpu", "torch")
    with pytest.raises(ValueError, match="not installed by the 'plots' extra"):
        require("plots", "torch")
    assert require("plots", "matplotlib.colors").__name__ == "matplotlib.colors"


def test_only_a_missing_package_is_a_missing_extra(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "rich", None)  # `import rich` fails as if rich were not installed
    with pytest.raises(MissingExtraError) as info:
        require("train", "rich")
    assert info.value.extra == "train" and info.value.name == "rich"
    # A package that is installed but fails inside with another ImportError is its own problem,
    # raised as it is (not hidden behind "install the extra").
    (tmp_path / "ray").mkdir()
    (tmp_path / "ray" / "__init__.py").write_text("raise ImportError('ray is broken')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "ray", raising=False)
    with pytest.raises(ImportError, match="ray is broken") as info:
        require("ray", "ray")
    assert not isinstance(info.value, MissingExtraError)


@pytest.mark.parametrize("env_id", ["FJM-v0", "FJMResidual-v0", "FJMResidualTrain-v0"])
def test_gym_make_with_the_module_prefix_needs_no_import(env_id):
    out = _python(f"""
        import sys, numpy as np, gymnasium as gym
        assert "fjm_gym" not in sys.modules
        env = gym.make("fjm_gym:{env_id}")
        env.reset(seed=0)
        env.step(np.zeros(1, np.float32))
        print(env.spec.id, env.spec.max_episode_steps)
    """, block=False)
    assert out.returncode == 0, out.stderr[-3000:]
    steps = {"FJM-v0": 100_000, "FJMResidual-v0": 10_000, "FJMResidualTrain-v0": 2_000}[env_id]
    assert out.stdout.split() == [env_id, str(steps)]


def test_one_version():
    import importlib.metadata

    import fjm_agents

    assert fjm_agents.__version__ is fjm_gym.__version__
    assert importlib.metadata.version("fjm-gym") == fjm_gym.__version__
    cff = (ROOT / "CITATION.cff").read_text()
    assert re.search(r"^version: (\S+)$", cff, re.M).group(1) == fjm_gym.__version__
    assert re.search(r'^\s+doi: "10\.3390/app12178511"$', cff, re.M)  # the paper (Applied Sciences 12(17), 8511)


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """The wheel ``pip install .`` would install, built from this checkout."""
    out = tmp_path_factory.mktemp("wheel")
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(out),
                    str(ROOT)], check=True, capture_output=True, timeout=300)
    (path,) = out.glob("fjm_gym-*.whl")
    return path


def test_the_wheel_installs_two_packages_typed_with_their_data(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    tops = {n.split("/")[0] for n in names if not n.split("/")[0].endswith(".dist-info")}
    assert tops == {"fjm_gym", "fjm_agents"}  # no top-level agents, no train.py
    assert {"fjm_gym/py.typed", "fjm_agents/py.typed", "fjm_agents/commands/train.py", "fjm_agents/residual/residual_init.py",
            "fjm_agents/controllers/sampling_radii.json",
            "fjm_gym/_extras.py", "fjm_gym/wrappers.py"} <= set(names)
    assert any(n.startswith("fjm_agents/policies/") and n.endswith(".zip") for n in names)
    assert any(n.startswith("fjm_agents/presets/") and n.endswith(".json") for n in names)


def test_the_wheel_has_a_light_core_the_extras_and_fjm_train(wheel):
    zf = zipfile.ZipFile(wheel)
    info = next(n for n in zf.namelist() if n.endswith(".dist-info/METADATA"))
    meta = email.parser.Parser().parsestr(zf.read(info).decode())
    assert meta["Version"] == fjm_gym.__version__
    requires = meta.get_all("Requires-Dist")
    core = sorted(re.split(r"[<>=\[ ;]", r)[0].lower() for r in requires if "extra ==" not in r)
    assert core == ["gymnasium", "numba", "numpy", "scipy", "tqdm"]
    assert not any("classic-control" in r for r in requires)
    assert set(meta.get_all("Provides-Extra")) >= set(EXTRAS) | {"all", "video"}
    for extra, modules in EXTRAS.items():  # every module an extra promises is installed by it
        listed = " ".join(r for r in requires if f'extra == "{extra}"' in r).lower().replace("-", "_")
        for module in modules:
            wanted = {"pygame": "pygame_ce", "mkdocstrings": "mkdocstrings"}.get(module, module)
            assert wanted in listed or "fjm_gym[" in listed, (extra, module, listed)
    entry_points = zf.read(info.replace("METADATA", "entry_points.txt")).decode()
    assert "fjm-train = fjm_agents.commands.train:main" in entry_points


def test_train_py_is_the_program_of_fjm_train():
    import fjm_agents.commands.train

    script = subprocess.run([sys.executable, "train.py", "--help"], cwd=ROOT, capture_output=True, text=True)
    # fjm-train's entry point (the wheel's entry_points.txt, checked above), under the same program name:
    command = _python("import sys; sys.argv = ['train.py', '--help']; from fjm_agents.commands.train import main; main()",
                      block=False)
    assert script.returncode == command.returncode == 0, script.stderr + command.stderr
    assert script.stdout == command.stdout and "--episode-seconds" in script.stdout
    assert fjm_agents.commands.train.__doc__.strip().splitlines()[0] in script.stdout
    # Importing the wrapper (as tests or tools may) runs nothing.
    imported = _python("import runpy; runpy.run_path('train.py', run_name='train')", block=False)
    assert imported.returncode == 0 and imported.stdout == "", imported.stderr


# -- FJMResidualTrain-v0 --------------------------------------------------------------------------

def _episode(env, seed: int) -> tuple[np.ndarray, np.ndarray, int]:
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    observations, rewards = [obs], []
    while True:
        obs, reward, terminated, truncated, _ = env.step(rng.uniform(-1, 1, size=1).astype(np.float32))
        observations.append(obs)
        rewards.append(reward)
        if terminated or truncated:
            return np.array(observations), np.array(rewards), int(truncated)


def test_the_training_id_is_what_fjm_train_builds_by_default():
    from fjm_agents.commands.train import env_kwargs, parse_args

    built = env_kwargs(parse_args([]))
    registered = gym.make("FJMResidualTrain-v0")
    assert registered.spec.max_episode_steps == built["max_episode_steps"] == 2_000  # 2 s of 1 ms agent steps
    trainer = gym.make("FJMResidual-v0", **built)
    for seed in (0, 1):
        a, b = _episode(registered, seed), _episode(trainer, seed)
        assert a[2] == b[2] == 1 and len(a[1]) == 2_000  # truncated after 2 s, not terminated
        np.testing.assert_array_equal(a[0], b[0])
        np.testing.assert_array_equal(a[1], b[1])
    # Snapshot starts: the episodes begin at a random time of a base-only run, not at t = 0.
    registered.reset(seed=0)
    assert registered.unwrapped.time > 0


@pytest.mark.parametrize("old, new", [("fjm_agents.batch", "fjm_agents.runners.batch"),
                                      ("fjm_agents.rbcfc", "fjm_agents.controllers.rbcfc"),
                                      ("fjm_agents.residual_env", "fjm_agents.residual.residual_env"),
                                      ("fjm_agents.codegen.cbc", "fjm_agents.controllers.codegen.cbc")])
def test_a_module_path_from_before_the_sub_packages_imports_the_new_module_with_a_warning(old, new):
    sys.modules.pop(old, None)
    with pytest.warns(DeprecationWarning, match=new.replace(".", r"\.")):
        module = importlib.import_module(old)
    assert module is importlib.import_module(new)
    assert module.__spec__.name == new  # its own spec, so importlib.reload(module) reloads it


def test_a_module_that_never_was_does_not_import():
    with pytest.raises(ModuleNotFoundError):
        __import__("fjm_agents.no_such_module")
