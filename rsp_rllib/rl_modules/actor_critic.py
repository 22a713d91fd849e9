"""Actor-critic RLModules for agents that map to one module.

All modules here take the same inputs and produce the same outputs as RLlib's
``DefaultPPOTorchRLModule`` (``Columns.ACTION_DIST_INPUTS`` logits for a Discrete
action space, ``compute_values`` returning ``[B]``), so PPO's learner uses them
unchanged. They differ only in how the policy network is shared:

* ``SharedPolicyModule``: one network for every agent, optionally with the agent-ID
  one-hot appended to its input (pymarl2 / MAPPO's usual baseline).
* ``IndividualPolicyModule``: no sharing; one network per agent.
* ``RSPPolicyModule``: the revised shared policy of RSP,
  ``(1 - g(o)) * shared(o) + g(o) * individual_a(o)``.

Observations may be a plain Box (a user's own env) or a Dict with keys
``obs`` / ``state`` / ``action_mask`` (``rsp_rllib.envs.RSPMultiAgentEnv``). The
agent's index arrives as the batch column ``rsp_agent_index`` (added by
``rsp_rllib.connectors.AgentIndexConnector``), never in the observation.

``model_config`` keys (all optional except ``n_agents`` where the agent index is
used): ``n_agents``, ``hidden`` (default [64, 64]), ``activation`` ("tanh"),
``agent_id_onehot`` (bool), ``critic_input`` ("obs" or "state"), ``critic_hidden``,
``critic_trunk`` ("mlp"; "gru" = rMAPPO's recurrent critic, fc -> GRU -> linear,
its state ``h_critic`` carried by the env runner like the actor's; needs
``trunk="gru"``), and for RSP ``gate`` ("learned" | "none"), ``gate_hidden`` ([32]),
``share_trunk`` (bool), ``individual_hidden`` (None, an int for every layer, or
widths), ``individual_trunk`` (None: same kind as ``trunk``; "mlp": feed-forward
even beside a GRU trunk; "gru" only with ``trunk="gru"``).
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from typing import Any

import torch
from ray.rllib.core.columns import Columns
from ray.rllib.core.rl_module.apis.value_function_api import ValueFunctionAPI
from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig
from ray.rllib.core.rl_module.rl_module import RLModule
from ray.rllib.core.rl_module.torch import TorchRLModule
from ray.rllib.utils.annotations import override

from rsp_rllib import constants as C
from rsp_rllib.nn import (
    MLP,
    AgentEmbedding,
    PerAgentMLP,
    SplitLinear,
    mix_outputs,
)
from rsp_rllib.nn.layers import activation_class
from rsp_rllib.rl_modules.spaces import flat_dim, parse_agent_spaces

_DEFAULTS: dict[str, Any] = {
    "hidden": None,  # None: RLlib's ``fcnet_hiddens`` if given, else [64, 64].
    "activation": None,  # None: RLlib's ``fcnet_activation`` if given, else "tanh".
    "agent_id_onehot": False,
    "critic_input": "obs",
    "critic_hidden": None,  # None: same as "hidden".
    "gate": "learned",
    "gate_hidden": [32],
    "share_trunk": False,
    "individual_hidden": None,  # None: same as "hidden".
    "individual_trunk": None,  # None: same as "trunk".
    "trunk": "mlp",  # "mlp" or "gru" (fc -> GRU, a stateful module).
    "critic_trunk": "mlp",  # "mlp" or "gru" (rMAPPO's recurrent critic).
    "value_norm": False,  # MAPPO's ValueNorm: the critic predicts normalized values.
}
_RLLIB_MODEL_KEYS = {f.name for f in dataclasses.fields(DefaultModelConfig)}
_GATES = ("learned", "none")
_TRUNKS = ("mlp", "gru")
#: Keys of the recurrent state (``Columns.STATE_IN`` / ``STATE_OUT``).
H_SHARED, H_INDIVIDUAL, H_CRITIC = "h_shared", "h_individual", "h_critic"
_CRITIC_INPUTS = ("obs", "state")


_WARNED_GATE_WITHOUT_LOSS: set[str] = set()


def _warn_gate_without_loss(module: str) -> None:
    """Warns (once per module class and process) that a learned gate is being
    trained without RSP's preference loss."""
    if module in _WARNED_GATE_WITHOUT_LOSS:
        return
    _WARNED_GATE_WITHOUT_LOSS.add(module)
    warnings.warn(
        f"{module}: the train batch has no {C.PREF_TARGET!r} column, so the RSP gate "
        "is trained WITHOUT its preference loss (L_pre): the learner pipeline lacks "
        "rsp_rllib.connectors.PreferenceTargetConnector or the learner is not "
        "RSPPPOTorchLearner. Build the config with rsp_rllib.enable_rsp(config, ...) "
        "(module, connectors and learner together), or use MAPPOConfig().rsp(...).",
        RuntimeWarning,
        stacklevel=3,
    )


class MultiAgentActorCriticModule(TorchRLModule, ValueFunctionAPI):
    """Base class: observation parsing, action masking, agent index, critic.

    Subclasses implement ``_build_policy()`` and ``_policy_logits(obs, agent_index)``.
    """

    #: Whether the policy needs the ``rsp_agent_index`` column.
    needs_agent_index: bool = True

    @override(TorchRLModule)
    def setup(self) -> None:
        given = dict(self.model_config or {})
        unknown = set(given) - set(_DEFAULTS) - {"n_agents"} - _RLLIB_MODEL_KEYS
        if unknown:
            raise ValueError(
                f"{type(self).__name__}: unknown model_config keys {sorted(unknown)}; "
                f"expected keys of {sorted([*_DEFAULTS, 'n_agents'])} (or RLlib's "
                "DefaultModelConfig)"
            )
        cfg = {**_DEFAULTS, **{k: v for k, v in given.items() if k in _DEFAULTS}}
        cfg["n_agents"] = given.get("n_agents")
        # A drop-in for RLlib's default module: same widths unless told otherwise.
        if cfg["hidden"] is None:
            cfg["hidden"] = list(given.get("fcnet_hiddens") or [64, 64])
        if cfg["activation"] is None:
            cfg["activation"] = given.get("fcnet_activation") or "tanh"
        if cfg["critic_hidden"] is None:
            cfg["critic_hidden"] = list(cfg["hidden"])
        if cfg["trunk"] not in _TRUNKS:
            raise ValueError(f"trunk must be one of {_TRUNKS}, got {cfg['trunk']!r}")
        if cfg["trunk"] == "gru" and len(cfg["hidden"]) > 2:
            raise ValueError(
                "trunk='gru' takes hidden=[fc_width] or [fc_width, gru_width], got "
                f"{cfg['hidden']}"
            )
        self.recurrent = cfg["trunk"] == "gru"
        if cfg["critic_trunk"] not in _TRUNKS:
            raise ValueError(
                f"critic_trunk must be one of {_TRUNKS}, got {cfg['critic_trunk']!r}"
            )
        self.recurrent_critic = cfg["critic_trunk"] == "gru"
        if self.recurrent_critic and not self.recurrent:
            raise ValueError(
                "critic_trunk='gru' needs a recurrent module (trunk='gru'): the GRU "
                "critic trains on the actor's sequences; got trunk="
                f"{cfg['trunk']!r}"
            )
        if self.recurrent_critic and len(cfg["critic_hidden"] or cfg["hidden"]) > 2:
            raise ValueError(
                "critic_trunk='gru' takes critic_hidden=[fc_width] or [fc_width, "
                f"gru_width], got {cfg['critic_hidden']}"
            )
        self.cfg = cfg
        spaces = parse_agent_spaces(
            self.observation_space, self.action_space, type(self).__name__
        )
        self.n_actions = spaces.n_actions
        self._dict_obs = spaces.dict_obs
        self.obs_dim = spaces.obs_dim
        self._has_mask = spaces.has_mask
        state_space = spaces.state_space

        n_agents = cfg["n_agents"]
        if self.needs_agent_index or cfg["agent_id_onehot"]:
            if not isinstance(n_agents, int) or n_agents < 1:
                raise ValueError(
                    f"{type(self).__name__}: model_config['n_agents'] must be a "
                    f"positive int, got {n_agents!r}"
                )
        self.n_agents = n_agents

        if cfg["critic_input"] not in _CRITIC_INPUTS:
            raise ValueError(
                f"critic_input must be one of {_CRITIC_INPUTS}, got "
                f"{cfg['critic_input']!r}"
            )
        if cfg["critic_input"] == "state":
            if state_space is None:
                raise ValueError(
                    "critic_input='state' (a centralized critic) needs a global state: "
                    f"the observation space must be a Dict with key {C.STATE_KEY!r}, "
                    f"got {self.observation_space}. Wrap the env with "
                    "rsp_rllib.envs.RSPMultiAgentEnv (with_state=True) or use "
                    "critic_input='obs'."
                )
            critic_in = flat_dim(state_space, f"observation[{C.STATE_KEY!r}]")
        else:
            critic_in = self.obs_dim
        # Running (debiased) mean and mean of squares of the value targets, for
        # MAPPO's value normalisation (updated by the learner; see update_value_norm).
        self.register_buffer("vn_mean", torch.zeros(()))
        self.register_buffer("vn_mean_sq", torch.zeros(()))
        self.register_buffer("vn_debias", torch.zeros(()))
        if self.recurrent_critic:
            self.critic = _RecurrentCritic(
                critic_in, cfg["critic_hidden"], activation=cfg["activation"]
            )
        else:
            self.critic = MLP(
                critic_in, cfg["critic_hidden"], 1, activation=cfg["activation"]
            )
        self._build_policy()

    # -- subclasses -------------------------------------------------------------
    def _build_policy(self) -> None:
        raise NotImplementedError

    def _policy_logits(
        self,
        obs: torch.Tensor,
        agent_index: torch.Tensor | None,
        state: dict[str, torch.Tensor],
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor], dict[str, torch.Tensor]]:
        """Unmasked logits ``[B, A]`` (``[B, T, A]`` when recurrent), extra train
        outputs, and the recurrent state out (empty for MLP trunks)."""
        raise NotImplementedError

    # -- helpers ----------------------------------------------------------------
    def _obs(self, batch: dict[str, Any]) -> torch.Tensor:
        obs = batch[Columns.OBS]
        return obs[C.OBS_KEY] if self._dict_obs else obs

    def _agent_index(self, batch: dict[str, Any]) -> torch.Tensor | None:
        if not (self.needs_agent_index or self.cfg["agent_id_onehot"]):
            return None
        if C.AGENT_INDEX not in batch:
            raise KeyError(
                f"{type(self).__name__} needs the batch column {C.AGENT_INDEX!r}; add "
                "rsp_rllib.connectors.AgentIndexConnector to the env-to-module and "
                "learner pipelines (rsp_rllib.enable_rsp and MAPPOConfig do this)"
            )
        idx = batch[C.AGENT_INDEX].long()
        return idx

    def _logits(self, batch: dict[str, Any]) -> tuple[torch.Tensor, dict[str, Any]]:
        state = batch.get(Columns.STATE_IN, {}) if self.recurrent else {}
        logits, extra, state_out = self._policy_logits(
            self._obs(batch), self._agent_index(batch), state
        )
        if state_out:
            extra = {**extra, Columns.STATE_OUT: state_out}
        if self._has_mask:
            mask = batch[Columns.OBS][C.ACTION_MASK_KEY]
            logits = torch.where(
                mask > 0, logits, torch.full_like(logits, torch.finfo(logits.dtype).min)
            )
        return logits, extra

    # -- RLModule API -----------------------------------------------------------
    @override(RLModule)
    def get_initial_state(self) -> dict[str, torch.Tensor]:
        """Zero GRU states (one per recurrent trunk); empty for MLP trunks."""
        if not self.recurrent:
            return {}
        widths = dict(self._state_widths())
        if self.recurrent_critic:
            widths[H_CRITIC] = self.critic.out_dim
        return {k: torch.zeros(w) for k, w in widths.items()}

    def _state_widths(self) -> dict[str, int]:
        return {}

    @override(RLModule)
    def _forward(self, batch: dict[str, Any], **kwargs) -> dict[str, Any]:
        return self._act(batch, step_critic=False)

    @override(RLModule)
    def _forward_exploration(self, batch: dict[str, Any], **kwargs) -> dict[str, Any]:
        return self._act(batch, step_critic=True)

    def _act(self, batch: dict[str, Any], *, step_critic: bool) -> dict[str, Any]:
        logits, extra = self._logits(batch)
        out = {Columns.ACTION_DIST_INPUTS: logits}
        if Columns.STATE_OUT in extra:
            out[Columns.STATE_OUT] = extra[Columns.STATE_OUT]
        if self.recurrent_critic:
            # Training samples carry the critic's state, so that the learner's
            # sequences start from it (as rMAPPO's buffer stores rnn_states_critic);
            # inference (greedy play) passes it through unused.
            h = self._critic_state(batch)
            if step_critic:
                _, h = self.critic(self._critic_input(batch), h)
            out[Columns.STATE_OUT] = {**out[Columns.STATE_OUT], H_CRITIC: h}
        return out

    @override(RLModule)
    def _forward_train(self, batch: dict[str, Any], **kwargs) -> dict[str, Any]:
        logits, extra = self._logits(batch)
        if C.GATE in extra and C.PREF_TARGET not in batch:
            _warn_gate_without_loss(type(self).__name__)
        return {Columns.ACTION_DIST_INPUTS: logits, **extra}

    def value_norm_stats(self) -> tuple[torch.Tensor, torch.Tensor]:
        """(mean, std) of the value targets seen so far (0, 1 before any update)."""
        debias = self.vn_debias.clamp(min=1e-5)
        mean = self.vn_mean / debias
        var = (self.vn_mean_sq / debias - mean**2).clamp(min=1e-2)
        if self.vn_debias.item() == 0:
            return torch.zeros_like(mean), torch.ones_like(mean)
        return mean, var.sqrt()

    @torch.no_grad()
    def update_value_norm(self, targets: torch.Tensor, beta: float = 0.99999) -> None:
        """Folds a batch of value targets into the running statistics (MAPPO)."""
        self.vn_mean.mul_(beta).add_((1 - beta) * targets.mean())
        self.vn_mean_sq.mul_(beta).add_((1 - beta) * (targets**2).mean())
        self.vn_debias.mul_(beta).add_(1 - beta)

    @override(ValueFunctionAPI)
    def compute_values(
        self, batch: dict[str, Any], embeddings: Any | None = None
    ) -> torch.Tensor:
        """Values in reward units ``[B]`` (``[B, T]`` for GRU trunks); with
        ``value_norm`` the critic's output is de-normalized with the running stats."""
        return self.denormalize_values(self.critic_output(batch))

    def denormalize_values(self, v: torch.Tensor) -> torch.Tensor:
        """The critic's units -> reward units (identity without ``value_norm``)."""
        if not self.cfg["value_norm"]:
            return v
        mean, std = self.value_norm_stats()
        return v * std + mean

    def normalize_values(self, v: torch.Tensor) -> torch.Tensor:
        """Reward units -> the critic's units (identity without ``value_norm``)."""
        if not self.cfg["value_norm"]:
            return v
        mean, std = self.value_norm_stats()
        return (v - mean) / std

    def critic_output(self, batch: dict[str, Any]) -> torch.Tensor:
        """The critic's own output ``[B]`` / ``[B, T]``: normalized values with
        ``value_norm`` (what rMAPPO clips), reward units otherwise."""
        x = self._critic_input(batch)
        if self.recurrent_critic:
            return self.critic(x, self._critic_state(batch))[0]
        return self.critic(x).squeeze(-1)

    def _critic_input(self, batch: dict[str, Any]) -> torch.Tensor:
        if self.cfg["critic_input"] == "state":
            return batch[Columns.OBS][C.STATE_KEY]
        return self._obs(batch)

    def _critic_state(self, batch: dict[str, Any]) -> torch.Tensor:
        state = batch.get(Columns.STATE_IN) or {}
        if H_CRITIC not in state:
            raise KeyError(
                f"{type(self).__name__}: a recurrent critic needs "
                f"batch[{Columns.STATE_IN!r}][{H_CRITIC!r}] (the critic's GRU state "
                "at each sequence start), got keys "
                f"{sorted(state)}"
            )
        return state[H_CRITIC]


class SharedPolicyModule(MultiAgentActorCriticModule):
    """One policy network for every agent (optionally fed the agent-ID one-hot)."""

    #: Only with ``agent_id_onehot=True`` (the base class checks that option too).
    needs_agent_index = False

    def _build_policy(self) -> None:
        cfg = self.cfg
        self.pi = _SharedNet(
            self.obs_dim,
            cfg["hidden"],
            self.n_actions,
            n_agents=self.n_agents if cfg["agent_id_onehot"] else 0,
            activation=cfg["activation"],
            recurrent=self.recurrent,
        )

    def _state_widths(self) -> dict[str, int]:
        return {H_SHARED: self.pi.out_dim}

    def _policy_logits(self, obs, agent_index, state):
        (z,) = self.pi.input_layer(obs)
        h, h_out = self.pi.trunk(z, agent_index, state.get(H_SHARED))
        return self.pi.head(h), {}, ({} if h_out is None else {H_SHARED: h_out})


class IndividualPolicyModule(MultiAgentActorCriticModule):
    """No parameter sharing: one policy network per agent (batched in one call)."""

    def _build_policy(self) -> None:
        cfg = self.cfg
        if self.recurrent:
            raise ValueError(
                "trunk='gru' is not available for IndividualPolicyModule (no "
                "sharing); use trunk='mlp'"
            )
        self.pi = PerAgentMLP(
            self.obs_dim,
            cfg["hidden"],
            self.n_actions,
            n_agents=self.n_agents,
            activation=cfg["activation"],
            out_gain=0.01,
        )

    def _policy_logits(self, obs, agent_index, state):
        return self.pi(obs, agent_index), {}, {}


class RSPPolicyModule(MultiAgentActorCriticModule):
    """RSP's revised shared policy (Eq. 7 / Eq. 8 of the paper).

    ``logits_a(o) = (1 - g(o)) * shared(o) + g(o) * individual_a(o)``

    * shared: the ordinary shared policy (trunk + head), optionally fed the
      agent-ID one-hot like the base method;
    * individual: a trunk shared among the individual networks (or, with
      ``share_trunk=True``, the shared policy's own trunk) and one linear head per
      agent; head a only sees rows of agent a;
    * g: the weight network, an MLP on the agent's observation with a sigmoid
      output (``gate="learned"``), or no gate and a plain sum (``gate="none"``,
      the paper's Eq. 7 ablation).

    The first layers of the three observation readers run as one matmul
    (``SplitLinear``) and the agent-ID one-hot enters the shared network as an
    ``AgentEmbedding``: mathematically the same networks, fewer calls per step.

    The train forward pass also returns ``rsp_gate`` ([B]) for the preference loss.
    """

    def _build_policy(self) -> None:
        cfg = self.cfg
        if cfg["gate"] not in _GATES:
            raise ValueError(f"gate must be one of {_GATES}, got {cfg['gate']!r}")
        kind = cfg["individual_trunk"] or cfg["trunk"]
        if kind not in _TRUNKS:
            raise ValueError(
                f"individual_trunk must be one of {_TRUNKS} or None, got {kind!r}"
            )
        if kind == "gru" and not self.recurrent:
            raise ValueError(
                "individual_trunk='gru' needs a recurrent module (trunk='gru'); with "
                f"trunk={cfg['trunk']!r} use individual_trunk=None or 'mlp'"
            )
        self.individual_recurrent = kind == "gru"
        act = cfg["activation"]
        ind_hidden = cfg["individual_hidden"] or cfg["hidden"]
        if isinstance(ind_hidden, int):  # One width for every individual layer.
            ind_hidden = [ind_hidden] * len(cfg["hidden"])
        ind_hidden = list(ind_hidden)
        gate_hidden = list(cfg["gate_hidden"])
        self.shared = _SharedNet(
            self.obs_dim,
            cfg["hidden"],
            self.n_actions,
            n_agents=self.n_agents if cfg["agent_id_onehot"] else 0,
            activation=act,
            recurrent=self.recurrent,
        )
        # The first layers of every part that reads the observation (shared trunk,
        # individual trunk, gate) run as one matmul: see SplitLinear.
        first = [cfg["hidden"][0]]
        if not cfg["share_trunk"]:
            first.append(ind_hidden[0])
        if cfg["gate"] == "learned":
            first.append(gate_hidden[0])
        self.shared.input_layer = SplitLinear(self.obs_dim, first, gain=math.sqrt(2))
        self.act = self.shared.act
        if cfg["share_trunk"]:
            self.individual_rest = None
            ind_dim = self.shared.out_dim
        else:
            self.individual_rest = _rest(
                ind_hidden, act, recurrent=self.individual_recurrent
            )
            ind_dim = ind_hidden[-1]
        self.individual_heads = PerAgentMLP(
            ind_dim, [], self.n_actions, n_agents=self.n_agents, out_gain=0.01
        )
        if cfg["gate"] == "learned":
            # The weight network g(o): MLP(obs) -> sigmoid, first layer fused above.
            self.gate_rest = MLP(
                gate_hidden[0], gate_hidden[1:], 1, activation="tanh", out_gain=0.01
            )
        else:
            self.gate_rest = None

    def _state_widths(self) -> dict[str, int]:
        widths = {H_SHARED: self.shared.out_dim}
        if self.individual_rest is not None and self.individual_recurrent:
            widths[H_INDIVIDUAL] = self.individual_heads.net[0].weight.shape[1]
        return widths

    def mixture_parts(
        self,
        obs: torch.Tensor,
        agent_index: torch.Tensor,
        state: dict[str, torch.Tensor] | None = None,
    ) -> tuple[
        torch.Tensor, torch.Tensor, torch.Tensor | None, dict[str, torch.Tensor]
    ]:
        """Shared logits, individual logits (``[..., A]``), g (``[...]``) or None, and
        the recurrent state out (empty for MLP trunks)."""
        state = state or {}
        parts = self.shared.input_layer(obs)
        h_shared, hs_out = self.shared.trunk(parts[0], agent_index, state.get(H_SHARED))
        shared = self.shared.head(h_shared)
        state_out = {} if hs_out is None else {H_SHARED: hs_out}
        if self.individual_rest is None:
            h_ind = h_shared
        elif self.individual_recurrent:
            h_ind, hi_out = self.individual_rest(
                self.act(parts[1]), state[H_INDIVIDUAL]
            )
            state_out[H_INDIVIDUAL] = hi_out
        else:
            h_ind = self.individual_rest(self.act(parts[1]))
        individual = self.individual_heads(
            h_ind.reshape(-1, h_ind.shape[-1]), agent_index.reshape(-1)
        ).reshape(*h_ind.shape[:-1], -1)
        g = None
        if self.gate_rest is not None:
            g = torch.sigmoid(self.gate_rest(torch.tanh(parts[-1]))).squeeze(-1)
        return shared, individual, g, state_out

    def _policy_logits(self, obs, agent_index, state):
        shared, individual, g, state_out = self.mixture_parts(obs, agent_index, state)
        extra = {} if g is None else {C.GATE: g}
        return mix_outputs(shared, individual, g), extra, state_out


def _rest(hidden: list[int], activation: str, *, recurrent: bool = False):
    """The layers after the first of a trunk: an MLP (identity for one layer) or,
    for a recurrent trunk, a GRU from ``hidden[0]`` to ``hidden[-1]``."""
    if recurrent:
        return _GRU(hidden[0], hidden[-1])
    if len(hidden) == 1:
        return torch.nn.Identity()
    return MLP(hidden[0], hidden[1:], None, activation=activation)


class _GRU(torch.nn.Module):
    """``[B, T, in]`` and ``h0 [B, H]`` -> ``([B, T, H], h_T [B, H])``."""

    def __init__(self, in_dim: int, hidden: int) -> None:
        super().__init__()
        self.gru = torch.nn.GRU(in_dim, hidden, batch_first=True)

    def forward(self, x: torch.Tensor, h0: torch.Tensor):
        if x.dim() != 3 or h0 is None:
            raise ValueError(
                "a recurrent trunk needs obs [B, T, L] and a state_in [B, H]; got obs "
                f"{tuple(x.shape)} and state {None if h0 is None else tuple(h0.shape)}"
            )
        y, h = self.gru(x, h0.unsqueeze(0).contiguous())
        return y, h.squeeze(0)


class _RecurrentCritic(torch.nn.Module):
    """rMAPPO's critic: ``fc -> act -> GRU -> linear`` (one value per step).

    ``forward(x [B, T, in], h0 [B, H]) -> (values [B, T], h_T [B, H])``.
    """

    def __init__(self, in_dim: int, hidden: list[int], *, activation: str) -> None:
        super().__init__()
        self.fc = MLP(in_dim, [], hidden[0], out_gain=math.sqrt(2))
        self.act = activation_class(activation)()
        self.gru = _GRU(hidden[0], hidden[-1])
        self.out = MLP(hidden[-1], [], 1)
        self.out_dim = hidden[-1]

    def forward(self, x: torch.Tensor, h0: torch.Tensor):
        y, h = self.gru(self.act(self.fc(x)), h0)
        return self.out(y).squeeze(-1), h


class _SharedNet(torch.nn.Module):
    """A shared policy whose first layer is split out (for fusing).

    ``trunk(z, idx, h0)``: z is the first layer's pre-activation ``[..., h0]``; the
    agent-ID one-hot (if ``n_agents > 0``) enters as an ``AgentEmbedding``; the
    rest is an MLP, or a GRU when ``recurrent`` (then it also returns ``h_T``).
    """

    def __init__(
        self,
        obs_dim: int,
        hidden: list[int],
        n_actions: int,
        *,
        n_agents: int,
        activation: str,
        recurrent: bool = False,
    ) -> None:
        super().__init__()
        self.input_layer = SplitLinear(obs_dim, [hidden[0]], gain=math.sqrt(2))
        self.agent_embedding = AgentEmbedding(n_agents, hidden[0]) if n_agents else None
        self.act = activation_class(activation)()
        self.recurrent = recurrent
        self.rest = _rest(hidden, activation, recurrent=recurrent)
        self.head = MLP(hidden[-1], [], n_actions, out_gain=0.01)
        self.out_dim = hidden[-1]

    def trunk(
        self,
        z: torch.Tensor,
        agent_index: torch.Tensor | None,
        h0: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        if self.agent_embedding is not None:
            z = z + self.agent_embedding(agent_index)
        if self.recurrent:
            return self.rest(self.act(z), h0)
        return self.rest(self.act(z)), None
