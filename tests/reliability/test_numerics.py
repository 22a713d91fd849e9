"""Numerical safety: NaN / inf inputs are named errors (or opt-in clips); a
diverging loss stops training with a message instead of a silent NaN model."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pettingzoo import ParallelEnv

from rsp_rllib import constants as C
from rsp_rllib.algorithms.divergence import TrainingDivergedError
from rsp_rllib.envs import RSPMultiAgentEnv, make_parallel_env
from tests.reliability.ckpt_tools import small_config

HERE = __name__


class CorruptingEnv(ParallelEnv):
    """A PettingZoo env (``builtin/same_action``) that corrupts one value.

    At step ``at`` (1-based env step of each episode) it writes ``value`` into
    ``agent``'s observation (``what="obs"``) or reward (``what="reward"``), or
    multiplies every reward by ``scale`` from the start (finite, but huge).
    """

    def __init__(self, what="obs", agent="agent_1", at=3, value=math.nan, scale=1.0):
        self.env = make_parallel_env("builtin/same_action")
        self.what, self.agent, self.at, self.value = what, agent, at, value
        self.scale = scale
        self.possible_agents = self.env.possible_agents
        self.metadata = self.env.metadata
        self.t = 0

    agents = property(lambda self: self.env.agents)
    state_space = property(lambda self: getattr(self.env, "state_space", None))

    def observation_space(self, agent):
        return self.env.observation_space(agent)

    def action_space(self, agent):
        return self.env.action_space(agent)

    def state(self):
        return self.env.state()

    def reset(self, seed=None, options=None):
        self.t = 0
        return self.env.reset(seed=seed, options=options)

    def step(self, actions):
        obs, rew, term, trunc, info = self.env.step(actions)
        self.t += 1
        rew = {a: r * self.scale for a, r in rew.items()}
        if self.t == self.at and self.agent in obs:
            if self.what == "obs":
                obs = dict(obs)
                obs[self.agent] = obs[self.agent].copy()
                obs[self.agent][0] = self.value
            else:
                rew[self.agent] = self.value
        return obs, rew, term, trunc, info

    def close(self):
        self.env.close()


def _make(config) -> RSPMultiAgentEnv:
    return RSPMultiAgentEnv(config)


def _play(env: RSPMultiAgentEnv, steps: int):
    env.reset(seed=0)
    out = None
    for _ in range(steps):
        out = env.step({a: 0 for a in env.agents})
    return out


@pytest.mark.parametrize(
    "what,value,match",
    [
        ("obs", math.nan, r"non-finite observation for agent 'agent_1' at step 3"),
        ("obs", math.inf, r"non-finite observation for agent 'agent_1' at step 3"),
        ("reward", -math.inf, r"non-finite reward for agent 'agent_1' at step 3"),
        ("reward", math.nan, r"non-finite reward for agent 'agent_1' at step 3"),
    ],
)
def test_nonfinite_env_data_is_a_named_error(what, value, match):
    env = _make(
        {"env": f"{HERE}:CorruptingEnv", "env_config": {"what": what, "value": value}}
    )
    _play(env, 2)  # Steps 1 and 2 are clean.
    with pytest.raises(ValueError, match=match):
        env.step({a: 0 for a in env.agents})


def test_opt_in_clip_replaces_nonfinite_values():
    env = _make(
        {
            "env": f"{HERE}:CorruptingEnv",
            "env_config": {"what": "obs", "value": -math.inf},
            "nonfinite": "clip",
            "clip_value": 50.0,
        }
    )
    obs, *_ = _play(env, 3)
    assert obs["agent_1"][C.OBS_KEY][0] == -50.0
    assert env.num_clipped == 1
    env = _make(
        {
            "env": f"{HERE}:CorruptingEnv",
            "env_config": {"what": "reward", "value": math.nan},
            "nonfinite": "clip",
        }
    )
    _, rewards, *_ = _play(env, 3)
    assert rewards["agent_1"] == 0.0 and env.num_clipped == 1


def test_training_on_nan_observations_stops_with_the_agent_and_step(ray_start):
    config = small_config("mappo-rsp").task(f"{HERE}:CorruptingEnv", {"at": 7})
    algo = config.build_algo()
    try:
        with pytest.raises(Exception) as err:
            algo.train()
    finally:
        algo.stop()
    chain, e = [], err.value
    while e is not None:
        chain.append(str(e))
        e = e.__cause__ or e.__context__
    assert any("agent 'agent_1' at step 7" in m for m in chain), chain


@pytest.mark.parametrize("name", ["mappo-rsp", "qmix-rsp"])
def test_diverging_loss_stops_training_with_a_message(ray_start, name):
    # Finite but huge rewards (1e30): the value / TD loss overflows float32.
    config = small_config(name).task(f"{HERE}:CorruptingEnv", {"scale": 1e30, "at": -1})
    algo = config.build_algo()
    try:
        with pytest.raises(TrainingDivergedError, match="training diverged") as err:
            for _ in range(3):
                algo.train()
        weights = [
            v.detach().numpy()
            for v in algo.learner_group._learner.module[C.SHARED_MODULE_ID]
            .state_dict()
            .values()
        ]
    finally:
        algo.stop()
    assert f"module {C.SHARED_MODULE_ID!r}" in str(err.value)
    assert all(np.isfinite(w).all() for w in weights)  # No NaN step was taken.
