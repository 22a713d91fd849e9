"""EnvRunners: RLlib's MultiAgentEnvRunner with less per-step Python."""

from rsp_rllib.env_runners.array_runner import ArrayEnvRunner
from rsp_rllib.env_runners.batched_metrics import BatchedMetricsEnvRunner

__all__ = ["ArrayEnvRunner", "BatchedMetricsEnvRunner"]
