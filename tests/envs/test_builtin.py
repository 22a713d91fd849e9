"""Tests of the built-in numpy tasks ``SameActionEnv`` and ``DistinctRolesEnv``."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

from rsp_rllib.envs.builtin import DistinctRolesEnv, SameActionEnv

ENV_CLASSES = [SameActionEnv, DistinctRolesEnv]

Policy = Callable[[dict[str, np.ndarray]], dict[str, int]]


def _rollout(
    env: SameActionEnv | DistinctRolesEnv,
    policy: Policy,
    seed: int | None,
    n_episodes: int = 1,
) -> tuple[list[float], list[float], list[np.ndarray]]:
    """Runs episodes; returns per-step team rewards, per-step RSA and observations.

    Args:
        env: The env.
        policy: ``{agent: obs [L]} -> {agent: action}``.
        seed: Seed of the first reset (later resets continue the stream).
        n_episodes: Episodes to run.

    Returns:
        ``(rewards, rsas, obs)``: lists over steps; ``obs`` holds ``[n, L]`` arrays
        of the observations the actions were taken on.
    """
    rewards: list[float] = []
    rsas: list[float] = []
    observations: list[np.ndarray] = []
    for ep in range(n_episodes):
        obs, _ = env.reset(seed=seed if ep == 0 else None)
        while env.agents:
            actions = policy(obs)
            observations.append(np.stack([obs[a] for a in env.possible_agents]))
            counts = np.bincount(list(actions.values()), minlength=env.n_actions)
            rsas.append(counts.max() / env.n_agents)
            obs, rew, term, trunc, infos = env.step(actions)
            assert len(set(rew.values())) == 1, "team reward must be shared"
            assert not any(term.values())
            rewards.append(next(iter(rew.values())))
    return rewards, rsas, observations


def _cue(o: np.ndarray, k: int) -> int:
    """Decodes the cue from an observation (argmax of the one-hot part)."""
    return int(np.argmax(o[:k]))


@pytest.mark.parametrize("cls", ENV_CLASSES)
def test_parallel_api(cls: type) -> None:
    parallel_api_test(cls(), num_cycles=30)


@pytest.mark.parametrize("cls", ENV_CLASSES)
def test_spaces_state_and_obs(cls: type) -> None:
    env = cls(n_agents=4, episode_len=3)
    assert env.possible_agents == ["agent_0", "agent_1", "agent_2", "agent_3"]
    obs, infos = env.reset(seed=1)
    assert infos == {a: {} for a in env.possible_agents}
    space = env.observation_space("agent_0")
    assert space is env.observation_space("agent_0")
    assert env.action_space("agent_2").n == env.n_actions
    for a, o in obs.items():
        assert o.dtype == np.float32 and o.shape == space.shape
        assert env.observation_space(a).contains(o)
    state = env.state()
    assert state.dtype == np.float32
    assert state.shape == (4 * space.shape[0],) == env.state_space.shape
    np.testing.assert_array_equal(
        state, np.concatenate([obs[a] for a in env.possible_agents])
    )
    assert env.state_space.contains(state)


def test_default_sizes() -> None:
    same = SameActionEnv()
    assert (same.n_agents, same.n_actions, same.episode_len) == (3, 5, 25)
    assert same.observation_space("agent_0").shape == (5 + 4,)
    distinct = DistinctRolesEnv(n_agents=4)
    assert (distinct.n_actions, distinct.episode_len) == (4, 25)
    assert distinct.observation_space("agent_0").shape == (4,)


@pytest.mark.parametrize("cls", ENV_CLASSES)
def test_truncation_then_step_raises(cls: type) -> None:
    env = cls(episode_len=4)
    env.reset(seed=0)
    actions = dict.fromkeys(env.possible_agents, 0)
    for t in range(4):
        _, _, term, trunc, _ = env.step(actions)
        assert not any(term.values())
        assert all(trunc.values()) == (t == 3)
        assert any(trunc.values()) == (t == 3)
    assert env.agents == []
    with pytest.raises(RuntimeError, match=r"reset\(\)"):
        env.step(actions)
    env.reset()
    assert env.agents == env.possible_agents


@pytest.mark.parametrize("cls", ENV_CLASSES)
def test_bad_actions(cls: type) -> None:
    env = cls()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="missing"):
        env.step({"agent_0": 0, "agent_1": 0})
    with pytest.raises(ValueError, match="agent_9"):
        env.step({"agent_0": 0, "agent_1": 0, "agent_9": 0})
    with pytest.raises(ValueError, match=r"\[0, "):
        env.step(dict.fromkeys(env.possible_agents, env.n_actions))


def test_state_before_reset_raises() -> None:
    with pytest.raises(RuntimeError, match=r"reset\(\)"):
        SameActionEnv().state()


@pytest.mark.parametrize(
    ("cls", "kwargs", "match"),
    [
        (SameActionEnv, {"n_agents": 1}, "n_agents=1"),
        (SameActionEnv, {"n_agents": 2.5}, "n_agents=2.5"),
        (SameActionEnv, {"episode_len": 0}, "episode_len=0"),
        (SameActionEnv, {"noise": -1.0}, "noise=-1.0"),
        (SameActionEnv, {"n_distractors": -1}, "n_distractors=-1"),
        (DistinctRolesEnv, {"n_agents": 4, "n_actions": 3}, "n_actions=3.*n_agents=4"),
        (DistinctRolesEnv, {"noise": float("nan")}, "noise=nan"),
    ],
)
def test_constructor_validation(cls: type, kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        cls(**kwargs)


def _random_policy(env: SameActionEnv | DistinctRolesEnv, seed: int) -> Policy:
    rng = np.random.default_rng(seed)
    return lambda obs: {a: int(rng.integers(env.n_actions)) for a in obs}


@pytest.mark.parametrize("cls", ENV_CLASSES)
def test_seeding_determinism(cls: type) -> None:
    env = cls()
    run_a = _rollout(env, _random_policy(env, 0), seed=7, n_episodes=2)
    run_b = _rollout(env, _random_policy(env, 0), seed=7, n_episodes=2)
    run_c = _rollout(env, _random_policy(env, 0), seed=8, n_episodes=2)
    assert run_a[0] == run_b[0]
    np.testing.assert_array_equal(np.stack(run_a[2]), np.stack(run_b[2]))
    assert not np.array_equal(np.stack(run_a[2]), np.stack(run_c[2]))
    # The unseeded second episode continues the stream instead of repeating it.
    first, second = np.stack(run_a[2][:25]), np.stack(run_a[2][25:])
    assert not np.array_equal(first, second)


def test_same_action_ideal_policy() -> None:
    env = SameActionEnv(n_agents=4, n_actions=6)
    k = env.n_actions

    def ideal(obs: dict[str, np.ndarray]) -> dict[str, int]:
        return {a: _cue(o, k) for a, o in obs.items()}

    rewards, rsas, _ = _rollout(env, ideal, seed=0, n_episodes=3)
    assert sum(rewards) == pytest.approx(3 * env.episode_len)
    assert all(r == 1.0 for r in rewards)
    assert all(rsa == 1.0 for rsa in rsas)


@pytest.mark.parametrize(("n", "k"), [(3, 3), (4, 6)])
def test_distinct_roles_ideal_policy(n: int, k: int) -> None:
    env = DistinctRolesEnv(n_agents=n, n_actions=k)

    def ideal(obs: dict[str, np.ndarray]) -> dict[str, int]:
        return {
            a: (_cue(o, k) + env.possible_agents.index(a)) % k for a, o in obs.items()
        }

    rewards, rsas, _ = _rollout(env, ideal, seed=0, n_episodes=3)
    assert sum(rewards) == pytest.approx(3 * env.episode_len)
    assert all(rsa == pytest.approx(1.0 / n) for rsa in rsas)


def test_distinct_roles_shared_policy_gets_one_over_n() -> None:
    n = 3
    env = DistinctRolesEnv(n_agents=n)
    # A deterministic shared policy that plays one target (here: the cue, i.e.
    # agent 0's role) gets exactly 1/n every step; so does a constant action.

    def cue_policy(obs: dict[str, np.ndarray]) -> dict[str, int]:
        return {a: _cue(o, n) for a, o in obs.items()}

    def constant(obs: dict[str, np.ndarray]) -> dict[str, int]:
        return dict.fromkeys(obs, 1)

    rewards, rsas, _ = _rollout(env, cue_policy, seed=0, n_episodes=4)
    assert all(r == pytest.approx(1.0 / n) for r in rewards)
    assert all(rsa == 1.0 for rsa in rsas)
    rewards, _, _ = _rollout(env, constant, seed=1, n_episodes=4)
    assert all(r == pytest.approx(1.0 / n) for r in rewards)
    # A stochastic shared policy: 1/n of the ideal reward in expectation.
    rewards, _, _ = _rollout(env, _random_policy(env, 3), seed=2, n_episodes=200)
    assert np.mean(rewards) == pytest.approx(1.0 / n, abs=0.02)


def _mean_population_std(observations: list[np.ndarray]) -> float:
    """Mean over steps and dims of the std across agents; obs items are ``[n, L]``."""
    return float(np.stack(observations).std(axis=1).mean())


def test_same_action_obs_dissimilar_distinct_roles_obs_similar() -> None:
    same, distinct = SameActionEnv(), DistinctRolesEnv()
    _, _, same_obs = _rollout(same, _random_policy(same, 0), seed=0, n_episodes=8)
    _, _, dist_obs = _rollout(
        distinct, _random_policy(distinct, 0), seed=0, n_episodes=8
    )
    same_std = _mean_population_std(same_obs)
    distinct_std = _mean_population_std(dist_obs)
    assert distinct_std < 0.02
    assert same_std > 0.1
    assert same_std > 10 * distinct_std
