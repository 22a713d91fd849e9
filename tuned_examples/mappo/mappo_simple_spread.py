"""MAPPO on mpe/simple_spread.

How to run:
    .venv/bin/python tuned_examples/mappo/mappo_simple_spread.py \
        [--steps N] [--seed S]
    (add --as-test to fail unless the expected return is reached)

Results: results/bench/mpe.md (learning over seeds),
    results/bench/throughput.md (speed); results/README.md names the command
    that wrote each file (figures live there, not here, where they go stale).
"""

from rsp_rllib import MAPPOConfig
from rsp_rllib.experiments.tuned import run_tuned_example

config = MAPPOConfig().task("mpe/simple_spread").sharing("shared", agent_id_onehot=True)
# MPE's update cadence, as the CLI (rsp_rllib.experiments.train.MPE_MAPPO_CADENCE):
# one 4-epoch, full-batch update per 500 env steps (20 envs x one 25-step episode).
config.training(train_batch_size_per_learner=500, minibatch_size=500, num_epochs=4)
config.env_runners(num_envs_per_env_runner=20)

stop = {"num_env_steps_sampled_lifetime": 300000}
success = None

if __name__ == "__main__":
    run_tuned_example(config, stop, success=success)
