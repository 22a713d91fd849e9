"""Pure functions for the paper's metrics (numpy, no Ray)."""

from rsp_rllib.metrics.similarity import alive_from_infos, observation_similarity, rsa

__all__ = ["alive_from_infos", "observation_similarity", "rsa"]
