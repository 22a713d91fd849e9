"""MAPPO's advantages: RLlib's GAE plus the old critic outputs and active rows,
or EPyMARL's n-step returns, with optional reward standardization."""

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
from rsp_rllib.algorithms.checks import check_int
from rsp_rllib.algorithms.running_stats import RunningMeanStd

#: How the value targets are computed: RLlib's GAE(lambda), or the n-step
#: returns EPyMARL's MAPPO uses (``ppo_learner.nstep_returns``).
ESTIMATORS = ("gae", "nstep")


def nstep_value_targets(
    values: np.ndarray,
    rewards: np.ndarray,
    terminateds: np.ndarray,
    truncateds: np.ndarray,
    gamma: float,
    n: int,
) -> np.ndarray:
    """n-step returns ``sum_{k<m} gamma^k r_{t+k} + gamma^m V(s_{t+m})`` per row.

    The flat layout and flag convention of RLlib's ``compute_value_targets``
    (``AddOneTsToEpisodesAndTruncate``): episode chunks one after another, each
    ending in an appended bootstrap step; ``terminateds[t]``: there is no
    s_{t+1} (the sum stops, no bootstrap); ``truncateds[t]``: step t ends the
    chunk (the sum stops and bootstraps from V(s_{t+1}), the appended step).
    ``m`` is ``n`` or the steps left to the chunk's end, whichever is fewer. The
    appended steps' own rows are meaningless (the loss mask drops them).
    """
    rewards = np.asarray(rewards, dtype=np.float64)
    values = np.asarray(values, dtype=np.float64)
    size = rewards.shape[0]
    last = size - 1
    stop = np.asarray(terminateds, dtype=bool) | np.asarray(truncateds, dtype=bool)
    boot_at_stop = ~np.asarray(terminateds, dtype=bool)
    rows = np.arange(size)
    targets = np.zeros(size)
    running = np.ones(size, dtype=bool)  # rows whose sum has not stopped
    scale = np.ones(size)
    for k in range(n):
        i = np.minimum(rows + k, last)
        targets += np.where(running, scale * rewards[i], 0.0)
        scale *= gamma
        ends = running & stop[i]
        boot = (ends & boot_at_stop[i]) | (running & ~stop[i] & (k == n - 1))
        targets += np.where(boot, scale * values[np.minimum(i + 1, last)], 0.0)
        running &= ~stop[i]
    return targets.astype(np.float32)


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

    Options (EPyMARL's MAPPO, ``ppo_learner.py``, where they differ from RLlib's):

    * ``estimator="nstep"``: value targets are ``nstep``-step returns
      (``nstep_value_targets``) bootstrapped from the critic at sampling time
      (EPyMARL bootstraps from a soft-updated target critic; there is none here),
      advantages ``targets - values``;
    * ``standardize_advantages=False``: the advantages as they are;
    * ``standardize_rewards=True``: rewards are standardized by a running mean and
      variance of the valid rows' rewards (per module, updated with each batch
      before it is used, as EPyMARL); the statistics are this piece's state, so
      they are checkpointed with the learner.

    Modules must provide ``critic_output`` and ``denormalize_values`` (this
    package's actor-critic modules); for others it raises a TypeError.
    """

    def __init__(
        self,
        input_observation_space=None,
        input_action_space=None,
        *,
        gamma: float,
        lambda_: float,
        estimator: str = "gae",
        nstep: int = 5,
        standardize_advantages: bool = True,
        standardize_rewards: bool = False,
    ):
        super().__init__(
            input_observation_space, input_action_space, gamma=gamma, lambda_=lambda_
        )
        if estimator not in ESTIMATORS:
            raise ValueError(
                f"advantage estimator must be one of {ESTIMATORS}, got {estimator!r}"
            )
        check_int("nstep", nstep, 1)
        self.estimator = estimator
        self.nstep = nstep
        self.standardize_advantages = bool(standardize_advantages)
        self.standardize_rewards = bool(standardize_rewards)
        self._reward_stats: dict[str, RunningMeanStd] = {}

    @override(GeneralAdvantageEstimation)
    def get_state(self, components=None, *, not_components=None, **kwargs):
        if not self._reward_stats:
            return {}
        return {
            "reward_stats": {k: v.get_state() for k, v in self._reward_stats.items()}
        }

    @override(GeneralAdvantageEstimation)
    def set_state(self, state: dict[str, Any]) -> None:
        self._reward_stats = {
            k: RunningMeanStd(*v) for k, v in state.get("reward_stats", {}).items()
        }

    def _rewards(self, module_id: Any, rewards: np.ndarray, valid: np.ndarray):
        if not self.standardize_rewards:
            return rewards
        stats = self._reward_stats.setdefault(str(module_id), RunningMeanStd())
        stats.update(rewards[valid])
        return stats.standardize(rewards).astype(np.float32)

    def _targets(self, values, rewards, terminateds, truncateds) -> np.ndarray:
        if self.estimator == "nstep":
            return nstep_value_targets(
                values, rewards, terminateds, truncateds, self.gamma, self.nstep
            )
        return compute_value_targets(
            values=values,
            rewards=rewards,
            terminateds=terminateds,
            truncateds=truncateds,
            gamma=self.gamma,
            lambda_=self.lambda_,
        )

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

            valid = flat(Columns.LOSS_MASK).astype(bool)
            rewards = self._rewards(module_id, flat(Columns.REWARDS), valid)
            targets = self._targets(
                values,
                rewards,
                flat(Columns.TERMINATEDS),
                flat(Columns.TRUNCATEDS),
            )
            advantages = targets - values
            if self.standardize_advantages:
                # The statistics: valid rows (not the bootstrap step RLlib appends
                # to each episode chunk), of alive agents where the batch says so.
                rows = valid.copy()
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
