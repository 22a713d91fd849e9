"""Env-runner faults: an env that raises or hangs at random; training goes on.

The faulty env is :class:`rsp_rllib.envs.faults.FaultyParallelEnv` (a real env
wrapper) around ``builtin/same_action``. Every step's info carries the episode's
tag, and every injected fault is recorded, so a spy on what the learner receives
(the real ``learner_group.update`` / ``replay.add`` still run) shows that no
sample of a broken episode gets there.

* MAPPO, local env runner, ``restart_failed_sub_environments=True``: RLlib
  re-creates the env and drops the episodes in progress (default suite).
* QMIX, one remote env runner, ``restart_failed_env_runners=True``: the runner's
  sample call fails, RLlib restarts the runner (a new process), the failed call's
  episodes are lost, training continues (slow: a restart takes ~15 s here).
* MAPPO, one remote env runner that hangs longer than ``sample_timeout_s``: RLlib
  drops that sample call (counted), training continues (slow).
"""

from __future__ import annotations

import os

import pytest

from rsp_rllib import constants as C
from rsp_rllib.envs.faults import (
    FaultyParallelEnv,
    InjectedEnvFault,
    make_faulty_env,
    read_faults,
)
from tests.reliability.ckpt_tools import small_config

FAULTY = "rsp_rllib.envs.faults:make_faulty_env"


def _faulty_config(name: str, log_dir, **faults):
    config = small_config(name, seed=0)
    env_config = {"task": "builtin/same_action", "seed": 0, "log_dir": str(log_dir)}
    config = config.task(FAULTY, {**env_config, **faults})
    # RLlib's env check steps the env at build time: a fault there (the fault stream
    # is seeded with the process id) would fail the build, not test recovery.
    return config.environment(disable_env_checking=True)


def _spy_mappo(algo) -> list:
    seen: list = []
    update = algo.learner_group.update

    def spy(*args, **kwargs):
        for episode in kwargs.get("episodes") or []:
            for sa in episode.agent_episodes.values():
                seen.extend(i.get(C.FAULT_TAG_KEY) for i in sa.get_infos())
        return update(*args, **kwargs)

    algo.learner_group.update = spy
    return seen


def _three_failures_dropped(config, spy, log_dir) -> list:
    """Trains 3 iterations of a config whose env fails 3 times (``max_faults=3``);
    checks that every failure was counted and that no step of a broken episode was
    trained on (``spy(algo)`` lists the fault tags of the steps trained on).
    Returns the results."""
    algo = config.build_algo()
    try:
        seen = spy(algo)
        results = [algo.train() for _ in range(3)]
    finally:
        algo.stop()
    faults = read_faults(log_dir)
    assert len(faults) == 3, faults
    assert results[-1]["env_runners"]["num_env_step_failures"] == 3
    assert results[-1]["training_iteration"] == 3
    broken = {f["tag"] for f in faults}
    assert seen and not broken & set(seen)
    return results


def test_faulty_env_raises_and_records(tmp_path):
    env = make_faulty_env(
        {"task": "builtin/same_action", "raise_prob": 1.0, "log_dir": str(tmp_path)}
    )
    obs, infos = env.reset(seed=0)
    assert {i[C.FAULT_TAG_KEY] for i in infos.values()} == {env.tag}
    with pytest.raises(InjectedEnvFault, match=f"episode {env.tag} at step 0"):
        env.step({a: 0 for a in env.agents})
    assert read_faults(tmp_path) == [
        {"kind": "raise", "tag": env.tag, "step": 0, "pid": env.instance_pid}
    ]
    # max_faults caps the faults over everything that shares log_dir.
    capped = make_faulty_env(
        {"raise_prob": 1.0, "log_dir": str(tmp_path), "max_faults": 1}
    )
    capped.reset(seed=0)
    capped.step({a: 0 for a in capped.agents})
    with pytest.raises(ValueError, match="raise_prob must be a probability"):
        FaultyParallelEnv(env.env, raise_prob=2.0)
    with pytest.raises(ValueError, match=r"unknown faulty-env config key\(s\)"):
        make_faulty_env({"rais_prob": 0.1})


def test_mappo_recreates_a_failed_env_and_drops_its_episode(ray_start, tmp_path):
    config = _faulty_config(
        "mappo-rsp", tmp_path, raise_prob=0.01, max_faults=3
    ).fault_tolerance(restart_failed_sub_environments=True)
    # Whole episodes only: a broken episode then has no earlier chunk that could
    # have reached the learner (with truncated chunks, the chunks returned before
    # the fault are valid data and are trained on, as RLlib does).
    config.env_runners(batch_mode="complete_episodes")
    results = _three_failures_dropped(config, _spy_mappo, tmp_path)
    assert results[-1]["num_env_steps_sampled_lifetime"] >= 1500


def _spy_replay(algo) -> list:
    seen: list = []
    add = algo.replay.add

    def spy(episodes, agent_ids=None):
        episodes = list(episodes)
        for ep in episodes:
            for info in ep.infos or []:
                seen.extend(v.get(C.FAULT_TAG_KEY) for v in info.values())
        return add(episodes, agent_ids=agent_ids)

    algo.replay.add = spy
    return seen


def test_qmix_local_runner_recreates_a_failed_env_and_drops_its_episodes(
    ray_start, tmp_path
):
    config = _faulty_config(
        "qmix-rsp", tmp_path, raise_prob=0.01, max_faults=3
    ).fault_tolerance(restart_failed_sub_environments=True)
    _three_failures_dropped(config, _spy_replay, tmp_path)


def test_qmix_local_runner_without_restart_names_the_option(ray_start, tmp_path):
    config = _faulty_config("qmix", tmp_path, raise_prob=1.0, max_faults=1)
    algo = config.build_algo()
    try:
        with pytest.raises(RuntimeError, match="restart_failed_sub_environments"):
            algo.train()
    finally:
        algo.stop()


@pytest.mark.slow
def test_qmix_restarts_a_failed_env_runner(ray_start, tmp_path):
    config = (
        _faulty_config("qmix-rsp", tmp_path, raise_prob=0.005, max_faults=1)
        .env_runners(num_env_runners=1)
        .fault_tolerance(
            restart_failed_env_runners=True, delay_between_env_runner_restarts_s=0.0
        )
    )
    algo = config.build_algo()
    seen = _spy_replay(algo)
    try:
        results = [algo.train() for _ in range(3)]
        restarts = algo.env_runner_group.num_remote_worker_restarts()
        healthy = algo.env_runner_group.num_healthy_remote_workers()
    finally:
        algo.stop()
    faults = read_faults(tmp_path)
    assert len(faults) == 1
    assert restarts == 1 and healthy == 1
    assert faults[0]["pid"] != os.getpid()  # in the runner process
    assert results[-1]["training_iteration"] == 3
    assert results[-1]["num_env_steps_sampled_lifetime"] >= 1500
    assert seen and faults[0]["tag"] not in set(seen)


@pytest.mark.slow
def test_mappo_drops_a_hanging_env_runners_sample(ray_start, tmp_path):
    config = (
        _faulty_config("mappo-rsp", tmp_path, hang_prob=0.01, hang_s=4.0, max_faults=1)
        .env_runners(num_env_runners=1, sample_timeout_s=1.0)
        .fault_tolerance(restart_failed_env_runners=True)
    )
    algo = config.build_algo()
    try:
        results = [algo.train() for _ in range(4)]
        dropped = algo.env_runner_group._num_env_runners_dropped_lifetime
    finally:
        algo.stop()
    assert [f["kind"] for f in read_faults(tmp_path)] == ["hang"]
    assert dropped >= 1
    assert results[-1]["training_iteration"] == 4
    assert results[-1]["num_env_steps_sampled_lifetime"] >= 1000
