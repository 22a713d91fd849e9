"""Tests of ``RSPMultiAgentEnv`` (the RLlib wrapper over PettingZoo envs)."""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
import pytest
from pettingzoo import ParallelEnv
from ray.rllib.env.env_context import EnvContext
from ray.rllib.env.multi_agent_env import MultiAgentEnv
from ray.rllib.env.multi_agent_episode import MultiAgentEpisode
from ray.rllib.utils.pre_checks.env import check_multiagent_environments

from rsp_rllib.constants import (
    ACTION_MASK_KEY,
    INFO_WON_KEY,
    OBS_KEY,
    PZ_ACTION_MASK_KEY,
    PZ_OBSERVATION_KEY,
    STATE_KEY,
)
from rsp_rllib.envs import RSPMultiAgentEnv, make_rllib_env
from rsp_rllib.envs.builtin import SameActionEnv

HERE = __name__  # the module name pytest imported this file under

ALL = "__all__"


class MaskedEnv(ParallelEnv):
    """Two agents using PettingZoo's ``{"observation", "action_mask"}`` convention.

    ``agent_1`` terminates after step 2, ``agent_0`` after step 4 with a win in its
    info. Rewards are reported for every possible agent every step (also for the
    finished one, which the wrapper must drop). Observation float32 [3] = (t, i, 0),
    mask int8 [4] allowing actions ``{t % 4, (t + 1) % 4}``; state float64 [2].
    """

    metadata = {"name": "masked_v0"}

    def __init__(self) -> None:
        self.possible_agents = ["agent_0", "agent_1"]
        self.agents: list[str] = []
        self._obs_space = gymnasium.spaces.Dict(
            {
                PZ_OBSERVATION_KEY: gymnasium.spaces.Box(-10, 10, (3,), np.float32),
                PZ_ACTION_MASK_KEY: gymnasium.spaces.Box(0, 1, (4,), np.int8),
            }
        )
        self._act_space = gymnasium.spaces.Discrete(4)
        self._t = 0

    def observation_space(self, agent: str) -> gymnasium.Space:
        return self._obs_space

    def action_space(self, agent: str) -> gymnasium.Space:
        return self._act_space

    def _obs(self, agents: list[str]) -> dict[str, dict[str, np.ndarray]]:
        mask = np.zeros(4, np.int8)
        mask[[self._t % 4, (self._t + 1) % 4]] = 1
        return {
            a: {
                PZ_OBSERVATION_KEY: np.array([self._t, i, 0], np.float32),
                PZ_ACTION_MASK_KEY: mask.copy(),
            }
            for i, a in enumerate(self.possible_agents)
            if a in agents
        }

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict, dict]:
        self._t = 0
        self.agents = list(self.possible_agents)
        return self._obs(self.agents), {a: {} for a in self.agents}

    def step(self, actions: dict[str, int]) -> tuple[dict, dict, dict, dict, dict]:
        self._t += 1
        agents = self.agents
        term = {a: False for a in agents}
        infos: dict[str, dict[str, Any]] = {a: {"t": self._t} for a in agents}
        if self._t == 2:
            term["agent_1"] = True
        if self._t == 4:
            term["agent_0"] = True
            infos["agent_0"][INFO_WON_KEY] = True
        obs = self._obs(agents)
        rewards = dict.fromkeys(self.possible_agents, 0.5)
        self.agents = [a for a in agents if not term[a]]
        return obs, rewards, term, dict.fromkeys(agents, False), infos

    def state(self) -> np.ndarray:
        return np.array([self._t, len(self.agents)], np.float64)


class NoStateEnv(SameActionEnv):
    """A built-in env whose ``state()`` is not implemented (and no state_space)."""

    def __init__(self) -> None:
        super().__init__()
        del self.state_space

    def state(self) -> np.ndarray:
        raise NotImplementedError("no state here")


class BoxActionEnv(SameActionEnv):
    """A built-in env with a continuous action space."""

    def action_space(self, agent: str) -> gymnasium.Space:
        return gymnasium.spaces.Box(-1.0, 1.0, (2,), np.float32)


class DiscreteObsEnv(SameActionEnv):
    """A built-in env claiming a Discrete observation space (unsupported)."""

    def observation_space(self, agent: str) -> gymnasium.Space:
        return gymnasium.spaces.Discrete(3)


def make_masked(env_config: dict[str, Any]) -> MaskedEnv:
    return MaskedEnv(**env_config)


def make_no_state(env_config: dict[str, Any]) -> NoStateEnv:
    return NoStateEnv(**env_config)


def make_box_action(env_config: dict[str, Any]) -> BoxActionEnv:
    return BoxActionEnv(**env_config)


def make_discrete_obs(env_config: dict[str, Any]) -> DiscreteObsEnv:
    return DiscreteObsEnv(**env_config)


def _run_episode(env: RSPMultiAgentEnv, seed: int = 0) -> list[tuple]:
    """Steps random legal actions until ``__all__``; returns the step tuples."""
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    steps = []
    while True:
        actions = {
            a: int(rng.choice(np.flatnonzero(obs[a][ACTION_MASK_KEY])))
            for a in env.agents
        }
        out = env.step(actions)
        steps.append(out)
        obs = out[0]
        if out[2][ALL] or out[3][ALL]:
            return steps


def test_spaces_and_attributes() -> None:
    env = RSPMultiAgentEnv({"env": "builtin/same_action", "env_config": {"noise": 0.5}})
    assert isinstance(env, MultiAgentEnv)
    assert isinstance(env.raw_env, SameActionEnv) and env.raw_env.noise == 0.5
    assert env.task_name == "builtin/same_action"
    assert env.n_actions == 5
    agents = ["agent_0", "agent_1", "agent_2"]
    assert env.possible_agents == agents and env.agents == agents
    assert set(env.observation_spaces) == set(env.action_spaces) == set(agents)
    assert isinstance(env.observation_space, gymnasium.spaces.Dict)
    assert isinstance(env.action_space, gymnasium.spaces.Dict)
    for a in agents:
        space = env.observation_spaces[a]
        assert env.get_observation_space(a) is space
        assert set(space.spaces) == {OBS_KEY, ACTION_MASK_KEY, STATE_KEY}
        assert space[OBS_KEY].shape == (9,)
        assert space[ACTION_MASK_KEY] == gymnasium.spaces.Box(0, 1, (5,), np.float32)
        assert space[STATE_KEY].shape == (27,)
        assert env.action_spaces[a] == gymnasium.spaces.Discrete(5)
        assert env.observation_space[a] is space


def test_reset_step_truncation() -> None:
    env = RSPMultiAgentEnv({"env": "builtin/distinct_roles"})
    obs, infos = env.reset(seed=3)
    assert set(obs) == set(env.possible_agents) and set(infos) == set(obs)
    assert env.observation_space.contains(obs)
    for o in obs.values():
        assert set(o) == {OBS_KEY, ACTION_MASK_KEY, STATE_KEY}
        np.testing.assert_array_equal(o[ACTION_MASK_KEY], np.ones(3, np.float32))
        assert o[ACTION_MASK_KEY].dtype == np.float32
        np.testing.assert_array_equal(o[STATE_KEY], env.raw_env.state())
    for t in range(1, 26):
        obs, rewards, terms, truncs, infos = env.step(dict.fromkeys(env.agents, 0))
        assert set(obs) == set(env.possible_agents)
        assert all(type(r) is float for r in rewards.values())
        assert terms == {**dict.fromkeys(env.possible_agents, False), ALL: False}
        done = t == 25
        assert truncs == {**dict.fromkeys(env.possible_agents, done), ALL: done}
        assert infos == {a: {} for a in env.possible_agents}
        assert env.observation_space.contains(obs)
    assert env.agents == []
    with pytest.raises(ValueError, match="agent_0"):
        env.step({"agent_0": 0})
    obs, _ = env.reset()
    assert set(obs) == set(env.possible_agents) == set(env.agents)


def test_reset_is_seeded() -> None:
    env_a = RSPMultiAgentEnv({"env": "builtin/same_action"})
    env_b = RSPMultiAgentEnv({"env": "builtin/same_action"})
    run_a, run_b = _run_episode(env_a, 5), _run_episode(env_b, 5)
    for a_out, b_out in zip(run_a, run_b, strict=True):
        assert a_out[1] == b_out[1]
        for agent in a_out[0]:
            np.testing.assert_array_equal(
                a_out[0][agent][OBS_KEY], b_out[0][agent][OBS_KEY]
            )


def test_unmasked_mask_is_shared_read_only_ones() -> None:
    env = RSPMultiAgentEnv({"env": "builtin/same_action"})
    obs, _ = env.reset(seed=0)
    mask = obs["agent_0"][ACTION_MASK_KEY]
    assert not mask.flags.writeable
    with pytest.raises(ValueError):
        mask[0] = 0.0


def test_with_state_false() -> None:
    env = RSPMultiAgentEnv({"env": "builtin/same_action", "with_state": False})
    assert set(env.observation_spaces["agent_0"].spaces) == {OBS_KEY, ACTION_MASK_KEY}
    obs, _ = env.reset(seed=0)
    assert set(obs["agent_1"]) == {OBS_KEY, ACTION_MASK_KEY}
    obs = env.step(dict.fromkeys(env.agents, 1))[0]
    assert set(obs["agent_1"]) == {OBS_KEY, ACTION_MASK_KEY}


def test_config_errors() -> None:
    with pytest.raises(ValueError, match="'bogus'") as info:
        RSPMultiAgentEnv({"env": "builtin/same_action", "bogus": 1})
    for key in ("env", "env_config", "with_state"):
        assert key in str(info.value)
    with pytest.raises(ValueError, match="needs 'env'"):
        RSPMultiAgentEnv({})
    with pytest.raises(ValueError, match="builtin/nope"):
        RSPMultiAgentEnv({"env": "builtin/nope"})
    with pytest.raises(ValueError, match="bogus"):
        RSPMultiAgentEnv({"env": "builtin/same_action", "env_config": {"bogus": 1}})


def test_actions_for_unknown_agents_rejected() -> None:
    env = RSPMultiAgentEnv({"env": "builtin/same_action"})
    env.reset(seed=0)
    with pytest.raises(ValueError, match="agent_7"):
        env.step({"agent_0": 0, "agent_1": 0, "agent_2": 0, "agent_7": 0})


def test_env_context_and_make_rllib_env() -> None:
    ctx = EnvContext({"env": "builtin/same_action", "with_state": False}, 2)
    env = make_rllib_env(ctx)
    assert isinstance(env, RSPMultiAgentEnv)
    assert not env.with_state


def test_masked_dict_obs_split_and_early_finish() -> None:
    env = RSPMultiAgentEnv({"env": f"{HERE}:make_masked"})
    assert env.task_name == f"{HERE}:make_masked"
    space = env.observation_spaces["agent_0"]
    assert space[OBS_KEY] == gymnasium.spaces.Box(-10, 10, (3,), np.float32)
    assert space[ACTION_MASK_KEY] == gymnasium.spaces.Box(0, 1, (4,), np.float32)
    assert space[STATE_KEY].shape == (2,)  # inferred from a first state() call
    obs, _ = env.reset()
    assert env.observation_space.contains(obs)
    np.testing.assert_array_equal(obs["agent_1"][OBS_KEY], [0, 1, 0])
    mask = obs["agent_1"][ACTION_MASK_KEY]
    assert mask.dtype == np.float32
    np.testing.assert_array_equal(mask, [1, 1, 0, 0])
    assert obs["agent_0"][STATE_KEY].dtype == np.float32

    steps = _run_episode(env)
    assert len(steps) == 4
    # Step 2: agent_1 terminates and still gets its final obs, then nothing.
    obs, rewards, terms, truncs, infos = steps[1]
    assert set(obs) == {"agent_0", "agent_1"}
    assert terms == {"agent_0": False, "agent_1": True, ALL: False}
    np.testing.assert_array_equal(obs["agent_1"][ACTION_MASK_KEY], [0, 0, 1, 1])
    for obs, rewards, terms, truncs, infos in steps[2:]:
        assert set(obs) == set(rewards) == set(infos) == {"agent_0"}
        assert set(terms) == set(truncs) == {"agent_0", ALL}
    obs, rewards, terms, truncs, infos = steps[-1]
    assert terms == {"agent_0": True, ALL: True}
    assert truncs == {"agent_0": False, ALL: False}
    assert infos["agent_0"] == {"t": 4, INFO_WON_KEY: True}
    np.testing.assert_array_equal(obs["agent_0"][STATE_KEY], [4, 0])


def test_masked_env_feeds_rllib_episode() -> None:
    env = RSPMultiAgentEnv({"env": f"{HERE}:make_masked"})
    episode = MultiAgentEpisode(
        observation_space=env.observation_space, action_space=env.action_space
    )
    obs, infos = env.reset()
    episode.add_env_reset(observations=obs, infos=infos)
    while not episode.is_done:
        actions = {
            a: int(np.argmax(obs[a][ACTION_MASK_KEY]))
            for a in episode.get_agents_to_act()
        }
        obs, rewards, terms, truncs, infos = env.step(actions)
        episode.add_env_step(
            obs, actions, rewards, infos, terminateds=terms, truncateds=truncs
        )
    assert episode.env_t == 4
    assert episode.agent_episodes["agent_1"].is_terminated
    assert len(episode.agent_episodes["agent_1"]) == 2
    assert len(episode.agent_episodes["agent_0"]) == 4


@pytest.mark.parametrize(
    "name", ["builtin/same_action", "builtin/distinct_roles", f"{HERE}:make_masked"]
)
def test_passes_rllib_env_checker(name: str) -> None:
    check_multiagent_environments(RSPMultiAgentEnv({"env": name}))


def test_env_without_state() -> None:
    with pytest.raises(ValueError) as info:
        RSPMultiAgentEnv({"env": f"{HERE}:make_no_state"})
    message = str(info.value)
    assert f"{HERE}:make_no_state" in message
    assert "env.state()" in message
    assert "MAPPO" in message and "QMIX" in message
    assert "with_state=False" in message
    env = RSPMultiAgentEnv({"env": f"{HERE}:make_no_state", "with_state": False})
    steps = _run_episode(env)
    assert len(steps) == 25 and STATE_KEY not in steps[-1][0]["agent_0"]


def test_non_discrete_action_space_rejected() -> None:
    with pytest.raises(ValueError, match="agent_0.*Box"):
        RSPMultiAgentEnv({"env": f"{HERE}:make_box_action"})


def test_unsupported_obs_space_rejected() -> None:
    with pytest.raises(ValueError, match="agent_0.*Discrete"):
        RSPMultiAgentEnv({"env": f"{HERE}:make_discrete_obs"})


def test_mpe_simple_spread() -> None:
    env = RSPMultiAgentEnv({"env": "mpe/simple_spread"})
    assert env.n_actions == 5
    space = env.observation_spaces["agent_0"]
    assert space[OBS_KEY].shape == (18,)
    assert space[STATE_KEY].shape == (54,)
    obs, _ = env.reset(seed=0)
    assert obs["agent_2"][STATE_KEY].shape == (54,)
    assert obs["agent_2"][OBS_KEY].shape == (18,)
    steps = _run_episode(env)
    assert len(steps) == 25
    obs, rewards, terms, truncs, _ = steps[-1]
    assert truncs[ALL] and not terms[ALL]
    assert all(type(r) is float for r in rewards.values())
    assert env.agents == []


def test_mpe_simple_spread_is_mpe2s_parallel_env_step_for_step() -> None:
    # The factory leaves out PettingZoo's checking wrappers; the episodes are the
    # same as mpe2's own parallel_env for the same seed and actions.
    from mpe2 import simple_spread_v3

    ours = RSPMultiAgentEnv({"env": "mpe/simple_spread"}).raw_env
    theirs = simple_spread_v3.parallel_env(
        N=3, local_ratio=0.5, max_cycles=25, continuous_actions=False
    )
    rng = np.random.default_rng(0)
    for seed in (0, 1):
        a, b = ours.reset(seed=seed), theirs.reset(seed=seed)
        for x, y in zip(a, b, strict=True):
            np.testing.assert_equal(x, y)
        while theirs.agents:
            actions = {agent: int(rng.integers(5)) for agent in theirs.agents}
            for x, y in zip(ours.step(actions), theirs.step(actions), strict=True):
                np.testing.assert_equal(x, y)
            np.testing.assert_array_equal(ours.state(), theirs.state())
        assert ours.agents == []


def test_action_outside_the_action_space_is_an_error() -> None:
    env = RSPMultiAgentEnv({"env": "mpe/simple_spread"})
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action 5 of 'agent_1' is outside .*5"):
        env.step({"agent_0": 0, "agent_1": 5, "agent_2": 0})
    with pytest.raises(ValueError, match="action -1 of 'agent_0'"):
        env.step({"agent_0": -1, "agent_1": 0, "agent_2": 0})
