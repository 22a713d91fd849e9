"""Adds each row's agent index as the batch column ``rsp_agent_index``."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from ray.rllib.connectors.connector_v2 import ConnectorV2
from ray.rllib.utils.annotations import override

from rsp_rllib import constants as C


class AgentIndexConnector(ConnectorV2):
    """Env-to-module or learner piece that writes the agent's position in ``agent_ids``.

    The index reaches the module as a batch column, so the environment's observation
    space stays untouched. As a learner piece it adds one index per timestep of each
    single-agent episode. It iterates the episodes exactly the way RLlib's own
    ``AddObservationsFromEpisodesToBatch`` does, so its rows line up with the
    observation rows (RLlib orders rows by ``MultiAgentEpisode.agent_ids``, a set).

    Args:
        agent_ids: The ordered list of all agent ids (``env.possible_agents``).
        as_learner_connector: True in a learner pipeline.
    """

    def __init__(
        self,
        input_observation_space=None,
        input_action_space=None,
        *,
        agent_ids: Sequence[Any],
        as_learner_connector: bool = False,
        **kwargs,
    ) -> None:
        super().__init__(input_observation_space, input_action_space, **kwargs)
        if len(agent_ids) == 0 or len(set(agent_ids)) != len(agent_ids):
            raise ValueError(
                f"agent_ids must be non-empty and unique, got {agent_ids!r}"
            )
        self.agent_ids = list(agent_ids)
        self._index = {aid: i for i, aid in enumerate(self.agent_ids)}
        self._as_learner_connector = as_learner_connector

    def index_of(self, agent_id: Any) -> int:
        """The agent's index; a ValueError for an agent not in ``agent_ids``."""
        try:
            return self._index[agent_id]
        except KeyError:
            raise ValueError(
                f"agent {agent_id!r} is not in the configured agent_ids "
                f"{self.agent_ids} (n_agents={len(self.agent_ids)}): the env's agents "
                "and the module's agent count do not match"
            ) from None

    @override(ConnectorV2)
    def __call__(
        self, *, rl_module, batch, episodes, explore=None, shared_data=None, **kwargs
    ) -> Any:
        if C.AGENT_INDEX in batch:
            return batch
        for sa_episode in self.single_agent_episode_iterator(
            episodes, agents_that_stepped_only=not self._as_learner_connector
        ):
            idx = self.index_of(sa_episode.agent_id)
            if self._as_learner_connector:
                n = len(sa_episode)
                self.add_n_batch_items(
                    batch, C.AGENT_INDEX, np.full(n, idx, np.int64), n, sa_episode
                )
            else:
                self.add_batch_item(batch, C.AGENT_INDEX, np.int64(idx), sa_episode)
        return batch
