"""Value-decomposition mixers: Q_tot = f(Q_1, ..., Q_n; s) (plain torch, no Ray).

* :class:`QMixer`: QMIX's monotonic hypernetwork mixer (Rashid et al., 2018) as in
  pymarl2: the state s generates non-negative mixing weights and state-dependent
  biases, so dQ_tot / dQ_a >= 0 for every agent a.
* :class:`VDNMixer`: VDN's sum Q_tot = sum_a Q_a (Sunehag et al., 2018).

A mixer is chosen by passing its class (``QMIXConfig().training(mixer=VDNMixer)``);
every mixer subclasses :class:`Mixer`, whose ``forward`` checks shapes and raises a
ValueError naming the shapes it got before calling the subclass's ``mix``.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


class Mixer(nn.Module):
    """Base class: shape checks around ``mix(agent_qs, state)``.

    Args:
        n_agents: Number of agents n.
        state_dim: Size S of the global state (ignored by mixers that do not read it,
            but still checked when a state is given).

    Class attributes:
        requires_state: Whether ``mix`` reads the global state (the env must then
            provide one).
    """

    requires_state: bool = True

    def __init__(self, n_agents: int, state_dim: int) -> None:
        super().__init__()
        if not (isinstance(n_agents, int) and n_agents >= 1):
            raise ValueError(
                f"{type(self).__name__}: n_agents must be >= 1, got {n_agents!r}"
            )
        if not (isinstance(state_dim, int) and state_dim >= 0):
            raise ValueError(
                f"{type(self).__name__}: state_dim must be an int >= 0, got "
                f"{state_dim!r}"
            )
        if self.requires_state and state_dim < 1:
            raise ValueError(
                f"{type(self).__name__} reads the global state: state_dim must be "
                f">= 1, got {state_dim}"
            )
        self.n_agents = n_agents
        self.state_dim = state_dim

    def forward(
        self, agent_qs: torch.Tensor, state: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Mixes per-agent values into the team value.

        Args:
            agent_qs: ``[..., n_agents]``, e.g. ``[B, T, n]``.
            state: ``[..., state_dim]`` with the same leading dims (may be None for a
                mixer with ``requires_state = False``).

        Returns:
            Q_tot ``[...]`` (the leading dims of ``agent_qs``).

        Raises:
            ValueError: On a shape mismatch (the message names both shapes).
        """
        name = type(self).__name__
        if agent_qs.dim() < 1 or agent_qs.shape[-1] != self.n_agents:
            raise ValueError(
                f"{name}: agent_qs must have shape [..., n_agents={self.n_agents}], "
                f"got {tuple(agent_qs.shape)}"
            )
        if state is None:
            if self.requires_state:
                raise ValueError(
                    f"{name} needs the global state [..., {self.state_dim}], got None"
                )
        elif (
            state.shape[:-1] != agent_qs.shape[:-1] or state.shape[-1] != self.state_dim
        ):
            raise ValueError(
                f"{name}: state must have shape {tuple(agent_qs.shape[:-1])} + "
                f"({self.state_dim},) to match agent_qs {tuple(agent_qs.shape)}, got "
                f"{tuple(state.shape)}"
            )
        return self.mix(agent_qs, state)

    def mix(self, agent_qs: torch.Tensor, state: torch.Tensor | None) -> torch.Tensor:
        """Subclasses: ``[..., n]`` (and ``[..., S]``) -> ``[...]``, shapes checked."""
        raise NotImplementedError


class VDNMixer(Mixer):
    """VDN: Q_tot = sum over agents of Q_a. No parameters; the state is not read.

    Args:
        n_agents: Number of agents n.
        state_dim: Size of the global state (only used for shape checks; 0 = none).
    """

    requires_state = False

    def __init__(self, n_agents: int, state_dim: int = 0, **unused: int) -> None:
        super().__init__(n_agents, state_dim)

    def mix(self, agent_qs: torch.Tensor, state: torch.Tensor | None) -> torch.Tensor:
        return agent_qs.sum(-1)


class QMixer(Mixer):
    """QMIX's monotonic mixing network, as in pymarl2.

    ``hidden = elu(Q @ |W1(s)| + b1(s))``, ``Q_tot = hidden @ |W2(s)| + V(s)``, where
    W1 (``[n, embed]``) and W2 (``[embed, 1]``) come from two-layer hypernetworks on
    the state, b1 from a linear layer and V from a two-layer MLP. Absolute values
    make every mixing weight non-negative, so Q_tot is monotone in each Q_a.

    Args:
        n_agents: Number of agents n.
        state_dim: Size S of the global state.
        embed_dim: Width of the mixing layer (pymarl2: 32).
        hypernet_hidden: Hidden width of the weight hypernetworks (pymarl2: 64).
    """

    def __init__(
        self,
        n_agents: int,
        state_dim: int,
        *,
        embed_dim: int = 32,
        hypernet_hidden: int = 64,
    ) -> None:
        super().__init__(n_agents, state_dim)
        for name, v in (("embed_dim", embed_dim), ("hypernet_hidden", hypernet_hidden)):
            if not (isinstance(v, int) and v >= 1):
                raise ValueError(f"QMixer: {name} must be an int >= 1, got {v!r}")
        self.embed_dim = embed_dim
        self.hyper_w1 = nn.Sequential(
            nn.Linear(state_dim, hypernet_hidden),
            nn.ReLU(),
            nn.Linear(hypernet_hidden, n_agents * embed_dim),
        )
        self.hyper_w2 = nn.Sequential(
            nn.Linear(state_dim, hypernet_hidden),
            nn.ReLU(),
            nn.Linear(hypernet_hidden, embed_dim),
        )
        self.hyper_b1 = nn.Linear(state_dim, embed_dim)
        self.value = nn.Sequential(
            nn.Linear(state_dim, embed_dim), nn.ReLU(), nn.Linear(embed_dim, 1)
        )

    def mix(self, agent_qs: torch.Tensor, state: torch.Tensor | None) -> torch.Tensor:
        # pymarl's bmm(q [N, 1, n], w1 [N, n, E]) and bmm(hidden, w2 [N, E, 1]),
        # written as broadcast products and sums: the same numbers, and half the
        # time of N tiny matmuls (fwd + bwd at N = 128 x 26, n = 3, E = 32).
        lead = agent_qs.shape[:-1]
        q = agent_qs.reshape(-1, self.n_agents, 1)  # [N, n, 1]
        s = state.reshape(-1, self.state_dim)  # [N, S]
        w1 = self.hyper_w1(s).abs().view(-1, self.n_agents, self.embed_dim)
        b1 = self.hyper_b1(s)  # [N, E]
        hidden = F.elu((q * w1).sum(1) + b1)  # [N, E]
        w2 = self.hyper_w2(s).abs()  # [N, E]
        v = self.value(s).squeeze(-1)  # [N]
        return ((hidden * w2).sum(-1) + v).view(lead)
