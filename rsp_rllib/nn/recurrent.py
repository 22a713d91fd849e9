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
  same shape as above, individual per-agent heads over one individual trunk
  (feed-forward by default, a GRU, or the shared trunk), and a weight network g on
  the agent's observation.

Both compute exactly the networks above, arranged for speed on small CPU batches:
the agent-ID one-hot enters as an :class:`~rsp_rllib.nn.AgentEmbedding` (its
columns of the first layer's weight, looked up instead of concatenated), and RSP's
three readers of the observation (shared fc, individual fc, gate's first layer)
run as one matmul (:class:`~rsp_rllib.nn.SplitLinear`).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from rsp_rllib.nn.gating import mix_outputs
from rsp_rllib.nn.layers import MLP, AgentEmbedding, PerAgentMLP, SplitLinear

#: Recurrent-state keys.
H_SHARED = "h"
H_INDIVIDUAL = "h_ind"
#: Kinds of RSP's individual trunk: a GRU like the shared one, or feed-forward.
INDIVIDUAL_TRUNKS = ("gru", "mlp")
#: Kinds of the (shared) agent network's trunk: pymarl's GRU, or feed-forward
#: (EPyMARL's ``use_rnn: False``: ``fc -> ReLU -> Linear -> ReLU -> fc``).
AGENT_TRUNKS = ("gru", "mlp")


def is_width(x: object) -> bool:
    """Whether ``x`` is a layer width: an int >= 1 (not a bool)."""
    return isinstance(x, int) and not isinstance(x, bool) and x >= 1


class GRUTrunk(nn.Module):
    """``ReLU -> GRU`` over the output of a first linear layer kept outside.

    The first layer (``fc`` in pymarl) lives with its caller so that it can be
    fused with other layers that read the same input.

    Args:
        hidden: Width of the first layer's output and of the GRU state.
    """

    def __init__(self, hidden: int) -> None:
        super().__init__()
        if hidden < 1:
            raise ValueError(f"GRUTrunk: hidden must be >= 1, got {hidden}")
        self.hidden = hidden
        self.gru = nn.GRU(hidden, hidden, batch_first=True)

    def forward(
        self, z: torch.Tensor, h0: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Args: z ``[B, T, H]`` (first-layer pre-activation), h0 ``[B, H]``.

        Returns: features ``[B, T, H]`` and the last state ``[B, H]``.
        """
        y, h = self.gru(F.relu(z), h0.unsqueeze(0).contiguous())
        return y, h.squeeze(0)


class FeedForwardTrunk(nn.Module):
    """``ReLU (-> Linear -> ReLU)...`` over the output of a first layer kept outside.

    The memoryless counterpart of :class:`GRUTrunk`: RSP's individual trunk with
    ``individual_trunk="mlp"``. With widths ``(H, H)`` (the default) it is
    ``ReLU -> Linear(H, H) -> ReLU``, as deep as ``fc -> GRU``.

    Args:
        widths: Output width of each layer, the first one's included (it lives
            outside, fused with other readers of the observation); ``(H,)`` is
            that layer's ReLU alone.
    """

    def __init__(self, widths: Sequence[int]) -> None:
        super().__init__()
        widths = [int(w) for w in widths]
        if not widths or any(w < 1 for w in widths):
            raise ValueError(
                f"FeedForwardTrunk: widths must be positive, got {list(widths)}"
            )
        self.widths = widths
        self.hidden = widths[-1]  # Width of the features.
        pairs = list(zip(widths[:-1], widths[1:], strict=True))
        # The second layer keeps the name it had when the trunk had only it, so
        # checkpoints of the default trunk still load.
        self.fc = nn.Linear(*pairs[0]) if pairs else None
        self.more = nn.ModuleList(nn.Linear(a, b) for a, b in pairs[1:])

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        """Args: z ``[..., widths[0]]`` (first-layer pre-activation).

        Returns: ``[..., widths[-1]]``.
        """
        y = F.relu(z)
        if self.fc is not None:
            y = F.relu(self.fc(y))
        for layer in self.more:
            y = F.relu(layer(y))
        return y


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


def _split_first_layer(
    obs_dim: int, hidden: int, n_agents: int
) -> tuple[nn.Linear, AgentEmbedding | None]:
    """pymarl's ``fc1 = Linear(obs_dim + n_agents, hidden)`` (PyTorch's default
    init), split into its observation columns and its agent-ID columns."""
    fc = nn.Linear(obs_dim + n_agents, hidden)
    obs_part = nn.Linear(obs_dim, hidden)
    with torch.no_grad():
        obs_part.weight.copy_(fc.weight[:, :obs_dim])
        obs_part.bias.copy_(fc.bias)
    if n_agents == 0:
        return obs_part, None
    embedding = AgentEmbedding(n_agents, hidden)
    with torch.no_grad():
        embedding.weight.copy_(fc.weight[:, obs_dim:].T)
    return obs_part, embedding


def _individual_widths(
    individual_hidden: int | Sequence[int] | None, hidden: int, kind: str
) -> list[int]:
    """The individual trunk's layer widths: an int ``w`` is one GRU of width ``w``
    or two feed-forward layers ``(w, w)``; a sequence gives the feed-forward
    layers (a GRU takes one width)."""
    w = hidden if individual_hidden is None else individual_hidden
    if isinstance(w, bool) or not isinstance(w, (int, Sequence)) or isinstance(w, str):
        raise ValueError(
            f"RSPRecurrentQNetwork: individual_hidden must be an int, a sequence of "
            f"ints or None, got {individual_hidden!r}"
        )
    if isinstance(w, int):
        widths = [w] if kind == "gru" else [w, w]
    else:
        widths = list(w)
    if not widths or not all(is_width(x) for x in widths):
        raise ValueError(
            f"RSPRecurrentQNetwork: individual_hidden widths must be ints >= 1, got "
            f"{individual_hidden!r}"
        )
    if kind == "gru" and len(widths) != 1:
        raise ValueError(
            "RSPRecurrentQNetwork: a GRU individual trunk has one width; "
            f"individual_hidden={individual_hidden!r} lists {len(widths)}"
        )
    return widths


class RecurrentQNetwork(nn.Module):
    """pymarl's GRU agent: ``Linear -> ReLU -> GRU -> Linear`` to Q-values.

    With ``trunk="mlp"`` the GRU is a ``Linear(H, H) -> ReLU`` (EPyMARL's agent with
    ``use_rnn: False``): each step's Q-values depend on its own input only. The
    network keeps the state interface (``{"h": [B, H]}``) so that the runners and
    the learner handle both trunks alike; a feed-forward trunk returns the state it
    was given, unchanged.

    Args:
        obs_dim: Observation features L.
        n_actions: Actions A.
        n_agents: Agents n (size of the ID one-hot).
        hidden: GRU width (pymarl2: 64), or the feed-forward layers' width.
        agent_id_onehot: Feed the agent-ID one-hot to the first layer.
        trunk: "gru" or "mlp" (:data:`AGENT_TRUNKS`).
    """

    def __init__(
        self,
        obs_dim: int,
        n_actions: int,
        n_agents: int,
        *,
        hidden: int = 64,
        agent_id_onehot: bool = True,
        trunk: str = "gru",
    ) -> None:
        super().__init__()
        if trunk not in AGENT_TRUNKS:
            raise ValueError(
                f"RecurrentQNetwork: trunk must be one of {AGENT_TRUNKS}, got {trunk!r}"
            )
        self.obs_dim = obs_dim
        self.n_agents = n_agents
        self.agent_id_onehot = agent_id_onehot
        self.input_layer, self.agent_embedding = _split_first_layer(
            obs_dim, hidden, n_agents if agent_id_onehot else 0
        )
        self.trunk = (
            GRUTrunk(hidden) if trunk == "gru" else FeedForwardTrunk((hidden, hidden))
        )
        self.head = nn.Linear(hidden, n_actions)

    def initial_state(self) -> dict[str, torch.Tensor]:
        """``{"h": zeros [H]}`` (one row; batch it)."""
        return {H_SHARED: torch.zeros(self.trunk.hidden)}

    def q_from_first_layer(
        self, z: torch.Tensor, agent_index: torch.Tensor, h0: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The network after its first layer's observation part.

        Args:
            z: ``input_layer(obs)`` ``[B, T, H]``.
            agent_index: ``[B, T]``.
            h0: ``[B, H]``.

        Returns: Q ``[B, T, A]``, the trunk's features ``[B, T, H]`` and the last
        state (``h0`` itself for a feed-forward trunk).
        """
        if self.agent_embedding is not None:
            z = z + self.agent_embedding(agent_index)
        if isinstance(self.trunk, GRUTrunk):
            y, h = self.trunk(z, h0)
        else:
            y, h = self.trunk(z), h0
        return self.head(y), y, h

    def forward(
        self,
        obs: torch.Tensor,
        agent_index: torch.Tensor,
        state: dict[str, torch.Tensor],
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor], dict[str, torch.Tensor]]:
        """See the module docstring; ``extra`` is empty."""
        _check_inputs(type(self).__name__, obs, agent_index, self.obs_dim)
        q, _, h = self.q_from_first_layer(
            self.input_layer(obs), agent_index, state[H_SHARED]
        )
        return q, {H_SHARED: h}, {}


class RSPRecurrentQNetwork(nn.Module):
    """RSP's revised shared Q-network: ``(1 - g) * Q_S + g * Q_I,a`` (Eq. 8).

    * Q_S: the plain shared network (``RecurrentQNetwork``), fed the agent-ID
      one-hot when ``shared_agent_id`` (like the base method).
    * Q_I,a: one linear head per agent (head a only gets gradient from agent a's
      rows) over an individual trunk shared by all individual heads: by default
      feed-forward, ``fc -> ReLU -> Linear -> ReLU``; ``individual_trunk="gru"``
      makes it ``fc -> ReLU -> GRU`` like the shared one; with ``share_trunk`` the
      heads sit on the shared network's trunk features instead.

    [decision] The individual trunk is feed-forward by default. Memory stays in
    the shared network, which Q_I,a only corrects (the gate g is memoryless too).
    A second GRU costs as much as the shared one (the learner's GRU passes over
    128 episodes dominate QMIX's update): QMIX-RSP ran clearly slower with it than
    feed-forward and learned no better on the built-in tasks over 3 seeds
    (results/qmix/rsp_trunk_kinds.md).
    * g: the weight network, an MLP (tanh hidden layers, sigmoid output) on the
      agent's raw observation, one scalar per row and timestep; ``gate=False``
      gives the Eq. 7 sum ``Q_S + Q_I,a`` (the "no weight network" ablation).

    Args:
        obs_dim: Observation features L.
        n_actions: Actions A.
        n_agents: Agents n.
        hidden: GRU width of the shared network.
        shared_agent_id: Agent-ID one-hot into the shared network.
        share_trunk: Individual heads on the shared trunk.
        gate: Use the weight network (else the Eq. 7 sum).
        gate_hidden: Hidden widths of the weight network.
        individual_hidden: The individual trunk's width (``None``: ``hidden``), or
            for the feed-forward trunk the widths of its layers: an int ``w`` is
            ``(w, w)``, two layers; ``(w,)`` is one layer.
        individual_trunk: "mlp" (feed-forward, no state) or "gru".
        trunk: The shared network's trunk, "gru" or "mlp" (see
            :class:`RecurrentQNetwork`).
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
        individual_hidden: int | Sequence[int] | None = None,
        individual_trunk: str = "mlp",
        trunk: str = "gru",
    ) -> None:
        super().__init__()
        if individual_trunk not in INDIVIDUAL_TRUNKS:
            raise ValueError(
                f"RSPRecurrentQNetwork: individual_trunk must be one of "
                f"{INDIVIDUAL_TRUNKS}, got {individual_trunk!r}"
            )
        if gate and not gate_hidden:
            raise ValueError("RSPRecurrentQNetwork: gate_hidden must not be empty")
        if share_trunk and individual_hidden not in (None, hidden):
            raise ValueError(
                "RSPRecurrentQNetwork: share_trunk puts the individual heads on the "
                f"shared trunk (width {hidden}); individual_hidden="
                f"{individual_hidden} contradicts it"
            )
        widths = _individual_widths(individual_hidden, hidden, individual_trunk)
        self.obs_dim = obs_dim
        self.n_agents = n_agents
        self.shared = RecurrentQNetwork(
            obs_dim,
            n_actions,
            n_agents,
            hidden=hidden,
            agent_id_onehot=shared_agent_id,
            trunk=trunk,
        )
        first = [self.shared.input_layer]
        if share_trunk:
            self.individual_trunk = None
            ind_width = hidden
        else:
            if individual_trunk == "gru":
                self.individual_trunk = GRUTrunk(widths[0])
            else:
                self.individual_trunk = FeedForwardTrunk(widths)
            ind_width = self.individual_trunk.hidden
            first.append(nn.Linear(obs_dim, widths[0]))
        self.individual_heads = PerAgentMLP(
            ind_width, [], n_actions, n_agents=n_agents, out_gain=1.0
        )
        if gate:
            gate_mlp = MLP(
                obs_dim, list(gate_hidden), 1, activation="tanh", out_gain=0.01
            )
            first.append(gate_mlp[0])
            # The weight network after its (fused) first layer.
            self.gate_rest = nn.Sequential(*list(gate_mlp)[1:])
        else:
            self.gate_rest = None
        # One matmul for every first layer that reads the observation; the shared
        # network's own copy is dropped (its weights now live in the fusion).
        self.input_layer = SplitLinear.from_linears(first)
        self.shared.input_layer = None

    def initial_state(self) -> dict[str, torch.Tensor]:
        """``{"h": zeros [H]}`` plus ``{"h_ind": zeros [H_ind]}`` with its own trunk."""
        state = self.shared.initial_state()
        if isinstance(self.individual_trunk, GRUTrunk):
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
        parts = self.input_layer(obs)
        q_shared, y_shared, h_shared = self.shared.q_from_first_layer(
            parts[0], agent_index, state[H_SHARED]
        )
        next_state = {H_SHARED: h_shared}
        if self.individual_trunk is None:
            y_ind = y_shared
        elif not isinstance(self.individual_trunk, GRUTrunk):
            y_ind = self.individual_trunk(parts[1])
        else:
            y_ind, next_state[H_INDIVIDUAL] = self.individual_trunk(
                parts[1], state[H_INDIVIDUAL]
            )
        q_ind = self.individual_heads(
            y_ind.reshape(b * t, -1), agent_index.reshape(b * t)
        )
        g = None
        if self.gate_rest is not None:
            g = torch.sigmoid(self.gate_rest(parts[-1].reshape(b * t, -1))).squeeze(-1)
        q = mix_outputs(q_shared.reshape(b * t, -1), q_ind, g).view(b, t, -1)
        extra = {} if g is None else {"gate": g.view(b, t)}
        return q, next_state, extra
