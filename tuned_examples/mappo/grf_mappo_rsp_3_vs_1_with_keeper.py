"""MAPPO-RSP on grf/academy_3_vs_1_with_keeper (Google Research Football).

Needs the `football` extra: `make football` (see the README, Extras).

How to run:
    .venv/bin/python tuned_examples/mappo/grf_mappo_rsp_3_vs_1_with_keeper.py \
        [--steps N] [--seed S]
    (--as-test has no threshold to check yet: success is None)
    The same run with progress.parquet / summary.json output:
    .venv/bin/rsp-rllib train --algo mappo-rsp --env grf/academy_3_vs_1_with_keeper \
        --env-config checkpoint_reward=True --steps N --seed S --out OUT

Results to expect (2-core CPU shared with other jobs):
    measured only with --steps 25000 (7-22 min per run; results/testbeds/
    grf_summary.md): greedy win rate 0.0 (no goal in 32 greedy episodes), train RSA
    ~0.39 (the uniform-random level), greedy RSA 0.33-0.67 (2 seeds). The default
    budget below (pymarl2's) has not been run here: about 10-20 hours per run.
"""

from rsp_rllib import MAPPOConfig
from rsp_rllib.tuned import run_tuned_example

TASK = "grf/academy_3_vs_1_with_keeper"
# Scoring + checkpoint reward, as the MAPPO paper's GRF runs (win = scored either way).
ENV_CONFIG = {"checkpoint_reward": True}

config = MAPPOConfig().task(TASK, ENV_CONFIG).rsp(beta=0.1)

# pymarl2's GRF budget (t_max 2.05M env steps); hours on this machine, see above.
stop = {"num_env_steps_sampled_lifetime": 2_000_000}
success = None

if __name__ == "__main__":
    run_tuned_example(config, stop, success=success)
