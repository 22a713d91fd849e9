"""Any PettingZoo env by import path: keyword factories, classes, RLlib-style
factories, and envs without ``state()`` (critic / mixer on concatenated obs)."""

from __future__ import annotations

import numpy as np
import pytest

from rsp_rllib.constants import OBS_KEY, STATE_KEY
from rsp_rllib.envs import RSPMultiAgentEnv, SameActionEnv, make_parallel_env

HERE = "tests.envs.test_import_paths"
WRAPPERS = "tests.envs.test_wrappers"


def keyword_factory(n_agents: int = 3, episode_len: int = 25):
    """PettingZoo's convention: keyword arguments with defaults."""
    return SameActionEnv(n_agents=n_agents, episode_len=episode_len)


def kwargs_factory(**kwargs):
    """Like mpe2's ``parallel_env(**kwargs)``."""
    return SameActionEnv(**kwargs)


def rllib_factory(env_config):
    """RLlib's convention: one env_config dict."""
    return SameActionEnv(**env_config)


def needs_positional(a, b):
    return SameActionEnv()


@pytest.mark.parametrize(
    "factory", ["keyword_factory", "kwargs_factory", "rllib_factory"]
)
def test_every_factory_convention_gets_the_env_config(factory):
    env = make_parallel_env(f"{HERE}:{factory}", {"n_agents": 2, "episode_len": 7})
    assert env.possible_agents == ["agent_0", "agent_1"]
    assert env.episode_len == 7


def test_pettingzoo_keyword_factory_by_import_path():
    env = make_parallel_env("mpe2.simple_spread_v3:parallel_env", {"N": 2})
    assert len(env.possible_agents) == 2


def test_keyword_factory_names_unknown_keys_and_positional_needs():
    with pytest.raises(ValueError, match=r"Unknown env_config key\(s\) \['bogus'\]"):
        make_parallel_env(f"{HERE}:keyword_factory", {"bogus": 1})
    with pytest.raises(TypeError, match=r"needs positional argument\(s\) \['a', 'b'\]"):
        make_parallel_env(f"{HERE}:needs_positional")


def test_auto_state_uses_env_state_or_concatenated_observations():
    with_state = RSPMultiAgentEnv({"env": "builtin/same_action", "with_state": "auto"})
    assert with_state.state_source == "env.state()"
    env = RSPMultiAgentEnv({"env": f"{WRAPPERS}:make_no_state", "with_state": "auto"})
    assert env.state_source == "concatenated observations"
    obs, _ = env.reset(seed=0)
    expected = np.concatenate([obs[a][OBS_KEY] for a in env.possible_agents])
    for a in env.possible_agents:
        np.testing.assert_array_equal(obs[a][STATE_KEY], expected)
        assert env.observation_space[a][STATE_KEY].contains(obs[a][STATE_KEY])
    with pytest.raises(ValueError, match=r"'with_state' must be True, False or 'auto'"):
        RSPMultiAgentEnv({"env": "builtin/same_action", "with_state": "yes"})
