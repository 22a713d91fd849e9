"""The paper's main grid: {QMIX, QMIX-RSP, MAPPO, MAPPO-RSP} x tasks x 5 seeds.

Two Tune experiments (one per Algorithm class: QMIX, MAPPO), each a
``tune.grid_search`` over runs x tasks x seeds; curves of RSA and test return /
win rate, base vs RSP per task, as in the paper's Fig. 3 / 4.

How to run:
    python tune_sweeps/paper_grid.py --smoke --storage ~/sweeps      # minutes
    python tune_sweeps/paper_grid.py --storage s3://bucket/sweeps        # cluster
    python tune_sweeps/paper_grid.py --storage ~/sweeps --resume      # after a kill
    rsp-rllib report ~/sweeps/rsp_results

Same options as ``rsp-rllib sweep paper_grid`` (``--help``).
"""

import sys

from rsp_rllib.experiments.sweeps.cli import main

if __name__ == "__main__":
    sys.exit(main("paper_grid"))
