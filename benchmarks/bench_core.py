"""Speed of the compiled closed-loop core: batch simulator, vector env, and a 10 s
RBCFC episode beside scipy's ``solve_ivp``.

Prints medians over ``--repeats``:

1. closed-loop steps per second of the batch simulator (plant + controller) on one core
   (``workers=1``: one thread), per controller, and for RBCFC on all cores;
2. the vector env (``gym.make_vec("FJM-v0", vectorization_mode="vector_entry_point")``) with
   zero actions, plant only, at 1, 64 and 1024 envs on one core, and at 1024 on all cores
   (``parallel=True``); also 1024 envs with uniform random actions (copies diverge and are
   reset every few dozen steps, by Python);
3. the wall time of one 10 s RBCFC episode of the paper scenario (100 000 steps, the whole
   trajectory recorded) beside ``scipy.integrate.solve_ivp`` (LSODA, ``rtol=1e-6``, scipy's
   default ``atol``) of the same closed loop with the controller in continuous time — the same
   equations (38), (4), (8)–(9), (16) as ODEs, the plant by :func:`fjm_gym.dynamics.derivative`
   — sampled at the same 10 kHz, their ratio, and the largest difference of the two e1
   trajectories;
4. the episode runner with and without its borrowed views (:mod:`fjm_gym._views`), CPU time per step;
5. without ``--quick``: the wall time of ``fjm-sweep``'s Monte-Carlo sample of 1002 ten-second episodes
   (the command in :mod:`fjm_agents.commands.sweep`'s documentation), figures included, on all cores.

    python benchmarks/bench_core.py            # ~2 minutes on a quiet 2-core machine
    python benchmarks/bench_core.py --quick    # fewer repeats, one solve_ivp run
    python benchmarks/bench_core.py --out docs/core/bench_core.md   # also the listing, with the machine
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import io
import math
import os
import platform
import statistics
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
from scipy.integrate import solve_ivp

import fjm_gym  # noqa: F401  (registers FJM-v0)
from fjm_agents import RBCFC
from fjm_agents.runners import batch
from fjm_agents.runners.batch import Episode, default_workers, episode_grid, run_batch
from fjm_agents.runners.closed_loop import new_work, run_closed_loop, run_settings
from fjm_agents.controllers.records import METRICS_DTYPE, Recording, new_signals
from fjm_gym.dynamics import derivative, fill_time_terms, time_terms_width
from fjm_gym.env import FJMEnv
from fjm_gym.references import evaluate_reference


@dataclass
class Args:
    repeats: int = 7
    """timed repeats of each figure (the median is printed)"""
    ivp_repeats: int = 3
    """timed repeats of solve_ivp (seconds each)"""
    quick: bool = False
    """3 repeats and one solve_ivp run"""
    out: str | None = None
    """also write the listing into this markdown file, with the command, the machine and its load"""


def parse_args() -> Args:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=Args.repeats)
    parser.add_argument("--ivp-repeats", type=int, default=Args.ivp_repeats)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--out", default=None)
    a = parser.parse_args()
    args = Args(a.repeats, a.ivp_repeats, a.quick, a.out)
    if args.quick:
        args.repeats, args.ivp_repeats = 3, 1
    return args


def median_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


# -- 1. batch simulator -----------------------------------------------------------------------------
def bench_batch(args: Args) -> None:
    n = 100_000
    run_batch(episode_grid(("rbcfc", "cbc", "afcfc")), n_steps=1000, workers=1)  # compile / load
    print("1. batch simulator, 10 s episodes of the paper scenario (plant + controller):")
    for controller in ("rbcfc", "cbc", "afcfc"):
        episodes = [Episode(controller, seed) for seed in range(4)]
        t = median_time(lambda: run_batch(episodes, n_steps=n, workers=1), args.repeats)
        print(f"   {controller:5s} one core : {len(episodes) * n / t / 1e6:6.2f} M steps/s "
              f"({t / len(episodes) * 1e3:.1f} ms per episode, set-up included)")
    t_plain = median_time(kernel_alone(n), args.repeats)
    print(f"   rbcfc kernel alone: {n / t_plain / 1e6:6.2f} M steps/s "
          f"(one run_closed_loop call, its inputs ready)")
    # output feedback (its budget: within 1.5× of the full-state step)
    encoders = {"measure": "encoders", "link_encoder_counts": 2**17, "motor_encoder_counts": 2**13}
    for observer in ("eso", "kalman"):
        t = median_time(kernel_alone(n, encoders, {"observer": observer}), args.repeats)
        print(f"   rbcfc + {observer:6s} on 17/13-bit encoders, kernel alone: {n / t / 1e6:6.2f} M steps/s "
              f"({t / n * 1e9:.0f} ns per step, ×{t / t_plain:.2f} the full-state step)")
    workers = default_workers()
    episodes = [Episode("rbcfc", seed) for seed in range(8 * workers)]
    t = median_time(lambda: run_batch(episodes, n_steps=n, workers=workers), args.repeats)
    print(f"   rbcfc {workers} cores: {len(episodes) * n / t / 1e6:6.2f} M steps/s ({len(episodes)} episodes)")


def kernel_alone(n: int, env_kwargs: dict | None = None, policy_kwargs: dict | None = None, kernel=run_closed_loop):
    """A function running one 10 s RBCFC episode through :func:`fjm_agents.runners.closed_loop.run_closed_loop`
    (metrics, no recording), with the env reset, the controller built and the time-only table
    filled beforehand (FJM-v0 and RBCFC keywords: ``env_kwargs``, ``policy_kwargs``; ``kernel``: the
    runner, or a variant of it with the same arguments)."""
    env = FJMEnv(**(env_kwargs or {}))
    env.reset(seed=0)
    policy = RBCFC(env, **(policy_kwargs or {}))
    k = env.kernel_inputs()
    table = np.empty((n, time_terms_width(k["substeps"])))
    fill_time_terms(k["dt"], k["substeps"], k["dist_terms"], k["ref_terms"], table)
    none2, none1, metrics = np.zeros((1, 4)), np.zeros(1), np.empty(1, METRICS_DTYPE)
    # no recording, but the recording's types (the signals a SIGNALS_DTYPE array)
    no_recording = Recording(x=none2, ref=none2, d=none2, u=none1, meas=none2, sig=new_signals(1))
    settings = run_settings("rbcfc", policy.u_max, n)

    def run():
        kernel(settings, policy.spec.records.new_closed_loop(k["plant"], k["act"], k["x"]), policy.constants, k["sensor"], k["dist_terms"],
               k["ref_terms"], none2, table, none1, metrics, new_work(k["substeps"]), no_recording)

    run()
    return run


# -- 2. vector env ------------------------------------------------------------------------------------
def bench_vector(args: Args) -> None:
    print("2. vector env, plant only (steps = env copies × vector steps):")
    rng = np.random.default_rng(0)
    for n_envs, parallel, random_actions in ((1, False, False), (64, False, False), (1024, False, False),
                                             (1024, True, False), (1024, False, True)):
        env = gym.make_vec("FJM-v0", num_envs=n_envs, vectorization_mode="vector_entry_point", parallel=parallel)
        env.reset(seed=0)
        calls = max(100, 1_000_000 // n_envs // 2)
        if random_actions:
            actions = [rng.uniform(-1, 1, (n_envs, 1)).astype(np.float32) for _ in range(calls)]
        else:
            actions = [np.zeros((n_envs, 1), dtype=np.float32)] * calls
        for a in actions[:20]:
            env.step(a)

        def run():
            for a in actions:
                env.step(a)

        t = median_time(run, args.repeats)
        cores = "all cores" if parallel else "one core"
        label = f"{n_envs:5d} envs, {cores}, {'random' if random_actions else 'zero'} actions"
        print(f"   {label:42s}: {n_envs * calls / t / 1e6:6.2f} M steps/s ({t / calls * 1e6:.1f} µs per step)")
        env.close()


# -- 3. one episode beside solve_ivp ---------------------------------------------------------------
def continuous_rbcfc_rhs(env, policy: RBCFC):
    """dy/dt of the RBCFC closed loop in continuous time: y = [x (4), p1, p2 (RESO (8)-(9)),
    z1, z1d, z2, z2d, z3, z3d (SCF (4)), ξ1..ξ4 (compensation (16))], the same laws as
    :func:`fjm_agents.controllers.rbcfc.rbcfc_act` without sampling (the torque never reaches u_max here)."""
    k = env.unwrapped.kernel_inputs()
    g = policy.gains
    k1, k2, k3, k4, wn, zeta, b1, b2 = (g[n] for n in ("k1", "k2", "k3", "k4", "omega_n", "zeta", "beta1", "beta2"))
    nom = policy.nominal
    K, I, J, mgl = nom.K, nom.I, nom.J, nom.M * nom.g * nom.L
    c4 = k4 if g["xi4_rate"] == "printed" else k4 / J
    p, w2_in, dist_terms, dist_scale, ref_terms = k["p"], k["w2_in"], k["dist_terms"], k["dist_scale"], k["ref_terms"]
    r = np.empty(5)
    xdot = np.empty(4)
    dy = np.empty(16)

    def rhs(t, y):
        x = y[0:4]
        p1, p2, z1, z1d, z2, z2d, z3, z3d, xi1, xi2, xi3, xi4 = y[4:16]
        evaluate_reference(t, ref_terms, r)
        sin_x1 = math.sin(x[0])
        d1h, d2h = p1 + b1 * x[1], p2 + b2 * x[3]
        e1 = x[0] - r[0]
        v1 = e1 - xi1
        a1 = -k1 * e1 + r[1]
        e2 = x[1] - z1
        v2 = e2 - xi2
        a2 = (-k2 * e2 + K * x[0] + mgl * sin_x1 + I * z1d - v1 - I * d1h) / K
        e3 = x[2] - z2
        v3 = e3 - xi3
        a3 = -k3 * e3 + z2d - K * v2
        e4 = x[3] - z3
        u = -k4 * e4 - K * (x[0] - x[2]) + J * z3d - v3 - J * d2h
        derivative(t, x, u, p, w2_in, dist_terms, dist_scale, xdot)
        dy[0:4] = xdot
        g1 = -x[2] - K / I * (x[0] - x[2]) - mgl / I * sin_x1
        g2 = K / J * (x[0] - x[2])
        dy[4] = -b1 * p1 - b1 * b1 * x[1] - b1 * (x[2] + g1)
        dy[5] = -b2 * p2 - b2 * b2 * x[3] - b2 * (u / J + g2)
        for i, (z, zd, a) in enumerate(((z1, z1d, a1), (z2, z2d, a2), (z3, z3d, a3))):
            dy[6 + 2 * i] = zd
            dy[7 + 2 * i] = -2.0 * zeta * wn * zd - wn * wn * (z - a)
        dy[12] = -k1 * xi1 + xi2 + (z1 - a1)
        dy[13] = -(k2 / I) * xi2 + (K / I) * (xi3 + z2 - a2)
        dy[14] = -k3 * xi3 + xi4 + (z3 - a3)
        dy[15] = -c4 * xi4
        return dy

    y0 = np.zeros(16)
    y0[0:4] = k["x"]
    return rhs, y0


def bench_solve_ivp(args: Args) -> None:
    n, dt = 100_000, 1e-4
    episode = [Episode("rbcfc", 0)]
    run_batch(episode, n_steps=1000, record_every=1, workers=1)
    ours = median_time(lambda: run_batch(episode, n_steps=n, record_every=1, workers=1), args.repeats)

    def cold():  # the first episode of a disturbance and reference: their time-only table is built too
        batch._TIME_TERMS = batch._TimeTermsCache()
        run_batch(episode, n_steps=n, record_every=1, workers=1)

    ours_cold = median_time(cold, args.repeats)
    traj = run_batch(episode, n_steps=n, record_every=1, workers=1).trajectories[0]
    e1_ours = traj["x"][:, 0] - traj["y_d"]

    env = gym.make("FJM-v0")
    env.reset(seed=0)
    rhs, y0 = continuous_rbcfc_rhs(env, RBCFC(env))
    t_eval = np.arange(n + 1) * dt
    sols = []

    def run():
        sols.append(solve_ivp(rhs, (0.0, n * dt), y0, method="LSODA", rtol=1e-6, t_eval=t_eval))

    theirs = median_time(run, args.ivp_repeats)
    sol = sols[-1]
    ref = np.empty(5)
    yd = np.empty(len(sol.t))
    for i, t in enumerate(sol.t):
        evaluate_reference(t, env.unwrapped.kernel_inputs()["ref_terms"], ref)
        yd[i] = ref[0]
    e1_ivp = sol.y[0] - yd
    diff = np.abs(e1_ivp - e1_ours[:len(e1_ivp)])
    worst = int(np.argmax(diff))
    late = diff[sol.t >= 2.4].max()
    print("3. one 10 s RBCFC episode (paper scenario, trajectory recorded at 10 kHz):")
    print(f"   ours, batch simulator, one core : {ours * 1e3:8.1f} ms (time-only table shared, as in any batch)")
    print(f"   ours, cold                      : {ours_cold * 1e3:8.1f} ms (that table built for this episode alone)")
    print(f"   solve_ivp LSODA rtol=1e-6       : {theirs * 1e3:8.1f} ms ({sol.nfev} RHS evaluations, {sol.message})")
    print(f"   ratio                           : {theirs / ours:8.0f} × ({theirs / ours_cold:.0f} × cold)")
    print(f"   max |Δe1|                        : {diff.max():.3e} rad at t = {sol.t[worst]:.4f} s "
          f"(|e1| there {abs(e1_ours[worst]):.3e}); from 2.4 s on: {late:.3e} rad")


# -- 4. what the borrowed views are worth -------------------------------------------------------------
def bench_views(args: Args) -> None:
    """The episode runner as it is (compiled for the RBCFC), beside the same source with its
    borrowed views (:mod:`fjm_gym._views`) replaced by the plain arrays and slices (compiled here,
    uncached)."""
    import inspect
    import textwrap

    import numba

    from fjm_agents.runners import closed_loop

    source = textwrap.dedent(inspect.getsource(closed_loop._run_closed_loop.py_func)).replace("@njit\n", "")
    plain = "\n".join(line for line in source.splitlines()
                      if not line.lstrip().startswith("dist_terms, ref_terms ="))
    for borrowed, array in (("borrow(work)", "work"), ("borrow(loop.x)", "loop.x"), ("borrow_matrix(noise)", "noise"),
                            ("borrow_row(terms, k)", "terms[k]")):
        plain = plain.replace(borrowed, array)
    assert "borrow(" not in plain and "borrow_" not in plain, "bench_views: the runner changed; update the replacements"
    namespace = dict(vars(closed_loop), closed_loop_step=closed_loop.closed_loop_step_for("rbcfc"))
    exec(plain, namespace)
    kernels = {"borrowed views": closed_loop.closed_loop_kernel("rbcfc"),
               "plain arrays": numba.njit(nogil=True, error_model="numpy")(namespace["_run_closed_loop"])}
    n = 100_000
    runs = {name: kernel_alone(n, kernel=kernel) for name, kernel in kernels.items()}
    times: dict[str, list[float]] = {name: [] for name in runs}
    for _ in range(args.repeats):  # alternately, so that a change of load hits both
        for name, run in runs.items():
            start = time.process_time()
            run()
            times[name].append(time.process_time() - start)
    print("4. the episode runner with and without borrowed views (one 10 s RBCFC episode, CPU time):")
    for name, ts in times.items():
        print(f"   {name:15s}: {statistics.median(ts) / n * 1e9:6.1f} ns per step")


#: fjm-sweep's Monte-Carlo sample of the compiled core's page (1002 episodes of 10 s), without its --out.
SWEEP = ["--sample", "334", "--load-mass", "0.9:2", "--stiffness", "0.9:1.2", "--dist-scale", "0.5:2", "--dist-freq",
         "0.5:2", "--noise", "0:0.05"]


def bench_sweep(args: Args) -> None:
    import tempfile

    from fjm_agents.commands import sweep

    with tempfile.TemporaryDirectory() as tmp, contextlib.redirect_stderr(io.StringIO()):
        with contextlib.redirect_stdout(io.StringIO()):
            sweep.main([*SWEEP, "--duration", "0.01", "--out", tmp])  # compiles what the sweep needs, uncounted
            start = time.perf_counter()
            sweep.main([*SWEEP, "--out", tmp])
            seconds = time.perf_counter() - start
    print("5. fjm-sweep " + " ".join(SWEEP) + " (1002 episodes of 10 s, all cores, figures included):")
    print(f"   wall time: {seconds:6.1f} s")


class _Tee(io.TextIOBase):
    """Standard output, kept as well."""

    def __init__(self, stream) -> None:
        self.stream, self.kept = stream, io.StringIO()

    def write(self, text: str) -> int:
        self.kept.write(text)
        return self.stream.write(text)

    def flush(self) -> None:
        self.stream.flush()


def main() -> None:
    args = parse_args()
    load = os.getloadavg()[0]
    tee = _Tee(sys.stdout)
    start = time.perf_counter()
    with contextlib.redirect_stdout(tee):
        bench_batch(args)
        bench_vector(args)
        bench_solve_ivp(args)
        bench_views(args)
        if not args.quick:
            bench_sweep(args)
        print(f"(total {time.perf_counter() - start:.0f} s)")
    if args.out:
        import llvmlite.binding as llvm

        command = "python benchmarks/bench_core.py " + " ".join(sys.argv[1:])
        machine = f"{platform.processor() or platform.machine()}, {len(os.sched_getaffinity(0))} cores, " \
                  f"LLVM host `{llvm.get_host_cpu_name()}`"
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(f"Measured with `{command}` on {datetime.date.today().isoformat()} ({machine}); "
                                  f"load average {load:.2f} before, {os.getloadavg()[0]:.2f} after. The total "
                                  f"includes compiling the kernels.\n\n```text\n{tee.kept.getvalue()}```\n")


if __name__ == "__main__":
    main()
