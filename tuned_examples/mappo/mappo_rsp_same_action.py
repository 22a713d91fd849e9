"""MAPPO-RSP on builtin/same_action.

How to run:
    .venv/bin/python tuned_examples/mappo/mappo_rsp_same_action.py \
        [--steps N] [--seed S]
    (add --as-test to fail unless the expected return is reached)

Results: results/bench/learning.md (learning over seeds),
    results/bench/throughput.md (speed); results/README.md names the command
    that wrote each file (figures live there, not here, where they go stale).
"""

from rsp_rllib import MAPPOConfig
from rsp_rllib.experiments.tuned import run_tuned_example

config = MAPPOConfig().task("builtin/same_action").rsp(beta=0.1)

stop = {"num_env_steps_sampled_lifetime": 30000}
success = {"env_runners/team/episode_return_mean": 14.0}

if __name__ == "__main__":
    run_tuned_example(config, stop, success=success)
