"""MAPPO-RSP on builtin/distinct_roles.

How to run:
    .venv/bin/python tuned_examples/mappo/mappo_rsp_distinct_roles.py \
        [--steps N] [--seed S]
    (add --as-test to fail unless the expected return is reached)

Results to expect (2-core CPU, default budget of 30,000 env steps, seed 0):
    team return ~20 after 30k env steps (ideal 25; a shared policy without identity
    is capped at 25/3 = 8.33), RSA falling from ~0.63 towards 1/3 (~0.49),
    greedy evaluation return 25.
"""

from rsp_rllib import MAPPOConfig
from rsp_rllib.tuned import run_tuned_example

config = MAPPOConfig().task("builtin/distinct_roles").rsp(beta=0.1)

stop = {"num_env_steps_sampled_lifetime": 30000}
success = {"env_runners/team/episode_return_mean": 15.0}

if __name__ == "__main__":
    run_tuned_example(config, stop, success=success)
