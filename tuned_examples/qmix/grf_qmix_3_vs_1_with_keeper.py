"""QMIX on grf/academy_3_vs_1_with_keeper (Google Research Football).

Needs the `football` extra: `make football` (docs/install.md).

How to run:
    .venv/bin/python tuned_examples/qmix/grf_qmix_3_vs_1_with_keeper.py \
        [--steps N] [--seed S]
    (--as-test has no threshold to check yet: success is None)
    The same run with progress.parquet / summary.json output:
    .venv/bin/rsp-rllib train --algo qmix --env grf/academy_3_vs_1_with_keeper \
        --env-config checkpoint_reward=True --steps N --seed S --out OUT

Results: results/testbeds/grf_summary.md (tables and curves),
    results/testbeds/fast_path.md (speed); results/README.md names the command
    that wrote each file (figures live there, not here, where they go stale).
"""

from rsp_rllib.algorithms.qmix import QMIXConfig
from rsp_rllib.experiments.tuned import run_tuned_example

TASK = "grf/academy_3_vs_1_with_keeper"
# Scoring + checkpoint reward, as the MAPPO paper's GRF runs (win = scored either way).
ENV_CONFIG = {"checkpoint_reward": True}

config = QMIXConfig().task(TASK, ENV_CONFIG).sharing("shared", agent_id_onehot=True)
# The time limit as terminal, as CDS's GRF envs and the CLI
# (rsp_rllib.experiments.train.QMIX_TIME_LIMIT_TERMINAL_FAMILIES).
config.training(time_limit_terminal=True)

# pymarl2's GRF budget: t_max 2.05M env steps (speed: results/testbeds/fast_path.md).
stop = {"num_env_steps_sampled_lifetime": 2_000_000}
success = None

if __name__ == "__main__":
    run_tuned_example(config, stop, success=success)
