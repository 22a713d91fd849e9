"""Ablation (the paper's Fig. 5): RSP vs its parts removed vs the baselines.

Runs: ``mappo-rsp`` (RSP), ``mappo-rsp-nopref`` (no preference loss, beta = 0),
``mappo-rsp-nogate`` (no weight network), ``mappo`` (shared + agent ID),
``mappo-noid`` (plain sharing), ``mappo-noshare`` (no sharing); on QMIX pass
``--algos qmix-rsp qmix-rsp-nopref qmix-rsp-nogate qmix qmix-noid``.

How to run:
    python tune_sweeps/ablation.py --smoke --storage ~/sweeps        # minutes
    python tune_sweeps/ablation.py --storage s3://bucket/sweeps         # cluster
    rsp-rllib report ~/sweeps/rsp_results

Same options as ``rsp-rllib sweep ablation`` (``--help``).
"""

import sys

from rsp_rllib.experiments.sweeps.cli import main

if __name__ == "__main__":
    sys.exit(main("ablation"))
