"""``enable_rsp``: revise an existing multi-agent PPOConfig with RSP."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from ray.rllib.algorithms.ppo import PPOConfig
from ray.rllib.callbacks.callbacks import RLlibCallback
from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
from ray.rllib.core.rl_module.rl_module import RLModuleSpec
from ray.rllib.utils import force_list

from rsp_rllib import constants as C
from rsp_rllib.algorithms.rllib_private import user_connector_factories
from rsp_rllib.algorithms.rsp_options import RSPOptions, split_search_spaces
from rsp_rllib.algorithms.wiring import (
    EnvToModuleFactory,
    LearnerFactory,
    resolve_agent_ids,
)
from rsp_rllib.callbacks import RSPMetricsCallback
from rsp_rllib.rl_modules import RSPPolicyModule


def enable_rsp(
    config: PPOConfig,
    *,
    agent_ids: Sequence[Any] | None = None,
    critic_input: str = "obs",
    separate_optimizers: bool = False,
    **rsp_options: Any,
) -> PPOConfig:
    """Returns a copy of ``config`` whose shared policy is revised with RSP.

    ``config`` is a multi-agent ``PPOConfig`` (new API stack) whose agents all map to
    one policy. The copy differs from it only in what RSP needs: ``RSPPolicyModule``
    (same hidden widths and activation as the config's default module, its shared
    network fed the same observation, a critic on the agent's observation like
    RLlib's default, one Adam over all parameters like RLlib's PPO), the
    agent-index and preference-target connectors (chained before any connectors
    the config already had), ``RSPPPOTorchLearner`` (PPO loss + beta * L_pre) and
    ``RSPMetricsCallback`` (RSA, os, team return; after the config's own callbacks).
    Everything else (env, PPO hyper-parameters, runners) is kept.

    ``beta``, ``tau`` and ``gamma`` may be Tune search spaces
    (``beta=tune.grid_search([0.0, 0.01, 0.1])``): every grid value is checked now,
    and each trial's learner checks the value it draws.

    Args:
        config: The config to revise (not modified).
        agent_ids: Ordered agent ids; default: the env's ``possible_agents``.
        critic_input: "obs" (RLlib's default critic) or "state" (needs a Dict
            observation with a "state" key).
        separate_optimizers: Opt-in: MAPPO's separate Adam optimizers for actor and
            critic (gradient clipping per part) instead of PPO's one.
        **rsp_options: Fields of ``RSPOptions`` (beta, gate, tau, gamma, ...).
            ``shared_agent_id`` defaults to False here (the config's module does not
            see the agent ID either); pass True for pymarl2 / MAPPO's agent-ID
            one-hot on the shared network.

    Raises:
        ValueError: not multi-agent, more than one policy, bad RSP options, or
            agent ids that do not match the env.
    """
    if not isinstance(config, PPOConfig):
        raise TypeError(f"enable_rsp needs a PPOConfig, got {type(config).__name__}")
    options, spaces = split_search_spaces(
        RSPOptions(shared_agent_id=False), rsp_options
    )
    if not config.is_multi_agent:
        raise ValueError(
            "enable_rsp needs a multi-agent config (config.multi_agent(policies=..., "
            "policy_mapping_fn=...)) whose agents share one policy"
        )
    if len(config.policies) != 1:
        raise ValueError(
            "RSP revises one shared policy: the config must map every agent to a "
            f"single policy, got policies {sorted(config.policies)}"
        )
    (module_id,) = list(config.policies)
    env_ids = resolve_agent_ids(config)
    ids = list(agent_ids) if agent_ids is not None else env_ids
    if set(ids) != set(env_ids) or len(ids) != len(env_ids):
        raise ValueError(
            f"agent_ids {ids} (n_agents={len(ids)}) do not match the env's "
            f"possible_agents {env_ids} (n_agents={len(env_ids)})"
        )

    new = config.copy(copy_frozen=False)
    base_model = config.model_config
    model_config = {
        "n_agents": len(ids),
        "hidden": list(base_model.get("fcnet_hiddens") or [64, 64]),
        "activation": base_model.get("fcnet_activation") or "tanh",
        "critic_input": critic_input,
        **options.model_config(),
    }
    new.rl_module(
        rl_module_spec=MultiRLModuleSpec(
            rl_module_specs={
                module_id: RLModuleSpec(
                    module_class=RSPPolicyModule, model_config=model_config
                )
            }
        )
    )
    from rsp_rllib.algorithms.mappo.mappo_learner import RSPPPOTorchLearner

    user = user_connector_factories(config)
    new.env_runners(
        env_to_module_connector=EnvToModuleFactory(ids, user["env_to_module"])
    )
    new.learners(
        learner_class=RSPPPOTorchLearner,
        learner_connector=LearnerFactory(ids, options, user["learner"]),
        learner_config_dict={
            **(config.learner_config_dict or {}),
            C.RSP_LEARNER_CONFIG_KEY: {**options.to_dict(), **spaces},
            C.SEPARATE_OPTIMIZERS_KEY: bool(separate_optimizers),
        },
    )
    user = [
        c for c in force_list(config.callbacks_class) if c not in (None, RLlibCallback)
    ]
    if RSPMetricsCallback not in user:
        new.callbacks([*user, RSPMetricsCallback])
    return new
