"""Recurrent agent Q-network RLModules for QMIX-style learners, and the mixer module.

* :class:`SharedRecurrentQModule`: pymarl2's shared GRU Q-network (optionally fed
  the agent-ID one-hot).
* :class:`RSPRecurrentQModule`: RSP's revised shared Q-network, same inputs and
  outputs.
* :class:`MixerModule`: a learner-only module holding a
  :class:`~rsp_rllib.nn.mixers.Mixer` (QMIX's hypernetwork mixer, VDN's sum, ...).

The agent modules implement RLlib's ``TargetNetworkAPI`` (the learner creates and
syncs the target copy) and ``InferenceOnlyAPI`` (env runners never hold it).

Layouts:

* Inference / exploration (env runners): one row per (env, agent).
  ``Columns.OBS`` = ``{OBS_KEY: [B, L], ACTION_MASK_KEY: [B, A]}`` (a plain Box
  ``[B, L]`` works too; either may carry a time rank of 1, ``[B, 1, ...]``),
  ``rsp_agent_index`` ``[B]`` (``AgentIndexConnector``) and ``Columns.STATE_IN``
  ``{"h": [B, H], ...}`` (default: the initial state). Returns ``Columns.ACTIONS``
  ``[B]`` and ``Columns.STATE_OUT``. ``forward_inference`` is greedy over the
  available actions; ``forward_exploration(batch, t=env_steps)`` is epsilon-greedy
  with epsilon linear from ``epsilon_start`` to ``epsilon_finish`` over
  ``epsilon_anneal_steps`` env steps, random actions drawn among available ones.
* Train / target (learner): joint, one row per episode with all agents aligned,
  ``Columns.OBS`` = ``{OBS_KEY: [B, T, n, L], ACTION_MASK_KEY: [B, T, n, A]}``;
  the agents are folded into the batch (agent j of the n axis has index j), the
  GRU runs over T from the initial state. Returns ``q_values`` ``[B, T, n, A]``
  (unmasked) and, with a weight network, ``rsp_gate`` ``[B, T, n]``.

``model_config`` keys: ``n_agents`` (required), ``hidden`` (GRU width, 64),
``agent_trunk`` ("gru", pymarl's agent; or "mlp", feed-forward: EPyMARL's
``use_rnn: False``, its state passed through unchanged),
``agent_id_onehot`` (True), ``obs_last_action`` (False here; QMIXConfig's
default True: pymarl2's input of the agent's previous action, one-hot, zeros at
an episode's first step; inference then needs the ``rsp_last_action`` column,
-1 at an episode's start), ``epsilon_start`` (1.0), ``epsilon_finish`` (0.05),
``epsilon_anneal_steps`` (100_000), and for RSP ``gate`` ("learned" | "none"),
``gate_hidden`` ([32]), ``share_trunk`` (False), ``individual_hidden`` (None: the
GRU width), ``individual_trunk`` (None = "mlp": feed-forward, no state; or "gru").
RLlib's ``DefaultModelConfig``
keys are accepted and ignored.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import torch
from ray.rllib.core.columns import Columns
from ray.rllib.core.learner.utils import make_target_network
from ray.rllib.core.rl_module.apis import InferenceOnlyAPI, TargetNetworkAPI
from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig
from ray.rllib.core.rl_module.rl_module import RLModule
from ray.rllib.core.rl_module.torch import TorchRLModule
from ray.rllib.utils.annotations import override
from torch import nn

from rsp_rllib import constants as C
from rsp_rllib.nn.action_selection import epsilon_greedy, linear_epsilon
from rsp_rllib.nn.mixers import Mixer
from rsp_rllib.nn.recurrent import (
    AGENT_TRUNKS,
    RecurrentQNetwork,
    RSPRecurrentQNetwork,
)
from rsp_rllib.rl_modules.spaces import flat_dim, parse_agent_spaces

_DEFAULTS: dict[str, Any] = {
    "hidden": 64,
    "agent_trunk": "gru",
    "agent_id_onehot": True,
    "obs_last_action": False,
    "epsilon_start": 1.0,
    "epsilon_finish": 0.05,
    "epsilon_anneal_steps": 100_000,
    "gate": "learned",
    "gate_hidden": [32],
    "share_trunk": False,
    "individual_hidden": None,  # None: same as "hidden".
    "individual_trunk": None,  # None: "mlp" (see RSPRecurrentQNetwork).
}
_RLLIB_MODEL_KEYS = {f.name for f in dataclasses.fields(DefaultModelConfig)}
_GATES = ("learned", "none")


class RecurrentQModule(TorchRLModule, TargetNetworkAPI, InferenceOnlyAPI):
    """Base class: spaces, layouts, action selection, target network.

    Subclasses implement ``_build_net() -> nn.Module`` returning a network with the
    interface of :class:`~rsp_rllib.nn.recurrent.RecurrentQNetwork`.
    """

    def _needs_agent_index(self) -> bool:
        """Whether the network reads ``rsp_agent_index`` (else it may be absent)."""
        return bool(self.cfg["agent_id_onehot"])

    @override(TorchRLModule)
    def setup(self) -> None:
        given = dict(self.model_config or {})
        unknown = set(given) - set(_DEFAULTS) - {"n_agents"} - _RLLIB_MODEL_KEYS
        if unknown:
            raise ValueError(
                f"{type(self).__name__}: unknown model_config keys {sorted(unknown)}; "
                f"expected keys of {sorted([*_DEFAULTS, 'n_agents'])}"
            )
        cfg = {**_DEFAULTS, **{k: v for k, v in given.items() if k in _DEFAULTS}}
        n_agents = given.get("n_agents")
        if not (isinstance(n_agents, int) and n_agents >= 1):
            raise ValueError(
                f"{type(self).__name__}: model_config['n_agents'] must be a positive "
                f"int, got {n_agents!r}"
            )
        if not (isinstance(cfg["hidden"], int) and cfg["hidden"] >= 1):
            raise ValueError(f"hidden must be an int >= 1, got {cfg['hidden']!r}")
        if cfg["agent_trunk"] not in AGENT_TRUNKS:
            raise ValueError(
                f"{type(self).__name__}: agent_trunk must be one of {AGENT_TRUNKS}, "
                f"got {cfg['agent_trunk']!r}"
            )
        self.cfg = cfg
        self.n_agents = n_agents
        spaces = parse_agent_spaces(
            self.observation_space, self.action_space, type(self).__name__
        )
        self.n_actions = spaces.n_actions
        self._dict_obs = spaces.dict_obs
        self.obs_dim = spaces.obs_dim
        self._has_mask = spaces.has_mask
        if not isinstance(cfg["obs_last_action"], bool):
            raise ValueError(
                f"obs_last_action must be True or False, got {cfg['obs_last_action']!r}"
            )
        #: The agent network's input width: the observation (+ last action one-hot).
        self.in_dim = self.obs_dim + (self.n_actions if cfg["obs_last_action"] else 0)
        self.net = self._build_net()
        self._initial = dict(self.net.initial_state())

    def _build_net(self) -> nn.Module:
        raise NotImplementedError

    # -- epsilon ------------------------------------------------------------------
    def epsilon_at(self, t: float) -> float:
        """Exploration rate after ``t`` env steps."""
        cfg = self.cfg
        return linear_epsilon(
            t, cfg["epsilon_start"], cfg["epsilon_finish"], cfg["epsilon_anneal_steps"]
        )

    # -- RLlib APIs -----------------------------------------------------------------
    @override(RLModule)
    def get_initial_state(self) -> dict[str, torch.Tensor]:
        return {k: v.clone() for k, v in self._initial.items()}

    @override(TargetNetworkAPI)
    def make_target_networks(self) -> None:
        self._target_net = make_target_network(self.net)

    @override(TargetNetworkAPI)
    def get_target_network_pairs(self) -> list[tuple[nn.Module, nn.Module]]:
        return [(self.net, self._target_net)]

    @override(InferenceOnlyAPI)
    def get_non_inference_attributes(self) -> list[str]:
        return ["_target_net"]

    # -- inputs ---------------------------------------------------------------------
    def _split_obs(self, batch: dict[str, Any]) -> tuple[torch.Tensor, Any]:
        obs = batch[Columns.OBS]
        if self._dict_obs:
            return obs[C.OBS_KEY], obs.get(C.ACTION_MASK_KEY)
        return obs, None

    def _rows_forward(
        self, batch: dict[str, Any]
    ) -> tuple[torch.Tensor, torch.Tensor | None, dict[str, torch.Tensor], bool]:
        """Inference layout: one GRU step. Returns q [B, A], mask, state out."""
        x, mask = self._split_obs(batch)
        time_ranked = x.dim() == 3
        if time_ranked:
            if x.shape[1] != 1:
                raise ValueError(
                    f"{type(self).__name__}: inference expects one timestep per row, "
                    f"got obs {tuple(x.shape)}"
                )
            x = x[:, 0]
            mask = None if mask is None else mask[:, 0]
        b = x.shape[0]
        if C.AGENT_INDEX in batch:
            idx = batch[C.AGENT_INDEX].reshape(b).long()
        elif self._needs_agent_index():
            raise KeyError(
                f"{type(self).__name__} needs the batch column {C.AGENT_INDEX!r}; add "
                "rsp_rllib.connectors.AgentIndexConnector to the env-to-module "
                "pipeline (QMIXConfig does this)"
            )
        else:
            idx = torch.zeros(b, dtype=torch.long, device=x.device)
        if self.cfg["obs_last_action"]:
            if C.LAST_ACTION not in batch:
                raise KeyError(
                    f"{type(self).__name__} was built with obs_last_action=True and "
                    f"needs the batch column {C.LAST_ACTION!r} (each row's previous "
                    "action, -1 at an episode's first step; QMIXEnvRunner adds it)"
                )
            last = batch[C.LAST_ACTION].reshape(b).long()
            x = torch.cat([x, _action_one_hot(last, self.n_actions)], dim=-1)
        state_in = batch.get(Columns.STATE_IN)
        if state_in is None:
            state_in = {
                k: v.to(x.device).expand(b, -1) for k, v in self._initial.items()
            }
        q, state_out, _ = self.net(x.unsqueeze(1), idx.unsqueeze(1), state_in)
        return q[:, 0], mask, state_out, time_ranked

    def _select(self, batch: dict[str, Any], epsilon: float) -> dict[str, Any]:
        q, mask, state_out, time_ranked = self._rows_forward(batch)
        actions = epsilon_greedy(q, mask, epsilon)
        if time_ranked:
            actions = actions.unsqueeze(1)
        return {Columns.ACTIONS: actions, Columns.STATE_OUT: state_out}

    def _joint_inputs(self, batch: dict[str, Any]) -> _JointInputs:
        """The agent network's inputs of a joint train batch (:class:`_JointInputs`)."""
        x, _ = self._split_obs(batch)
        if x.dim() != 4 or x.shape[2] != self.n_agents:
            raise ValueError(
                f"{type(self).__name__}: the train batch must be joint, obs "
                f"[B, T, n_agents={self.n_agents}, {self.obs_dim}], got "
                f"{tuple(x.shape)}"
            )
        b, t, n, _ = x.shape
        prev = None
        if self.cfg["obs_last_action"]:
            # pymarl2's _build_inputs: step s sees the one-hot of action s-1 (zeros
            # at s = 0); the final observation (s = T) sees the last action taken.
            acts = batch[Columns.ACTIONS].long()  # [B, T_a, n]
            prev = torch.full((b, t, n), -1, dtype=torch.long, device=x.device)
            k = min(t - 1, acts.shape[1])
            prev[:, 1 : k + 1] = acts[:, :k]
        return _JointInputs(
            x, prev, batch.get(Columns.LOSS_MASK), self._initial, self.n_actions
        )

    def _joint_forward(
        self, net: nn.Module, batch: dict[str, Any], *, reuse: bool = False
    ) -> dict[str, Any]:
        """Train layout: ``[B, T, n, ...]`` -> q ``[B, T, n, A]`` (+ gate).

        The inputs are built once per batch for the online and the target pass: a
        call keeps them, and a ``reuse`` call on the same batch (the same tensors)
        takes them instead of building them again, then lets them go.
        """
        key = _batch_key(batch)
        kept = self.__dict__.pop("_kept_joint_inputs", None)
        if reuse and kept is not None and _same_batch(kept[0], key):
            inputs = kept[1]
        else:
            inputs = self._joint_inputs(batch)
            if not reuse:
                self.__dict__["_kept_joint_inputs"] = (key, inputs)
        q, gate = inputs.run(net)
        out = {C.Q_VALUES: q.permute(0, 2, 1, 3)}
        if gate is not None:
            out[C.GATE] = gate.permute(0, 2, 1)
        return out

    # -- forward passes ----------------------------------------------------------------
    @override(RLModule)
    def _forward_inference(self, batch: dict[str, Any], **kwargs) -> dict[str, Any]:
        return self._select(batch, 0.0)

    @override(RLModule)
    def _forward_exploration(
        self, batch: dict[str, Any], t: int = 0, **kwargs
    ) -> dict[str, Any]:
        return self._select(batch, self.epsilon_at(t))

    @override(RLModule)
    def _forward(self, batch: dict[str, Any], **kwargs) -> dict[str, Any]:
        return self._select(batch, 0.0)

    @override(RLModule)
    def _forward_train(self, batch: dict[str, Any], **kwargs) -> dict[str, Any]:
        return self._joint_forward(self.net, batch)

    @override(TargetNetworkAPI)
    def forward_target(self, batch: dict[str, Any]) -> dict[str, Any]:
        """Target network on the joint train layout: ``q_values`` ``[B, T, n, A]``
        (with the inputs of the last ``forward_train`` when it had this batch)."""
        return self._joint_forward(self._target_net, batch, reuse=True)


#: Length groups of a train batch's episodes (see :class:`_JointInputs`). More
#: groups skip more padding but make smaller GRU calls; of 4 to 16, 8 did best over
#: QMIX(-RSP)'s smacv2_10_units and 5_units updates together (12 was a little
#: faster on 10 units only; results/testbeds/fast_path.md).
LENGTH_BUCKETS = 8


def _action_one_hot(actions: torch.Tensor, n_actions: int) -> torch.Tensor:
    """One-hot of ``actions`` (any shape) over ``n_actions``; -1 -> zeros."""
    hot = nn.functional.one_hot(actions.clamp(min=0), n_actions)
    return hot.to(torch.float32) * (actions >= 0).unsqueeze(-1)


def _batch_key(batch: dict[str, Any]) -> tuple[Any, ...]:
    """The tensors of a joint train batch that its inputs are built from (kept
    with the inputs, so that no other tensor can take their ids meanwhile)."""
    obs = batch[Columns.OBS]
    obs = obs.get(C.OBS_KEY) if isinstance(obs, dict) else obs
    return (obs, batch.get(Columns.ACTIONS), batch.get(Columns.LOSS_MASK))


def _same_batch(a: tuple[Any, ...], b: tuple[Any, ...]) -> bool:
    return all(x is y for x, y in zip(a, b, strict=True))


def merge_equal_lengths(
    groups: list[tuple[torch.Tensor, int]], b: int, t: int
) -> list[tuple[torch.Tensor | None, int]]:
    """Length groups (episode indices sorted by length, each group's longest
    length) with neighbours of the same length merged into one: one GRU call
    over their rows together costs less than one per group (its backward most).
    All ``b`` episodes in one group as long as the batch (``t``, no padding, as on
    MPE, whose episodes all last 25 steps) becomes ``(None, t)``: the whole batch,
    no gather."""
    merged: list[tuple[torch.Tensor, int]] = []
    for episodes, t_g in groups:
        if merged and merged[-1][1] == t_g:
            merged[-1] = (torch.cat([merged[-1][0], episodes]), t_g)
        else:
            merged.append((episodes, t_g))
    if len(merged) == 1 and merged[0][1] == t and merged[0][0].numel() == b:
        return [(None, t)]
    return merged


def _episodes(t: torch.Tensor, episodes: torch.Tensor | None) -> torch.Tensor:
    """Rows ``episodes`` of ``t`` (dim 0), or ``t`` itself for None."""
    return t if episodes is None else torch.index_select(t, 0, episodes)


class _JointInputs:
    """The agent network's inputs of one joint train batch, without the padding.

    A batch pads every episode to the longest one's ``T + 1`` observations; on
    SMAX most episodes are far shorter than the 100-step limit that some reach, so
    the GRU would spend most of its time on padding. With a ``LOSS_MASK`` (and at
    least ``2 * LENGTH_BUCKETS`` episodes) the episodes are sorted by length and
    split into :data:`LENGTH_BUCKETS` groups (neighbours of the same longest length
    merged: :func:`merge_equal_lengths`), and each group runs only up to its own
    longest episode. Every valid step gets the Q-values (and gate) of the padded
    forward pass (the GRU at step s reads steps <= s only; up to float rounding of
    the smaller matrix products). Padding beyond a group's longest episode gets
    zeros instead of values computed from zero inputs; every use of padded steps is
    masked.

    Each group's rows (one per (episode, agent), episode-major, the last action's
    one-hot appended) are gathered in one copy; :meth:`run` runs a network over
    them, so the online and the target network share them.

    Args:
        x: Observations ``[B, T + 1, n, L]``.
        prev: The previous action of each step ``[B, T + 1, n]`` (-1: none), or
            None (no last-action input).
        mask: ``[B, T]`` valid steps, or None (one group, padding included).
        initial: The network's initial state (one row per key).
        n_actions: Actions A (the one-hot width).
    """

    def __init__(
        self,
        x: torch.Tensor,
        prev: torch.Tensor | None,
        mask: torch.Tensor | None,
        initial: dict[str, torch.Tensor],
        n_actions: int,
    ) -> None:
        b, t, n, obs_dim = x.shape
        self.shape = (b, n, t)
        if mask is None or b < 2 * LENGTH_BUCKETS:
            groups = [(None, t)]
        else:
            lengths = (mask.sum(1).long() + 1).clamp(max=t)  # Valid observations.
            order = torch.argsort(lengths)
            groups = merge_equal_lengths(
                [
                    (g, int(lengths[g].max()))
                    for g in torch.tensor_split(order, LENGTH_BUCKETS)
                    if g.numel() > 0
                ],
                b,
                t,
            )
        in_dim = obs_dim + (0 if prev is None else n_actions)
        agent_major = x.permute(0, 2, 1, 3)  # [B, n, T + 1, L], a view
        self.groups = []
        for episodes, t_g in groups:
            g = b if episodes is None else int(episodes.numel())
            # [G, n, t_g, L]: contiguous after index_select (one copy), a view of
            # all episodes otherwise (copied once by the reshape below).
            obs = _episodes(agent_major[:, :, :t_g], episodes)
            if prev is None:
                rows = obs
            else:
                rows = x.new_empty(g, n, t_g, in_dim)
                rows[..., :obs_dim] = obs
                last = _episodes(prev.permute(0, 2, 1)[:, :, :t_g], episodes)
                rows[..., obs_dim:] = _action_one_hot(last, n_actions)
            idx = torch.arange(n, device=x.device).repeat(g).unsqueeze(1)
            state0 = {k: v.to(x.device).expand(g * n, -1) for k, v in initial.items()}
            self.groups.append(
                (
                    episodes,
                    rows.reshape(g * n, t_g, in_dim),
                    idx.expand(g * n, t_g).contiguous(),
                    state0,
                )
            )

    def run(self, net: nn.Module) -> tuple[torch.Tensor, torch.Tensor | None]:
        """``net`` over the rows: Q ``[B, n, T + 1, A]`` and the gate
        ``[B, n, T + 1]`` (or None), zeros past each group's longest episode."""
        b, n, t = self.shape
        if len(self.groups) == 1 and self.groups[0][0] is None:
            _, rows, idx, state0 = self.groups[0]
            q, _, extra = net(rows, idx, state0)
            gate = extra.get("gate")
            return q.view(b, n, t, -1), None if gate is None else gate.view(b, n, t)
        q_out = gate_out = None
        for episodes, rows, idx, state0 in self.groups:
            g, t_g = int(episodes.numel()), rows.shape[1]
            q_g, _, extra = net(rows, idx, state0)
            if q_out is None:
                q_out = q_g.new_zeros(b, n, t, q_g.shape[-1])
                if "gate" in extra:
                    gate_out = q_g.new_zeros(b, n, t)
            q_out[episodes, :, :t_g] = q_g.view(g, n, t_g, -1)
            if gate_out is not None:
                gate_out[episodes, :, :t_g] = extra["gate"].view(g, n, t_g)
        return q_out, gate_out


class SharedRecurrentQModule(RecurrentQModule):
    """pymarl2's shared GRU agent network (+ agent-ID one-hot when configured)."""

    def _build_net(self) -> nn.Module:
        return RecurrentQNetwork(
            self.in_dim,
            self.n_actions,
            self.n_agents,
            hidden=self.cfg["hidden"],
            agent_id_onehot=self.cfg["agent_id_onehot"],
            trunk=self.cfg["agent_trunk"],
        )


class RSPRecurrentQModule(RecurrentQModule):
    """RSP's revised shared Q-network: ``(1 - g) * Q_S + g * Q_I,a``.

    ``agent_id_onehot`` feeds the ID to the shared part only; the individual heads
    always need ``rsp_agent_index``.
    """

    def _needs_agent_index(self) -> bool:
        return True

    def _build_net(self) -> nn.Module:
        cfg = self.cfg
        if cfg["gate"] not in _GATES:
            raise ValueError(f"gate must be one of {_GATES}, got {cfg['gate']!r}")
        return RSPRecurrentQNetwork(
            self.in_dim,
            self.n_actions,
            self.n_agents,
            hidden=cfg["hidden"],
            shared_agent_id=cfg["agent_id_onehot"],
            share_trunk=cfg["share_trunk"],
            gate=cfg["gate"] == "learned",
            gate_hidden=cfg["gate_hidden"],
            individual_hidden=cfg["individual_hidden"],
            individual_trunk=cfg["individual_trunk"] or "mlp",
            trunk=cfg["agent_trunk"],
        )


class MixerModule(TorchRLModule, TargetNetworkAPI, InferenceOnlyAPI):
    """Learner-only module around a :class:`~rsp_rllib.nn.mixers.Mixer`.

    ``observation_space`` is the global-state Box (shape ``[S]``; ``[0]`` when the
    mixer reads no state). ``model_config``: ``mixer_class`` (a ``Mixer``
    subclass), ``n_agents``, ``mixer_config`` (keyword arguments of the class).

    ``forward_train({"agent_qs": [..., n], "state": [..., S]})`` returns
    ``{"q_tot": [...]}``; ``forward_target`` does the same with the target copy.
    """

    @override(TorchRLModule)
    def setup(self) -> None:
        cfg = dict(self.model_config or {})
        mixer_class = cfg.get("mixer_class")
        if not (isinstance(mixer_class, type) and issubclass(mixer_class, Mixer)):
            raise ValueError(
                f"MixerModule: model_config['mixer_class'] must be a subclass of "
                f"rsp_rllib.nn.mixers.Mixer, got {mixer_class!r}"
            )
        space = self.observation_space
        state_dim = flat_dim(space, "MixerModule's observation space (the state)")
        self.mixer: Mixer = mixer_class(
            int(cfg["n_agents"]), state_dim, **dict(cfg.get("mixer_config") or {})
        )

    def _mix(self, mixer: Mixer, batch: dict[str, Any]) -> dict[str, Any]:
        state = batch.get(C.STATE_KEY) if self.mixer.requires_state else None
        return {C.Q_TOT: mixer(batch[C.AGENT_QS], state)}

    @override(RLModule)
    def _forward(self, batch: dict[str, Any], **kwargs) -> dict[str, Any]:
        return self._mix(self.mixer, batch)

    @override(TargetNetworkAPI)
    def make_target_networks(self) -> None:
        self._target_mixer = make_target_network(self.mixer)

    @override(TargetNetworkAPI)
    def get_target_network_pairs(self) -> list[tuple[nn.Module, nn.Module]]:
        return [(self.mixer, self._target_mixer)]

    @override(TargetNetworkAPI)
    def forward_target(self, batch: dict[str, Any]) -> dict[str, Any]:
        return self._mix(self._target_mixer, batch)

    @override(InferenceOnlyAPI)
    def get_non_inference_attributes(self) -> list[str]:
        return ["_target_mixer"]
