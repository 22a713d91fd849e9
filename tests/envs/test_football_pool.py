"""FootballPoolEnv: GRF envs in worker processes give exactly the in-process envs'
episodes; a killed worker is reported (never a hang) and the env runner recovers;
bad worker counts are named.

Needs the ``football`` extra (``make football``; CI builds it); skipped without it
except for the argument checks.
"""

from __future__ import annotations

import os
import signal
import time

import numpy as np
import pytest

from rsp_rllib import constants as C
from rsp_rllib.envs.array_envs import default_workers
from rsp_rllib.envs.football_pool import FootballWorkerError, check_workers
from rsp_rllib.envs.sequential import SequentialArrayEnv

TASK = "grf/academy_pass_and_shoot_with_keeper"
CONFIG = {"env": TASK, "env_config": {"time_limit": 40}, "with_state": True}


def _gfootball():
    return pytest.importorskip("gfootball")


def test_worker_counts_are_checked():
    cpus = os.cpu_count() or 1
    with pytest.raises(ValueError, match="GRF workers must be an int >= 1, got 0"):
        check_workers(0, 4)
    with pytest.raises(ValueError, match="GRF workers must be an int >= 1, got 1.5"):
        check_workers(1.5, 4)
    with pytest.raises(ValueError, match=f"more than this machine's {cpus} CPUs"):
        check_workers(cpus + 1, cpus + 4)
    with pytest.raises(ValueError, match="more than num_envs=1"):
        check_workers(2, 1) if cpus >= 2 else check_workers(1, 0)
    assert check_workers(1, 3) == 1
    assert default_workers(8, 0) == min(8, cpus)
    assert default_workers(8, cpus * 2) == 1


def test_same_episodes_as_in_process_envs():
    _gfootball()
    from rsp_rllib.envs.football_pool import FootballPoolEnv

    workers = min(2, os.cpu_count() or 1)
    pool = FootballPoolEnv(CONFIG, 3, workers)
    local = SequentialArrayEnv(CONFIG, 3)
    try:
        a, b = pool.reset_arrays(7), local.reset_arrays(7)
        np.testing.assert_array_equal(a.obs, b.obs)
        np.testing.assert_array_equal(a.state, b.state)
        rng = np.random.default_rng(0)
        ends = 0
        for t in range(90):
            acts = rng.integers(0, pool.n_actions, (3, len(pool.agent_ids)))
            x, y = pool.step_arrays(acts), local.step_arrays(acts)
            np.testing.assert_array_equal(x.obs.obs, y.obs.obs, err_msg=f"t={t}")
            np.testing.assert_array_equal(x.reward, y.reward)
            np.testing.assert_array_equal(x.terminated, y.terminated)
            np.testing.assert_array_equal(x.truncated, y.truncated)
            assert x.infos == y.infos
            assert (x.reset is None) == (y.reset is None)
            if x.reset is not None:
                np.testing.assert_array_equal(x.reset.obs, y.reset.obs)
                assert x.reset_infos == y.reset_infos
                ends += int(x.done.sum())
        assert ends >= 3  # Episode ends and auto-resets were exercised.
        assert all(C.INFO_WON_KEY in info for info in x.infos[0].values())
    finally:
        pool.close()
        local.close()


def test_a_killed_worker_is_reported_not_waited_for():
    _gfootball()
    from rsp_rllib.envs.football_pool import FootballPoolEnv

    pool = FootballPoolEnv(CONFIG, 2, 1, timeout_s=30)
    try:
        pool.reset_arrays(0)
        os.kill(pool.worker_pids[0], signal.SIGKILL)
        start = time.monotonic()
        with pytest.raises(FootballWorkerError, match=r"GRF worker 0 \(pid \d+"):
            pool.step_arrays(np.zeros((2, len(pool.agent_ids)), np.int64))
        assert time.monotonic() - start < 25  # Found dead, not timed out.
    finally:
        pool.close()


def test_env_runner_recreates_the_workers_after_a_kill(ray_start):
    _gfootball()
    from rsp_rllib import MAPPOConfig
    from rsp_rllib.env_runners import ArrayEnvRunner
    from rsp_rllib.envs.football_pool import FootballPoolEnv

    config = (
        MAPPOConfig()
        .task(TASK, {"time_limit": 40})
        .env_runners(num_envs_per_env_runner=2)
        .fault_tolerance(restart_failed_sub_environments=True)
        .debugging(seed=0)
    )
    config.env_workers = 1
    runner = ArrayEnvRunner(config=config)
    try:
        assert isinstance(runner.env, FootballPoolEnv)
        runner.sample(num_timesteps=20, random_actions=True)
        old = runner.env.worker_pids[0]
        os.kill(old, signal.SIGKILL)
        episodes = runner.sample(num_timesteps=20, random_actions=True)
        assert sum(e.env_steps() for e in episodes) >= 20
        assert runner.env.worker_pids[0] != old
        metrics = runner.get_metrics()
        assert metrics["num_env_step_failures"].peek() == 1
    finally:
        runner.stop()
