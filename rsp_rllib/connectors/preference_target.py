"""Learner piece adding RSP's preference target T^t = smooth_step(tau - x^t)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from ray.rllib.connectors.connector_v2 import ConnectorV2
from ray.rllib.utils.annotations import override

from rsp_rllib import constants as C
from rsp_rllib.algorithms.rsp_core import PreferenceTarget
from rsp_rllib.algorithms.rsp_options import RSPOptions
from rsp_rllib.metrics import alive_from_infos

_DEFAULTS = RSPOptions()


def raw_observations(observations: Any) -> np.ndarray:
    """The raw per-agent observation array ``[T, L]`` from episode observations.

    Accepts what ``SingleAgentEpisode.get_observations`` returns: an array, a dict of
    arrays (Dict spaces, numpy'd episodes) or a list of per-step arrays / dicts.
    """
    if isinstance(observations, dict):
        return np.asarray(observations[C.OBS_KEY])
    if isinstance(observations, list):
        if observations and isinstance(observations[0], dict):
            return np.stack([o[C.OBS_KEY] for o in observations])
        return np.stack(observations)
    return np.asarray(observations)


class PreferenceTargetConnector(ConnectorV2):
    """Adds ``rsp_obs_similarity``, ``rsp_rel_spread``, ``rsp_pref_target`` and
    ``rsp_pref_tau`` columns to a multi-agent train batch.

    For every timestep t of a multi-agent episode the n agents' raw observations
    (dead agents left out) go to RSP's shared core,
    ``rsp_rllib.algorithms.rsp_core.PreferenceTarget``, which QMIX-RSP's learner
    calls too: os^t (the paper's metric), the relative spread x^t and the target
    ``T^t = smooth_step(tau - x^t, gamma)``, the same for every agent at t, so that
    more similar observations push the gate towards the individual policy. All
    episodes of a batch go in one call; the core's running feature statistics (and
    running median with ``tau="median"``) are this piece's state, checkpointed by
    ``RSPPPOTorchLearner``.

    Args:
        tau: Threshold on x, or ``"median"``; default ``RSPOptions().tau``.
        gamma: Width of the smooth-step, > 0; default ``RSPOptions().gamma``.
        tau_window: How many recent timesteps the running median covers.
    """

    def __init__(
        self,
        input_observation_space=None,
        input_action_space=None,
        *,
        tau: float | str = _DEFAULTS.tau,
        gamma: float = _DEFAULTS.gamma,
        tau_window: int = _DEFAULTS.tau_window,
        **kwargs,
    ) -> None:
        super().__init__(input_observation_space, input_action_space, **kwargs)
        self.core = PreferenceTarget(tau, gamma, tau_window)

    @override(ConnectorV2)
    def get_state(self, components=None, *, not_components=None, **kwargs):
        return self.core.get_state()

    @override(ConnectorV2)
    def set_state(self, state: dict[str, Any]) -> None:
        self.core.set_state(state)

    @staticmethod
    def episode_observations(
        agent_episodes: Sequence[Any],
    ) -> tuple[np.ndarray, np.ndarray]:
        """Raw observations ``[T, n, L]`` and alive flags ``[T, n]`` of one
        multi-agent episode's single-agent episodes."""
        lengths = {len(sa) for sa in agent_episodes}
        if len(lengths) != 1:
            raise ValueError(
                "RSP's preference target needs all agents to act at every "
                f"timestep of an episode; got per-agent lengths "
                f"{[len(sa) for sa in agent_episodes]}"
            )
        (t_len,) = lengths
        obs = np.stack(
            [
                raw_observations(sa.get_observations(slice(0, t_len))).reshape(
                    t_len, -1
                )
                for sa in agent_episodes
            ],
            axis=1,
        )
        alive = np.stack(
            [
                alive_from_infos(sa.get_infos(slice(0, t_len)), C.INFO_ALIVE_KEY)
                for sa in agent_episodes
            ],
            axis=1,
        )
        return obs, alive

    @override(ConnectorV2)
    def __call__(
        self, *, rl_module, batch, episodes, explore=None, shared_data=None, **kwargs
    ) -> Any:
        if C.PREF_TARGET in batch or not episodes:
            return batch
        per_episode = [
            [episode.agent_episodes[aid] for aid in episode.agent_ids]
            for episode in episodes
        ]
        arrays = [self.episode_observations(eps) for eps in per_episode]
        lengths = [obs.shape[0] for obs, _ in arrays]
        out = self.core.compute(
            np.concatenate([obs for obs, _ in arrays]),
            np.concatenate([alive for _, alive in arrays]),
        )
        bounds = np.cumsum([0, *lengths])
        columns = {
            C.OBS_SIMILARITY: out.os.numpy(),
            C.REL_SPREAD: out.spread.numpy(),
            C.PREF_TARGET: out.target.numpy(),
        }
        for i, agent_episodes in enumerate(per_episode):
            lo, hi = bounds[i], bounds[i + 1]
            taus = np.full(hi - lo, out.tau, np.float32)
            for sa in agent_episodes:
                for key, col in columns.items():
                    self.add_n_batch_items(batch, key, col[lo:hi], hi - lo, sa)
                self.add_n_batch_items(batch, C.PREF_TAU, taus, hi - lo, sa)
        return batch
