"""GAE for rMAPPO: RLlib's advantages plus the old critic outputs and active rows."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from ray.rllib.connectors.common.numpy_to_tensor import NumpyToTensor
from ray.rllib.connectors.learner.general_advantage_estimation import (
    GeneralAdvantageEstimation,
)
from ray.rllib.core.columns import Columns
from ray.rllib.evaluation.postprocessing import Postprocessing
from ray.rllib.utils.annotations import override
from ray.rllib.utils.numpy import convert_to_numpy
from ray.rllib.utils.postprocessing.value_predictions import compute_value_targets
from ray.rllib.utils.postprocessing.zero_padding import (
    split_and_zero_pad_n_episodes,
    unpad_data_if_necessary,
)

from rsp_rllib import constants as C


class MAPPOAdvantages(GeneralAdvantageEstimation):
    """RLlib's ``GeneralAdvantageEstimation`` with what rMAPPO's loss also needs.

    The same value targets and advantages as RLlib's piece, and in addition:

    * ``Columns.VF_PREDS``: the critic's own output at sampling time
      (``critic_output``: normalized values with value normalisation), which
      rMAPPO's clipped value loss clips around (its ``value_preds``);
    * the advantages are standardized over the valid rows (RLlib's piece also
      counts the bootstrap step it appends to each episode chunk), and with the
      ``rsp_active`` column (``ActiveMaskConnector``) over the active (alive) rows
      only, as rMAPPO does (``R_MAPPO.train``: dead agents' advantages are NaN for
      mean and std).

    Modules must provide ``critic_output`` and ``denormalize_values`` (this
    package's actor-critic modules); for others it raises a TypeError.
    """

    @override(GeneralAdvantageEstimation)
    def __call__(self, *, rl_module, episodes, batch, **kwargs) -> Any:
        sa_episodes = list(
            self.single_agent_episode_iterator(episodes, agents_that_stepped_only=False)
        )
        results: dict[Any, dict[str, np.ndarray]] = {}
        device = None
        for module_id, module_batch in batch.items():
            module = rl_module[module_id]
            inner = module.unwrapped() if hasattr(module, "unwrapped") else module
            if not hasattr(inner, "critic_output"):
                raise TypeError(
                    f"MAPPOAdvantages: module {module_id!r} ({type(inner).__name__}) "
                    "has no critic_output(); use RLlib's GeneralAdvantageEstimation "
                    "(plain PPO value loss) for it"
                )
            with torch.no_grad():
                raw = inner.critic_output(module_batch)
                values = inner.denormalize_values(raw)
            device = raw.device
            lens = [len(e) for e in sa_episodes if e.module_id in (None, module_id)]
            raw = unpad_data_if_necessary(lens, convert_to_numpy(raw))
            values = unpad_data_if_necessary(lens, convert_to_numpy(values))

            def flat(column: str, lens=lens, module_batch=module_batch) -> np.ndarray:
                return unpad_data_if_necessary(
                    lens, convert_to_numpy(module_batch[column])
                )

            targets = compute_value_targets(
                values=values,
                rewards=flat(Columns.REWARDS),
                terminateds=flat(Columns.TERMINATEDS),
                truncateds=flat(Columns.TRUNCATEDS),
                gamma=self.gamma,
                lambda_=self.lambda_,
            )
            advantages = targets - values
            # The statistics: valid rows (not the bootstrap step RLlib appends to
            # each episode chunk), of alive agents where the batch says so.
            rows = flat(Columns.LOSS_MASK).astype(bool)
            if C.ACTIVE in module_batch:
                rows &= flat(C.ACTIVE).astype(bool)
            rows = advantages[rows] if rows.any() else advantages
            advantages = (advantages - rows.mean()) / max(1e-4, rows.std())
            out = {
                Postprocessing.ADVANTAGES: advantages,
                Postprocessing.VALUE_TARGETS: targets,
                Columns.VF_PREDS: raw,
            }
            if inner.is_stateful():
                seq = inner.model_config["max_seq_len"]
                out = {
                    k: np.stack(
                        split_and_zero_pad_n_episodes(
                            v, episode_lens=lens, max_seq_len=seq
                        ),
                        axis=0,
                    )
                    for k, v in out.items()
                }
            results[module_id] = {k: v.astype(np.float32) for k, v in out.items()}
        if self._numpy_to_tensor_connector is None:
            self._numpy_to_tensor_connector = NumpyToTensor(
                as_learner_connector=True, device=device
            )
        tensors = self._numpy_to_tensor_connector(
            rl_module=rl_module, batch=results, episodes=episodes
        )
        for module_id, columns in tensors.items():
            batch[module_id].update(columns)
        return batch
