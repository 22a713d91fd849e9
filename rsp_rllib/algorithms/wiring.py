"""Connector factories and env introspection shared by MAPPOConfig and enable_rsp.

Factories are small picklable classes (configs travel to remote env runners and
learners), each chaining an optional user-supplied factory after our pieces.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from ray.rllib.env.env_context import EnvContext

from rsp_rllib.algorithms.rsp_options import RSPOptions
from rsp_rllib.connectors import (
    ActiveMaskConnector,
    AgentIndexConnector,
    PreferenceTargetConnector,
)


def prepend_pieces(pipeline: Any, pieces: Sequence[Any]) -> Any:
    """Puts ``pieces`` (in order) at the front of a built connector pipeline
    (``ConnectorPipelineV2.prepend``); returns the pipeline."""
    for piece in reversed(list(pieces)):
        pipeline.prepend(piece)
    return pipeline


def _as_list(pieces: Any) -> list:
    if pieces is None:
        return []
    return list(pieces) if isinstance(pieces, (list, tuple)) else [pieces]


class EnvToModuleFactory:
    """``env_to_module_connector`` callable: agent index, then the user's pieces."""

    def __init__(self, agent_ids: Sequence[Any], user: Callable | None = None) -> None:
        self.agent_ids = list(agent_ids)
        self.user = user

    def __call__(self, env=None, spaces=None, device=None) -> list:
        pieces = [AgentIndexConnector(agent_ids=self.agent_ids)]
        if self.user is not None:
            pieces += _as_list(self.user(env, spaces, device))
        return pieces


class LearnerFactory:
    """``learner_connector`` callable: agent index (+ preference target), user's."""

    def __init__(
        self,
        agent_ids: Sequence[Any],
        rsp: RSPOptions | None,
        user: Callable | None = None,
        *,
        active_mask: bool = False,
    ) -> None:
        self.agent_ids = list(agent_ids)
        self.rsp = rsp
        self.user = user
        self.active_mask = active_mask

    def __call__(self, input_observation_space=None, input_action_space=None) -> list:
        pieces = [
            AgentIndexConnector(agent_ids=self.agent_ids, as_learner_connector=True)
        ]
        if self.active_mask:
            pieces.append(ActiveMaskConnector())
        if self.rsp is not None and self.rsp.gate == "learned":
            # RSPPPOTorchLearner.build() then gives it the core of the learner's
            # own (per trial resolved, where Tune searched them) RSP options.
            pieces.append(
                PreferenceTargetConnector(
                    tau=self.rsp.tau,
                    gamma=self.rsp.gamma,
                    tau_window=self.rsp.tau_window,
                )
            )
        if self.user is not None:
            pieces += _as_list(self.user(input_observation_space, input_action_space))
        return pieces


def make_env_from_config(config: Any) -> Any:
    """Builds one env the way RLlib would (class, callable or registered name)."""
    env = config.env
    ctx = EnvContext(config.env_config or {}, worker_index=0, num_workers=0)
    if isinstance(env, str):
        from rsp_rllib.algorithms.rllib_private import registered_env_creator

        creator = registered_env_creator(env)
        if creator is not None:
            return creator(ctx)
        raise ValueError(
            f"cannot build env {env!r} to read its agents: it is not registered with "
            "ray.tune.register_env; register it, or pass agent_ids=[...] explicitly"
        )
    if callable(env):
        return env(ctx)
    raise ValueError(
        f"config.env must be an env class, a creator or a registered name, got {env!r}"
    )


def resolve_agent_ids(config: Any) -> list[Any]:
    """The env's ``possible_agents``, in order."""
    env = make_env_from_config(config)
    try:
        agents = list(getattr(env, "possible_agents", None) or [])
    finally:
        close = getattr(env, "close", None)
        if close is not None:
            close()
    if not agents:
        raise ValueError(
            f"env {config.env!r} exposes no possible_agents; pass agent_ids=[...]"
        )
    return agents
