"""Vectorized multi-agent envs that step N envs as numpy arrays.

An :class:`ArrayVectorEnv` steps ``num_envs`` copies of one task at once: actions go
in as one int array ``[N, n]`` and observations, masks, the global state, rewards and
the episode flags come back as arrays (:class:`ArrayObs`, :class:`ArrayStep`), with
finished envs reset inside the same call (their first observation of the next
episode comes in :attr:`ArrayStep.reset`). No per-agent dicts are built on this
path; :class:`~rsp_rllib.env_runners.ArrayEnvRunner` and QMIX's runner sample from
it directly.

It is also an RLlib ``VectorMultiAgentEnv``: :meth:`ArrayVectorEnv.reset` /
:meth:`ArrayVectorEnv.step` take and return the per-env lists of per-agent dicts of
``SyncVectorMultiAgentEnv`` (``autoreset_mode="next_step"``: the call after an
episode's last step returns the next episode's first observation with zero rewards
and ignores that env's actions), with the observations of
:class:`~rsp_rllib.envs.RSPMultiAgentEnv` (``{ACTION_MASK_KEY, OBS_KEY[, STATE_KEY]}``
per agent), so RLlib's own ``MultiAgentEnvRunner`` can sample from it too.

Implementations:

* :class:`rsp_rllib.envs.sequential.SequentialArrayEnv`: ``N``
  :class:`~rsp_rllib.envs.RSPMultiAgentEnv` of any task, stepped one after the
  other (every agent must act at every step).
* :class:`rsp_rllib.envs.smax.SMAXVectorEnv`: ``N`` SMAX battles in one jitted,
  vmapped JAX call per step.
* :class:`rsp_rllib.envs.football_pool.FootballPoolEnv`: GRF envs in worker processes.

:func:`rsp_rllib.envs.array_envs.make_array_env` picks one for a task.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import gymnasium
import numpy as np
from ray.rllib.env.multi_agent_env import MultiAgentEnv
from ray.rllib.env.vector.vector_multi_agent_env import VectorMultiAgentEnv

from rsp_rllib.constants import (
    ACTION_MASK_KEY,
    INFO_ALIVE_KEY,
    INFO_WON_KEY,
    OBS_KEY,
    STATE_KEY,
)

__all__ = [
    "ArrayObs",
    "ArrayStep",
    "ArrayVectorEnv",
    "alive_won_infos",
    "check_num_envs",
]

_ALL = "__all__"


@dataclasses.dataclass
class ArrayObs:
    """What ``M`` envs' agents observe at one timestep.

    Attributes:
        obs: float32 ``[M, n, L]`` raw observations.
        avail: float32 ``[M, n, K]`` action masks (1 = available).
        state: float32 ``[M, S]`` global state, or None for a task without one.
        alive: bool ``[M, n]``: ``INFO_ALIVE_KEY`` of each agent (all True for tasks
            that do not report it).
    """

    obs: np.ndarray
    avail: np.ndarray
    state: np.ndarray | None
    alive: np.ndarray

    def take(self, index: np.ndarray) -> ArrayObs:
        """The rows ``index`` (copies)."""
        return ArrayObs(
            np.array(self.obs[index]),
            np.array(self.avail[index]),
            None if self.state is None else np.array(self.state[index]),
            np.array(self.alive[index]),
        )

    def put(self, index: np.ndarray, other: ArrayObs) -> None:
        """Writes ``other``'s rows into the rows ``index`` (in place)."""
        self.obs[index] = other.obs
        self.avail[index] = other.avail
        if self.state is not None:
            self.state[index] = other.state
        self.alive[index] = other.alive


@dataclasses.dataclass
class ArrayStep:
    """One step of ``N`` envs.

    Attributes:
        obs: The observation after the step (for an env whose episode just ended:
            its last observation, not the reset one).
        reward: ``[N, n]`` (float64 where the env gives Python floats).
        terminated, truncated: bool ``[N]`` (the episode ended this step).
        won: bool ``[N]`` (``INFO_WON_KEY``) or None for tasks without it.
        reset: For the envs ``done = terminated | truncated`` (in index order):
            their next episode's first observation; None when no env finished.
        infos: Per env ``{agent: info dict}`` of the step, for envs whose infos
            carry more than alive / won (None otherwise: the runner builds them
            from ``alive`` and ``won``).
        reset_infos: The same for the reset observations (``done`` envs only).
    """

    obs: ArrayObs
    reward: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    won: np.ndarray | None
    reset: ArrayObs | None
    infos: list[dict[Any, dict]] | None = None
    reset_infos: list[dict[Any, dict]] | None = None

    @property
    def done(self) -> np.ndarray:
        """bool ``[N]``: the envs whose episode ended this step."""
        return self.terminated | self.truncated

    def next_obs(self) -> ArrayObs:
        """What the agents observe next: :attr:`obs`, with the reset observation
        of every env whose episode ended (the same object when none did)."""
        if self.reset is None:
            return self.obs
        nxt = self.obs.take(slice(None))
        nxt.put(np.flatnonzero(self.done), self.reset)
        return nxt


def alive_won_infos(
    agent_ids: Sequence[Any], alive: np.ndarray, won: bool | None
) -> dict[Any, dict]:
    """One env's ``{agent: {INFO_ALIVE_KEY: alive[j][, INFO_WON_KEY: won]}}``
    (``won=None``: a task without the flag)."""
    out = {}
    for j, aid in enumerate(agent_ids):
        info = {INFO_ALIVE_KEY: bool(alive[j])}
        if won is not None:
            info[INFO_WON_KEY] = won
        out[aid] = info
    return out


class _SubEnvView(MultiAgentEnv):
    """What RLlib reads of one sub-env (agents and spaces); it cannot be stepped."""

    def __init__(self, parent: ArrayVectorEnv) -> None:
        super().__init__()
        self.possible_agents = list(parent.agent_ids)
        self.agents = list(parent.agent_ids)
        self.observation_spaces = dict(parent.single_observation_spaces)
        self.action_spaces = dict(parent.single_action_spaces)
        self.observation_space = gymnasium.spaces.Dict(self.observation_spaces)
        self.action_space = gymnasium.spaces.Dict(self.action_spaces)
        self.task_name = parent.task_name

    def reset(self, *, seed=None, options=None):
        raise RuntimeError(
            "a sub-env of an ArrayVectorEnv is stepped through its parent's "
            "reset() / step() (or reset_arrays() / step_arrays())"
        )

    step = reset


class ArrayVectorEnv(VectorMultiAgentEnv):
    """Base of the array-stepped vector envs (see the module docstring).

    Subclasses set the attributes below in ``__init__`` (then call
    :meth:`_build_spaces`) and implement :meth:`reset_arrays` and
    :meth:`step_arrays`.

    Attributes:
        task_name: The registered task.
        num_envs: ``N``.
        agent_ids: The agents, in the order of the arrays' agent axis.
        obs_dim, n_actions, state_dim: ``L``, ``K`` and ``S`` (None: no state).
        reports_won: Whether the task reports ``INFO_WON_KEY``.
        envs: ``N`` views with each sub-env's agents and spaces (what RLlib's runner
            reads); they cannot be stepped.
    """

    task_name: str
    agent_ids: list[Any]
    obs_dim: int
    n_actions: int
    state_dim: int | None
    reports_won: bool = False
    obs_low: float = -np.inf
    obs_high: float = np.inf

    def _build_spaces(self) -> None:
        spaces: dict[str, gymnasium.Space] = {
            ACTION_MASK_KEY: gymnasium.spaces.Box(
                0.0, 1.0, (self.n_actions,), np.float32
            ),
            OBS_KEY: gymnasium.spaces.Box(
                self.obs_low, self.obs_high, (self.obs_dim,), np.float32
            ),
        }
        if self.state_dim is not None:
            spaces[STATE_KEY] = gymnasium.spaces.Box(
                -np.inf, np.inf, (self.state_dim,), np.float32
            )
        space = gymnasium.spaces.Dict(spaces)
        self.single_observation_spaces = dict.fromkeys(self.agent_ids, space)
        self.single_action_spaces = {
            a: gymnasium.spaces.Discrete(self.n_actions) for a in self.agent_ids
        }
        self.single_observation_space = gymnasium.spaces.Dict(
            self.single_observation_spaces
        )
        self.single_action_space = gymnasium.spaces.Dict(self.single_action_spaces)
        self.observation_space = self.single_observation_space
        self.action_space = self.single_action_space
        self.envs = [_SubEnvView(self) for _ in range(self.num_envs)]
        self._autoreset: np.ndarray = np.zeros(self.num_envs, bool)
        self._pending: ArrayObs | None = None
        self._pending_infos: list[dict] | None = None

    # -- the array API -------------------------------------------------------------
    def reset_arrays(self, seed: int | None = None) -> ArrayObs:
        """Resets every env; env i's key / seed stream starts from ``seed + i``.

        ``seed=None`` continues each env's stream (fresh random streams the first
        time).
        """
        raise NotImplementedError

    def step_arrays(
        self, actions: np.ndarray, active: np.ndarray | None = None
    ) -> ArrayStep:
        """Steps the envs with int ``actions [N, n]``; finished envs auto-reset.

        Args:
            actions: One action per env and agent.
            active: bool ``[N]``: step only these envs (default: all). An inactive
                env keeps its state; its rows of the result repeat its current
                observation with zero reward and no episode end.
        """
        raise NotImplementedError

    def reset_infos(self) -> list[dict[Any, dict]] | None:
        """Per env ``{agent: info}`` of the last :meth:`reset_arrays` (None: the
        runner builds alive / won infos)."""
        return None

    # -- RLlib's dict API (SyncVectorMultiAgentEnv, autoreset "next_step") --------
    def _dicts(self, o: ArrayObs, i: int) -> dict[Any, dict[str, np.ndarray]]:
        state = None if o.state is None else o.state[i]
        out = {}
        for j, aid in enumerate(self.agent_ids):
            d = {ACTION_MASK_KEY: o.avail[i, j], OBS_KEY: o.obs[i, j]}
            if state is not None:
                d[STATE_KEY] = state
            out[aid] = d
        return out

    def _infos(self, o: ArrayObs, i: int, won: bool | None) -> dict[Any, dict]:
        return alive_won_infos(self.agent_ids, o.alive[i], won)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """RLlib's vector reset: ``([obs dict per env], [infos dict per env])``."""
        super().reset(seed=seed, options=options)
        o = self.reset_arrays(seed)
        self._autoreset[:] = False
        self._pending = None
        self._pending_infos = None
        given = self.reset_infos()
        won = False if self.reports_won else None
        infos = [
            given[i] if given is not None else self._infos(o, i, won)
            for i in range(self.num_envs)
        ]
        return [self._dicts(o, i) for i in range(self.num_envs)], infos

    def step(self, actions: Sequence[dict[Any, Any]]):
        """RLlib's vector step over per-env action dicts (``"next_step"`` autoreset).

        Returns:
            Per-env lists of observation, reward, terminated, truncated and info
            dicts (``"__all__"`` in the flags).
        """
        if len(actions) != self.num_envs:
            raise ValueError(
                f"step() needs one action dict per env ({self.num_envs}), got "
                f"{len(actions)}"
            )
        acts = np.zeros((self.num_envs, len(self.agent_ids)), np.int64)
        for i, a in enumerate(actions):
            if self._autoreset[i]:
                continue
            missing = [aid for aid in self.agent_ids if aid not in a]
            if missing:
                raise ValueError(
                    f"{type(self).__name__}: env {i} got no action for agents "
                    f"{missing} (every agent acts at every step)"
                )
            acts[i] = [a[aid] for aid in self.agent_ids]
        # Envs waiting for their "next step" reset were reset inside the previous
        # call already; they step nothing now (their actions are ignored).
        pending, pending_infos = self._pending, self._pending_infos
        waiting = self._autoreset.copy()
        res = self.step_arrays(acts, ~waiting) if not waiting.all() else None
        obs_l, rew_l, term_l, trunc_l, info_l = [], [], [], [], []
        zero = dict.fromkeys(self.agent_ids, 0.0)
        not_done = {**dict.fromkeys(self.agent_ids, False), _ALL: False}
        won0 = False if self.reports_won else None
        w = 0
        for i in range(self.num_envs):
            if waiting[i]:
                obs_l.append(self._dicts(pending, w))
                info_l.append(
                    pending_infos[w]
                    if pending_infos is not None
                    else self._infos(pending, w, won0)
                )
                rew_l.append(dict(zero))
                term_l.append(dict(not_done))
                trunc_l.append(dict(not_done))
                w += 1
                continue
            won = None if res.won is None else bool(res.won[i])
            obs_l.append(self._dicts(res.obs, i))
            info_l.append(
                res.infos[i] if res.infos is not None else self._infos(res.obs, i, won)
            )
            rew_l.append(
                {aid: float(res.reward[i, j]) for j, aid in enumerate(self.agent_ids)}
            )
            te, tr = bool(res.terminated[i]), bool(res.truncated[i])
            term_l.append({**dict.fromkeys(self.agent_ids, te), _ALL: te})
            trunc_l.append({**dict.fromkeys(self.agent_ids, tr), _ALL: tr})
        # Keep this step's resets for the next call; envs that were waiting and not
        # stepped now are no longer waiting.
        if res is not None and res.reset is not None:
            self._pending, self._pending_infos = res.reset, res.reset_infos
            self._autoreset = res.done & ~waiting
        else:
            self._pending, self._pending_infos = None, None
            self._autoreset[:] = False
        return obs_l, rew_l, term_l, trunc_l, info_l


def check_num_envs(num_envs: Any) -> None:
    if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)):
        raise ValueError(f"num_envs must be an int >= 1, got {num_envs!r}")
    if num_envs < 1:
        raise ValueError(f"num_envs must be an int >= 1, got {num_envs!r}")
