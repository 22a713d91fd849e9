"""Beta sweep: one RSP algorithm on one task over a grid of preference-loss weights.

Default: MAPPO-RSP on ``builtin/distinct_roles``, beta in {0, 0.001, ..., 1}, 5
seeds; the report adds the final test metric against beta.

How to run:
    python tune_sweeps/beta_sweep.py --smoke --storage ~/sweeps
    python tune_sweeps/beta_sweep.py --algos qmix-rsp --tasks mpe/simple_spread \\
        --betas 0 0.01 0.1 --storage s3://bucket/sweeps
    rsp-rllib report ~/sweeps/rsp_results

Same options as ``rsp-rllib sweep beta_sweep`` (``--help``).
"""

import sys

from rsp_rllib.experiments.sweeps.cli import main

if __name__ == "__main__":
    sys.exit(main("beta_sweep"))
