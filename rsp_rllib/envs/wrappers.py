"""RLlib ``MultiAgentEnv`` over any PettingZoo ``ParallelEnv`` with Discrete actions.

Every agent's observation becomes a dict::

    {ACTION_MASK_KEY: float32 [K], OBS_KEY: raw obs [L], STATE_KEY: state [S]}

(``STATE_KEY`` only with ``with_state=True``). The raw observation and the mask come
from PettingZoo's ``{"observation", "action_mask"}`` convention when the env uses it;
otherwise the obs is used as is and the mask is all ones. The global state comes
from ``env.state()``.

Numerical safety: every observation, state and reward is checked for NaN / inf. By
default (``nonfinite="raise"``) a non-finite value is a ``ValueError`` naming the
task, the agent, the episode step and the value; with ``nonfinite="clip"`` (opt-in)
NaN becomes 0 and values beyond +-``clip_value`` (infinities included) are clipped to
it, and ``num_clipped`` counts the values changed.

This is on the training hot path: per step it builds each returned dict once with a
comprehension, shares one state array among the agents' observation dicts and, for
unmasked envs, one read-only all-ones mask array; it never copies observations.
"""

from __future__ import annotations

import logging
import math
from typing import Any

import gymnasium
import numpy as np
from pettingzoo import ParallelEnv
from ray.rllib.env.multi_agent_env import MultiAgentEnv

from rsp_rllib.constants import (
    ACTION_MASK_KEY,
    NONFINITE_CLIP_VALUE,
    NONFINITE_MODES,
    OBS_KEY,
    PZ_ACTION_MASK_KEY,
    PZ_OBSERVATION_KEY,
    STATE_KEY,
)
from rsp_rllib.envs.registry import resolve_env

__all__ = ["RSPMultiAgentEnv", "make_rllib_env"]

#: Accepted top-level keys of the wrapper's config.
CONFIG_KEYS: tuple[str, ...] = (
    "env",
    "env_config",
    "with_state",
    "nonfinite",
    "clip_value",
)

_ALL = "__all__"

logger = logging.getLogger(__name__)

#: Sum over all axes (``np.add.reduce(x, None)``: what ``np.sum`` ends in, minus
#: its Python-level overhead; this is on the per-step hot path).
_SUM = np.add.reduce


class RSPMultiAgentEnv(MultiAgentEnv):
    """RLlib multi-agent env over a registered task or a PettingZoo factory.

    Config keys:
        ``"env"`` (required): a registered task name (``"builtin/same_action"``)
        or an import path ``"package.module:factory"``.
        ``"env_config"`` (default ``{}``): dict passed to the factory.
        ``"with_state"`` (default ``True``): add ``STATE_KEY`` (``env.state()``) to
        every agent's observation; ``"auto"``: ``env.state()`` where the env has a
        working one, else the concatenation of all agents' raw observations
        (possible-agent order, zeros for an agent without an observation at that
        step); ``False``: no state.
        ``"nonfinite"`` (default ``"raise"``): ``"raise"`` a ValueError on NaN / inf
        in an observation, state or reward (naming agent and step), or ``"clip"``
        them (NaN -> 0, beyond +-``clip_value`` -> +-``clip_value``).
        ``"clip_value"`` (default ``NONFINITE_CLIP_VALUE`` = 1e6): the clip bound.

    Attributes:
        raw_env: The wrapped PettingZoo ``ParallelEnv``.
        task_name: The ``"env"`` string it was built from.
        n_actions: ``K``, the largest ``Discrete`` action-space size over agents
            (all agents share it in every registered task).
        n_actions_per_agent: ``{agent: K_i}``.
        with_state: Whether observations carry ``STATE_KEY``.
        nonfinite: ``"raise"`` or ``"clip"`` (see above).
        num_clipped: Values changed by the ``"clip"`` mode so far.
        episode_step: Env steps taken in the current episode.
        possible_agents: The env's possible agents.
        agents: The live agents.
        observation_spaces: ``{agent: Dict(ACTION_MASK_KEY: Box(0, 1, [K_i]),
            OBS_KEY: Box [L], STATE_KEY: Box [S])}``.
        action_spaces: ``{agent: Discrete(K_i)}``.
        observation_space: ``gymnasium.spaces.Dict`` of ``observation_spaces``.
        action_space: ``gymnasium.spaces.Dict`` of ``action_spaces``.
    """

    def __init__(self, config: dict[str, Any] | None = None) -> None:
        """Builds the PettingZoo env and the per-agent spaces.

        Args:
            config: ``{"env": ..., "env_config": ..., "with_state": ...}``; RLlib
                passes an ``EnvContext`` (a dict).

        Raises:
            TypeError: If ``env_config`` is not a dict.
            ValueError: On unknown or missing config keys, a non-Discrete action
                space, an observation space that is neither a Box nor PettingZoo's
                ``{"observation": Box, "action_mask": ...}`` Dict, or
                ``with_state=True`` for an env without a working ``state()``.
        """
        super().__init__()
        config = dict(config or {})
        unknown = sorted(set(config) - set(CONFIG_KEYS), key=str)
        if unknown:
            raise ValueError(
                f"Unknown RSPMultiAgentEnv config key(s) {unknown}; accepted keys: "
                f"{list(CONFIG_KEYS)}."
            )
        if "env" not in config:
            raise ValueError(
                "RSPMultiAgentEnv config needs 'env': a registered task name (see "
                "rsp_rllib.envs.list_tasks()) or an import path "
                "'package.module:factory'."
            )
        env_config = config.get("env_config") or {}
        if not isinstance(env_config, dict):
            raise TypeError(
                f"RSPMultiAgentEnv 'env_config' must be a dict, got {env_config!r}."
            )
        with_state = config.get("with_state", True)
        if with_state not in (True, False, "auto"):
            raise ValueError(
                f"RSPMultiAgentEnv 'with_state' must be True, False or 'auto', got "
                f"{with_state!r}."
            )
        self.with_state: bool = bool(with_state)
        self._auto_state = with_state == "auto"
        #: Where STATE_KEY comes from: "env.state()", "concatenated observations"
        #: or None (no state).
        self.state_source: str | None = None
        self.nonfinite: str = config.get("nonfinite", "raise")
        if self.nonfinite not in NONFINITE_MODES:
            raise ValueError(
                f"RSPMultiAgentEnv 'nonfinite' must be one of {NONFINITE_MODES}, got "
                f"{self.nonfinite!r}."
            )
        clip = config.get("clip_value", NONFINITE_CLIP_VALUE)
        if not (
            isinstance(clip, (int, float))
            and not isinstance(clip, bool)
            and math.isfinite(clip)
            and clip > 0
        ):
            raise ValueError(
                f"RSPMultiAgentEnv 'clip_value' must be a finite number > 0, got "
                f"{clip!r}."
            )
        self.clip_value = float(clip)
        self.num_clipped = 0
        self.episode_step = 0
        self.task_name, factory = resolve_env(config["env"])
        self.raw_env: ParallelEnv = factory(dict(env_config))

        self.possible_agents = list(self.raw_env.possible_agents)
        self.agents = list(self.possible_agents)
        self._masked: dict[str, bool] = {}
        self._ones: dict[str, np.ndarray] = {}
        self.n_actions_per_agent: dict[str, int] = {}
        raw_obs_spaces: dict[str, gymnasium.spaces.Box] = {}
        mask_spaces: dict[str, gymnasium.spaces.Box] = {}
        ones_by_size: dict[int, np.ndarray] = {}
        for agent in self.possible_agents:
            act_space = self.raw_env.action_space(agent)
            if not isinstance(act_space, gymnasium.spaces.Discrete):
                raise ValueError(
                    f"RSPMultiAgentEnv needs Discrete action spaces, but agent "
                    f"{agent!r} of {self.task_name!r} has {act_space!r}."
                )
            k = int(act_space.n)
            self.n_actions_per_agent[agent] = k
            raw_obs_spaces[agent], self._masked[agent] = self._split_obs_space(
                agent, self.raw_env.observation_space(agent)
            )
            mask_spaces[agent] = gymnasium.spaces.Box(0.0, 1.0, (k,), np.float32)
            if k not in ones_by_size:
                ones = np.ones(k, dtype=np.float32)
                ones.flags.writeable = False
                ones_by_size[k] = ones
            self._ones[agent] = ones_by_size[k]
        self.n_actions: int = max(self.n_actions_per_agent.values())
        self._any_masked = any(self._masked.values())

        self._obs_dims = {
            a: int(np.prod(raw_obs_spaces[a].shape)) for a in self.possible_agents
        }
        state_space = self._state_space() if self.with_state else None
        self._state_dtype = None if state_space is None else state_space.dtype
        self.observation_spaces = {}
        for agent in self.possible_agents:
            spaces: dict[str, gymnasium.Space] = {
                ACTION_MASK_KEY: mask_spaces[agent],
                OBS_KEY: raw_obs_spaces[agent],
            }
            if state_space is not None:
                spaces[STATE_KEY] = state_space
            self.observation_spaces[agent] = gymnasium.spaces.Dict(spaces)
        self.action_spaces = {
            agent: self.raw_env.action_space(agent) for agent in self.possible_agents
        }
        self.observation_space = gymnasium.spaces.Dict(self.observation_spaces)
        self.action_space = gymnasium.spaces.Dict(self.action_spaces)
        # Agents that finished earlier in the current episode (get no more data).
        self._finished: set[str] = set()
        self._live: set[str] = set(self.agents)

    # -- construction helpers --------------------------------------------------------

    def _split_obs_space(
        self, agent: str, space: gymnasium.Space
    ) -> tuple[gymnasium.spaces.Box, bool]:
        """Returns ``(raw obs Box, whether the env provides an action mask)``.

        Args:
            agent: The agent (for error messages).
            space: The env's observation space of ``agent``.

        Raises:
            ValueError: If ``space`` is neither a Box nor PettingZoo's masked Dict
                with a Box ``"observation"`` part.
        """
        if isinstance(space, gymnasium.spaces.Box):
            return space, False
        if (
            isinstance(space, gymnasium.spaces.Dict)
            and PZ_OBSERVATION_KEY in space.spaces
            and PZ_ACTION_MASK_KEY in space.spaces
        ):
            inner = space[PZ_OBSERVATION_KEY]
            if not isinstance(inner, gymnasium.spaces.Box):
                raise ValueError(
                    f"The {PZ_OBSERVATION_KEY!r} part of agent {agent!r}'s "
                    f"observation space in {self.task_name!r} must be a Box, got "
                    f"{inner!r}."
                )
            return inner, True
        raise ValueError(
            f"Agent {agent!r} of {self.task_name!r} has observation space {space!r}; "
            f"RSPMultiAgentEnv supports a Box, or a Dict with keys "
            f"{PZ_OBSERVATION_KEY!r} (a Box) and {PZ_ACTION_MASK_KEY!r} (PettingZoo's "
            "action-masking convention)."
        )

    def _no_state_error(self, err: Exception) -> ValueError:
        """Returns the error for ``with_state=True`` on an env without ``state()``."""
        return ValueError(
            f"Env {self.task_name!r} ({type(self.raw_env).__qualname__}) has no "
            f"working state() ({type(err).__name__}: {err}). The algorithm needs a "
            "global state via env.state() (e.g. MAPPO's centralized critic or the "
            "QMIX mixer); pass with_state='auto' to use the agents' concatenated "
            "observations instead, or with_state=False to run without one."
        )

    def _state_space(self) -> gymnasium.spaces.Box:
        """Returns the Box of ``env.state()``: ``env.state_space`` or inferred.

        Raises:
            ValueError: If the env has no working ``state()`` or its state space is
                not a Box.
        """
        try:
            space = self._env_state_space()
        except ValueError:
            if not self._auto_state:
                raise
            self.state_source = "concatenated observations"
            size = sum(self._obs_dims.values())
            return gymnasium.spaces.Box(-np.inf, np.inf, (size,), np.float32)
        self.state_source = "env.state()"
        return space

    def _env_state_space(self) -> gymnasium.spaces.Box:
        """The Box of the env's own ``state()``; ValueError without a working one."""
        space = getattr(self.raw_env, "state_space", None)
        if space is None:
            self.raw_env.reset()
            try:
                sample = np.asarray(self.raw_env.state())
            except (AttributeError, NotImplementedError) as err:
                raise self._no_state_error(err) from err
            return gymnasium.spaces.Box(-np.inf, np.inf, sample.shape, np.float32)
        if not callable(getattr(self.raw_env, "state", None)):
            raise self._no_state_error(AttributeError("no state() method"))
        if not isinstance(space, gymnasium.spaces.Box):
            raise ValueError(
                f"Env {self.task_name!r} has state_space {space!r}; RSPMultiAgentEnv "
                "needs a Box state."
            )
        return space

    # -- per-step helpers ------------------------------------------------------------

    def _get_state(self, raw_obs: dict[str, Any]) -> np.ndarray | None:
        """Returns the global state in the state space's dtype (None without one):
        ``env.state()``, or the agents' concatenated observations (``"auto"``).

        Raises:
            ValueError: If ``state()`` is not implemented.
        """
        if self._state_dtype is None:
            return None
        if self.state_source == "concatenated observations":
            parts = []
            for a in self.possible_agents:
                o = raw_obs.get(a)
                if o is None:
                    parts.append(np.zeros(self._obs_dims[a], np.float32))
                    continue
                if self._masked[a]:
                    o = o[PZ_OBSERVATION_KEY]
                parts.append(np.asarray(o, np.float32).reshape(-1))
            return np.concatenate(parts)
        try:
            return np.asarray(self.raw_env.state(), dtype=self._state_dtype)
        except (AttributeError, NotImplementedError) as err:
            raise self._no_state_error(err) from err

    def _wrap_obs(self, raw_obs: dict[str, Any]) -> dict[str, dict[str, Any]]:
        """``_dict_obs`` plus the non-finite check (or clip) of every agent's data."""
        obs = self._dict_obs(raw_obs)
        if not obs:
            return obs
        first = next(iter(obs.values()))
        state = first.get(STATE_KEY)
        # Hot path: the sum is finite iff every value is (barring an overflow of
        # huge finite values, which the exact check below then clears).
        total = sum(_SUM(d[OBS_KEY], None) for d in obs.values())
        if state is not None:
            total += _SUM(state, None)
        if math.isfinite(total):
            return obs
        for agent, d in obs.items():
            if not np.isfinite(d[OBS_KEY]).all():
                d[OBS_KEY] = self._nonfinite(d[OBS_KEY], agent, "observation")
        if state is not None and not np.isfinite(state).all():
            fixed = self._nonfinite(state, next(iter(obs)), "global state")
            for d in obs.values():
                d[STATE_KEY] = fixed
        return obs

    def _nonfinite(self, value: Any, agent: str, what: str) -> Any:
        """Raises on a non-finite value or, with ``nonfinite="clip"``, clips it.

        Args:
            value: The observation / state array ``[L]`` or the reward (float).
            agent: Whose data it is.
            what: "observation", "global state" or "reward".

        Returns:
            The clipped value (same shape and dtype; a float for a reward).

        Raises:
            ValueError: In ``"raise"`` mode, naming task, agent, step and the value.
        """
        arr = np.asarray(value)
        bad = ~np.isfinite(arr)
        if self.nonfinite == "raise":
            where = np.flatnonzero(bad.reshape(-1)).tolist()
            shown = arr.reshape(-1)[where[:5]].tolist()
            raise ValueError(
                f"Env {self.task_name!r} returned a non-finite {what} for agent "
                f"{agent!r} at step {self.episode_step} of the episode (0 = reset): "
                f"{shown} at flat index {where[:5]}"
                f"{' ...' if len(where) > 5 else ''}. Fix the env, or opt in to "
                "clipping with the wrapper config nonfinite='clip'."
            )
        c = self.clip_value
        changed = int(bad.sum() + (np.abs(arr[~bad]) > c).sum())
        if self.num_clipped == 0:
            logger.warning(
                "Env %r: clipping a non-finite %s of agent %r at step %d "
                "(nonfinite='clip', clip_value=%g); further clips are counted in "
                "num_clipped.",
                self.task_name,
                what,
                agent,
                self.episode_step,
                c,
            )
        self.num_clipped += changed
        fixed = np.clip(np.nan_to_num(arr, nan=0.0, posinf=c, neginf=-c), -c, c)
        if np.ndim(value) == 0:
            return float(fixed)
        return fixed.astype(arr.dtype, copy=False)

    def _dict_obs(self, raw_obs: dict[str, Any]) -> dict[str, dict[str, Any]]:
        """Turns the env's observations into the per-agent Dict observations.

        Args:
            raw_obs: ``{agent: raw obs}`` from the env (agents already finished
                are dropped).

        Returns:
            ``{agent: {ACTION_MASK_KEY: float32 [K], OBS_KEY: [L],
            STATE_KEY: [S]}}``.
        """
        state = self._get_state(raw_obs)
        finished = self._finished
        if not self._any_masked:
            ones = self._ones
            if state is None:
                return {
                    a: {ACTION_MASK_KEY: ones[a], OBS_KEY: o}
                    for a, o in raw_obs.items()
                    if a not in finished
                }
            return {
                a: {ACTION_MASK_KEY: ones[a], OBS_KEY: o, STATE_KEY: state}
                for a, o in raw_obs.items()
                if a not in finished
            }
        out: dict[str, dict[str, Any]] = {}
        for a, o in raw_obs.items():
            if a in finished:
                continue
            if self._masked[a]:
                d = {
                    ACTION_MASK_KEY: np.asarray(
                        o[PZ_ACTION_MASK_KEY], dtype=np.float32
                    ),
                    OBS_KEY: o[PZ_OBSERVATION_KEY],
                }
            else:
                d = {ACTION_MASK_KEY: self._ones[a], OBS_KEY: o}
            if state is not None:
                d[STATE_KEY] = state
            out[a] = d
        return out

    # -- MultiAgentEnv API -----------------------------------------------------------

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, dict[str, Any]], dict[str, Any]]:
        """Resets the PettingZoo env.

        Args:
            seed: Passed to the env's ``reset`` (``None`` continues its stream).
            options: Passed to the env's ``reset``.

        Returns:
            ``(obs, infos)``: ``{agent: Dict obs}`` (see the class docstring) and
            the env's infos unchanged.

        Raises:
            ValueError: With ``nonfinite="raise"``, on a NaN / inf observation or
                state.
        """
        raw_obs, infos = self.raw_env.reset(seed=seed, options=options)
        self.episode_step = 0
        self._finished = set()
        self.agents = list(self.raw_env.agents)
        self._live = set(self.agents)
        return self._wrap_obs(raw_obs), infos

    def step(
        self, action_dict: dict[str, Any]
    ) -> tuple[
        dict[str, dict[str, Any]],
        dict[str, float],
        dict[str, bool],
        dict[str, bool],
        dict[str, Any],
    ]:
        """Steps the PettingZoo env with the live agents' actions.

        Args:
            action_dict: ``{agent: int action}`` for live agents.

        Returns:
            ``(obs, rewards, terminateds, truncateds, infos)``: Dict observations of
            the agents still in the episode at this step (an agent that finishes
            now gets its final obs here and nothing afterwards), python-float
            rewards, bool done flags plus ``"__all__"`` (True once every agent is
            done or the env has no agents left; ``truncateds["__all__"]`` if the
            last agents were truncated, else ``terminateds["__all__"]``), and the
            env's per-agent infos unchanged (a task reports a win with
            ``INFO_WON_KEY``).

        Raises:
            ValueError: If ``action_dict`` has an agent that is not live or an
                action outside its agent's ``Discrete`` space, or (with
                ``nonfinite="raise"``) an observation, state or reward is NaN / inf.
        """
        if not self._live.issuperset(action_dict):
            bad = sorted(set(action_dict) - self._live, key=str)
            raise ValueError(
                f"Actions for unknown or finished agent(s) {bad}; live agents: "
                f"{self.agents}."
            )
        sizes = self.n_actions_per_agent
        for agent, action in action_dict.items():
            if not 0 <= action < sizes[agent]:
                raise ValueError(
                    f"action {action!r} of {agent!r} is outside its action space "
                    f"Discrete({sizes[agent]})"
                )
        raw_obs, rew, term, trunc, infos = self.raw_env.step(action_dict)
        self.episode_step += 1
        finished = self._finished
        obs = self._wrap_obs(raw_obs)
        if finished:
            rewards = {a: float(r) for a, r in rew.items() if a not in finished}
            terminateds = {a: bool(d) for a, d in term.items() if a not in finished}
            truncateds = {a: bool(d) for a, d in trunc.items() if a not in finished}
            infos = {a: i for a, i in infos.items() if a not in finished}
        else:
            rewards = {a: float(r) for a, r in rew.items()}
            terminateds = {a: bool(d) for a, d in term.items()}
            truncateds = {a: bool(d) for a, d in trunc.items()}
        for a, r in rewards.items():
            if not math.isfinite(r):
                rewards[a] = self._nonfinite(r, a, "reward")
        done_now = [a for a, d in terminateds.items() if d]
        done_now += [a for a, d in truncateds.items() if d]
        if done_now:
            finished.update(done_now)
        agents = self.raw_env.agents
        self.agents = [a for a in agents if a not in finished]
        self._live = set(self.agents)
        over = not self.agents
        any_trunc = over and (any(truncateds.values()) or not done_now)
        if over:
            # Every agent that still got data this step is done now.
            for a in obs:
                if not (terminateds.get(a) or truncateds.get(a)):
                    truncateds[a] = True
                    terminateds.setdefault(a, False)
        terminateds[_ALL] = over and not any_trunc
        truncateds[_ALL] = any_trunc
        return obs, rewards, terminateds, truncateds, infos

    def close(self) -> None:
        """Closes the PettingZoo env."""
        self.raw_env.close()


def make_rllib_env(env_config: dict[str, Any]) -> RSPMultiAgentEnv:
    """Env creator for ``tune.register_env``: ``RSPMultiAgentEnv(env_config)``.

    Args:
        env_config: The wrapper config (``"env"``, ``"env_config"``,
            ``"with_state"``); RLlib passes an ``EnvContext``.

    Returns:
        The wrapped env.
    """
    return RSPMultiAgentEnv(env_config)
