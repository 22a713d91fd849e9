"""RLlib callbacks: the paper's metrics from sampled episodes."""

from rsp_rllib.callbacks.metrics_callback import RSPMetricsCallback, episode_metrics

__all__ = ["RSPMetricsCallback", "episode_metrics"]
