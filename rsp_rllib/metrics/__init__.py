"""Pure functions for the paper's metrics (numpy, no Ray)."""

from rsp_rllib.metrics.similarity import observation_similarity, rsa

__all__ = ["observation_similarity", "rsa"]
