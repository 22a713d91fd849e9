"""MAPPO on builtin/distinct_roles.

How to run:
    .venv/bin/python tuned_examples/mappo/mappo_distinct_roles.py \
        [--steps N] [--seed S]
    (add --as-test to fail unless the expected return is reached)

Results: results/bench/learning.md (learning over seeds),
    results/bench/throughput.md (speed); results/README.md names the command
    that wrote each file (figures live there, not here, where they go stale).
"""

from rsp_rllib import MAPPOConfig
from rsp_rllib.experiments.tuned import run_tuned_example

config = (
    MAPPOConfig().task("builtin/distinct_roles").sharing("shared", agent_id_onehot=True)
)

stop = {"num_env_steps_sampled_lifetime": 30000}
success = None

if __name__ == "__main__":
    run_tuned_example(config, stop, success=success)
