"""MAPPO on builtin/distinct_roles.

How to run:
    .venv/bin/python tuned_examples/mappo/mappo_distinct_roles.py \
        [--steps N] [--seed S]
    (add --as-test to fail unless the expected return is reached)

Results to expect (2-core CPU, default budget of 30,000 env steps, seed 0):
    team return stays near 8.3 after 30k env steps (a shared actor with the agent-ID
    one-hot does not find the per-agent roles in this budget; ideal 25), RSA ~0.64.
"""

from rsp_rllib import MAPPOConfig
from rsp_rllib.tuned import run_tuned_example

config = (
    MAPPOConfig().task("builtin/distinct_roles").sharing("shared", agent_id_onehot=True)
)

stop = {"num_env_steps_sampled_lifetime": 30000}
success = None

if __name__ == "__main__":
    run_tuned_example(config, stop, success=success)
