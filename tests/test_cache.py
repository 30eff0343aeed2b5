"""The on-disk cache of compiled kernels never serves stale physics, and its absence breaks nothing.

Each test runs a fresh Python process on a copy of the package sources (``fjm_gym``, ``agents``)
in a temporary directory, so that editing a kernel there or making its cache locations unusable
touches nothing of the checkout.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

#: Imports from the copy, computes one control period from x(0) of the paper scenario in Python
#: with dynamics.derivative (RK4, the env's substeps) and, with STEP, steps FJM-v0 once and, with
#: SIMULATE, runs one step of simulate (RBCFC). Prints what it found as JSON.
PROBE = r"""
import json, warnings
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    import numpy as np, gymnasium as gym
    import fjm_gym, fjm_agents
    from fjm_gym import dynamics
    from fjm_gym.env import FJMEnv
    from fjm_gym.step_kernel import packed_step

    def period(x, u):
        # One control period of RK4 substeps with dynamics.derivative, as the model defines it.
        x = np.array(x, dtype=np.float64)
        n, dt = ki["substeps"], ki["dt"]
        h = dt / n
        args = (ki["p"], ki["w2_in"], ki["dist_terms"], ki["dist_scale"])
        for i in range(n):
            t = i * h
            k = [np.empty(4) for _ in range(4)]
            dynamics.derivative(t, x, u, *args, k[0])
            dynamics.derivative(t + h / 2, x + h / 2 * k[0], u, *args, k[1])
            dynamics.derivative(t + h / 2, x + h / 2 * k[1], u, *args, k[2])
            dynamics.derivative(t + h, x + h * k[2], u, *args, k[3])
            x = x + h / 6 * (k[0] + 2 * k[1] + 2 * k[2] + k[3])
        return x.tolist()

    def hits(dispatcher):
        return sum(dispatcher.stats.cache_hits.values()), sum(dispatcher.stats.cache_misses.values())

    env = gym.make("FJM-v0")
    env.reset(seed=0)
    ki = env.unwrapped.kernel_inputs()
    result = {"files": [fjm_gym.__file__, fjm_agents.__file__], "env_derivative": period(ki["x"], 0.0),
              "derivative": hits(dynamics.derivative)}
    if STEP:
        result.update(env=env.step(np.zeros(1, np.float32))[4]["state"].tolist(), packed_step=hits(packed_step))
    if SIMULATE:
        from fjm_agents import RBCFC
        from fjm_agents.runners.closed_loop import closed_loop_kernel, simulate

        traj = simulate(RBCFC(env), env, seed=0, n_steps=1)
        result.update(simulate=traj.x[1].tolist(), simulate_derivative=period(ki["x"], float(traj.u[0])),
                      run_closed_loop=hits(closed_loop_kernel("rbcfc")))
result["warnings"] = [f"{w.category.__name__}: {w.message}" for w in caught]
print(json.dumps(result))
"""

#: Variables that would send the copy's cache somewhere else than its default location.
_CACHE_VARIABLES = ("FJM_GYM_CACHE_DIR", "NUMBA_CACHE_DIR", "NUMBA_CACHE_LOCATOR_CLASSES", "NUMBA_DISABLE_JIT",
                    "FJM_GYM_QUIET", "FJM_GYM_NOTICE_AFTER")
#: The line a process prints while it compiles (fjm_gym._feedback).
NOTICE = "fjm-gym: compiling kernels for this machine, first run only"


def _copy_sources(dest: Path) -> Path:
    for folder, package in (("fjm_gym", "fjm_gym"), ("agents", "fjm_agents")):  # agents/ is installed as fjm_agents
        shutil.copytree(ROOT / folder, dest / package, ignore=shutil.ignore_patterns("__pycache__", "policies"))
    return dest


def _probe(src: Path, preamble: str = "", step: bool = True, simulate: bool = False, **env_vars: str) -> dict:
    """Run :data:`PROBE` on the sources in ``src`` (each of ``step`` and ``simulate`` compiles more)."""
    env = {k: v for k, v in os.environ.items() if k not in _CACHE_VARIABLES}
    env.update(PYTHONPATH=str(src), PYTHONDONTWRITEBYTECODE="1", **env_vars)
    done = subprocess.run([sys.executable, "-c", f"STEP, SIMULATE = {step}, {simulate}\n" + preamble + PROBE], cwd=src, env=env,
                          capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-3000:]
    result = json.loads(done.stdout.strip().splitlines()[-1])
    assert all(Path(f).is_relative_to(src) for f in result["files"]), result["files"]  # not the checkout
    result["notices"] = done.stderr.count(NOTICE)
    return result


def _close(a, b) -> bool:
    # RK4 with dynamics.derivative does the compiled step's operations in another order: they
    # agree to rounding (states of order 1, a handful of operations per stage), 1e-12 is far
    # above that and far below the 1e-4 rad/s the gravity edit changes q̇ by in one period.
    return max(abs(x - y) for x, y in zip(a, b)) <= 1e-12


def test_editing_a_kernel_in_another_file_recompiles_its_callers(tmp_path):
    src = _copy_sources(tmp_path)
    first = _probe(src, simulate=True, FJM_GYM_NOTICE_AFTER="0")  # the notice at once, however fast the machine
    assert first["packed_step"][1] >= 1 and first["run_closed_loop"][1] >= 1, "nothing was compiled"
    assert first["notices"] == 1, "a compiling process must say so once on stderr"
    assert _close(first["env"], first["env_derivative"]) and _close(first["simulate"], first["simulate_derivative"])
    cached = list(src.glob("fjm_gym/__pycache__/*.nbi")), list(src.glob("fjm_agents/**/__pycache__/*.nbi"))
    assert all(cached), "no cache index was written beside the sources"

    again = _probe(src, simulate=True, FJM_GYM_NOTICE_AFTER="0")  # unchanged sources: the cache, same numbers
    assert again["packed_step"] == [1, 0] and again["run_closed_loop"] == [1, 0]
    assert again["notices"] == 0, "a process that compiles nothing must say nothing"
    assert again["env"] == first["env"] and again["simulate"] == first["simulate"]

    # Double the gravity term of the model, in dynamics.py only: the env's step (step_kernel.py)
    # and simulate (agents/runners/closed_loop.py) inline it from there.
    dynamics = src / "fjm_gym" / "dynamics.py"
    text = dynamics.read_text()
    gravity = "p[P_M] * p[P_G] * p[P_L] * sin_q"
    assert text.count(gravity) == 1
    dynamics.write_text(text.replace(gravity, "2.0 * " + gravity))

    edited = _probe(src, simulate=True)
    assert edited["env_derivative"] != first["env_derivative"], "the edit did not change dynamics.derivative"
    assert _close(edited["env"], edited["env_derivative"]), "env.step kept the old physics"
    assert _close(edited["simulate"], edited["simulate_derivative"]), "simulate kept the old physics"
    assert edited["packed_step"][1] >= 1 and edited["run_closed_loop"][1] >= 1


def test_an_edit_recompiles_only_the_kernels_that_reach_the_edited_file(tmp_path):
    # FJM-v0's kernels (fjm_gym) never import a controller, and the episode runner compiled for
    # the RBCFC reaches the RBCFC's sources alone: an edit of the AFCFC leaves both cached, an
    # edit of the RBCFC's command filter recompiles the runner and leaves FJM-v0's kernels cached.
    src = _copy_sources(tmp_path)
    first = _probe(src, simulate=True)
    assert first["packed_step"][1] >= 1 and first["run_closed_loop"][1] >= 1, "nothing was compiled"
    for name, runner_compiled in (("controllers/afcfc.py", False), ("blocks/command_filter.py", True)):
        source = src / "fjm_agents" / name
        source.write_text(source.read_text() + "\n# an edit\n")
        edited = _probe(src, simulate=True)
        assert edited["packed_step"] == [1, 0] and edited["derivative"] == [1, 0], f"{name}: FJM-v0 recompiled"
        assert (edited["run_closed_loop"][1] >= 1) == runner_compiled, (name, edited["run_closed_loop"])
        assert edited["env"] == first["env"] and edited["simulate"] == first["simulate"]


def test_fjm_compile_fills_the_cache_the_env_then_uses(tmp_path):
    src = _copy_sources(tmp_path / "src")
    cache = tmp_path / "cache"
    env = {k: v for k, v in os.environ.items() if k not in _CACHE_VARIABLES}
    env.update(PYTHONPATH=str(src), PYTHONDONTWRITEBYTECODE="1", FJM_GYM_CACHE_DIR=str(cache))
    command = [sys.executable, "-m", "fjm_agents.commands.compile", "--features", "fjm", "--no-progress"]
    outputs = []
    for _ in range(2):
        done = subprocess.run(command, cwd=src, env=env, capture_output=True, text=True, timeout=900)
        assert done.returncode == 0, done.stderr[-3000:]
        outputs.append(done.stdout.strip().splitlines()[-1])
    assert "compiled" in outputs[0] and "cached already" not in outputs[0], outputs
    assert "every kernel was cached already" in outputs[1], outputs
    stepped = _probe(src, FJM_GYM_CACHE_DIR=str(cache))
    assert stepped["packed_step"] == [1, 0] and stepped["notices"] == 0


@pytest.mark.parametrize("temp", ["writable", "unusable"])
def test_no_writable_cache_location_still_imports_and_steps_with_one_warning(tmp_path, temp):
    # We may run as root, for whom no directory is read-only: a path below a regular file is
    # unusable for everyone. The copy's __pycache__ directories are regular files too. Then the
    # kernels are cached in a private temporary directory, or, if there is none (the stdlib's
    # tempfile.tempdir below the file as well), not at all: then the env must still step.
    src = _copy_sources(tmp_path / "src")
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    for package_dir in {p.parent for p in src.rglob("*.py")}:
        (package_dir / "__pycache__").write_text("")
    temp_dir = tmp_path / "tmp"
    temp_dir.mkdir()
    preamble = "" if temp == "writable" else f"import tempfile; tempfile.tempdir = {str(blocker / 'tmp')!r}\n"
    result = _probe(src, preamble, step=temp == "unusable", FJM_GYM_CACHE_DIR=str(blocker / "cache"),
                    HOME=str(blocker / "home"), XDG_CACHE_HOME=str(blocker / "xdg"), TMPDIR=str(temp_dir))
    ours = [w for w in result["warnings"] if "cache" in w.lower()]
    assert len(ours) == 1, result["warnings"]
    assert str(blocker / "cache") in ours[0], "the warning does not name the unusable FJM_GYM_CACHE_DIR"
    cached = list(temp_dir.rglob("*.nbi"))
    if temp == "writable":
        assert str(temp_dir) in ours[0] and cached, "not cached in the temporary directory"
    else:
        assert "not cached" in ours[0] and not cached and result["packed_step"][0] == 0
        assert _close(result["env"], result["env_derivative"])


def test_fjm_gym_cache_dir_holds_the_cache(tmp_path):
    src = _copy_sources(tmp_path / "src")
    cache = tmp_path / "cache"
    first = _probe(src, step=False, FJM_GYM_CACHE_DIR=str(cache), FJM_GYM_QUIET="1", FJM_GYM_NOTICE_AFTER="0")
    assert not [w for w in first["warnings"] if "cache" in w.lower()], first["warnings"]
    assert first["notices"] == 0, "FJM_GYM_QUIET=1 must silence the notice"
    assert list(cache.rglob("*.nbi")), "nothing was cached in FJM_GYM_CACHE_DIR"
    assert not list(src.rglob("*.nbi")), "kernels were cached beside the sources as well"
    again = _probe(src, step=False, FJM_GYM_CACHE_DIR=str(cache))
    assert again["derivative"] == [1, 0] and again["env_derivative"] == first["env_derivative"]


def test_a_kernel_compiled_after_an_edit_is_not_cached_as_fresh(tmp_path):
    # A process stamps the cache with the sources as they were when fjm_gym was imported. A
    # module it imports after an edit compiles the edited code: cached under the stamp of before,
    # it would be served to every later process once the edit is undone.
    src = _copy_sources(tmp_path)
    const, kernel = src / "fjm_gym" / "_probe_const.py", src / "fjm_gym" / "_probe_kernel.py"
    const.write_text("VALUE = 1.0\n")
    kernel.write_text("from fjm_gym._jit import njit\nfrom fjm_gym._probe_const import VALUE\n\n\n"
                      "@njit\ndef probe():\n    return VALUE\n")
    env = {k: v for k, v in os.environ.items() if k not in _CACHE_VARIABLES}
    env.update(PYTHONPATH=str(src), PYTHONDONTWRITEBYTECODE="1")
    edit_during_run = (f"import fjm_gym._cache\nfrom pathlib import Path\nconst = Path({str(const)!r})\n"
                       "const.write_text('VALUE = 2.0\\n')\nfrom fjm_gym._probe_kernel import probe\n"
                       "print(probe())\nconst.write_text('VALUE = 1.0\\n')\n")
    plain_run = "from fjm_gym._probe_kernel import probe\nprint(probe())\n"
    outputs = []
    for script in (edit_during_run, plain_run):
        done = subprocess.run([sys.executable, "-c", script], cwd=src, env=env, capture_output=True, text=True,
                              timeout=300)
        assert done.returncode == 0, done.stderr[-3000:]
        outputs.append(done.stdout.split())
    assert outputs == [["2.0"], ["1.0"]]


def test_cache_location_order(tmp_path):
    # The choice itself, on directories of this test (nothing is compiled): the first writable of
    # FJM_GYM_CACHE_DIR, NUMBA_CACHE_DIR, __pycache__, the user cache, a temporary directory.
    from fjm_gym._cache import choose_cache_root

    blocker = tmp_path / "a-file"
    blocker.write_text("")
    sources = [str(tmp_path / "src" / "fjm_gym"), str(tmp_path / "src" / "agents")]
    for d in sources:
        os.makedirs(d)
    bad, good = str(blocker / "x"), str(tmp_path / "good")
    no_temp = lambda: None  # noqa: E731
    assert choose_cache_root(sources, good, bad, bad, no_temp) == (good, None)
    root, warning = choose_cache_root(sources, bad, good, bad, no_temp)
    assert root == good and f"FJM_GYM_CACHE_DIR={bad}" in warning
    assert choose_cache_root(sources, None, None, bad, no_temp) == ("", None)  # __pycache__ beside the sources
    assert all(os.path.isdir(os.path.join(d, "__pycache__")) for d in sources)
    for d in sources:
        shutil.rmtree(os.path.join(d, "__pycache__"))
        Path(d, "__pycache__").write_text("")
    assert choose_cache_root(sources, None, None, good, no_temp) == (good, None)  # the user cache: no warning
    root, warning = choose_cache_root(sources, None, None, bad, lambda: good)
    assert root == good and "temporary directory" in warning
    root, warning = choose_cache_root(sources, None, bad, bad, no_temp)
    assert root is None and "not cached" in warning and f"NUMBA_CACHE_DIR={bad}" in warning


def test_a_shared_cache_never_serves_one_kernels_code_for_another(tmp_path):
    # Two processes sharing a cache, written out step by step: A saved an overload and B read the
    # index; the source changed and A saves another overload under the new stamp. Numba's files
    # number their data from 1 again after a stale index, so the new code would land in the file
    # B's index names: B would load it for the old overload. Ours name each file once.
    from numba.core.caching import IndexDataCacheFile

    from fjm_gym._cache import SharedIndexDataCacheFile

    for cls, reused in ((IndexDataCacheFile, True), (SharedIndexDataCacheFile, False)):
        folder = tmp_path / cls.__name__
        folder.mkdir()
        old = cls(str(folder), "kernel-1.py311", "stamp 1")
        old.save(("sig a",), "code of a, stamp 1")
        reader_index = old._load_index()  # process B, before the edit
        new = cls(str(folder), "kernel-1.py311", "stamp 2")
        new.save(("sig b",), "code of b, stamp 2")
        served = old._load_data(reader_index[("sig a",)]) if (folder / reader_index[("sig a",)]).exists() else None
        assert (served == "code of b, stamp 2") is reused, (cls.__name__, served)
        assert new.load(("sig b",)) == "code of b, stamp 2" and new.load(("sig a",)) is None


def test_processes_saving_into_one_cache_at_once_lose_no_entry(tmp_path):
    # 4 processes × 25 saves of their own keys into one index, at the same time: every key is there
    # and names its own data (numba's unlocked read-extend-write loses entries this way).
    script = (
        "import sys\nfrom fjm_gym._cache import SharedIndexDataCacheFile\n"
        "f = SharedIndexDataCacheFile(sys.argv[1], 'kernel-1.py311', 'stamp')\n"
        "for i in range(25):\n    f.save((sys.argv[2], i), f'{sys.argv[2]} {i}')\n")
    env = {k: v for k, v in os.environ.items() if k not in _CACHE_VARIABLES}
    env.update(PYTHONPATH=str(ROOT), FJM_GYM_QUIET="1")
    procs = [subprocess.Popen([sys.executable, "-c", script, str(tmp_path), f"p{n}"], env=env) for n in range(4)]
    assert [p.wait(timeout=300) for p in procs] == [0] * 4
    from fjm_gym._cache import SharedIndexDataCacheFile

    f = SharedIndexDataCacheFile(str(tmp_path), "kernel-1.py311", "stamp")
    assert {key: f.load(key) for key in f._load_index()} == {(f"p{n}", i): f"p{n} {i}" for n in range(4) for i in range(25)}
    assert len(list(tmp_path.glob("kernel-1.py311.*.nbc"))) == 100


@pytest.mark.parametrize("value", ["soon", "-1", "nan"])
def test_a_bad_notice_delay_is_refused_by_name(value):
    env = dict(os.environ, FJM_GYM_NOTICE_AFTER=value)
    done = subprocess.run([sys.executable, "-c", "import fjm_gym"], env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode != 0
    assert "FJM_GYM_NOTICE_AFTER must be a number of seconds >= 0" in done.stderr and repr(value) in done.stderr
