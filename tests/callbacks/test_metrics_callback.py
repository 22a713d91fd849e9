"""Episode metrics over chunked episodes, as RLlib hands them to on_episode_end."""

import gymnasium as gym
import numpy as np
import pytest
from ray.rllib.env.multi_agent_episode import MultiAgentEpisode

from rsp_rllib import constants as C
from rsp_rllib.callbacks import episode_metrics
from rsp_rllib.metrics import observation_similarity, rsa

AGENTS = ["a0", "a1", "a2"]


def chunked_episode(actions: np.ndarray, obs: np.ndarray, cut_at: int):
    """A MultiAgentEpisode with joint actions [T, n], cut into two chunks."""
    space = gym.spaces.Dict(
        {C.OBS_KEY: gym.spaces.Box(-np.inf, np.inf, (obs.shape[-1],), np.float32)}
    )
    ep = MultiAgentEpisode(
        observation_space=gym.spaces.Dict(dict.fromkeys(AGENTS, space)),
        action_space=gym.spaces.Dict({a: gym.spaces.Discrete(5) for a in AGENTS}),
    )
    ep.add_env_reset(
        observations={a: {C.OBS_KEY: obs[0, i]} for i, a in enumerate(AGENTS)}
    )
    chunks = []
    for t in range(actions.shape[0]):
        if t == cut_at:
            chunks.append(ep)
            ep = ep.cut()
        last = t == actions.shape[0] - 1
        ep.add_env_step(
            observations={a: {C.OBS_KEY: obs[t + 1, i]} for i, a in enumerate(AGENTS)},
            actions={a: int(actions[t, i]) for i, a in enumerate(AGENTS)},
            rewards={a: float(i) for i, a in enumerate(AGENTS)},
            truncateds={"__all__": last, **dict.fromkeys(AGENTS, last)},
        )
    chunks.append(ep)
    return chunks


@pytest.mark.parametrize("cut_at", [0, 3, 6])
def test_metrics_span_all_chunks(cut_at):
    rng = np.random.default_rng(0)
    actions = rng.integers(0, 3, size=(7, 3))
    obs = rng.normal(size=(8, 3, 4)).astype(np.float32)
    m = episode_metrics(chunked_episode(actions, obs, cut_at))
    assert m["length"] == 7
    assert m["rsa_mean"] == pytest.approx(rsa(actions).mean())
    assert m["os_mean"] == pytest.approx(
        observation_similarity(obs[:7]).mean(), rel=1e-6
    )
    assert m["team_return"] == pytest.approx(7 * np.mean([0.0, 1.0, 2.0]))
