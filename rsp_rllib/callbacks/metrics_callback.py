"""RSA, observation similarity, team return and win rate of finished episodes.

All work happens once per finished episode, vectorized over its timesteps (no
per-step Python in the sampling loop). Episode chunks from earlier sample calls
arrive as ``prev_episode_chunks`` and are included.
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np
from ray.rllib.callbacks.callbacks import RLlibCallback

from rsp_rllib import constants as C
from rsp_rllib.connectors.preference_target import raw_observations
from rsp_rllib.metrics import alive_from_infos, observation_similarity, rsa

logger = logging.getLogger(__name__)


def _alive(infos: list[Any]) -> np.ndarray:
    """bool ``[T]``: each info's ``INFO_ALIVE_KEY`` (True where a task sets none)."""
    return alive_from_infos(infos, C.INFO_ALIVE_KEY)


def _agent_arrays(
    chunks: list[Any],
) -> tuple[list[Any], np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """Actions ``[T, n]``, obs ``[T, n, L]``, team reward ``[T]`` and alive ``[T, n]``.

    ``alive[t, i]`` is agent i's ``INFO_ALIVE_KEY`` in the info that came with its
    observation at t (the one it acted on); True for tasks that do not report it.
    """
    agents = sorted(chunks[-1].agent_episodes, key=str)
    acts, obs, rews, alive = [], [], [], []
    for aid in agents:
        a_parts, o_parts, r_parts, l_parts = [], [], [], []
        for ch in chunks:
            sa = ch.agent_episodes.get(aid)
            if sa is None or len(sa) == 0:
                continue
            # With a local env runner, PPO's learner pipeline appends one artificial
            # timestep in place to the chunks RLlib keeps for metrics
            # (AddOneTsToEpisodesAndTruncate): count env steps of the chunk only.
            n = min(len(sa), len(ch))
            a_parts.append(np.asarray(sa.get_actions(slice(0, n))).reshape(n))
            o_parts.append(
                raw_observations(sa.get_observations(slice(0, n))).reshape(n, -1)
            )
            r_parts.append(
                np.asarray(sa.get_rewards(slice(0, n)), np.float64).reshape(n)
            )
            l_parts.append(_alive(sa.get_infos(slice(0, n))))
        if not a_parts:
            return None
        acts.append(np.concatenate(a_parts))
        obs.append(np.concatenate(o_parts))
        rews.append(np.concatenate(r_parts))
        alive.append(np.concatenate(l_parts))
    if len({a.shape[0] for a in acts}) != 1:
        return None
    return (
        agents,
        np.stack(acts, 1),
        np.stack(obs, 1),
        np.stack(rews, 1).mean(1),
        np.stack(alive, 1),
    )


def episode_metrics(chunks: list[Any]) -> dict[str, float] | None:
    """The paper's per-episode metrics from a finished episode's chunks.

    Returns None when agents did not act at every timestep (RSA and os are then
    undefined by this project's definition). Agents whose info says they are dead
    (``INFO_ALIVE_KEY`` False: SMAC-style no-op only) are left out of RSA and os at
    that timestep, as in SMAC; timesteps with no live agent are skipped.
    """
    arrays = _agent_arrays(chunks)
    if arrays is None:
        return None
    _, actions, obs, team_reward, alive = arrays
    if alive.all():
        rsa_t = rsa(actions.astype(np.int64))
        os_t = observation_similarity(obs)
    else:
        some = alive.any(1)
        rsa_t = rsa(actions[some].astype(np.int64), alive[some])
        os_t = observation_similarity(obs[some], alive[some])
    if rsa_t.size == 0:
        return None
    return {
        "rsa_mean": float(rsa_t.mean()),
        "rsa_sum": float(rsa_t.sum()),
        "rsa_steps": float(rsa_t.size),
        "os_mean": float(os_t.mean()),
        "team_return": float(team_reward.sum()),
        "length": float(actions.shape[0]),
    }


class RSPMetricsCallback(RLlibCallback):
    """Logs RSA, os, team return and win rate under ``result["env_runners"]``.

    Keys (see ``rsp_rllib.constants``): ``rsa/episode_mean`` (mean over the
    iteration's episodes of each episode's mean RSA), ``rsa/step_mean`` (mean over
    all their timesteps), ``obs_similarity/mean``, ``team/episode_return_mean``
    (per episode, the mean over agents of their returns: the team reward's return
    when every agent gets it), ``team/episode_len_mean`` and ``team/win_rate``
    (only for tasks whose final info carries ``won``).
    """

    def on_episode_end(
        self,
        *,
        episode: Any,
        prev_episode_chunks: list[Any] | None = None,
        metrics_logger: Any = None,
        **kwargs: Any,
    ) -> None:
        chunks = [*(prev_episode_chunks or []), episode]
        m = episode_metrics(chunks)
        if m is None:
            logger.warning(
                "RSA/os skipped for an episode whose agents did not all act at every "
                "timestep"
            )
        else:
            log = metrics_logger.log_value
            log(C.RSA_EPISODE_MEAN, m["rsa_mean"], reduce="mean")
            log(C.OBS_SIM_MEAN, m["os_mean"], reduce="mean")
            log(C.TEAM_RETURN_MEAN, m["team_return"], reduce="mean")
            log(C.EPISODE_LEN_MEAN, m["length"], reduce="mean")
            log("rsa/_sum", m["rsa_sum"], reduce="sum")
            log("rsa/_steps", m["rsa_steps"], reduce="sum")
        won = _won(episode)
        if won is not None:
            metrics_logger.log_value(C.WIN_RATE, float(won), reduce="mean")

    def on_train_result(
        self,
        *,
        algorithm: Any = None,
        metrics_logger: Any = None,
        result: dict,
        **kwargs: Any,
    ) -> None:
        runners = result.get("env_runners", {})
        steps = runners.pop("rsa/_steps", None)
        total = runners.pop("rsa/_sum", None)
        if steps:
            runners[C.RSA_STEP_MEAN] = float(total) / float(steps)


def _won(episode: Any) -> bool | None:
    """The ``won`` flag of any agent's last info, or None if no agent reports one."""
    for sa in episode.agent_episodes.values():
        if len(sa) == 0:
            continue
        info = sa.get_infos(-1)
        if isinstance(info, dict) and C.INFO_WON_KEY in info:
            return bool(info[C.INFO_WON_KEY])
    return None
