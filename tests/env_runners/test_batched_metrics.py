"""BatchedMetricsEnvRunner logs the same counters as RLlib's MultiAgentEnvRunner."""

import pytest
from ray.rllib.env.multi_agent_env_runner import MultiAgentEnvRunner

from rsp_rllib.algorithms.mappo import MAPPOConfig
from rsp_rllib.env_runners import BatchedMetricsEnvRunner


def _runner(cls):
    config = (
        MAPPOConfig()
        .task("builtin/distinct_roles")
        .env_runners(env_runner_cls=cls, num_envs_per_env_runner=4)
        .debugging(seed=3)
    )
    return cls(config=config)


def _values(tree):
    if isinstance(tree, dict):
        return {k: _values(v) for k, v in tree.items()}
    return float(tree.peek())


def _counters(metrics: dict) -> dict:
    keep = ("num_env_steps", "num_agent_steps", "num_module_steps", "num_episodes")
    return {k: _values(v) for k, v in metrics.items() if k.startswith(keep)}


@pytest.mark.parametrize("how", [{"num_timesteps": 130}, {"num_episodes": 5}])
def test_same_counters_as_rllibs_runner(how):
    ours, theirs = _runner(BatchedMetricsEnvRunner), _runner(MultiAgentEnvRunner)
    try:
        for _ in range(2):  # Two calls: window sums reset, lifetime sums add up.
            ep_ours = ours.sample(**how, random_actions=True)
            ep_theirs = theirs.sample(**how, random_actions=True)
            assert sum(e.env_steps() for e in ep_ours) == sum(
                e.env_steps() for e in ep_theirs
            )
            m_ours, m_theirs = (
                _counters(ours.get_metrics()),
                _counters(theirs.get_metrics()),
            )
            assert m_ours == m_theirs
            # Not a tautology: every agent step of the returned episodes is counted
            # (episode mode also counts steps of the unfinished ones it drops).
            assert m_ours["num_module_steps_sampled"]["shared"] >= 3 * sum(
                e.env_steps() for e in ep_ours
            )
    finally:
        ours.stop()
        theirs.stop()


def test_mappo_uses_a_subclass_of_it_by_default():
    # ArrayEnvRunner; with config.array_env = False it is this runner.
    assert issubclass(MAPPOConfig().env_runner_cls, BatchedMetricsEnvRunner)
