"""Adds whether each row's agent was alive as the batch column ``rsp_active``."""

from __future__ import annotations

from typing import Any

import numpy as np
from ray.rllib.connectors.connector_v2 import ConnectorV2
from ray.rllib.utils.annotations import override

from rsp_rllib import constants as C


class ActiveMaskConnector(ConnectorV2):
    """Learner piece for MAPPO's death masking (rMAPPO's ``active_masks``).

    Writes one bool per timestep of each single-agent episode: the agent's
    ``INFO_ALIVE_KEY`` info at the observation of that step (SMAX: alive when it
    observed; True where the task reports none, e.g. GRF or MPE, where no agent
    dies). The learner then leaves a dead agent's steps out of the policy, value and
    entropy terms, and the advantages are standardized over the active steps only
    (``MAPPOAdvantages``). The rows line up with the observation rows the same way
    ``AgentIndexConnector``'s do.
    """

    @override(ConnectorV2)
    def __call__(
        self, *, rl_module, batch, episodes, explore=None, shared_data=None, **kwargs
    ) -> Any:
        if C.ACTIVE in batch:
            return batch
        for sa_episode in self.single_agent_episode_iterator(
            episodes, agents_that_stepped_only=False
        ):
            n = len(sa_episode)
            infos = sa_episode.get_infos(slice(0, n))
            active = np.fromiter(
                (bool((info or {}).get(C.INFO_ALIVE_KEY, True)) for info in infos),
                dtype=bool,
                count=n,
            )
            self.add_n_batch_items(batch, C.ACTIVE, active, n, sa_episode)
        return batch
