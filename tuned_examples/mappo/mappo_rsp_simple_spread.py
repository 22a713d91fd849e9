"""MAPPO-RSP on mpe/simple_spread.

How to run:
    .venv/bin/python tuned_examples/mappo/mappo_rsp_simple_spread.py \
        [--steps N] [--seed S]
    (add --as-test to fail unless the expected return is reached)

Results: results/bench/mpe.md (learning over seeds),
    results/bench/throughput.md (speed); results/README.md names the command
    that wrote each file (figures live there, not here, where they go stale).
"""

from rsp_rllib import MAPPOConfig
from rsp_rllib.experiments.tuned import run_tuned_example

config = (
    MAPPOConfig()
    .task("mpe/simple_spread")
    .rsp(beta=0.1)
    .advantages(standardize_rewards=True)
)

stop = {"num_env_steps_sampled_lifetime": 300000}
success = None

if __name__ == "__main__":
    run_tuned_example(config, stop, success=success)
