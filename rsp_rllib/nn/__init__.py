"""Plain torch building blocks (no Ray imports): MLPs, per-agent layers, the gate."""

from rsp_rllib.nn.gating import GateNetwork, mix_outputs
from rsp_rllib.nn.layers import (
    MLP,
    AgentEmbedding,
    PerAgentLinear,
    PerAgentMLP,
    SplitLinear,
)
from rsp_rllib.nn.smooth_step import smooth_step

__all__ = [
    "MLP",
    "AgentEmbedding",
    "SplitLinear",
    "GateNetwork",
    "PerAgentLinear",
    "PerAgentMLP",
    "mix_outputs",
    "smooth_step",
]
