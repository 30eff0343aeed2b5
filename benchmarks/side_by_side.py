"""The speed benchmarks of two revisions, side by side in one run on the same machine.

    python benchmarks/side_by_side.py --base 86513e8            # ~15 minutes on a quiet machine
    python benchmarks/side_by_side.py --base 86513e8 --rounds 1 --bench bench_env
    python benchmarks/side_by_side.py --base 86513e8 --out docs/core/side_by_side.md   # also into a file

``--base`` is checked out into a temporary git worktree; the other side is this checkout (its
working tree, uncommitted changes included). ``--bench bench_batch`` (not run by default) runs this
checkout's ``benchmarks/bench_batch.py`` on both sides; ``--cpu N`` pins every process to core N. Each round runs every benchmark once for each side,
in alternating order (the side that goes first changes from round to round), so a change of the
machine's load hits both. Each benchmark is the revision's *own* script
(``benchmarks/<name>.py``) in a fresh process with that revision's packages first on the path and
its own numba cache, filled by an uncounted first run.

The lines of the two outputs are matched by their label (the text before the first ``": "``, and
the rest with its numbers taken out). For each line printed by both, the table gives the median
over the rounds of its first number after the label on each side, and their ratio (this checkout /
base: above 1 is faster for a rate, slower for a time; the unit is in the line). Lines that only one
side prints are listed apart.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: Each benchmark with the arguments that keep a round at a few minutes.
BENCHMARKS = {
    "bench_core": ["--quick"],
    "bench_env": ["--steps", "50000", "--repeats", "5"],
    "bench_residual": ["--steps", "10000", "--repeats", "5"],
    "bench_batch": [],
}
#: Benchmarks whose script is this checkout's on both sides (they call only an API every revision has).
THIS_SCRIPT = {"bench_batch"}
#: A number, not the digits of a name ("FJM-v0", "Pendulum-v1").
_NUMBER = re.compile(r"(?<![\w.])[-+]?(?:\d[\d,]*\.?\d*|\.\d+)(?:[eE][-+]?\d+)?")


def _python_path(tree: Path, scratch: Path) -> str:
    """A folder with ``fjm_gym`` and ``fjm_agents`` (the tree's ``agents/``) linked in, plus the tree
    itself (revisions before the ``fjm_agents`` name import ``agents`` from the top level)."""
    links = scratch / "path"
    links.mkdir(parents=True, exist_ok=True)
    for name, target in (("fjm_gym", tree / "fjm_gym"), ("fjm_agents", tree / "agents")):
        if target.is_dir():
            (links / name).symlink_to(target, target_is_directory=True)
    return os.pathsep.join([str(links), str(tree)])


def _run(tree: Path, scratch: Path, name: str, args: list[str], cpu: int | None = None) -> list[str]:
    script = (ROOT if name in THIS_SCRIPT else tree) / "benchmarks" / f"{name}.py"
    if not script.is_file():
        return []
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(scratch / "path"), str(tree)]), FJM_GYM_CACHE_DIR=str(scratch / "cache"), NUMBA_CACHE_DIR=str(scratch / "numba"))
    pin = None if cpu is None else (lambda: os.sched_setaffinity(0, {cpu}))
    done = subprocess.run([sys.executable, str(script), *args], cwd=scratch, env=env, capture_output=True, text=True,
                          preexec_fn=pin)
    if done.returncode != 0:
        raise RuntimeError(f"{script} failed ({done.returncode}):\n{done.stderr[-3000:]}")
    return done.stdout.splitlines()


def _key_and_value(line: str) -> tuple[str, float] | None:
    """The line's label (the text before its first ``": "``, kept as it is, then the rest with its
    numbers as ``#``) and its value (the first number after the label)."""
    head, sep, tail = line.partition(": ")
    if not sep:
        head, tail = "", line
    numbers = _NUMBER.findall(tail)
    if not numbers:
        return None
    key = " ".join((head + sep + _NUMBER.sub("#", tail)).split())
    try:
        return key, float(numbers[0].replace(",", ""))
    except ValueError:
        return None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--base", required=True, help="the git revision to compare with (e.g. 86513e8)")
    parser.add_argument("--rounds", type=int, default=3, help="rounds (each runs every benchmark on both sides)")
    parser.add_argument("--no-warmup", action="store_true",
                        help="count the first run of each side too (it fills the numba caches)")
    parser.add_argument("--bench", action="append", choices=sorted(BENCHMARKS),
                        help="only this benchmark (repeatable); default: all but bench_batch")
    parser.add_argument("--cpu", type=int, default=None,
                        help="run every benchmark process on this core alone (default: any core)")
    parser.add_argument("--out", default=None, help="also write the tables (markdown) into this file, with the "
                                                    "command, the machine and its load")
    args = parser.parse_args()
    if args.rounds < 1:
        parser.error(f"--rounds must be >= 1, got {args.rounds}")
    if args.cpu is not None and args.cpu not in os.sched_getaffinity(0):
        parser.error(f"--cpu must be one of this process's cores {sorted(os.sched_getaffinity(0))}, got {args.cpu}")
    names = args.bench or [name for name in BENCHMARKS if name not in THIS_SCRIPT]
    load_before = os.getloadavg()[0]
    commit = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", args.base], capture_output=True,
                            text=True, check=True).stdout.strip()
    with tempfile.TemporaryDirectory(prefix="side_by_side_") as tmp:
        tmp_path = Path(tmp)
        base_tree = tmp_path / "base-tree"
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", "-q", str(base_tree), commit], check=True)
        try:
            sides = {"base": (base_tree, tmp_path / "base"), "this": (ROOT, tmp_path / "this")}
            for tree, scratch in sides.values():
                scratch.mkdir()
                _python_path(tree, scratch)
            values: dict[str, dict[str, dict[str, list[float]]]] = {n: {"base": defaultdict(list), "this": defaultdict(list)}
                                                                  for n in names}
            if not args.no_warmup:  # fill each side's numba cache, so that no round counts a compile
                for name in names:
                    for tree, scratch in sides.values():
                        _run(tree, scratch, name, BENCHMARKS[name], args.cpu)
                print("warm-up done", file=sys.stderr, flush=True)
            for r in range(args.rounds):
                order = ["base", "this"] if r % 2 == 0 else ["this", "base"]
                for name in names:
                    for side in order:
                        tree, scratch = sides[side]
                        for line in _run(tree, scratch, name, BENCHMARKS[name], args.cpu):
                            kv = _key_and_value(line)
                            if kv is not None:
                                values[name][side][kv[0]].append(kv[1])
                print(f"round {r + 1}/{args.rounds} done", file=sys.stderr, flush=True)
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(base_tree)], check=False)
            shutil.rmtree(base_tree, ignore_errors=True)
    lines = [f"base = {commit}, this = {ROOT.name} (its working tree); medians of {args.rounds} round(s), "
             f"load before: {load_before:.2f}, after: {os.getloadavg()[0]:.2f}"]
    for name in names:
        base, this = values[name]["base"], values[name]["this"]
        lines += ["", f"## {name} {' '.join(BENCHMARKS[name])}", "", "| line (numbers as #) | base | this | this / base |",
                  "|---|---:|---:|---:|"]
        for key in [k for k in this if k in base]:
            b, t = statistics.median(base[key]), statistics.median(this[key])
            ratio = f"{t / b:.3f}" if b else "—"
            lines.append(f"| {key} | {b:.4g} | {t:.4g} | {ratio} |")
        only = [("base", k) for k in base if k not in this] + [("this", k) for k in this if k not in base]
        for side, key in only:
            lines.append(f"- only {side}: {key} = {statistics.median((base if side == 'base' else this)[key]):.4g}")
    print("\n".join(lines))
    if args.out:
        import datetime
        import platform

        command = "python benchmarks/side_by_side.py " + " ".join(sys.argv[1:])
        machine = f"{platform.processor() or platform.machine()}, {len(os.sched_getaffinity(0))} cores"
        try:
            import llvmlite.binding as llvm

            machine += f", LLVM host `{llvm.get_host_cpu_name()}`"
        except ImportError:
            pass
        header = f"Measured with `{command}` on {datetime.date.today().isoformat()} ({machine}).\n\n"
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(header + "\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
