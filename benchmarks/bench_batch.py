"""The batch simulator's speed with many repeats: the lines of ``bench_core`` figures 1 and 3 that
a revision of the core must keep (one core, wall clock).

    python benchmarks/bench_batch.py                  # ~1 minute once compiled
    python benchmarks/side_by_side.py --base 86513e8 --bench bench_batch --rounds 5 --cpu 1
    python benchmarks/side_by_side.py --base 86513e8 --bench bench_batch --rounds 9   # + all cores

For RBCFC, CBC and AFCFC: the median over ``--repeats`` calls of ``run_batch`` of four 10 s
paper-scenario episodes (seeds 0–3, ``workers=1``, metrics only), after an uncounted warm call;
for RBCFC on all the process's cores too, when it has more than one (eight episodes per core, as
``bench_core``'s line; not with ``--cpu``); then one 10 s RBCFC episode with metrics only and the
same episode recorded (``record_every=1``), with the minor page faults per recorded call: its
7-8 MB of trajectory arrays come from the operating system afresh at every call when glibc's
allocator has returned them (each first write to a page faults). Since ``run_batch`` allocates
them as one block, glibc keeps it for the next call (0-250 faults per call here); revisions before
that (86513e8) allocated four arrays and paid about 1 600-1 900. To time the runners without them
on both sides, keep the allocator from returning memory::

    GLIBC_TUNABLES=glibc.malloc.mmap_threshold=268435456:glibc.malloc.trim_threshold=1073741824 \
        python benchmarks/side_by_side.py --base 86513e8 --bench bench_batch --rounds 9 --cpu 1

It uses only ``run_batch`` and ``Episode``, which every revision since the first has, so
``side_by_side.py`` runs this file of this checkout on both sides (``--cpu 1`` pins both to one
core, away from other work).
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import time

try:
    from fjm_agents.runners.batch import Episode, run_batch
except ImportError:  # revisions before the sub-packages, or before the package was named fjm_agents
    try:
        from fjm_agents.batch import Episode, run_batch
    except ImportError:
        from agents.batch import Episode, run_batch

N_STEPS = 100_000  # 10 s at 10 kHz


def median_seconds(fn, repeats: int) -> float:
    """``bench_core.median_time``'s measure, not imported from it: this file runs against older
    revisions' packages too, which ``bench_core``'s imports do not all find."""
    fn()  # compiled and warm
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7, help="timed calls per line (median)")
    args = parser.parse_args()
    if args.repeats < 1:
        parser.error(f"--repeats must be >= 1, got {args.repeats}")
    for controller in ("rbcfc", "cbc", "afcfc"):
        episodes = [Episode(controller, seed) for seed in range(4)]
        seconds = median_seconds(lambda: run_batch(episodes, n_steps=N_STEPS, workers=1), args.repeats)
        print(f"{controller} one core: {4 * N_STEPS / seconds / 1e6:.3f} M steps/s (4 episodes of 10 s, median of "
              f"{args.repeats})")
    cores = len(os.sched_getaffinity(0))
    if cores > 1:
        episodes = [Episode("rbcfc", seed) for seed in range(8 * cores)]
        seconds = median_seconds(lambda: run_batch(episodes, n_steps=N_STEPS, workers=cores), args.repeats)
        print(f"rbcfc {cores} cores: {len(episodes) * N_STEPS / seconds / 1e6:.3f} M steps/s ({len(episodes)} episodes "
              f"of 10 s, median of {args.repeats})")
    episode = [Episode("rbcfc", 0)]
    seconds = median_seconds(lambda: run_batch(episode, n_steps=N_STEPS, workers=1), args.repeats)
    print(f"one 10 s RBCFC episode, metrics only (ms, lower is better): {seconds * 1e3:.2f} ms (median of "
          f"{args.repeats})")
    faults_before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    seconds = median_seconds(lambda: run_batch(episode, n_steps=N_STEPS, record_every=1, workers=1), args.repeats)
    faults = (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - faults_before) / (args.repeats + 1)
    print(f"one recorded 10 s RBCFC episode (ms, lower is better): {seconds * 1e3:.2f} ms (median of {args.repeats}; "
          f"{faults:.0f} page faults per call)")


if __name__ == "__main__":
    main()
