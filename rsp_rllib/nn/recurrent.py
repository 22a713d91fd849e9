"""Recurrent agent Q-networks (plain torch, no Ray): pymarl's GRU agent and RSP's.

Both networks map a sequence of one agent's observations to per-action Q-values,

    forward(obs [B, T, L], agent_index [B, T], state {name: [B, H]})
        -> (q [B, T, A], next_state {name: [B, H]}, extra {name: [B, T]})

so the RL module can swap one for the other. Rows are (episode, agent) sequences:
agents are folded into the batch dimension and the GRU runs over T in one call.

* :class:`RecurrentQNetwork`: pymarl's RNN agent, ``fc -> ReLU -> GRU -> fc``, fed
  the agent-ID one-hot when ``agent_id_onehot`` (pymarl2's default).
* :class:`RSPRecurrentQNetwork`: RSP's revised shared Q-network (Eq. 8),
  ``Q_a = (1 - g(o)) * Q_S(o) + g(o) * Q_I,a(o)``, with a shared Q-network of the
  same shape as above, individual per-agent heads over one individual GRU trunk
  (or the shared trunk), and a weight network g on the agent's observation.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from rsp_rllib.nn.gating import GateNetwork, mix_outputs
from rsp_rllib.nn.layers import PerAgentMLP

#: Recurrent-state keys.
H_SHARED = "h"
H_INDIVIDUAL = "h_ind"


class GRUTrunk(nn.Module):
    """``fc -> ReLU -> GRU``: features of a sequence.

    Args:
        in_dim: Input features.
        hidden: Width of the fc layer and of the GRU state.
    """

    def __init__(self, in_dim: int, hidden: int) -> None:
        super().__init__()
        if in_dim < 1 or hidden < 1:
            raise ValueError(
                f"GRUTrunk: in_dim and hidden must be >= 1, got {in_dim}, {hidden}"
            )
        self.hidden = hidden
        self.fc = nn.Linear(in_dim, hidden)
        self.gru = nn.GRU(hidden, hidden, batch_first=True)

    def forward(
        self, x: torch.Tensor, h0: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Args: x ``[B, T, in]``, h0 ``[B, H]``. Returns ``[B, T, H]``, ``[B, H]``."""
        y, h = self.gru(F.relu(self.fc(x)), h0.unsqueeze(0).contiguous())
        return y, h.squeeze(0)


def _check_inputs(
    name: str, obs: torch.Tensor, agent_index: torch.Tensor, obs_dim: int
) -> None:
    if obs.dim() != 3 or obs.shape[-1] != obs_dim:
        raise ValueError(
            f"{name}: obs must be [B, T, {obs_dim}], got {tuple(obs.shape)}"
        )
    if agent_index.shape != obs.shape[:2]:
        raise ValueError(
            f"{name}: agent_index must be [B, T] = {tuple(obs.shape[:2])}, got "
            f"{tuple(agent_index.shape)}"
        )


class RecurrentQNetwork(nn.Module):
    """pymarl's GRU agent: ``Linear -> ReLU -> GRU -> Linear`` to Q-values.

    Args:
        obs_dim: Observation features L.
        n_actions: Actions A.
        n_agents: Agents n (size of the ID one-hot).
        hidden: GRU width (pymarl2: 64).
        agent_id_onehot: Append the agent-ID one-hot to the observation.
    """

    def __init__(
        self,
        obs_dim: int,
        n_actions: int,
        n_agents: int,
        *,
        hidden: int = 64,
        agent_id_onehot: bool = True,
    ) -> None:
        super().__init__()
        self.obs_dim = obs_dim
        self.n_agents = n_agents
        self.agent_id_onehot = agent_id_onehot
        self.trunk = GRUTrunk(obs_dim + (n_agents if agent_id_onehot else 0), hidden)
        self.head = nn.Linear(hidden, n_actions)

    def initial_state(self) -> dict[str, torch.Tensor]:
        """``{"h": zeros [H]}`` (one row; batch it)."""
        return {H_SHARED: torch.zeros(self.trunk.hidden)}

    def forward(
        self,
        obs: torch.Tensor,
        agent_index: torch.Tensor,
        state: dict[str, torch.Tensor],
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor], dict[str, torch.Tensor]]:
        """See the module docstring; ``extra`` is empty."""
        _check_inputs(type(self).__name__, obs, agent_index, self.obs_dim)
        x = obs
        if self.agent_id_onehot:
            x = torch.cat(
                [obs, F.one_hot(agent_index, self.n_agents).to(obs.dtype)], -1
            )
        y, h = self.trunk(x, state[H_SHARED])
        return self.head(y), {H_SHARED: h}, {}


class RSPRecurrentQNetwork(nn.Module):
    """RSP's revised shared Q-network: ``(1 - g) * Q_S + g * Q_I,a`` (Eq. 8).

    * Q_S: the plain shared network (``GRUTrunk`` + linear head), fed the agent-ID
      one-hot when ``shared_agent_id`` (like the base method).
    * Q_I,a: one linear head per agent (head a only gets gradient from agent a's
      rows) over an individual GRU trunk shared by all individual heads; with
      ``share_trunk`` the heads sit on the shared network's GRU features instead.
    * g: :class:`~rsp_rllib.nn.GateNetwork` on the agent's raw observation, one
      scalar per row and timestep; ``gate=False`` gives the Eq. 7 sum
      ``Q_S + Q_I,a`` (the "no weight network" ablation).

    Args:
        obs_dim: Observation features L.
        n_actions: Actions A.
        n_agents: Agents n.
        hidden: GRU width of both trunks.
        shared_agent_id: Agent-ID one-hot into the shared network.
        share_trunk: Individual heads on the shared trunk.
        gate: Use the weight network (else the Eq. 7 sum).
        gate_hidden: Hidden widths of the weight network.
    """

    def __init__(
        self,
        obs_dim: int,
        n_actions: int,
        n_agents: int,
        *,
        hidden: int = 64,
        shared_agent_id: bool = True,
        share_trunk: bool = False,
        gate: bool = True,
        gate_hidden: Sequence[int] = (32,),
    ) -> None:
        super().__init__()
        self.obs_dim = obs_dim
        self.n_agents = n_agents
        self.shared_agent_id = shared_agent_id
        self.shared = RecurrentQNetwork(
            obs_dim, n_actions, n_agents, hidden=hidden, agent_id_onehot=shared_agent_id
        )
        self.individual_trunk = None if share_trunk else GRUTrunk(obs_dim, hidden)
        self.individual_heads = PerAgentMLP(
            hidden, [], n_actions, n_agents=n_agents, out_gain=1.0
        )
        self.gate = GateNetwork(obs_dim, gate_hidden) if gate else None

    def initial_state(self) -> dict[str, torch.Tensor]:
        """``{"h": zeros [H]}`` plus ``{"h_ind": zeros [H]}`` with its own trunk."""
        state = self.shared.initial_state()
        if self.individual_trunk is not None:
            state[H_INDIVIDUAL] = torch.zeros(self.individual_trunk.hidden)
        return state

    def forward(
        self,
        obs: torch.Tensor,
        agent_index: torch.Tensor,
        state: dict[str, torch.Tensor],
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor], dict[str, torch.Tensor]]:
        """See the module docstring; ``extra`` holds the gate ``"gate"`` ``[B, T]``."""
        _check_inputs(type(self).__name__, obs, agent_index, self.obs_dim)
        b, t = obs.shape[:2]
        shared_net = self.shared
        x = obs
        if self.shared_agent_id:
            x = torch.cat(
                [obs, F.one_hot(agent_index, self.n_agents).to(obs.dtype)], -1
            )
        y_shared, h_shared = shared_net.trunk(x, state[H_SHARED])
        q_shared = shared_net.head(y_shared)  # [B, T, A]
        next_state = {H_SHARED: h_shared}
        if self.individual_trunk is None:
            y_ind = y_shared
        else:
            y_ind, next_state[H_INDIVIDUAL] = self.individual_trunk(
                obs, state[H_INDIVIDUAL]
            )
        flat_idx = agent_index.reshape(b * t)
        q_ind = self.individual_heads(y_ind.reshape(b * t, -1), flat_idx)
        g = None if self.gate is None else self.gate(obs.reshape(b * t, -1))
        q = mix_outputs(q_shared.reshape(b * t, -1), q_ind, g).view(b, t, -1)
        extra = {} if g is None else {"gate": g.view(b, t)}
        return q, next_state, extra
