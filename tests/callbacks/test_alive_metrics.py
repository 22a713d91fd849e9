"""RSA / os leave out agents whose info says alive=False (SMAC-style dead agents)."""

import gymnasium as gym
import numpy as np
import pytest
from ray.rllib.env.multi_agent_episode import MultiAgentEpisode

from rsp_rllib import constants as C
from rsp_rllib.callbacks import episode_metrics
from rsp_rllib.metrics import observation_similarity, rsa

AGENTS = ["a0", "a1", "a2"]


def episode(actions: np.ndarray, obs: np.ndarray, alive: np.ndarray):
    """A MultiAgentEpisode; ``alive[t]`` goes with the observation at t."""
    space = gym.spaces.Dict(
        {C.OBS_KEY: gym.spaces.Box(-np.inf, np.inf, (obs.shape[-1],), np.float32)}
    )
    ep = MultiAgentEpisode(
        observation_space=gym.spaces.Dict(dict.fromkeys(AGENTS, space)),
        action_space=gym.spaces.Dict({a: gym.spaces.Discrete(5) for a in AGENTS}),
    )

    def infos(t):
        return {a: {C.INFO_ALIVE_KEY: bool(alive[t, i])} for i, a in enumerate(AGENTS)}

    ep.add_env_reset(
        observations={a: {C.OBS_KEY: obs[0, i]} for i, a in enumerate(AGENTS)},
        infos=infos(0),
    )
    for t in range(actions.shape[0]):
        last = t == actions.shape[0] - 1
        ep.add_env_step(
            observations={a: {C.OBS_KEY: obs[t + 1, i]} for i, a in enumerate(AGENTS)},
            actions={a: int(actions[t, i]) for i, a in enumerate(AGENTS)},
            rewards=dict.fromkeys(AGENTS, 1.0),
            infos=infos(t + 1),
            terminateds={"__all__": last, **dict.fromkeys(AGENTS, last)},
        )
    return [ep]


def test_dead_agents_are_left_out():
    # a2 dies after t=1 and plays the no-op 4 from then on; a0 and a1 agree.
    actions = np.array([[0, 0, 1], [2, 2, 3], [1, 1, 4], [3, 3, 4]])
    alive = np.array([[1, 1, 1], [1, 1, 1], [1, 1, 0], [1, 1, 0], [1, 1, 0]], bool)
    obs = np.random.default_rng(0).normal(size=(5, 3, 4)).astype(np.float32)
    obs[2:, 2] = 0.0
    m = episode_metrics(episode(actions, obs, alive))
    # 2/3 while all live, 2/2 once a2 is dead.
    assert m["rsa_mean"] == pytest.approx(np.mean([2 / 3, 2 / 3, 1.0, 1.0]))
    assert m["rsa_mean"] != pytest.approx(rsa(actions).mean())
    assert m["os_mean"] == pytest.approx(
        observation_similarity(obs[:4], alive[:4]).mean(), rel=1e-6
    )


def test_steps_with_no_live_agent_are_skipped():
    actions = np.array([[0, 1, 1], [4, 4, 4]])
    alive = np.array([[1, 1, 1], [0, 0, 0], [0, 0, 0]], bool)
    obs = np.ones((3, 3, 2), np.float32)
    m = episode_metrics(episode(actions, obs, alive))
    assert m["rsa_mean"] == pytest.approx(2 / 3)
    assert m["length"] == 2
