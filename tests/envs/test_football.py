"""Google Research Football tasks (grf/*): API, shapes, seeding, win flag, training.

Tests that need gfootball skip when it is not installed (`make football` builds
it; CI installs it). The missing-extra error and the config checks run always.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rsp_rllib import constants as C
from rsp_rllib.envs import football
from rsp_rllib.envs.registry import get_task, list_tasks, make_parallel_env

TASK = "grf/academy_3_vs_1_with_keeper"
FAST_TASK = "grf/academy_pass_and_shoot_with_keeper"  # 2 agents, the fastest.
#: gfootball's default action set: 0 idle, 5 right, 11 short pass, 12 shot.
IDLE, RIGHT, SHORT_PASS, SHOT = 0, 5, 11, 12


@pytest.fixture(scope="module")
def gfootball():
    return pytest.importorskip("gfootball")


def _random_episode(env, rng, seed=None, max_steps=1000):
    """Plays one episode with random actions; returns its per-step records."""
    obs, infos = env.reset(seed=seed)
    steps = [(obs, None, None, None, infos)]
    for _ in range(max_steps):
        acts = {a: int(rng.integers(0, 19)) for a in env.agents}
        obs, rew, term, trunc, infos = env.step(acts)
        steps.append((obs, rew, term, trunc, infos))
        if not env.agents:
            break
    return steps


# -- always (no gfootball needed) --------------------------------------------------


def test_tasks_are_registered_with_agent_counts_and_extra():
    names = {s.name: s for s in list_tasks()}
    for scenario, n in football.GRF_SCENARIOS.items():
        spec = names[f"grf/{scenario}"]
        assert spec.n_agents == n
        assert spec.extra == "football"
        assert spec.has_win and spec.has_state and not spec.has_action_mask
    assert get_task(TASK).n_agents == 3


def test_missing_gfootball_names_the_extra_and_make_target(monkeypatch):
    # A None entry makes `import gfootball.env` raise ImportError.
    monkeypatch.setitem(sys.modules, "gfootball", None)
    monkeypatch.setitem(sys.modules, "gfootball.env", None)
    with pytest.raises(football.FootballMissingError) as err:
        make_parallel_env(TASK)
    msg = str(err.value)
    assert TASK in msg and "'football' extra" in msg and "make football" in msg
    assert isinstance(err.value, ImportError)


@pytest.mark.parametrize(
    ("env_config", "error", "match"),
    [
        ({"time_limt": 10}, ValueError, r"Unknown env_config key\(s\) \['time_limt'\]"),
        ({"time_limit": 0}, ValueError, "time_limit must be a positive int, got 0"),
        ({"time_limit": 2.5}, ValueError, "time_limit must be a positive int"),
        ({"checkpoint_reward": "yes"}, TypeError, "checkpoint_reward must be a bool"),
    ],
)
def test_bad_env_config(env_config, error, match):
    with pytest.raises(error, match=match):
        make_parallel_env(TASK, env_config)


def test_unknown_scenario():
    with pytest.raises(ValueError, match="Unknown GRF scenario 'academy_corner'"):
        football.football_factory("academy_corner")
    with pytest.raises(ValueError, match="seconds must be positive"):
        football.simulator_steps_per_second(TASK.split("/")[1], 0)


# -- with gfootball ----------------------------------------------------------------


def test_parallel_api(gfootball):
    from pettingzoo.test import parallel_api_test

    env = make_parallel_env(FAST_TASK, {"time_limit": 40})
    try:
        parallel_api_test(env, num_cycles=120)
    finally:
        env.close()


@pytest.mark.parametrize("scenario", sorted(football.GRF_SCENARIOS))
def test_every_task_builds_and_steps(gfootball, scenario):
    n = football.GRF_SCENARIOS[scenario]
    env = make_parallel_env(f"grf/{scenario}")
    try:
        obs, infos = env.reset(seed=0)
        assert env.agents == [f"player_{i}" for i in range(n)]
        assert all(o.shape == (115,) for o in obs.values())
        assert env.state().shape == (n * 115,)
        for _ in range(10):
            if not env.agents:
                break
            obs, rew, *_ = env.step(dict.fromkeys(env.agents, RIGHT))
            assert len(obs) == len(rew) == n
    finally:
        env.close()


def test_shapes_masks_state_and_rewards_through_the_rllib_wrapper(gfootball):
    from rsp_rllib.envs.wrappers import RSPMultiAgentEnv

    env = RSPMultiAgentEnv({"env": TASK})
    try:
        assert env.possible_agents == ["player_0", "player_1", "player_2"]
        obs, _ = env.reset(seed=3)
        assert set(obs) == set(env.possible_agents)
        raw = np.stack([obs[a][C.OBS_KEY] for a in env.possible_agents])
        for a in env.possible_agents:
            o = obs[a]
            assert o[C.OBS_KEY].shape == (115,) and o[C.OBS_KEY].dtype == np.float32
            assert o[C.STATE_KEY].shape == (3 * 115,)
            np.testing.assert_array_equal(o[C.STATE_KEY], raw.reshape(-1))
            np.testing.assert_array_equal(o[C.ACTION_MASK_KEY], np.ones(19))
            assert env.observation_spaces[a].contains(o)
            assert env.action_spaces[a].n == 19
        # simple115v2 views are global: agents differ only in the active-player
        # one-hot (features 97-107), where each has its own player marked.
        other = np.ones(115, bool)
        other[97:108] = False
        assert np.all(raw[:, other] == raw[0, other])
        active = raw[:, 97:108]
        assert np.all(active.sum(axis=1) == 1)
        assert len({int(i) for i in active.argmax(axis=1)}) == 3
        rng = np.random.default_rng(0)
        for _ in range(400):
            acts = {a: int(rng.integers(0, 19)) for a in env.agents}
            obs, rew, term, trunc, infos = env.step(acts)
            assert len(set(rew.values())) == 1  # one team reward
            assert all(C.INFO_WON_KEY in i for i in infos.values())
            if term["__all__"] or trunc["__all__"]:
                obs, _ = env.reset()
    finally:
        env.close()


def test_terminated_vs_truncated(gfootball):
    env = make_parallel_env(TASK, {"time_limit": 5})
    try:
        env.reset(seed=0)
        for _ in range(5):
            _, _, term, trunc, _ = env.step(dict.fromkeys(env.agents, IDLE))
        assert all(trunc.values()) and not any(term.values())
        assert env.agents == []
        with pytest.raises(RuntimeError, match="call reset"):
            env.step(dict.fromkeys(env.possible_agents, IDLE))
    finally:
        env.close()
    # Without the time limit, random play ends by a gfootball event (out of play,
    # possession change or a goal) before the scenario's 400 frames: terminated.
    env = make_parallel_env(TASK, {"time_limit": 1000})
    try:
        rng = np.random.default_rng(1)
        for ep in range(3):
            last = _random_episode(env, rng, seed=ep)[-1]
            term, trunc = last[2], last[3]
            assert all(term.values()) and not any(trunc.values())
    finally:
        env.close()


def test_bad_actions(gfootball):
    env = make_parallel_env(TASK)
    try:
        env.reset(seed=0)
        with pytest.raises(ValueError, match="needs one action for each of"):
            env.step({"player_0": 0})
        with pytest.raises(ValueError, match=r"Action 19 of 'player_1' is not"):
            env.step({"player_0": 0, "player_1": 19, "player_2": 0})
    finally:
        env.close()


def _trajectory(env, seed, n_episodes=2):
    """Observations and rewards of ``n_episodes`` seeded-random episodes."""
    rng = np.random.default_rng(seed)
    out = []
    for ep in range(n_episodes):
        for obs, rew, *_ in _random_episode(env, rng, seed=seed if ep == 0 else None):
            out.append(np.stack(list(obs.values())))
            if rew is not None:
                out.append(np.array(list(rew.values())))
    return out


def test_seeded_episodes_are_reproducible(gfootball):
    a = make_parallel_env(TASK)
    b = make_parallel_env(TASK)
    try:
        ta = _trajectory(a, seed=7)
        tb = _trajectory(b, seed=7)
        assert len(ta) == len(tb)
        for x, y in zip(ta, tb, strict=True):
            np.testing.assert_array_equal(x, y)
        # Re-seeding the same env replays it; another seed gives another game.
        ta2 = _trajectory(a, seed=7)
        assert len(ta2) == len(ta)
        assert all(np.array_equal(x, y) for x, y in zip(ta, ta2, strict=True))
        tc = _trajectory(a, seed=8)
        assert len(tc) != len(ta) or any(
            not np.array_equal(x, y) for x, y in zip(ta, tc, strict=True)
        )
    finally:
        a.close()
        b.close()


def _fingerprint(task: str) -> str:
    """Hex sum and length of one seeded random episode's observations."""
    env = make_parallel_env(task)
    try:
        rng = np.random.default_rng(5)
        obs, _ = env.reset(seed=5)
        acc = [np.stack(list(obs.values()))]
        while env.agents:
            obs, *_ = env.step({a: int(rng.integers(0, 19)) for a in env.agents})
            acc.append(np.stack(list(obs.values())))
    finally:
        env.close()
    return f"{np.concatenate(acc).astype(np.float64).sum().hex()} {len(acc)}"


@pytest.mark.slow  # A second process importing Ray and gfootball (~20 s).
def test_seeded_episode_is_reproducible_across_processes(gfootball):
    child = (
        "import sys; from tests.envs.test_football import _fingerprint; "
        "print(_fingerprint(sys.argv[1]))"
    )
    out = subprocess.run(
        [sys.executable, "-c", child, TASK],
        check=True,
        capture_output=True,
        text=True,
        timeout=300,
        cwd=Path(__file__).resolve().parents[2],
    ).stdout.splitlines()[-1]
    assert out == _fingerprint(TASK)


def test_win_flag_is_set_by_a_goal(gfootball):
    """A scripted pass-run-shoot play scores in some seeded episodes (2 of these
    10 with gfootball 2.10.2; random play scores in ~1%); won is exactly 'scored'.
    """
    env = make_parallel_env(TASK)
    outcomes = []
    try:
        for seed in range(10):
            env.reset(seed=seed)
            t = 0
            while env.agents:
                act = SHORT_PASS if t < 2 else (RIGHT if t < 5 else SHOT)
                _, rew, term, trunc, infos = env.step(dict.fromkeys(env.agents, act))
                t += 1
            scored = infos["player_0"]["score_reward"] > 0
            assert all(i[C.INFO_WON_KEY] == scored for i in infos.values())
            if scored:
                assert all(r == 1.0 for r in rew.values())
                assert all(term.values()) and not any(trunc.values())
            outcomes.append(scored)
    finally:
        env.close()
    assert any(outcomes) and not all(outcomes)


def test_checkpoint_reward_adds_dense_reward(gfootball):
    env = make_parallel_env(TASK, {"checkpoint_reward": True})
    try:
        env.reset(seed=0)
        total = 0.0
        while env.agents:
            _, rew, *_ = env.step(dict.fromkeys(env.agents, RIGHT))
            total += rew["player_0"]
        # Running at goal with the ball collects checkpoints: 0.1 per ring and
        # agent, averaged over the 3 agents.
        assert total > 0
    finally:
        env.close()


def test_simulator_steps_per_second(gfootball):
    sps = football.simulator_steps_per_second("academy_3_vs_1_with_keeper", 0.5)
    assert sps > 0


# -- training runs -----------------------------------------------------------------


def test_short_mappo_rsp_run_reports_win_rate_and_rsa(gfootball, ray_start):
    from rsp_rllib import MAPPOConfig

    config = (
        MAPPOConfig()
        .task(TASK, {"time_limit": 40})
        .rsp(beta=0.01)
        .training(train_batch_size_per_learner=400, minibatch_size=200, num_epochs=1)
        .env_runners(num_envs_per_env_runner=2)
        .debugging(seed=0)
    )
    algo = config.build_algo()
    try:
        for _ in range(2):
            result = algo.train()
    finally:
        algo.stop()
    er = result["env_runners"]
    assert 0.0 <= er[C.WIN_RATE] <= 1.0
    assert 1 / 3 <= er[C.RSA_EPISODE_MEAN] <= 1.0
    assert np.isfinite(er[C.OBS_SIM_MEAN])
    learner = result["learners"][C.SHARED_MODULE_ID]
    assert np.isfinite(learner[C.PREF_LOSS]) and 0 <= learner[C.GATE_MEAN] <= 1


def test_short_qmix_rsp_run_reports_win_rate_and_rsa(gfootball, ray_start):
    from rsp_rllib.algorithms.qmix import QMIXConfig

    config = (
        QMIXConfig()
        .task(TASK, {"time_limit": 40})
        .rsp(beta=0.01)
        .training(train_batch_episodes=8, replay_capacity=100)
        .env_runners(num_envs_per_env_runner=2)
        .reporting(min_sample_timesteps_per_iteration=300)
        .debugging(seed=0)
    )
    algo = config.build_algo()
    try:
        for _ in range(2):
            result = algo.train()
    finally:
        algo.stop()
    er = result["env_runners"]
    assert 0.0 <= er[C.WIN_RATE] <= 1.0
    assert 1 / 3 <= er[C.RSA_EPISODE_MEAN] <= 1.0
    learner = result["learners"][C.SHARED_MODULE_ID]
    assert np.isfinite(learner[C.QMIX_LOSS]) and np.isfinite(learner[C.PREF_LOSS])
