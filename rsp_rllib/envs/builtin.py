"""Two fast numpy PettingZoo ``ParallelEnv`` tasks for checking role-sharing methods.

Both are one-step contextual games repeated for ``episode_len`` steps: each step a
cue ``c ~ U{0..K-1}`` is drawn, every agent observes something about it, all agents
act at once, and every agent receives the same team reward. Episodes end by
truncation after ``episode_len`` steps; ``terminations`` are always False.

* :class:`SameActionEnv` (``builtin/same_action``): the homogeneous task. Every agent
  should play the cue; agents' observations differ only in private distractors, so
  sharing one policy helps.
* :class:`DistinctRolesEnv` (``builtin/distinct_roles``): the diversity task. Agents
  see (nearly) the same observation but must each play a different action, so a
  shared policy without agent identity fails.

All per-step work is vectorised over agents: one ``[n, L]`` float32 observation
array is drawn per step and each agent's observation is a row view of it.
"""

from __future__ import annotations

from typing import Any, ClassVar, NoReturn

import gymnasium
import numpy as np
from pettingzoo import ParallelEnv

__all__ = ["DistinctRolesEnv", "SameActionEnv"]


def _check_int(name: str, value: Any, minimum: int, expected: str) -> int:
    """Validates an integer constructor argument.

    Args:
        name: The argument's name (for the error message).
        value: The value given.
        minimum: Smallest accepted value.
        expected: Human-readable description of what is accepted.

    Returns:
        ``value`` as a python int.

    Raises:
        ValueError: If ``value`` is not an integer ``>= minimum``.
    """
    is_int = isinstance(value, (int, np.integer)) and not isinstance(value, bool)
    if not (is_int and value >= minimum):
        raise ValueError(f"{name}={value!r} is not valid: expected {expected}.")
    return int(value)


def _check_noise(value: Any) -> float:
    """Validates the ``noise`` constructor argument.

    Args:
        value: The value given.

    Returns:
        ``value`` as a python float.

    Raises:
        ValueError: If ``value`` is not a finite real number ``>= 0``.
    """
    is_real = isinstance(value, (int, float, np.integer, np.floating))
    if not (is_real and not isinstance(value, bool) and 0.0 <= value < np.inf):
        raise ValueError(
            f"noise={value!r} is not valid: expected a finite number >= 0."
        )
    return float(value)


class _CueGameEnv(ParallelEnv):
    """Shared machinery of the built-in repeated one-step cue games.

    Subclasses set ``metadata``, fill ``self._targets_offset`` (int64 ``[n]``: agent
    ``i`` is rewarded for ``a_i == (c + offset_i) % K``) and implement
    :meth:`_draw_obs`.

    Attributes:
        possible_agents: ``["agent_0", ..., "agent_{n-1}"]``.
        agents: The live agents (empty after truncation until the next reset).
        n_agents: ``n``.
        n_actions: ``K``, size of every agent's ``Discrete`` action space.
        episode_len: Steps per episode (truncation after this many).
        obs_dim: ``L``, length of one agent's observation.
        state_space: ``Box`` of shape ``[n * L]`` (all observations concatenated).
    """

    metadata: ClassVar[dict[str, Any]] = {"name": "cue_game_v0", "render_modes": []}

    def __init__(
        self, *, n_agents: int, n_actions: int, episode_len: int, obs_dim: int
    ) -> None:
        """Sets up agents, spaces and the RNG (validated values only).

        Args:
            n_agents: Number of agents ``n``.
            n_actions: Number of actions ``K``.
            episode_len: Steps per episode.
            obs_dim: Observation length ``L``.
        """
        super().__init__()
        self.n_agents = n_agents
        self.n_actions = n_actions
        self.episode_len = episode_len
        self.obs_dim = obs_dim
        self.render_mode = None
        self.possible_agents: list[str] = [f"agent_{i}" for i in range(n_agents)]
        self.agents: list[str] = []
        self._agent_index = {a: i for i, a in enumerate(self.possible_agents)}
        low, high = self._obs_bounds()
        obs_space = gymnasium.spaces.Box(low=low, high=high, dtype=np.float32)
        act_space = gymnasium.spaces.Discrete(n_actions)
        self.observation_spaces = dict.fromkeys(self.possible_agents, obs_space)
        self.action_spaces = dict.fromkeys(self.possible_agents, act_space)
        self.state_space = gymnasium.spaces.Box(
            low=np.tile(low, n_agents), high=np.tile(high, n_agents), dtype=np.float32
        )
        self._targets_offset = np.zeros(n_agents, dtype=np.int64)
        self._rng = np.random.default_rng()
        self._t = 0
        self._cue = 0
        self._obs: np.ndarray | None = None  # float32 [n, L]

    # -- subclass hooks --------------------------------------------------------------

    def _obs_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Returns float32 ``(low, high)``, each ``[L]``, of one agent's observation."""
        raise NotImplementedError

    def _draw_obs(self, cue: int) -> np.ndarray:
        """Draws all agents' observations for a cue.

        Args:
            cue: The current cue ``c`` in ``[0, K)``.

        Returns:
            float32 ``[n, L]``, row ``i`` is agent ``i``'s observation.
        """
        raise NotImplementedError

    # -- PettingZoo API --------------------------------------------------------------

    def observation_space(self, agent: str) -> gymnasium.spaces.Box:
        """Returns the (cached) observation space of ``agent``: float32 ``Box [L]``."""
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> gymnasium.spaces.Discrete:
        """Returns the (cached) action space of ``agent``: ``Discrete(K)``."""
        return self.action_spaces[agent]

    def _new_cue(self) -> None:
        """Draws the next cue and the observations showing it."""
        self._cue = int(self._rng.integers(self.n_actions))
        self._obs = self._draw_obs(self._cue)

    def _obs_dict(self) -> dict[str, np.ndarray]:
        """Returns ``{agent: float32 [L]}``, row views of the current observations."""
        obs = self._obs
        return {a: obs[i] for i, a in enumerate(self.possible_agents)}

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        """Starts a new episode.

        Args:
            seed: Seeds a fresh ``np.random.default_rng``; ``None`` continues the
                current random stream (so a seeded reset followed by unseeded
                resets is reproducible).
            options: Ignored.

        Returns:
            ``(obs, infos)``: ``{agent: float32 [L]}`` and ``{agent: {}}``.
        """
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self.agents = list(self.possible_agents)
        self._t = 0
        self._new_cue()
        return self._obs_dict(), {a: {} for a in self.possible_agents}

    def step(
        self, actions: dict[str, Any]
    ) -> tuple[
        dict[str, np.ndarray],
        dict[str, float],
        dict[str, bool],
        dict[str, bool],
        dict[str, dict[str, Any]],
    ]:
        """Scores the joint action against the current cue and draws the next one.

        Args:
            actions: ``{agent: int in [0, K)}`` for every live agent.

        Returns:
            ``(obs, rewards, terminations, truncations, infos)``, each keyed by
            agent: next observations float32 ``[L]``, the team reward (same float
            for every agent), ``False``, ``True`` only on step ``episode_len``, and
            ``{}``.

        Raises:
            RuntimeError: If the episode is over (or never started); call reset().
            ValueError: If an agent's action is missing, there are extra keys, or
                an action is outside ``[0, K)``.
        """
        agents = self.agents
        if not agents:
            raise RuntimeError(
                "The episode is over (or was never started): call reset() before "
                "step()."
            )
        if len(actions) != len(agents):
            self._raise_bad_actions(actions)
        try:
            acts = np.fromiter(
                (actions[a] for a in agents), dtype=np.int64, count=len(agents)
            )
        except KeyError:
            self._raise_bad_actions(actions)
        if acts.min() < 0 or acts.max() >= self.n_actions:
            raise ValueError(
                f"Actions must be integers in [0, {self.n_actions}); got "
                f"{dict(zip(agents, acts.tolist(), strict=True))}."
            )
        targets = (self._cue + self._targets_offset) % self.n_actions
        reward = float(np.count_nonzero(acts == targets)) / self.n_agents
        self._t += 1
        truncated = self._t >= self.episode_len
        self._new_cue()
        obs = self._obs_dict()
        rewards = dict.fromkeys(agents, reward)
        terminations = dict.fromkeys(agents, False)
        truncations = dict.fromkeys(agents, truncated)
        infos: dict[str, dict[str, Any]] = {a: {} for a in agents}
        if truncated:
            self.agents = []
        return obs, rewards, terminations, truncations, infos

    def _raise_bad_actions(self, actions: dict[str, Any]) -> NoReturn:
        """Raises a ValueError describing how ``actions`` mismatches the live agents.

        Args:
            actions: The action dict given to :meth:`step`.

        Raises:
            ValueError: Always.
        """
        missing = sorted(set(self.agents) - set(actions))
        extra = sorted(set(actions) - set(self.agents), key=str)
        raise ValueError(
            f"step() needs exactly one action per live agent {self.agents}; "
            f"missing: {missing}, unexpected: {extra}."
        )

    def state(self) -> np.ndarray:
        """Returns the global state: all agents' current observations concatenated.

        Returns:
            float32 ``[n * L]`` (a copy).

        Raises:
            RuntimeError: If reset() was never called.
        """
        if self._obs is None:
            raise RuntimeError("call reset() before state().")
        return self._obs.reshape(-1).copy()

    def close(self) -> None:
        """Nothing to release."""


class SameActionEnv(_CueGameEnv):
    """Homogeneous task: every agent must play the cue; sharing a policy helps.

    Each step a cue ``c ~ U{0..K-1}`` is drawn. Agent ``i`` observes
    ``concat(one_hot(c) [K], d_i [D])`` where ``d_i ~ U(-noise, noise)^D`` is a
    private distractor drawn independently per agent and step, so the agents'
    observations are dissimilar although the task is the same for all of them.
    Team reward each step = ``mean_i 1[a_i == c]``.

    Ideal numbers: playing ``a_i = c`` gives reward 1 every step, so the ideal
    return is ``episode_len``; all agents then take the same action, so the ideal
    RSA (max count of the same action / n) is ``1``.

    Shapes: observation float32 ``[K + D]`` with bounds ``[0, 1]`` on the one-hot
    part and ``[-noise, noise]`` on the distractors; action ``Discrete(K)``;
    state float32 ``[n * (K + D)]``.
    """

    metadata: ClassVar[dict[str, Any]] = {
        "name": "same_action_v0",
        "render_modes": [],
        "is_parallelizable": True,
    }

    def __init__(
        self,
        *,
        n_agents: int = 3,
        n_actions: int = 5,
        episode_len: int = 25,
        noise: float = 1.0,
        n_distractors: int = 4,
    ) -> None:
        """Builds the env.

        Args:
            n_agents: Number of agents ``n`` (>= 2).
            n_actions: Number of actions and cues ``K`` (>= 2).
            episode_len: Steps per episode (>= 1).
            noise: Half-width of the uniform distractors (>= 0).
            n_distractors: Distractor dimensions ``D`` per agent (>= 0).

        Raises:
            ValueError: On an invalid argument (the message names it).
        """
        n_agents = _check_int("n_agents", n_agents, 2, "an integer >= 2")
        n_actions = _check_int("n_actions", n_actions, 2, "an integer >= 2")
        episode_len = _check_int("episode_len", episode_len, 1, "an integer >= 1")
        self.noise = _check_noise(noise)
        self.n_distractors = _check_int(
            "n_distractors", n_distractors, 0, "an integer >= 0"
        )
        super().__init__(
            n_agents=n_agents,
            n_actions=n_actions,
            episode_len=episode_len,
            obs_dim=n_actions + self.n_distractors,
        )

    def _obs_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Returns float32 ``(low, high)``, each ``[K + D]``."""
        k, d = self.n_actions, self.n_distractors
        low = np.concatenate([np.zeros(k), np.full(d, -self.noise)])
        high = np.concatenate([np.ones(k), np.full(d, self.noise)])
        return low.astype(np.float32), high.astype(np.float32)

    def _draw_obs(self, cue: int) -> np.ndarray:
        """Returns float32 ``[n, K + D]``: shared one-hot cue, private distractors."""
        k = self.n_actions
        obs = np.zeros((self.n_agents, self.obs_dim), dtype=np.float32)
        obs[:, cue] = 1.0
        if self.n_distractors:
            obs[:, k:] = self._rng.uniform(
                -self.noise, self.noise, (self.n_agents, self.n_distractors)
            )
        return obs


class DistinctRolesEnv(_CueGameEnv):
    """Diversity task: agents with near-identical observations must act differently.

    Each step a cue ``c ~ U{0..K-1}`` is drawn. Every agent observes
    ``one_hot(c) + eps_i`` with ``eps_i ~ N(0, noise^2)^K`` iid per agent (noise
    default 0.01), so the observations are nearly identical. Agent ``i`` is
    rewarded for ``a_i == (c + i) % K``; team reward each step =
    ``mean_i 1[a_i == (c + i) % K]``.

    Ideal numbers: playing ``a_i = (c + i) % K`` gives reward 1 every step, so the
    ideal return is ``episode_len``; the ``n`` target actions are all distinct
    (``K >= n``), so the ideal RSA (max count of the same action / n) is ``1/n``.

    Why sharing without identity fails: a shared policy without agent identity maps
    the near-identical observations to (essentially) the same action distribution
    ``p``. Agent ``i`` is then right with probability ``p[(c + i) % K]``, so the
    expected team reward is ``(1/n) * sum_i p[(c + i) % K] <= 1/n`` (the targets are
    distinct, so the probabilities sum to at most 1): at most ``1/n`` of the ideal
    return in expectation, with equality e.g. for any deterministic policy that plays
    one of the targets.

    Shapes: observation float32 ``[K]`` (unbounded ``Box``); action
    ``Discrete(K)``; state float32 ``[n * K]``.
    """

    metadata: ClassVar[dict[str, Any]] = {
        "name": "distinct_roles_v0",
        "render_modes": [],
        "is_parallelizable": True,
    }

    def __init__(
        self,
        *,
        n_agents: int = 3,
        n_actions: int | None = None,
        episode_len: int = 25,
        noise: float = 0.01,
    ) -> None:
        """Builds the env.

        Args:
            n_agents: Number of agents ``n`` (>= 2).
            n_actions: Number of actions and cues ``K`` (>= n); defaults to ``n``.
            episode_len: Steps per episode (>= 1).
            noise: Standard deviation of the per-agent gaussian observation noise
                (>= 0).

        Raises:
            ValueError: On an invalid argument (the message names it).
        """
        n_agents = _check_int("n_agents", n_agents, 2, "an integer >= 2")
        if n_actions is None:
            n_actions = n_agents
        n_actions = _check_int(
            "n_actions",
            n_actions,
            n_agents,
            f"an integer >= n_agents={n_agents} (every agent needs its own action)",
        )
        episode_len = _check_int("episode_len", episode_len, 1, "an integer >= 1")
        self.noise = _check_noise(noise)
        super().__init__(
            n_agents=n_agents,
            n_actions=n_actions,
            episode_len=episode_len,
            obs_dim=n_actions,
        )
        self._targets_offset = np.arange(n_agents, dtype=np.int64)

    def _obs_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Returns float32 ``(low, high)``, each ``[K]`` (unbounded)."""
        k = self.n_actions
        return (
            np.full(k, -np.inf, dtype=np.float32),
            np.full(k, np.inf, dtype=np.float32),
        )

    def _draw_obs(self, cue: int) -> np.ndarray:
        """Returns float32 ``[n, K]``: one-hot cue plus small per-agent noise."""
        if self.noise > 0.0:
            obs = self._rng.standard_normal(
                (self.n_agents, self.n_actions), dtype=np.float32
            )
            obs *= self.noise
        else:
            obs = np.zeros((self.n_agents, self.n_actions), dtype=np.float32)
        obs[:, cue] += 1.0
        return obs
