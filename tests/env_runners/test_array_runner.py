"""ArrayEnvRunner hands the learner the episodes RLlib's runner builds, counts the
same steps, trains, and refuses what it cannot run."""

from __future__ import annotations

import numpy as np
import pytest
from ray.rllib.core.columns import Columns
from ray.rllib.env.multi_agent_env_runner import MultiAgentEnvRunner

from rsp_rllib import constants as C
from rsp_rllib.algorithms.mappo import MAPPOConfig
from rsp_rllib.env_runners import ArrayEnvRunner, BatchedMetricsEnvRunner
from rsp_rllib.envs.sequential import SequentialArrayEnv

TASK = "builtin/distinct_roles"


def _config(task: str = TASK, **runner):
    return (
        MAPPOConfig()
        .task(task)
        .rsp(beta=0.1)
        .env_runners(num_envs_per_env_runner=3, **runner)
        .debugging(seed=3)
    )


def _agent_data(episode) -> dict:
    out = {}
    for aid, sa in episode.agent_episodes.items():
        n = len(sa)
        obs = sa.get_observations(slice(0, n + 1))
        out[aid] = {
            "obs": np.asarray(obs[C.OBS_KEY]),
            "mask": np.asarray(obs[C.ACTION_MASK_KEY]),
            "state": np.asarray(obs[C.STATE_KEY]),
            "actions": np.asarray(sa.get_actions(slice(0, n))),
            "rewards": np.asarray(sa.get_rewards(slice(0, n))),
            "infos": sa.get_infos(slice(0, n + 1)),
            "t_started": sa.t_started,
            "flags": np.array([sa.is_terminated, sa.is_truncated]),
        }
    return out


@pytest.mark.parametrize("how", [{"num_timesteps": 80}, {"num_episodes": 4}])
def test_same_episodes_as_rllibs_runner(how):
    """Greedy actions of the same module: the same chunks (observations, masks,
    state, actions, rewards, infos, flags, start times) as RLlib's runner, over two
    calls (ongoing episodes cut and continued). In episode mode only the first call
    compares: RLlib's runner also steps the envs past the k-th episode start (see
    test_episode_mode_starts_exactly_the_episodes_it_returns), so the envs' next
    episodes differ."""
    ours = ArrayEnvRunner(config=_config())
    theirs = MultiAgentEnvRunner(config=_config())
    theirs.module.set_state(ours.module.get_state())
    try:
        for _ in range(2 if "num_timesteps" in how else 1):
            mine = ours.sample(**how, explore=False)
            ref = theirs.sample(**how, explore=False)
            assert len(mine) == len(ref)

            def key(e):
                return (e.env_t_started, e.env_t, e.get_return())

            for a, b in zip(sorted(mine, key=key), sorted(ref, key=key), strict=True):
                assert (a.env_t_started, a.env_t) == (b.env_t_started, b.env_t)
                assert (a.is_terminated, a.is_truncated) == (
                    b.is_terminated,
                    b.is_truncated,
                )
                da, db = _agent_data(a), _agent_data(b)
                assert da.keys() == db.keys()
                for aid in da:
                    for field in da[aid]:
                        if field == "infos":
                            assert da[aid][field] == db[aid][field]
                        else:
                            np.testing.assert_array_equal(
                                da[aid][field], db[aid][field], err_msg=field
                            )
    finally:
        ours.stop()
        theirs.stop()


def _buffer(buf) -> dict:
    return {
        "data": buf.data,
        "lookback": buf.lookback,
        "finalized": buf.finalized,
        "space": buf.space,
    }


def _assert_same(a, b, where: str) -> None:
    """Deep equality of nested dicts / lists / arrays, dtypes included."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and list(a) == list(b), where
        for k in a:
            _assert_same(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, list):
        assert isinstance(b, list) and len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _assert_same(x, y, f"{where}[{i}]")
    elif isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray), where
        assert a.dtype == b.dtype and a.shape == b.shape, where
        np.testing.assert_array_equal(a, b, err_msg=where)
    else:
        assert type(a) is type(b) and a == b, where


def _episode_fields(e) -> dict:
    out = {
        "id": e.id_,
        "env_t": e.env_t,
        "env_t_started": e.env_t_started,
        "agent_t_started": dict(e.agent_t_started),
        "lookback": e._len_lookback_buffers,
        "flags": [e.is_terminated, e.is_truncated],
        "hanging": [
            dict(e._hanging_actions_end),
            dict(e._hanging_extra_model_outputs_end),
            dict(e._hanging_rewards_end),
            dict(e._hanging_rewards_begin),
        ],
        "env_t_to_agent_t": {k: _buffer(v) for k, v in e.env_t_to_agent_t.items()},
        "agents": {},
    }
    for aid, sa in e.agent_episodes.items():
        out["agents"][aid] = {
            "ids": [sa.agent_id, sa.module_id, sa.multi_agent_episode_id],
            "t": [sa.t_started, sa.t, len(sa)],
            "flags": [sa.is_terminated, sa.is_truncated, sa.is_numpy],
            "spaces": [sa.observation_space, sa.action_space],
            "observations": _buffer(sa.observations),
            "infos": _buffer(sa.infos),
            "actions": _buffer(sa.actions),
            "rewards": _buffer(sa.rewards),
            "extra": {k: _buffer(v) for k, v in sa.extra_model_outputs.items()},
        }
    return out


@pytest.mark.parametrize(
    "task, recurrent", [(TASK, False), (TASK, True), ("builtin/same_action", False)]
)
def test_numpy_chunks_equal_rllibs_constructor_then_to_numpy(task, recurrent):
    """The episodes assembled from the arrays are, field by field (dtypes, lookback
    buffers, agent-step maps, flags, infos, model outputs), the ones RLlib's
    MultiAgentEpisode builds from per-step dicts and ``to_numpy()`` converts:
    ongoing chunks (with and without a lookback step) and finished episodes, with
    and without a recurrent module's state outputs."""
    runner = ArrayEnvRunner(config=_config(task).recurrent(recurrent))
    seen = []
    build = runner._chunk

    def checked(ep, t1, terminated, truncated):
        mine = build(ep, t1, terminated, truncated)
        ref = runner._dict_chunk(ep, t1, terminated, truncated).to_numpy()
        _assert_same(_episode_fields(mine), _episode_fields(ref), "episode")
        seen.append((ep.t0 > 0, terminated, truncated))
        return mine

    runner._chunk = checked
    try:
        for _ in range(3):  # Later calls continue chunks (a lookback step).
            episodes = runner.sample(num_timesteps=40, explore=True)
            assert all(e.is_numpy for e in episodes)
            agent = next(iter(episodes[0].agent_episodes.values()))
            assert (Columns.STATE_OUT in agent.extra_model_outputs) == recurrent
        kinds = set(seen)
        assert (True, False, False) in kinds  # A continued, ongoing chunk.
        assert any(done for _, done, _ in kinds)  # Finished episodes.
    finally:
        runner.stop()


def test_episode_mode_starts_exactly_the_episodes_it_returns():
    """sample(num_episodes=k) plays k episodes and returns them all (RLlib's runner
    keeps every env stepping and returns the first k to finish, which favours short
    episodes); every step it took is counted."""
    runner = ArrayEnvRunner(config=_config())
    try:
        episodes = runner.sample(num_episodes=5, random_actions=True)
        assert len(episodes) == 5 and all(e.is_done for e in episodes)
        metrics = runner.get_metrics()
        assert metrics["num_episodes"].peek() == 5
        assert metrics["num_env_steps_sampled"].peek() == sum(len(e) for e in episodes)
    finally:
        runner.stop()


@pytest.mark.parametrize("how", [{"num_timesteps": 130}, {"num_timesteps": 8}])
def test_same_counters_as_rllibs_runner(how):
    ours = ArrayEnvRunner(config=_config())
    theirs = MultiAgentEnvRunner(config=_config())
    keep = ("num_env_steps", "num_agent_steps", "num_module_steps", "num_episodes")

    def counters(metrics):
        def values(tree):
            if isinstance(tree, dict):
                return {k: values(v) for k, v in tree.items()}
            return float(tree.peek())

        return {k: values(v) for k, v in metrics.items() if k.startswith(keep)}

    try:
        for _ in range(2):
            ours.sample(**how, random_actions=True)
            theirs.sample(**how, random_actions=True)
            assert counters(ours.get_metrics()) == counters(theirs.get_metrics())
    finally:
        ours.stop()
        theirs.stop()


def test_episode_metrics_and_callbacks():
    """RLlib's return / length statistics and the RSA callback come out."""
    runner = ArrayEnvRunner(config=_config())
    try:
        for _ in range(3):
            runner.sample(num_timesteps=60, random_actions=True)
        metrics = runner.get_metrics()
        assert metrics["episode_len_mean"].peek() == 25
        assert np.isfinite(metrics["episode_return_mean"].peek())
        assert 0.0 <= metrics[C.RSA_EPISODE_MEAN].peek() <= 1.0
    finally:
        runner.stop()


def test_mappo_uses_it_by_default_and_array_env_false_is_rllibs_loop():
    assert MAPPOConfig().env_runner_cls is ArrayEnvRunner
    config = _config()
    config.array_env = False
    runner = ArrayEnvRunner(config=config)
    try:
        assert not isinstance(runner.env, SequentialArrayEnv)
        episodes = runner.sample(num_timesteps=30, random_actions=True)
        assert sum(e.env_steps() for e in episodes) >= 30
    finally:
        runner.stop()
    assert issubclass(ArrayEnvRunner, BatchedMetricsEnvRunner)


def test_refuses_user_connectors_and_other_envs():
    config = _config()
    config.env_runners(env_to_module_connector=lambda env, spaces, device: [])
    with pytest.raises(ValueError, match="config.array_env = False"):
        ArrayEnvRunner(config=config)
    other = MAPPOConfig().environment("CartPole-v1")
    with pytest.raises(ValueError, match="samples the tasks of rsp_rllib"):
        ArrayEnvRunner(config=other)


def test_agents_that_leave_early_get_a_clear_error():
    """The array path needs every agent at every step."""
    env = SequentialArrayEnv(
        {
            "env": "tests.envs.test_wrappers:make_masked",
            "env_config": {},
            "with_state": False,
        },
        2,
    )
    env.reset_arrays(0)
    with pytest.raises(ValueError, match="needs every agent to observe"):
        for _ in range(10):
            env.step_arrays(np.zeros((2, len(env.agent_ids)), np.int64))


def test_dict_api_matches_rllibs_sync_vector_env():
    """RLlib's vector-env dict API over the sequential array env ("next_step"
    autoreset) gives what SyncVectorMultiAgentEnv gives, the envs' own infos of the
    reset steps included."""
    from ray.rllib.env.vector.sync_vector_multi_agent_env import (
        SyncVectorMultiAgentEnv,
    )

    from rsp_rllib.envs import RSPMultiAgentEnv

    config = {"env": TASK, "env_config": {}, "with_state": True}
    ours = SequentialArrayEnv(config, 2)
    theirs = SyncVectorMultiAgentEnv(
        [lambda: RSPMultiAgentEnv(dict(config)) for _ in range(2)]
    )
    o1, i1 = ours.reset(seed=1)
    o2, i2 = theirs.reset(seed=1)
    assert i1 == list(i2)
    resets = 0
    for _ in range(60):
        actions = [{aid: 0 for aid in ours.agent_ids} for _ in range(2)]
        o1, r1, t1, u1, i1 = ours.step(actions)
        o2, r2, t2, u2, i2 = theirs.step(actions)
        for env in range(2):
            assert r1[env] == pytest.approx(r2[env])
            assert t1[env] == t2[env] and u1[env] == u2[env]
            assert i1[env] == i2[env]
            for aid in o1[env]:
                for key in o1[env][aid]:
                    np.testing.assert_array_equal(o1[env][aid][key], o2[env][aid][key])
            resets += int(u1[env]["__all__"])
    assert resets >= 2


def test_num_envs_is_checked():
    with pytest.raises(ValueError, match="num_envs must be an int >= 1, got 0"):
        SequentialArrayEnv({"env": TASK}, 0)


@pytest.mark.parametrize("trunk", ["mlp", "gru"])
def test_mappo_trains_on_it(ray_start, trunk):
    config = _config().network(trunk=trunk)
    config.training(train_batch_size_per_learner=300, minibatch_size=150, num_epochs=1)
    algo = config.build_algo()
    try:
        result = algo.train()
        assert result["env_runners"]["num_env_steps_sampled"] >= 300
        assert C.PREF_LOSS in result["learners"][C.SHARED_MODULE_ID]
    finally:
        algo.stop()


def test_bad_dict_api_and_seed_inputs_are_named():
    env = SequentialArrayEnv({"env": TASK}, 2)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"needs one action dict per env \(2\), got 1"):
        env.step([{aid: 0 for aid in env.agent_ids}])
    partial = {env.agent_ids[0]: 0}
    with pytest.raises(ValueError, match=r"env 1 got no action for agents \['agent_1'"):
        env.step([{aid: 0 for aid in env.agent_ids}, partial])
    with pytest.raises(ValueError, match=r"needs one seed per env \(2\), got 3"):
        env.reset_arrays([1, 2, 3])


def test_bench_refuses_an_unknown_sampling_path():
    from rsp_rllib.experiments.bench import throughput

    with pytest.raises(ValueError, match=r"unknown path 'fast'; expected one of"):
        throughput([TASK], ["mappo"], (0,), 1, 0, paths=("fast",))
