"""An :class:`~rsp_rllib.envs.vector.ArrayVectorEnv` of any task: ``N``
:class:`~rsp_rllib.envs.RSPMultiAgentEnv` stepped one after the other."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from rsp_rllib.constants import (
    ACTION_MASK_KEY,
    INFO_ALIVE_KEY,
    OBS_KEY,
    STATE_KEY,
)
from rsp_rllib.envs.vector import ArrayObs, ArrayStep, ArrayVectorEnv, check_num_envs
from rsp_rllib.envs.wrappers import RSPMultiAgentEnv

__all__ = ["SequentialArrayEnv"]

_ALL = "__all__"


class SequentialArrayEnv(ArrayVectorEnv):
    """``N`` :class:`~rsp_rllib.envs.RSPMultiAgentEnv` stepped one after the other.

    Works for every registered task and import path whose agents all act at every
    step of an episode (a ValueError names the env, step and agents otherwise).
    Rewards of agents without one are 0. Infos are the envs' own.

    Args:
        wrapper_config: :class:`~rsp_rllib.envs.RSPMultiAgentEnv`'s config
            (``{"env": task, "env_config": ..., "with_state": ...}``).
        num_envs: ``N >= 1``.
    """

    def __init__(self, wrapper_config: dict[str, Any], num_envs: int) -> None:
        super().__init__()
        check_num_envs(num_envs)
        self.num_envs = int(num_envs)
        self.sub_envs = [
            RSPMultiAgentEnv(dict(wrapper_config)) for _ in range(num_envs)
        ]
        first = self.sub_envs[0]
        self.task_name = first.task_name
        self.agent_ids = list(first.possible_agents)
        space = first.observation_spaces[self.agent_ids[0]]
        self.obs_dim = int(np.prod(space[OBS_KEY].shape))
        self.n_actions = int(first.n_actions)
        self.state_dim = (
            int(np.prod(space[STATE_KEY].shape)) if STATE_KEY in space.spaces else None
        )
        if len(set(first.n_actions_per_agent.values())) != 1:
            raise ValueError(
                f"{type(self).__name__} needs one action-space size for all agents; "
                f"{self.task_name!r} has {first.n_actions_per_agent}"
            )
        self._build_spaces()
        n = len(self.agent_ids)
        self._obs = ArrayObs(
            np.zeros((num_envs, n, self.obs_dim), np.float32),
            np.ones((num_envs, n, self.n_actions), np.float32),
            None
            if self.state_dim is None
            else np.zeros((num_envs, self.state_dim), np.float32),
            np.ones((num_envs, n), bool),
        )
        self._steps = np.zeros(num_envs, np.int64)
        self._reset_infos: list[dict] | None = None

    def _write(self, o: ArrayObs, row: int, i: int, obs: dict, where: str) -> None:
        if len(obs) != len(self.agent_ids):
            missing = [a for a in self.agent_ids if a not in obs]
            raise ValueError(
                f"{type(self).__name__}: {self.task_name!r} env {i} gave no "
                f"observation to agents {missing} {where}; the array path needs "
                "every agent to observe and act at every step (use RLlib's "
                "loop, config.array_env = False, for tasks whose agents come and "
                "go)"
            )
        for j, aid in enumerate(self.agent_ids):
            d = obs[aid]
            o.obs[row, j] = d[OBS_KEY]
            o.avail[row, j] = d[ACTION_MASK_KEY]
        if o.state is not None:
            o.state[row] = obs[self.agent_ids[0]][STATE_KEY]

    def _alive(self, infos: dict) -> list[bool]:
        """Each agent's ``INFO_ALIVE_KEY`` (True where the task reports none)."""
        return [
            bool(infos.get(a, {}).get(INFO_ALIVE_KEY, True)) for a in self.agent_ids
        ]

    def reset_arrays(self, seed: int | Sequence[int] | None = None) -> ArrayObs:
        """As :meth:`ArrayVectorEnv.reset_arrays`; ``seed`` may also be one seed
        per env."""
        if seed is None or isinstance(seed, (int, np.integer)):
            seeds = [
                None if seed is None else int(seed) + i for i in range(self.num_envs)
            ]
        else:
            seeds = [int(s) for s in seed]
            if len(seeds) != self.num_envs:
                raise ValueError(
                    f"reset_arrays needs one seed per env ({self.num_envs}), got "
                    f"{len(seeds)}"
                )
        infos_l = []
        for i, env in enumerate(self.sub_envs):
            obs, infos = env.reset(seed=seeds[i])
            self._write(self._obs, i, i, obs, "at reset")
            self._obs.alive[i] = self._alive(infos)
            infos_l.append(infos)
        self._steps[:] = 0
        self._reset_infos = infos_l
        return self._obs.take(slice(None))

    def reset_infos(self) -> list[dict[Any, dict]] | None:
        return self._reset_infos

    def step_arrays(
        self, actions: np.ndarray, active: np.ndarray | None = None
    ) -> ArrayStep:
        N, n = self.num_envs, len(self.agent_ids)
        out = self._obs.take(slice(None))
        reward = np.zeros((N, n), np.float64)
        term = np.zeros(N, bool)
        trunc = np.zeros(N, bool)
        infos_l: list[dict] = []
        resets: list[tuple[int, dict, dict]] = []
        acts = np.asarray(actions).tolist()
        for i, env in enumerate(self.sub_envs):
            if active is not None and not active[i]:
                infos_l.append({a: {} for a in self.agent_ids})
                continue
            obs, rew, te, tr, infos = env.step(
                dict(zip(self.agent_ids, acts[i], strict=True))
            )
            self._steps[i] += 1
            te_all, tr_all = bool(te.get(_ALL, False)), bool(tr.get(_ALL, False))
            if not (te_all or tr_all):
                left = [a for a in self.agent_ids if te.get(a) or tr.get(a)]
                if left:
                    raise ValueError(
                        f"{type(self).__name__}: agents {left} of {self.task_name!r} "
                        f"env {i} finished at step {self._steps[i]} before the "
                        "episode ended; the array path needs every agent to observe "
                        "and act at every step (set config.array_env = False for "
                        "RLlib's loop, which handles agents that come and go)"
                    )
                self._write(out, i, i, obs, f"at step {self._steps[i]}")
            elif obs:
                # The last observation of an episode may omit finished agents: keep
                # their previous one (it is not acted on).
                for j, aid in enumerate(self.agent_ids):
                    if aid in obs:
                        out.obs[i, j] = obs[aid][OBS_KEY]
                        out.avail[i, j] = obs[aid][ACTION_MASK_KEY]
                if out.state is not None:
                    out.state[i] = next(iter(obs.values()))[STATE_KEY]
            out.alive[i] = self._alive(infos)
            reward[i] = [rew.get(a, 0.0) for a in self.agent_ids]
            term[i], trunc[i] = te_all, tr_all
            infos_l.append(infos)
            if te_all or tr_all:
                obs0, infos0 = env.reset()
                self._steps[i] = 0
                resets.append((i, obs0, infos0))
        reset = None
        reset_infos = None
        if resets:
            idx = np.array([r[0] for r in resets])
            reset = self._obs.take(idx)
            for row, (i, obs0, infos0) in enumerate(resets):
                self._write(reset, row, i, obs0, "at reset")
                reset.alive[row] = self._alive(infos0)
            reset_infos = [r[2] for r in resets]
        step = ArrayStep(out, reward, term, trunc, None, reset, infos_l, reset_infos)
        self._obs = step.next_obs().take(slice(None))
        return step

    def close_extras(self, **kwargs: Any) -> None:
        for env in getattr(self, "sub_envs", []):
            env.close()
