"""The fastest :class:`~rsp_rllib.envs.vector.ArrayVectorEnv` for a task
(:func:`make_array_env`): it sits above every implementation, so none of them
imports another's module."""

from __future__ import annotations

import os
from typing import Any

from rsp_rllib.envs.football_pool import FootballPoolEnv
from rsp_rllib.envs.mpe_jax import SIMPLE_SPREAD_JAX_TASK, SpreadJaxVectorEnv
from rsp_rllib.envs.registry import resolve_env
from rsp_rllib.envs.sequential import SequentialArrayEnv
from rsp_rllib.envs.smax import SMAXVectorEnv
from rsp_rllib.envs.vector import ArrayVectorEnv, check_num_envs

__all__ = ["default_workers", "has_own_array_env", "make_array_env"]


def default_workers(num_envs: int, num_env_runners: int = 0) -> int:
    """Worker processes of a process-pool vector env when none are configured:
    this machine's CPUs shared among the env runners, at most one per env."""
    cpus = os.cpu_count() or 1
    return max(1, min(num_envs, cpus // max(1, num_env_runners)))


def has_own_array_env(task: str) -> bool:
    """Whether a task has an array env of its own (not N single envs stepped one
    after the other): the smax tasks, the grf tasks and ``mpe/simple_spread_jax``."""
    return task.startswith(("smax/", "grf/")) or task == SIMPLE_SPREAD_JAX_TASK


def make_array_env(
    wrapper_config: dict[str, Any],
    num_envs: int,
    workers: int | None = None,
    num_env_runners: int = 0,
) -> ArrayVectorEnv:
    """The fastest :class:`ArrayVectorEnv` for a task.

    ``smax/*`` tasks: :class:`~rsp_rllib.envs.smax.SMAXVectorEnv` (one JAX call per
    step); ``mpe/simple_spread_jax``:
    :class:`~rsp_rllib.envs.mpe_jax.SpreadJaxVectorEnv` (the same); ``grf/*`` tasks:
    :class:`~rsp_rllib.envs.football_pool.FootballPoolEnv`
    (``workers`` processes; 0 = the envs in this process); every other task:
    :class:`~rsp_rllib.envs.sequential.SequentialArrayEnv`.

    Args:
        wrapper_config: :class:`~rsp_rllib.envs.RSPMultiAgentEnv`'s config.
        num_envs: ``N >= 1`` (``num_envs_per_env_runner``).
        workers: GRF worker processes (None: :func:`default_workers`).
        num_env_runners: Remote env runners (for the default worker count).
    """
    check_num_envs(num_envs)
    task, _ = resolve_env(wrapper_config["env"])
    if task.startswith("smax/"):
        return SMAXVectorEnv.from_wrapper_config(wrapper_config, num_envs)
    if task == SIMPLE_SPREAD_JAX_TASK:
        return SpreadJaxVectorEnv.from_wrapper_config(wrapper_config, num_envs)
    if task.startswith("grf/"):
        if workers is None:
            workers = default_workers(num_envs, num_env_runners)
        if workers != 0:
            return FootballPoolEnv(wrapper_config, num_envs, workers)
    return SequentialArrayEnv(wrapper_config, num_envs)
