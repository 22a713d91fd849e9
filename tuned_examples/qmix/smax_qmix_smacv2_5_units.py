"""QMIX on smax/smacv2_5_units (JaxMARL SMAX, SMACv2-style 5 vs 5).

Needs the `smax` extra: `make smax` or `pip install -e '.[smax]'` (docs/install.md).

How to run:
    .venv/bin/python tuned_examples/qmix/smax_qmix_smacv2_5_units.py \
        [--steps N] [--seed S]
    The same run with progress.parquet / summary.json output (win rate, RSA):
    .venv/bin/rsp-rllib train --algo qmix --env smax/smacv2_5_units \
        --steps N --seed S --out OUT

Results: results/testbeds/smax.md (tables and curves),
    results/testbeds/fast_path.md (speed); results/README.md names the command
    that wrote each file (figures live there, not here, where they go stale).
"""

from rsp_rllib.algorithms.qmix import QMIXConfig
from rsp_rllib.experiments.tuned import run_tuned_example

TASK = "smax/smacv2_5_units"

config = QMIXConfig().task(TASK).sharing("shared", agent_id_onehot=True)
# pymarl2's SMAC update cadence (one update per 8 new episodes), SMAC's reward
# scale (team reward x10 in the TD targets) and the time limit as terminal, as the
# CLI runs QMIX on SMAX (rsp_rllib.experiments.train.SMAC_CADENCE_FAMILIES,
# SMAC_REWARD_SCALE, QMIX_TIME_LIMIT_TERMINAL_FAMILIES).
config.training(episodes_per_update=8, reward_scale=10.0, time_limit_terminal=True)

# SMACv2's usual budget is 10M env steps (speed here: results/testbeds/fast_path.md).
stop = {"num_env_steps_sampled_lifetime": 2_000_000}
success = None

if __name__ == "__main__":
    run_tuned_example(config, stop, success=success)
