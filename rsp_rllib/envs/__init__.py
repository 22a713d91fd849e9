"""Cooperative multi-agent tasks and the RLlib env wrapper.

* :mod:`~rsp_rllib.envs.registry`: named tasks (``"family/task"``) and import-path
  factories (``"package.module:factory"``) for PettingZoo ``ParallelEnv``\\ s.
* :mod:`~rsp_rllib.envs.builtin`: two fast numpy test tasks,
  ``builtin/same_action`` and ``builtin/distinct_roles``.
* :mod:`~rsp_rllib.envs.mpe`: ``mpe/simple_spread`` (``mpe2``, imported lazily).
* :mod:`~rsp_rllib.envs.wrappers`: :class:`RSPMultiAgentEnv`, the RLlib
  ``MultiAgentEnv`` whose per-agent observations are ``{OBS_KEY, ACTION_MASK_KEY,
  STATE_KEY}`` dicts.
"""

from __future__ import annotations

from rsp_rllib.envs.builtin import DistinctRolesEnv, SameActionEnv
from rsp_rllib.envs.registry import (
    TaskSpec,
    UnknownTaskError,
    get_task,
    list_tasks,
    make_parallel_env,
    register_task,
    resolve_env,
)
from rsp_rllib.envs.wrappers import RSPMultiAgentEnv, make_rllib_env

__all__ = [
    "DistinctRolesEnv",
    "RSPMultiAgentEnv",
    "SameActionEnv",
    "TaskSpec",
    "UnknownTaskError",
    "get_task",
    "list_tasks",
    "make_parallel_env",
    "make_rllib_env",
    "register_task",
    "resolve_env",
]
