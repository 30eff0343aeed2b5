"""Train a residual policy on FJMResidual-v0: ``python train.py ...`` in a clone is the installed
command ``fjm-train ...``; the program is :mod:`fjm_agents.commands.train` (``python train.py --help``).

    python train.py --seed 1 --out runs/residual-seed1
"""

import sys

from fjm_agents.commands.train import main

if __name__ == "__main__":
    sys.exit(main())
