"""A robustness sweep over the link's load mass, with the batch simulator, and its plot.

    python examples/robustness_sweep.py            # 7 load ratios x 3 controllers x 3 seeds, 10 s each (~2 s)
    python examples/robustness_sweep.py --quick    # 3 ratios x 3 controllers x 1 seed (CI)

The true link mass M and inertia I are scaled by the ratio; the controllers keep the paper's
nominal model. ``run_batch`` runs every episode in compiled code on all cores, bit for bit the
``env.step(policy.predict(obs))`` loop; ``fjm-sweep --load-mass ... --seeds 3`` runs the same
grid from the command line. Writes ``sweep.csv`` and ``steady_max_vs_load_mass.png`` into
``--out``. Needs the ``plots`` extra (matplotlib).
"""

import argparse
import csv
from pathlib import Path

import matplotlib
import numpy as np

from fjm_agents.runners.batch import Episode, run_batch
from fjm_gym import PAPER_PARAMS as P

matplotlib.use("Agg")  # files only, no window
import matplotlib.pyplot as plt  # noqa: E402

parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
parser.add_argument("--quick", action="store_true", help="3 ratios and 1 seed (for CI)")
parser.add_argument("--out", default="runs/examples/robustness_sweep", help="output folder")
args = parser.parse_args()
ratios = (0.5, 1.0, 2.0) if args.quick else (0.5, 0.75, 0.9, 1.0, 1.25, 1.5, 2.0)
seeds = range(1 if args.quick else 3)
out = Path(args.out)
out.mkdir(parents=True, exist_ok=True)

episodes = [Episode(controller, seed=seed, scenario="paper",
                    config={"params": {"M": P.M * r, "I": P.I * r}, "nominal_params": {}},  # {}: the paper's
                    labels={"load_mass_ratio": r})
            for r in ratios for controller in ("rbcfc", "cbc", "afcfc") for seed in seeds]
rows = run_batch(episodes, n_steps=100_000).rows()  # 10 s; metrics computed online, no trajectories
columns = ["controller", "seed", "load_mass_ratio", "steady_max", "mse", "diverged"]
with open(out / "sweep.csv", "w", newline="") as f:
    writer = csv.DictWriter(f, fieldnames=columns, extrasaction="ignore")
    writer.writeheader()
    writer.writerows(rows)

fig, ax = plt.subplots(figsize=(7, 4))
for controller in ("rbcfc", "cbc", "afcfc"):
    mine = [r for r in rows if r["controller"] == controller]
    ok = [r for r in ratios if not any(m["diverged"] for m in mine if m["load_mass_ratio"] == r)]
    median = [np.median([m["steady_max"] for m in mine if m["load_mass_ratio"] == r]) for r in ok]
    line, = ax.plot(ok, median, "o-", label=controller.upper())
    lost = sorted({m["load_mass_ratio"] for m in mine if m["diverged"]})
    ax.plot(lost, [0.97] * len(lost), "x", color=line.get_color(), transform=ax.get_xaxis_transform())
ax.set(yscale="log", xlabel="load mass ratio (true M, I / nominal)", ylabel="steady max |e1| (rad), t ≥ 5 s",
       title="median over seeds; x: diverged")
ax.legend()
fig.savefig(out / "steady_max_vs_load_mass.png", dpi=120, bbox_inches="tight")
print(f"{len(rows)} episodes, {sum(r['diverged'] for r in rows)} diverged; wrote {out}/sweep.csv and the plot")
