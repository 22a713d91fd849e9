"""MAPPO (Yu et al. 2022) and MAPPO-RSP on RLlib's PPO."""

from rsp_rllib.algorithms.mappo.mappo import MAPPO, MAPPOConfig
from rsp_rllib.algorithms.mappo.mappo_learner import RSPPPOTorchLearner

__all__ = ["MAPPO", "MAPPOConfig", "RSPPPOTorchLearner"]
