"""Learner piece computing RSP's preference target T^t = smooth_step(tau - os^t)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from ray.rllib.connectors.connector_v2 import ConnectorV2
from ray.rllib.utils.annotations import override

from rsp_rllib import constants as C
from rsp_rllib.metrics import alive_from_infos, observation_similarity
from rsp_rllib.nn.smooth_step import smooth_step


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
    """Adds ``rsp_obs_similarity``, ``rsp_pref_target`` and ``rsp_pref_tau`` columns.

    For every timestep t of a multi-agent episode the n agents' raw observations are
    stacked into an n x L matrix and os^t (mean over columns of the population std
    across agents) is computed; the target is ``T^t = smooth_step(tau - os^t, gamma)``,
    the same for every agent at t, so that more similar observations (lower os) push
    the gate towards the individual policy. With ``tau=None`` the threshold is the
    median of the os values of the last ``tau_window`` timesteps seen (this batch
    included); that history is part of the connector's state (checkpointed).

    Args:
        tau: Fixed threshold, or None for the running median.
        gamma: Width of the smooth-step, > 0.
        tau_window: How many recent timesteps the running median covers.
    """

    def __init__(
        self,
        input_observation_space=None,
        input_action_space=None,
        *,
        tau: float | None,
        gamma: float,
        tau_window: int = 10_000,
        **kwargs,
    ) -> None:
        super().__init__(input_observation_space, input_action_space, **kwargs)
        if not gamma > 0:
            raise ValueError(f"gamma must be > 0, got {gamma!r}")
        if tau_window < 1:
            raise ValueError(f"tau_window must be >= 1, got {tau_window!r}")
        self.tau = tau
        self.gamma = float(gamma)
        self._history = np.zeros(tau_window, np.float64)
        self._count = 0  # Total values ever pushed.

    # -- running median ---------------------------------------------------------
    def _push(self, values: np.ndarray) -> None:
        cap = self._history.shape[0]
        values = values[-cap:]
        pos = (self._count + np.arange(values.shape[0])) % cap
        self._history[pos] = values
        self._count += values.shape[0]

    def current_tau(self) -> float:
        """The threshold in force (fixed, or the median of the history)."""
        if self.tau is not None:
            return float(self.tau)
        filled = min(self._count, self._history.shape[0])
        if filled == 0:
            raise RuntimeError("running-median tau requested before any os was seen")
        return float(np.median(self._history[:filled]))

    @override(ConnectorV2)
    def get_state(self, components=None, *, not_components=None, **kwargs):
        return {"history": self._history.copy(), "count": self._count}

    @override(ConnectorV2)
    def set_state(self, state: dict[str, Any]) -> None:
        self._history = np.asarray(state["history"], np.float64).copy()
        self._count = int(state["count"])

    # -- the piece --------------------------------------------------------------
    @staticmethod
    def episode_similarity(agent_episodes: Sequence[Any]) -> np.ndarray:
        """os^t ``[T]`` for one multi-agent episode's single-agent episodes."""
        lengths = {len(sa) for sa in agent_episodes}
        if len(lengths) != 1:
            raise ValueError(
                "RSP's observation similarity needs all agents to act at every "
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
        )  # [T, n, L]
        alive = np.stack(
            [
                alive_from_infos(sa.get_infos(slice(0, t_len)), C.INFO_ALIVE_KEY)
                for sa in agent_episodes
            ],
            axis=1,
        )  # [T, n]
        if alive.all():
            return observation_similarity(obs)
        # SMAC-style dead agents (alive=False in their info) are left out of the
        # spread; a timestep with no agent alive gets os 0.
        return np.nan_to_num(observation_similarity(obs, alive), nan=0.0)

    @override(ConnectorV2)
    def __call__(
        self, *, rl_module, batch, episodes, explore=None, shared_data=None, **kwargs
    ) -> Any:
        if C.PREF_TARGET in batch:
            return batch
        per_episode = []
        for episode in episodes:
            agent_episodes = [episode.agent_episodes[aid] for aid in episode.agent_ids]
            per_episode.append(
                (agent_episodes, self.episode_similarity(agent_episodes))
            )
        if self.tau is None and per_episode:
            self._push(np.concatenate([os_t for _, os_t in per_episode]))
        tau = self.current_tau() if per_episode else 0.0
        for agent_episodes, os_t in per_episode:
            target = smooth_step(tau - os_t, self.gamma).astype(np.float32)
            os32 = os_t.astype(np.float32)
            taus = np.full_like(os32, tau)
            for sa in agent_episodes:
                n = len(sa)
                self.add_n_batch_items(batch, C.OBS_SIMILARITY, os32, n, sa)
                self.add_n_batch_items(batch, C.PREF_TARGET, target, n, sa)
                self.add_n_batch_items(batch, C.PREF_TAU, taus, n, sa)
        return batch
