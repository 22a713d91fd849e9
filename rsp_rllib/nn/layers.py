"""MLPs and per-agent (unshared) layers evaluated in one batched call."""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn


def activation_class(name: str) -> type[nn.Module]:
    """The torch activation module class for "relu", "tanh" or "silu"."""
    table = {"relu": nn.ReLU, "tanh": nn.Tanh, "silu": nn.SiLU}
    if name not in table:
        raise ValueError(
            f"unknown activation {name!r}; expected one of {sorted(table)}"
        )
    return table[name]


class MLP(nn.Sequential):
    """Fully connected network: ``in_dim -> hidden... -> out_dim``.

    Args:
        in_dim: Input features.
        hidden: Hidden layer widths (may be empty).
        out_dim: Output features; ``None`` ends on the last hidden layer's
            activation (a trunk).
        activation: "relu", "tanh" or "silu".
        out_gain: Orthogonal init gain of the output layer (small for policy heads).
    """

    def __init__(
        self,
        in_dim: int,
        hidden: Sequence[int],
        out_dim: int | None = None,
        *,
        activation: str = "tanh",
        out_gain: float = 1.0,
    ) -> None:
        if in_dim <= 0:
            raise ValueError(f"MLP: in_dim must be > 0, got {in_dim}")
        act = activation_class(activation)
        layers: list[nn.Module] = []
        last = in_dim
        for width in hidden:
            lin = nn.Linear(last, width)
            nn.init.orthogonal_(lin.weight, gain=math.sqrt(2.0))
            nn.init.zeros_(lin.bias)
            layers += [lin, act()]
            last = width
        if out_dim is not None:
            lin = nn.Linear(last, out_dim)
            nn.init.orthogonal_(lin.weight, gain=out_gain)
            nn.init.zeros_(lin.bias)
            layers.append(lin)
            last = out_dim
        if not layers:
            raise ValueError("MLP: needs at least one hidden layer or an out_dim")
        super().__init__(*layers)
        self.out_dim = last


class SplitLinear(nn.Module):
    """Several linear layers that read the same input, computed as one matmul.

    On the small batches of a sampling loop the cost of a layer is mostly the call,
    not the arithmetic, so reading the observation once for the shared trunk, the
    individual trunk and the gate saves two thirds of those calls.

    Args:
        in_dim: Input features.
        out_dims: Output width of each layer.
        gain: Orthogonal init gain (applied per block).
    """

    def __init__(self, in_dim: int, out_dims: Sequence[int], *, gain: float) -> None:
        super().__init__()
        if not out_dims or any(d < 1 for d in out_dims):
            raise ValueError(f"SplitLinear: out_dims must be positive, got {out_dims}")
        self.out_dims = [int(d) for d in out_dims]
        self.linear = nn.Linear(in_dim, sum(self.out_dims))
        with torch.no_grad():
            for block in self.linear.weight.split(self.out_dims, 0):
                nn.init.orthogonal_(block, gain=gain)
            nn.init.zeros_(self.linear.bias)

    @classmethod
    def from_linears(cls, layers: Sequence[nn.Linear]) -> SplitLinear:
        """The fusion of existing layers (same input width), keeping their weights.

        Lets each part keep its own initialisation (e.g. PyTorch's default for
        pymarl's agent network, orthogonal for the gate).
        """
        in_dims = {lin.in_features for lin in layers}
        if len(in_dims) != 1:
            raise ValueError(
                f"SplitLinear.from_linears: layers must read the same input width, "
                f"got in_features {sorted(in_dims)}"
            )
        fused = cls(in_dims.pop(), [lin.out_features for lin in layers], gain=1.0)
        with torch.no_grad():
            fused.linear.weight.copy_(torch.cat([lin.weight for lin in layers], 0))
            fused.linear.bias.copy_(torch.cat([lin.bias for lin in layers], 0))
        return fused

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """Args: x ``[B, in]``. Returns one ``[B, out_dims[i]]`` tensor per layer."""
        return self.linear(x).split(self.out_dims, -1)


class AgentEmbedding(nn.Embedding):
    """The agent-ID one-hot's contribution to a first layer, as a table lookup.

    ``Linear(concat(x, one_hot(a)))`` equals ``Linear_x(x) + E[a]``; the lookup
    avoids building the one-hot and a wider matmul.
    """

    def __init__(self, n_agents: int, dim: int) -> None:
        super().__init__(n_agents, dim)
        with torch.no_grad():
            nn.init.orthogonal_(self.weight, gain=math.sqrt(2.0))


class PerAgentLinear(nn.Module):
    """``n_agents`` independent linear layers applied to ``[n_agents, B, in]`` at once.

    Args:
        n_agents: Number of agents (independent weight sets).
        in_dim: Input features.
        out_dim: Output features.
        gain: Orthogonal init gain of each agent's weight.
    """

    def __init__(
        self, n_agents: int, in_dim: int, out_dim: int, *, gain: float
    ) -> None:
        super().__init__()
        weight = torch.empty(n_agents, in_dim, out_dim)
        for a in range(n_agents):
            nn.init.orthogonal_(weight[a], gain=gain)
        self.weight = nn.Parameter(weight)
        self.bias = nn.Parameter(torch.zeros(n_agents, 1, out_dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Args: x ``[n_agents, B, in]``. Returns ``[n_agents, B, out]``."""
        return torch.baddbmm(self.bias, x, self.weight)


class PerAgentMLP(nn.Module):
    """One MLP per agent, with no parameter shared between agents.

    All agents' networks run on the whole batch in one batched matmul per layer and
    each row then keeps the output of its own agent's network, so agent ``a``'s
    parameters only receive gradient from rows with ``agent_index == a``.

    Args:
        in_dim: Input features.
        hidden: Hidden widths of every agent's MLP (may be empty: a linear head).
        out_dim: Output features; ``None`` ends on the last hidden activation.
        n_agents: Number of agents.
        activation: Hidden activation.
        out_gain: Orthogonal init gain of the output layer.
    """

    def __init__(
        self,
        in_dim: int,
        hidden: Sequence[int],
        out_dim: int | None,
        *,
        n_agents: int,
        activation: str = "tanh",
        out_gain: float = 1.0,
    ) -> None:
        super().__init__()
        if n_agents < 1:
            raise ValueError(f"PerAgentMLP: n_agents must be >= 1, got {n_agents}")
        self.n_agents = n_agents
        act = activation_class(activation)
        layers: list[nn.Module] = []
        last = in_dim
        for width in hidden:
            layers += [
                PerAgentLinear(n_agents, last, width, gain=math.sqrt(2.0)),
                act(),
            ]
            last = width
        if out_dim is not None:
            layers.append(PerAgentLinear(n_agents, last, out_dim, gain=out_gain))
            last = out_dim
        if not layers:
            raise ValueError("PerAgentMLP: needs a hidden layer or an out_dim")
        self.net = nn.Sequential(*layers)
        self.out_dim = last

    def forward(self, x: torch.Tensor, agent_index: torch.Tensor) -> torch.Tensor:
        """Args: x ``[B, in]``; agent_index ``[B]`` int in ``[0, n_agents)``.

        Returns: ``[B, out]``, row b from the network of agent ``agent_index[b]``.
        """
        if x.dim() != 2 or agent_index.shape != x.shape[:1]:
            raise ValueError(
                f"PerAgentMLP: expected x [B, in] and agent_index [B], got "
                f"{tuple(x.shape)} and {tuple(agent_index.shape)}"
            )
        if len(self.net) == 1:
            # A linear head: every agent's weights as one [in, n * out] matmul, then
            # each row keeps its agent's block. Same result as the batched path with
            # about a third of its cost (no [n, B, in] copy, and the backward of a
            # gather is a cheap scatter into [B, n, out]).
            lin: PerAgentLinear = self.net[0]
            n, d_in, d_out = lin.weight.shape
            w = lin.weight.permute(1, 0, 2).reshape(d_in, n * d_out)
            out_all = torch.addmm(lin.bias.reshape(n * d_out), x, w).view(-1, n, d_out)
            index = agent_index.view(-1, 1, 1).expand(-1, 1, d_out)
            return out_all.gather(1, index).squeeze(1)
        out_all = self.net(x.unsqueeze(0).expand(self.n_agents, -1, -1))  # [n, B, out]
        rows = torch.arange(x.shape[0], device=x.device)
        return out_all[agent_index, rows]
