"""Compile time: how long a user waits for the first result, with an empty kernel cache (cold) and
with the cache the cold run wrote (warm), each figure from fresh processes.

    python benchmarks/bench_compile.py             # the first-use figures, the edit, fjm-reproduce
    python benchmarks/bench_compile.py --commands  # + fjm-benchmark (the README's main job)
    python benchmarks/bench_compile.py --suite     # + the README's test line, cold and warm
    python benchmarks/bench_compile.py --variants  # + how the kernels are inlined: compile against speed
    python benchmarks/bench_compile.py --repeats 3 # the median of 3 cold runs of each first use

Each case runs on a copy of the package sources (``fjm_gym``, ``agents`` as ``fjm_agents``) in a
temporary directory, with a kernel cache of its own (``FJM_GYM_CACHE_DIR``), so the checkout's
caches are neither used nor touched; the test suite runs in the checkout with a cache of its own.
The figures are written, with the machine and its load, to ``docs/core/compile.json`` and
``docs/core/compile.md`` (the table the documentation includes), and the cold compile of each
top-level kernel to ``fjm_gym/compile_estimates.json`` (what the line on stderr during a first run
quotes, :mod:`fjm_gym._feedback`). ``--no-write`` only prints.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "docs" / "core"
ESTIMATES = ROOT / "fjm_gym" / "compile_estimates.json"

#: Each probe prints one JSON line: the seconds of its phases and the top-level compiles it saw.
PROBES = {
    "FJM-v0": """
import gymnasium as gym, numpy as np
t = time.perf_counter()
env = gym.make("fjm_gym:FJM-v0"); env.reset(seed=0); env.step(np.zeros(1, np.float32))
phases["first step"] = time.perf_counter() - t
""",
    "FJMResidual-v0": """
import gymnasium as gym, numpy as np
t = time.perf_counter()
env = gym.make("fjm_gym:FJMResidual-v0"); env.reset(seed=0); env.step(np.zeros(1, np.float32))
phases["first step"] = time.perf_counter() - t
""",
    "simulate": """
import gymnasium as gym
from fjm_agents import RBCFC
from fjm_agents.runners.closed_loop import simulate
t = time.perf_counter()
env = gym.make("fjm_gym:FJM-v0"); simulate(RBCFC(env), env, seed=0, n_steps=1000)
phases["first step"] = time.perf_counter() - t
""",
    "run_batch": """
from fjm_agents.runners.batch import Episode, run_batch
t = time.perf_counter()
run_batch([Episode(controller="rbcfc", seed=s) for s in range(2)], n_steps=1000)
phases["first step"] = time.perf_counter() - t
""",
}

#: What each probe's figure means in the table.
LABELS = {
    "FJM-v0": "FJM-v0: `gym.make` + `reset` + first `step`",
    "FJMResidual-v0": "FJMResidual-v0: `gym.make` + `reset` + first `step`",
    "simulate": "first `simulate` (RBCFC, from `gym.make`)",
    "run_batch": "first `run_batch` (RBCFC, 2 episodes)",
}

#: ``--variants``: how ``njit_inline`` kernels reach their callers (the line of fjm_gym/_jit.py
#: that defines it, replaced in the copy), and what each costs at the first run and at every step.
VARIANTS = {
    "inlined by LLVM (forceinline; the default)": "njit_inline = _decorator(forceinline=True)",
    "inlined at numba-IR level (inline='always')": 'njit_inline = _decorator(inline="always")',
    "not inlined (a call each)": "njit_inline = _decorator()",
}
SPEED = """
import gymnasium as gym, numpy as np
from fjm_agents import RBCFC
from fjm_agents.runners.closed_loop import simulate
env = gym.make("fjm_gym:FJM-v0"); policy = RBCFC(env)
times = []
for _ in range(7):
    t = time.perf_counter(); simulate(policy, env, seed=0, n_steps=100_000); times.append(time.perf_counter() - t)
phases["simulate 1e5 steps"] = min(times)
r = gym.make("fjm_gym:FJMResidual-v0").unwrapped; r.reset(seed=0); a = np.zeros(1, np.float32)
times = []
for _ in range(5):
    t = time.perf_counter()
    for _ in range(2000):
        if r.step(a)[2]: r.reset()
    times.append(time.perf_counter() - t)
phases["residual agent step"] = min(times) / 2000
"""

HEADER = """
import json, sys, time
start = time.perf_counter()
import fjm_gym, fjm_agents
from fjm_gym._feedback import observe
phases = {"import": time.perf_counter() - start}
"""
FOOTER = """
print(json.dumps({"phases": phases, "compiles": observe().log}))
"""


def _copy_sources(dest: Path) -> Path:
    for folder, package in (("fjm_gym", "fjm_gym"), ("agents", "fjm_agents")):
        shutil.copytree(ROOT / folder, dest / package, ignore=shutil.ignore_patterns("__pycache__"))
    return dest


def _environment(src: Path, cache: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("FJM_GYM_CACHE_DIR", "NUMBA_CACHE_DIR", "FJM_GYM_QUIET")}
    env.update(PYTHONPATH=str(src), FJM_GYM_CACHE_DIR=str(cache), FJM_GYM_QUIET="1")
    return env


def _probe(src: Path, cache: Path, body: str) -> dict:
    done = subprocess.run([sys.executable, "-c", HEADER + body + FOOTER], cwd=src, env=_environment(src, cache),
                          capture_output=True, text=True, timeout=1800)
    if done.returncode != 0:
        raise RuntimeError(done.stderr[-3000:])
    return json.loads(done.stdout.strip().splitlines()[-1])


def _command(src: Path, cache: Path, args: list[str]) -> float:
    start = time.perf_counter()
    done = subprocess.run([sys.executable, *args], cwd=src, env=_environment(src, cache), capture_output=True,
                          text=True, timeout=3600)
    if done.returncode != 0:
        raise RuntimeError(done.stderr[-3000:])
    return time.perf_counter() - start


def _machine() -> dict:
    import llvmlite.binding as llvm
    import numba

    model = platform.processor()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return {"cpu": model, "llvm_host": llvm.get_host_cpu_name(), "cores": cores, "python": platform.python_version(),
            "numba": numba.__version__, "system": platform.system()}


def _row(label: str, cold: float, warm: float | None, goal: str, runs: list[float] | None = None) -> dict:
    row = {"what": label, "cold_s": round(cold, 2), "warm_s": None if warm is None else round(warm, 2), "goal": goal}
    if runs is not None and len(runs) > 1:
        row["cold_runs_s"] = [round(s, 2) for s in runs]
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--commands", action="store_true", help="also fjm-benchmark (minutes cold)")
    parser.add_argument("--suite", action="store_true", help="also the README's test line, cold and warm")
    parser.add_argument("--variants", action="store_true", help="also the inlining variants (minutes)")
    parser.add_argument("--repeats", type=int, default=1,
                        help="cold runs (each with an empty cache) of each first use and of fjm-reproduce; "
                             "their median is the figure (default 1)")
    parser.add_argument("--no-write", action="store_true", help="print only; write nothing")
    args = parser.parse_args()
    if args.repeats < 1:
        parser.error(f"--repeats must be >= 1, got {args.repeats}")
    load_before = os.getloadavg()
    rows = []
    estimates: dict[str, dict] = {}
    with tempfile.TemporaryDirectory() as tmp:
        src = _copy_sources(Path(tmp) / "src")
        for name, body in PROBES.items():
            colds, warms = [], []
            for i in range(args.repeats):  # the machine's speed drifts: the median of cold runs, each cache empty
                cache = Path(tmp) / f"cache-{name}-{i}"
                colds.append(_probe(src, cache, body))
                warms.append(_probe(src, cache, body)["phases"])
                for kernel, seconds, within in colds[-1]["compiles"]:
                    if seconds > estimates.get(kernel, {}).get("seconds", 0.0):
                        estimates[kernel] = {"seconds": round(seconds, 2), "kernels": within}
            firsts = [c["phases"]["first step"] for c in colds]
            rows.append(_row(LABELS[name], statistics.median(firsts), statistics.median(w["first step"] for w in warms),
                             {"FJM-v0": "≤ 3 s", "FJMResidual-v0": "≤ 15 s"}.get(name, "≤ 10 s"), firsts))
            if name == "FJM-v0":
                rows.insert(0, _row("`import fjm_gym, fjm_agents`", statistics.median(c["phases"]["import"] for c in colds),
                                    statistics.median(w["import"] for w in warms), ""))
            print(f"{rows[-1]['what']}: cold {rows[-1]['cold_s']:.2f} s, warm {rows[-1]['warm_s']:.2f} s "
                  f"(cold runs: {', '.join(f'{s:.2f}' for s in firsts)})", flush=True)

        # An edit of a controller's source: FJM-v0's kernels and the RBCFC's runner stay cached.
        cache = Path(tmp) / "cache-simulate-0"  # what the first simulate run compiled
        _probe(src, cache, PROBES["FJM-v0"])  # FJM-v0's kernels into that cache too
        afcfc = src / "fjm_agents" / "controllers" / "afcfc.py"
        afcfc.write_text(afcfc.read_text() + "\n# an edit\n")
        for name in ("FJM-v0", "simulate"):
            after = _probe(src, cache, PROBES[name])
            rows.append(_row(f"after an edit of `agents/controllers/afcfc.py`: {LABELS[name]}", after["phases"]["first step"],
                             None, "no recompile"))
            print(f"{rows[-1]['what']}: {rows[-1]['cold_s']:.2f} s", flush=True)

        out = Path(tmp) / "out"
        colds, warms = [], []
        for i in range(args.repeats):
            cache = Path(tmp) / f"cache-reproduce-{i}"
            colds.append(_command(src, cache, ["-m", "fjm_agents.commands.reproduce", "--out", str(out)]))
            warms.append(_command(src, cache, ["-m", "fjm_agents.commands.reproduce", "--out", str(out)]))
        rows.append(_row("`fjm-reproduce --out …`", statistics.median(colds), statistics.median(warms), "≤ 30 s cold",
                         colds))
        print(f"fjm-reproduce: cold {rows[-1]['cold_s']:.1f} s, warm {rows[-1]['warm_s']:.1f} s "
              f"(cold runs: {', '.join(f'{s:.1f}' for s in colds)})", flush=True)
        if args.commands:
            cache = Path(tmp) / "cache-benchmark"
            bench = ["-m", "fjm_agents.commands.benchmark", "--out", str(Path(tmp) / "bench")]
            cold = _command(src, cache, bench)
            warm = _command(src, cache, bench)
            rows.append(_row("`fjm-benchmark --out …`", cold, warm, ""))
            print(f"fjm-benchmark: cold {cold:.1f} s, warm {warm:.1f} s", flush=True)
        if args.suite:
            cache = Path(tmp) / "cache-suite"
            suite = ["-m", "pytest", "-q", "-n", "2", "--dist", "loadfile", "-p", "no:cacheprovider"]
            env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR",)}
            env["FJM_GYM_CACHE_DIR"] = str(cache)
            times = []
            for _ in range(2):
                start = time.perf_counter()
                done = subprocess.run([sys.executable, *suite], cwd=ROOT, env=env, capture_output=True, text=True)
                times.append(time.perf_counter() - start)
                summary = done.stdout.strip().splitlines()[-1] if done.stdout.strip() else done.stderr[-500:]
                print(f"test suite: {times[-1]:.0f} s ({summary})", flush=True)
            rows.append(_row("the README's test line (`pytest -q -n 2 --dist loadfile`)", times[0], times[1],
                             "≤ 8 min cold, ≤ 5 min warm"))
        variants = []
        if args.variants:
            jit = (ROOT / "fjm_gym" / "_jit.py").read_text()
            for name, line in VARIANTS.items():
                assert jit.count(VARIANTS[next(iter(VARIANTS))]) == 1, "bench_compile: _jit.py changed"
                vsrc = _copy_sources(Path(tmp) / f"variant-{len(variants)}")
                (vsrc / "fjm_gym" / "_jit.py").write_text(jit.replace(VARIANTS[next(iter(VARIANTS))], line))
                cache = Path(tmp) / f"cache-variant-{len(variants)}"
                residual = _probe(vsrc, cache, PROBES["FJMResidual-v0"])["phases"]["first step"]
                sim = _probe(vsrc, cache, PROBES["simulate"])["phases"]["first step"]
                speed = _probe(vsrc, cache, SPEED)["phases"]
                variants.append({"variant": name, "residual_first_step_s": round(residual, 2),
                                 "simulate_first_s": round(sim, 2),
                                 "simulate_1e5_ms": round(1e3 * speed["simulate 1e5 steps"], 2),
                                 "residual_agent_step_us": round(1e6 * speed["residual agent step"], 2)})
                print(variants[-1], flush=True)
    load_after = os.getloadavg()
    result = {"command": "python benchmarks/bench_compile.py" + (" --commands" if args.commands else "")
              + (" --suite" if args.suite else "") + (" --variants" if args.variants else "")
              + (f" --repeats {args.repeats}" if args.repeats > 1 else ""),
              "date": datetime.date.today().isoformat(), "machine": _machine(),
              "load_1min": [round(load_before[0], 2), round(load_after[0], 2)], "rows": rows, "variants": variants}
    if args.no_write:
        print(json.dumps(result, indent=1))
        return
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "compile.json").write_text(json.dumps(result, indent=1) + "\n")
    m = result["machine"]
    lines = [f"Measured with `{result['command']}` on {result['date']}: {m['cpu']} (LLVM host `{m['llvm_host']}`), "
             f"{m['cores']} cores, Python {m['python']}, numba {m['numba']}; load average "
             f"{result['load_1min'][0]} before, {result['load_1min'][1]} after. Cold: an empty kernel cache; warm: "
             f"the cache the cold run wrote; each in a fresh process"
             + (f"; cold and warm the median of {args.repeats} runs, each cold one with an empty cache "
                f"(their range in brackets)" if args.repeats > 1 else "") + ".", "",
             "| what | cold (s) | warm (s) | goal |", "|---|---|---|---|"]
    for row in rows:
        warm = "" if row["warm_s"] is None else f"{row['warm_s']:.2f}"
        runs = row.get("cold_runs_s")
        spread = f" ({min(runs):.2f}–{max(runs):.2f})" if runs else ""
        lines.append(f"| {row['what']} | {row['cold_s']:.2f}{spread} | {warm} | {row['goal']} |")
    if variants:
        lines += ["", "How the step's kernels reach their callers (`--variants`; cold: the first run in an empty "
                  "cache; warm: the fastest of 7 `simulate` calls of 10⁵ steps and of 5 × 2000 FJMResidual-v0 agent "
                  "steps):", "", "| variant | FJMResidual-v0 first step, cold (s) | first `simulate`, cold (s) | "
                  "`simulate` 10⁵ steps, warm (ms) | FJMResidual-v0 agent step, warm (µs) |", "|---|---|---|---|---|"]
        lines += [f"| {v['variant']} | {v['residual_first_step_s']:.1f} | {v['simulate_first_s']:.1f} | "
                  f"{v['simulate_1e5_ms']:.1f} | {v['residual_agent_step_us']:.2f} |" for v in variants]
    (OUT / "compile.md").write_text("\n".join(lines) + "\n")
    ESTIMATES.write_text(json.dumps({"command": result["command"], "date": result["date"], "machine": m,
                                     "kernels": dict(sorted(estimates.items()))}, indent=1) + "\n")
    print(f"written: {OUT / 'compile.md'}, {OUT / 'compile.json'}, {ESTIMATES}")


if __name__ == "__main__":
    main()
