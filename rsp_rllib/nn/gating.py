"""The RSP weight network g(o) and the mixture of shared and individual outputs."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from rsp_rllib.nn.layers import MLP


class GateNetwork(nn.Module):
    """Small MLP with a sigmoid output: one weight g(o) in [0, 1] per row.

    Args:
        in_dim: Observation features.
        hidden: Hidden widths.
        init_bias: Initial pre-sigmoid bias (0 gives g = 0.5 at start).
    """

    def __init__(self, in_dim: int, hidden: Sequence[int], *, init_bias: float = 0.0):
        super().__init__()
        self.net = MLP(in_dim, hidden, 1, activation="tanh", out_gain=0.01)
        nn.init.constant_(self.net[-1].bias, init_bias)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """Args: obs ``[B, in]``. Returns g ``[B]`` in [0, 1]."""
        return torch.sigmoid(self.net(obs)).squeeze(-1)


def mix_outputs(
    shared: torch.Tensor, individual: torch.Tensor, gate: torch.Tensor | None
) -> torch.Tensor:
    """RSP's revised output (Eq. 8), or the gate-free sum (Eq. 7) when gate is None.

    Args:
        shared: Shared network output ``[B, A]``.
        individual: Individual head output ``[B, A]``.
        gate: g ``[B]`` in [0, 1], or ``None``.

    Returns:
        ``(1 - g) * shared + g * individual`` (or ``shared + individual``), ``[B, A]``.
    """
    if shared.shape != individual.shape:
        raise ValueError(
            f"mix_outputs: shared {tuple(shared.shape)} and individual "
            f"{tuple(individual.shape)} must have the same shape"
        )
    if gate is None:
        return shared + individual
    g = gate.unsqueeze(-1)
    return (1.0 - g) * shared + g * individual
