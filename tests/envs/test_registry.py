"""Tests of the task registry and import-path resolution."""

from __future__ import annotations

import dataclasses
from typing import Any

import gymnasium
import numpy as np
import pytest
from pettingzoo import ParallelEnv

from rsp_rllib.envs import (
    TaskSpec,
    UnknownTaskError,
    get_task,
    list_tasks,
    make_parallel_env,
    register_task,
    registry,
    resolve_env,
)
from rsp_rllib.envs.builtin import DistinctRolesEnv, SameActionEnv

BUILTIN_NAMES = ["builtin/distinct_roles", "builtin/same_action", "mpe/simple_spread"]


class TinyEnv(ParallelEnv):
    """Two agents, obs float32 [2], Discrete(2) actions, ``length`` steps."""

    metadata = {"name": "tiny_v0"}

    def __init__(self, length: int = 2) -> None:
        self.length = length
        self.possible_agents = ["a", "b"]
        self.agents: list[str] = []
        self._obs_space = gymnasium.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self._act_space = gymnasium.spaces.Discrete(2)
        self._t = 0

    def observation_space(self, agent: str) -> gymnasium.spaces.Box:
        return self._obs_space

    def action_space(self, agent: str) -> gymnasium.spaces.Discrete:
        return self._act_space

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict]]:
        self.agents = list(self.possible_agents)
        self._t = 0
        return {a: np.zeros(2, np.float32) for a in self.agents}, {
            a: {} for a in self.agents
        }

    def step(self, actions: dict[str, int]) -> tuple[dict, dict, dict, dict, dict]:
        self._t += 1
        done = self._t >= self.length
        agents = self.agents
        if done:
            self.agents = []
        return (
            {a: np.zeros(2, np.float32) for a in agents},
            dict.fromkeys(agents, 1.0),
            dict.fromkeys(agents, False),
            dict.fromkeys(agents, done),
            {a: {} for a in agents},
        )


def make_tiny(env_config: dict[str, Any]) -> TinyEnv:
    """Import-path factory used by the tests: ``TinyEnv(**env_config)``."""
    return TinyEnv(**env_config)


def make_not_an_env(env_config: dict[str, Any]) -> object:
    """A broken factory: returns something that is not a ParallelEnv."""
    return gymnasium.make("CartPole-v1")


NOT_CALLABLE = 42

HERE = __name__  # the module name pytest imported this file under


@pytest.fixture
def scratch_registry(monkeypatch: pytest.MonkeyPatch) -> dict[str, TaskSpec]:
    """Gives the test a copy of the registry, restored afterwards."""
    copy = dict(registry._REGISTRY)
    monkeypatch.setattr(registry, "_REGISTRY", copy)
    return copy


def test_list_tasks_contents() -> None:
    tasks = list_tasks()
    names = [t.name for t in tasks]
    assert names == sorted(names)
    assert set(BUILTIN_NAMES) <= set(names)
    same = get_task("builtin/same_action")
    assert same.family == "builtin"
    assert (same.n_agents, same.has_state, same.has_action_mask) == (3, True, False)
    assert (same.ideal_return, same.ideal_rsa, same.extra) == (25.0, "1", "")
    distinct = get_task("builtin/distinct_roles")
    assert (distinct.ideal_return, distinct.ideal_rsa) == (25.0, "1/n")
    spread = get_task("mpe/simple_spread")
    assert spread.family == "mpe" and spread.extra == "" and not spread.has_win
    assert spread.ideal_return is None and spread.ideal_rsa is None
    for t in tasks:
        assert t.description and "\n" not in t.description


def test_task_spec_is_frozen() -> None:
    spec = get_task("builtin/same_action")
    with pytest.raises(dataclasses.FrozenInstanceError):
        spec.name = "x/y"  # type: ignore[misc]


def test_unknown_name_message() -> None:
    with pytest.raises(UnknownTaskError) as info:
        get_task("builtin/nope")
    assert isinstance(info.value, ValueError)
    message = str(info.value)
    assert "'builtin/nope'" in message
    for name in BUILTIN_NAMES:
        assert name in message
    assert "package.module:factory" in message
    with pytest.raises(UnknownTaskError, match="no_such_task"):
        resolve_env("no_such_task")
    with pytest.raises(UnknownTaskError, match="package.module:factory"):
        make_parallel_env("mpe/nope")


def test_builtin_factories() -> None:
    name, factory = resolve_env("builtin/same_action")
    assert name == "builtin/same_action"
    env = factory({"n_agents": 4})
    assert isinstance(env, SameActionEnv) and env.n_agents == 4
    env = make_parallel_env("builtin/distinct_roles", {"episode_len": 7})
    assert isinstance(env, DistinctRolesEnv) and env.episode_len == 7
    assert isinstance(make_parallel_env("builtin/same_action"), SameActionEnv)


def test_builtin_factory_rejects_unknown_keys() -> None:
    with pytest.raises(ValueError, match="bogus") as info:
        make_parallel_env("builtin/same_action", {"bogus": 1})
    assert "n_distractors" in str(info.value)  # lists the accepted keys
    with pytest.raises(ValueError, match="n_distractors"):
        make_parallel_env("builtin/distinct_roles", {"n_distractors": 2})


def test_mpe_factory_rejects_unknown_keys() -> None:
    with pytest.raises(ValueError, match="continuous_actions") as info:
        make_parallel_env("mpe/simple_spread", {"continuous_actions": True})
    for key in ("N", "local_ratio", "max_cycles"):
        assert key in str(info.value)


def test_import_path_factory() -> None:
    path = f"{HERE}:make_tiny"
    name, factory = resolve_env(path)
    assert name == path
    env = factory({"length": 5})
    assert isinstance(env, TinyEnv) and env.length == 5
    env = make_parallel_env(path, {"length": 3})
    assert isinstance(env, TinyEnv) and env.length == 3


def test_import_path_class_is_constructed_with_kwargs() -> None:
    env = make_parallel_env(f"{HERE}:TinyEnv", {"length": 4})
    assert isinstance(env, TinyEnv) and env.length == 4
    with pytest.raises(ValueError, match="nope"):
        make_parallel_env(f"{HERE}:TinyEnv", {"nope": 1})


def test_bad_import_paths() -> None:
    with pytest.raises(ValueError, match="no_such_pkg_rsp_xyz"):
        resolve_env("no_such_pkg_rsp_xyz.mod:factory")
    with pytest.raises(ValueError, match="no attribute 'missing_factory'"):
        resolve_env(f"{HERE}:missing_factory")
    with pytest.raises(ValueError, match="malformed"):
        resolve_env(f"{HERE}:")
    with pytest.raises(ValueError, match="malformed"):
        resolve_env(":make_tiny")
    with pytest.raises(TypeError, match="not callable"):
        resolve_env(f"{HERE}:NOT_CALLABLE")
    with pytest.raises(TypeError, match="CartPole|TimeLimit|OrderEnforcing"):
        make_parallel_env(f"{HERE}:make_not_an_env")
    with pytest.raises(TypeError, match="pettingzoo.ParallelEnv"):
        make_parallel_env(f"{HERE}:make_not_an_env")
    with pytest.raises(TypeError):
        resolve_env(3)  # type: ignore[arg-type]


def test_register_task(scratch_registry: dict[str, TaskSpec]) -> None:
    spec = TaskSpec(
        name="test/tiny", description="Tiny test env.", factory=make_tiny, n_agents=2
    )
    register_task(spec)
    assert get_task("test/tiny") is spec
    assert "test/tiny" in [t.name for t in list_tasks()]
    assert isinstance(make_parallel_env("test/tiny"), TinyEnv)
    with pytest.raises(ValueError, match="already registered"):
        register_task(spec)
    for bad in ("tiny", "a/b/c", "/tiny", "test/"):
        with pytest.raises(ValueError, match="family/task"):
            register_task(dataclasses.replace(spec, name=bad))


def test_registered_factory_result_is_type_checked(
    scratch_registry: dict[str, TaskSpec],
) -> None:
    register_task(
        TaskSpec(
            name="test/broken",
            description="Returns a gymnasium env.",
            factory=make_not_an_env,  # type: ignore[arg-type]
            n_agents=1,
        )
    )
    with pytest.raises(TypeError, match="test/broken"):
        make_parallel_env("test/broken")


def test_scratch_registry_was_restored() -> None:
    assert "test/tiny" not in [t.name for t in list_tasks()]
