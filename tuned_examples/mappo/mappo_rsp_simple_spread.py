"""MAPPO-RSP on mpe/simple_spread.

How to run:
    .venv/bin/python tuned_examples/mappo/mappo_rsp_simple_spread.py \
        [--steps N] [--seed S]
    (add --as-test to fail unless the expected return is reached)

Results to expect (2-core CPU, default budget of 300,000 env steps, seed 0):
    see results/bench for measured curves; random play scores a team return
    of -27.0 +- 7.6
    (200 episodes, 25 steps).
"""

from rsp_rllib import MAPPOConfig
from rsp_rllib.tuned import run_tuned_example

config = MAPPOConfig().task("mpe/simple_spread").rsp(beta=0.1)

stop = {"num_env_steps_sampled_lifetime": 300000}
success = None

if __name__ == "__main__":
    run_tuned_example(config, stop, success=success)
