"""Tiny PettingZoo tasks for QMIX tests (imported by path "tests...:factory")."""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from pettingzoo import ParallelEnv


class MaskedEnv(ParallelEnv):
    """2 agents, 4 actions; a random non-empty action mask per agent and step.

    Reward: fraction of agents that play their lowest available action. Episodes end by
    termination with probability ``terminate_prob`` per step, else by truncation
    after ``episode_len`` steps. ``with_state=False`` removes ``state()``.
    """

    metadata = {"name": "masked_v0", "render_modes": []}

    def __init__(
        self, episode_len: int = 6, terminate_prob: float = 0.0, with_state: bool = True
    ) -> None:
        self.possible_agents = ["a", "b"]
        self.agents: list[str] = []
        self.episode_len = episode_len
        self.terminate_prob = terminate_prob
        inner = gymnasium.spaces.Box(-1.0, 1.0, (3,), np.float32)
        mask = gymnasium.spaces.Box(0, 1, (4,), np.int8)
        self._obs_space = gymnasium.spaces.Dict(
            {"observation": inner, "action_mask": mask}
        )
        self._act_space = gymnasium.spaces.Discrete(4)
        if with_state:
            self.state_space = gymnasium.spaces.Box(-1.0, 1.0, (6,), np.float32)
        self._with_state = with_state
        self._rng = np.random.default_rng()

    def observation_space(self, agent):
        return self._obs_space

    def action_space(self, agent):
        return self._act_space

    def _draw(self) -> dict[str, Any]:
        masks = self._rng.random((2, 4)) < 0.5
        masks[np.arange(2), self._rng.integers(4, size=2)] = True
        self._masks = masks.astype(np.int8)
        self._obs = self._rng.uniform(-1, 1, (2, 3)).astype(np.float32)
        return {
            a: {"observation": self._obs[i], "action_mask": self._masks[i]}
            for i, a in enumerate(self.possible_agents)
        }

    def reset(self, seed=None, options=None):
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self.agents = list(self.possible_agents)
        self._t = 0
        return self._draw(), {a: {} for a in self.agents}

    def step(self, actions):
        # (RLlib's env checker steps with random actions, so no error here; the
        # tests check the sampled actions against the masks.)
        lowest = self._masks.argmax(1)
        reward = float(
            np.mean([actions[a] == lowest[i] for i, a in enumerate(self.agents)])
        )
        self._t += 1
        term = bool(self._rng.random() < self.terminate_prob)
        trunc = (not term) and self._t >= self.episode_len
        obs = self._draw()
        agents = list(self.agents)
        if term or trunc:
            self.agents = []
        return (
            obs,
            dict.fromkeys(agents, reward),
            dict.fromkeys(agents, term),
            dict.fromkeys(agents, trunc),
            {a: {} for a in agents},
        )

    def state(self):
        if not self._with_state:
            raise NotImplementedError("no state")
        return self._obs.reshape(-1).copy()


def masked_env(env_config: dict) -> MaskedEnv:
    return MaskedEnv(**env_config)
