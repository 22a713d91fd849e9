"""QMIX with remote env runners: sampling overlapped with the updates, threads."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from rsp_rllib import constants as C
from rsp_rllib.algorithms import torch_threads as TT
from rsp_rllib.algorithms.qmix import QMIXConfig


def _config(sample_ahead: bool, seed: int = 0) -> QMIXConfig:
    return (
        QMIXConfig()
        .task("builtin/distinct_roles")
        .rsp()
        .training(
            train_batch_episodes=16, replay_capacity=200, sample_ahead=sample_ahead
        )
        .env_runners(num_env_runners=1, num_envs_per_env_runner=4)
        .reporting(min_sample_timesteps_per_iteration=300)
        .debugging(seed=seed)
    )


def _run(config: QMIXConfig, iterations: int = 4):
    algo = config.build_algo()
    try:
        results = [algo.train() for _ in range(iterations)]
        in_flight = set(algo._sampling)
        weights = algo.learner_group.get_weights()[C.SHARED_MODULE_ID]
        threads = algo._learner_threads
    finally:
        algo.stop()
    return results, in_flight, weights, threads


def test_sample_ahead_keeps_a_sample_in_flight_and_repeats_exactly(ray_start):
    first = _run(_config(sample_ahead=True))
    second = _run(_config(sample_ahead=True))
    results, in_flight, weights, threads = first
    # The runner's next sample was started before the updates and is still out.
    assert in_flight == {1}
    # The learner updated, on episodes from the remote runner.
    assert C.SHARED_MODULE_ID in results[-1]["learners"]
    assert results[-1][C.REPLAY_RESULTS][C.REPLAY_NUM_EPISODES] > 16
    # Same seed, one runner: the same calls in the same order, the same data.
    for key, value in weights.items():
        np.testing.assert_array_equal(value, second[2][key], err_msg=key)
    returns = [r["env_runners"]["episode_return_mean"] for r in results]
    assert returns == [r["env_runners"]["episode_return_mean"] for r in second[0]]
    # The runner samples while the learner updates: one thread for the learner.
    assert threads == 1


def test_without_sample_ahead_nothing_is_in_flight(ray_start):
    results, in_flight, _, threads = _run(_config(sample_ahead=False), iterations=3)
    assert in_flight == set()
    assert C.SHARED_MODULE_ID in results[-1]["learners"]
    assert threads == TT.default_learner_threads()


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"sample_ahead": 1}, "sample_ahead must be True or False, got 1"),
        ({"learner_threads": 0}, "learner_threads must be None or an int >= 1"),
        ({"learner_threads": 1.5}, "learner_threads must be None or an int >= 1"),
        ({"learner_threads": True}, "learner_threads must be None or an int >= 1"),
    ],
)
def test_bad_values(changes, match):
    config = QMIXConfig().task("builtin/same_action").training(**changes)
    with pytest.raises(ValueError, match=match):
        config.validate()


def test_default_learner_threads(monkeypatch):
    monkeypatch.setattr(TT.os, "sched_getaffinity", lambda _pid: set(range(16)))
    assert TT.default_learner_threads() == TT.MAX_DEFAULT_LEARNER_THREADS
    monkeypatch.setattr(TT.os, "sched_getaffinity", lambda _pid: {0, 1})
    assert TT.default_learner_threads() == 2
    assert TT.default_learner_threads(busy=1) == 1
    assert TT.default_learner_threads(busy=4) == 1  # Never below one.


def _granted_and_threads() -> tuple[int | None, int]:
    return TT.ray_granted_cpus(), TT.default_learner_threads()


def test_a_ray_worker_counts_only_the_cpus_it_was_granted(ray_start):
    """Side-by-side trials of a sweep: each trial's learner stays within its CPUs."""
    import ray

    # The driver is not a worker: its own CPUs (on the 2-CPU test node).
    assert TT.ray_granted_cpus() is None
    remote = ray.remote(_granted_and_threads)
    one = ray.get(remote.options(num_cpus=1).remote())
    two = ray.get(remote.options(num_cpus=2).remote())
    none = ray.get(remote.options(num_cpus=0).remote())
    assert one == (1, 1)
    assert two == (2, min(2, len(TT.os.sched_getaffinity(0))))
    assert none == (1, 1)  # A 0-CPU task still runs on one.


def test_torch_threads_restores_the_count():
    before = torch.get_num_threads()
    with TT.torch_threads(2):
        assert torch.get_num_threads() == 2
    assert torch.get_num_threads() == before
    with pytest.raises(RuntimeError), TT.torch_threads(2):
        raise RuntimeError("boom")
    assert torch.get_num_threads() == before
