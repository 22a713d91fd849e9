"""MAPPO-RSP on smax/smacv2_5_units (JaxMARL SMAX, SMACv2-style 5 vs 5).

Needs the `smax` extra: `make smax` or `pip install -e '.[smax]'` (README, Extras).

How to run:
    .venv/bin/python tuned_examples/mappo/smax_mappo_rsp_smacv2_5_units.py \
        [--steps N] [--seed S]
    The same run with progress.parquet / summary.json output (win rate, RSA):
    .venv/bin/rsp-rllib train --algo mappo-rsp --env smax/smacv2_5_units \
        --steps N --seed S --out OUT

Results to expect (2-core CPU):
    2 seeds x 25k env steps (2-4 min each on the shared machine): team return 0.42
    (random valid play 0.24, maximum 2), greedy win rate 0.08 +- 0.02, train RSA 0.61,
    greedy RSA 0.67, gate ~0.50. results/testbeds/smax.md has the table and curves.
"""

from rsp_rllib import MAPPOConfig
from rsp_rllib.tuned import run_tuned_example

TASK = "smax/smacv2_5_units"

config = MAPPOConfig().task(TASK).rsp(beta=0.1)

# SMACv2's usual budget is 10M env steps; days on this machine, see above.
stop = {"num_env_steps_sampled_lifetime": 2_000_000}
success = None

if __name__ == "__main__":
    run_tuned_example(config, stop, success=success)
