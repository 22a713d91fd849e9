"""What an agent module reads from its spaces (shared by the PPO and Q modules).

Observation spaces are a flat ``Box`` (the observation alone) or the ``Dict`` that
:class:`~rsp_rllib.envs.RSPMultiAgentEnv` produces: ``{obs, action_mask?, state?}``.
Action spaces must be ``Discrete``.
"""

from __future__ import annotations

import dataclasses

import gymnasium as gym

from rsp_rllib import constants as C


def flat_dim(space: gym.Space, what: str) -> int:
    """Width of a 1-D Box; ValueError naming ``what`` for anything else."""
    if not isinstance(space, gym.spaces.Box) or len(space.shape) != 1:
        raise ValueError(f"{what} must be a 1-D Box, got {space}")
    return int(space.shape[0])


@dataclasses.dataclass(frozen=True)
class AgentSpaces:
    """Attributes:
    n_actions: Discrete actions A.
    dict_obs: The observation is the Dict layout.
    obs_dim: Width of the agent's own observation L.
    has_mask: The observation carries an ``action_mask``.
    state_space: The global-state Box, or None.
    """

    n_actions: int
    dict_obs: bool
    obs_dim: int
    has_mask: bool
    state_space: gym.Space | None


def parse_agent_spaces(
    observation_space: gym.Space, action_space: gym.Space, owner: str
) -> AgentSpaces:
    """Validates the spaces of an agent module (``owner`` names it in errors)."""
    if not isinstance(action_space, gym.spaces.Discrete):
        raise ValueError(
            f"{owner} supports Discrete action spaces only, got {action_space}"
        )
    if isinstance(observation_space, gym.spaces.Dict):
        if C.OBS_KEY not in observation_space.spaces:
            raise ValueError(
                f"Dict observation space needs key {C.OBS_KEY!r}, got keys "
                f"{list(observation_space.spaces)}"
            )
        return AgentSpaces(
            n_actions=int(action_space.n),
            dict_obs=True,
            obs_dim=flat_dim(
                observation_space[C.OBS_KEY], f"observation[{C.OBS_KEY!r}]"
            ),
            has_mask=C.ACTION_MASK_KEY in observation_space.spaces,
            state_space=observation_space.spaces.get(C.STATE_KEY),
        )
    return AgentSpaces(
        n_actions=int(action_space.n),
        dict_obs=False,
        obs_dim=flat_dim(observation_space, "observation space"),
        has_mask=False,
        state_space=None,
    )
