"""Whole-episode replay for QMIX: all agents aligned per timestep, padded batches.

RLlib's ``MultiAgentEpisodeReplayBuffer`` samples per-agent transitions; a GRU agent
network with a mixer needs whole joint episodes. A :class:`JointEpisode` holds one
finished episode as aligned numpy arrays (built by ``QMIXEnvRunner`` directly, or
from an RLlib ``MultiAgentEpisode`` with :meth:`JointEpisode.from_multi_agent_episode`);
:class:`EpisodeReplayBuffer` keeps the last ``capacity`` episodes (FIFO) and samples
padded sequence batches (:meth:`EpisodeReplayBuffer.sample`).

Termination and truncation stay apart: ``terminated`` marks a true end of the task
(no bootstrap), ``truncated`` a time limit (bootstrap from the final observation,
which every episode keeps as its step ``T``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from rsp_rllib import constants as C
from rsp_rllib.connectors.preference_target import raw_observations

TEAM_REWARDS = ("mean", "sum")

#: Keys of the dict :meth:`EpisodeReplayBuffer.sample` returns.
OBS = "obs"
AVAIL = "avail_actions"
STATE = "state"
ACTIONS = "actions"
REWARD = "reward"
TERMINATED = "terminated"
FILLED = "filled"
ALIVE = "alive"
LENGTHS = "lengths"


@dataclasses.dataclass
class JointEpisode:
    """One finished multi-agent episode, every agent present at every timestep.

    Attributes (T = number of env steps, n agents in the fixed agent order):
        obs: float32 ``[T+1, n, L]`` raw observations; row T is the final one.
        avail_actions: float32 ``[T+1, n, A]`` availability masks (1 = available).
        state: float32 ``[T+1, S]`` global state, or None (env without state).
        actions: int64 ``[T, n]``.
        rewards: float32 ``[T, n]`` per-agent rewards.
        terminated: The episode ended in a terminal state (no bootstrap).
        truncated: The episode was cut by a time limit (bootstrap from step T).
        infos: Optional per-step info dicts (not stored by the replay).
        alive: Optional bool ``[T+1, n]``: False where a SMAC-style task says the
            agent is dead (``alive=False`` in its info). Dead agents are left out of
            the observation similarity os (None: all alive).
    """

    obs: np.ndarray
    avail_actions: np.ndarray
    state: np.ndarray | None
    actions: np.ndarray
    rewards: np.ndarray
    terminated: bool
    truncated: bool
    infos: list[Any] | None = None
    alive: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Raises ValueError when the arrays do not fit together."""
        t1 = self.obs.shape[0]
        if self.obs.ndim != 3 or t1 < 2:
            raise ValueError(
                f"JointEpisode: obs must be [T+1, n, L] with T >= 1, got "
                f"{self.obs.shape}"
            )
        n = self.obs.shape[1]
        checks = [
            ("avail_actions", self.avail_actions, (t1, n)),
            ("actions", self.actions, (t1 - 1, n)),
            ("rewards", self.rewards, (t1 - 1, n)),
        ]
        if self.state is not None:
            checks.append(("state", self.state, (t1,)))
        if self.alive is not None:
            checks.append(("alive", self.alive, (t1, n)))
        for name, arr, lead in checks:
            if arr.shape[: len(lead)] != lead:
                raise ValueError(
                    f"JointEpisode: {name} must start with {lead} to match obs "
                    f"{self.obs.shape}, got {arr.shape}"
                )
        if self.terminated and self.truncated:
            raise ValueError("JointEpisode: terminated and truncated are exclusive")
        if not (self.terminated or self.truncated):
            raise ValueError("JointEpisode: the episode is not finished")

    def __len__(self) -> int:
        return int(self.actions.shape[0])

    @property
    def n_agents(self) -> int:
        return int(self.obs.shape[1])

    def env_steps(self) -> int:
        """Env steps T (RLlib's episode API, used by evaluation)."""
        return len(self)

    def agent_steps(self) -> int:
        """Agent steps T * n."""
        return len(self) * self.n_agents

    def team_rewards(self, mode: str = "mean") -> np.ndarray:
        """float32 ``[T]``: the mean (or sum) over agents of their rewards."""
        if mode == "mean":
            return self.rewards.mean(1).astype(np.float32)
        if mode == "sum":
            return self.rewards.sum(1).astype(np.float32)
        raise ValueError(
            f"team reward mode must be one of {TEAM_REWARDS}, got {mode!r}"
        )

    @classmethod
    def from_multi_agent_episode(
        cls, episode: Any, agent_ids: Sequence[Any]
    ) -> JointEpisode:
        """Converts a finished RLlib ``MultiAgentEpisode`` (one chunk, from t = 0).

        The observations must be ``RSPMultiAgentEnv`` dicts (``OBS_KEY``,
        ``ACTION_MASK_KEY``, optionally ``STATE_KEY``) or plain arrays.

        Raises:
            ValueError: If the episode is not done, is a later chunk, or an agent did
                not act at every timestep.
        """
        if not episode.is_done:
            raise ValueError("JointEpisode needs a finished episode (is_done=False)")
        if getattr(episode, "env_t_started", 0):
            raise ValueError(
                "JointEpisode needs whole episodes, got a chunk starting at env step "
                f"{episode.env_t_started}: sample with batch_mode='complete_episodes'"
            )
        missing = [a for a in agent_ids if a not in episode.agent_episodes]
        lengths = {
            a: len(episode.agent_episodes[a]) for a in agent_ids if a not in missing
        }
        if missing or len(set(lengths.values())) != 1:
            raise ValueError(
                "QMIX needs every agent to act at every timestep of an episode; got "
                f"per-agent lengths {lengths}, missing agents {missing}"
            )
        (t,) = set(lengths.values())
        obs, avail, state, acts, rews = [], [], None, [], []
        for aid in agent_ids:
            sa = episode.agent_episodes[aid]
            o = sa.get_observations(slice(0, t + 1))
            if isinstance(o, dict) or (
                isinstance(o, list) and o and isinstance(o[0], dict)
            ):
                obs.append(raw_observations(o).reshape(t + 1, -1))
                if isinstance(o, list):
                    mask = np.stack([x[C.ACTION_MASK_KEY] for x in o])
                    st = (
                        np.stack([x[C.STATE_KEY] for x in o])
                        if C.STATE_KEY in o[0]
                        else None
                    )
                else:
                    mask = np.asarray(o[C.ACTION_MASK_KEY])
                    st = np.asarray(o[C.STATE_KEY]) if C.STATE_KEY in o else None
                avail.append(mask.astype(np.float32))
                if state is None and st is not None:
                    state = st.astype(np.float32).reshape(t + 1, -1)
            else:
                obs.append(np.asarray(o, np.float32).reshape(t + 1, -1))
            acts.append(np.asarray(sa.get_actions(slice(0, t))).reshape(t))
            rews.append(np.asarray(sa.get_rewards(slice(0, t)), np.float32).reshape(t))
        obs_arr = np.stack(obs, 1).astype(np.float32)
        if avail:
            avail_arr = np.stack(avail, 1)
        else:
            n_act = int(episode.agent_episodes[agent_ids[0]].action_space.n)
            avail_arr = np.ones((t + 1, len(agent_ids), n_act), np.float32)
        terminated = bool(episode.is_terminated)
        return cls(
            obs=obs_arr,
            avail_actions=avail_arr,
            state=state,
            actions=np.stack(acts, 1).astype(np.int64),
            rewards=np.stack(rews, 1),
            terminated=terminated,
            truncated=not terminated,
        )


@dataclasses.dataclass
class _Stored:
    obs: np.ndarray
    avail: np.ndarray
    state: np.ndarray | None
    actions: np.ndarray
    reward: np.ndarray  # [T] team reward
    terminated: bool
    alive: np.ndarray | None  # bool [T+1, n]; None: every agent alive throughout


class EpisodeReplayBuffer:
    """FIFO buffer of whole joint episodes; samples padded sequence batches.

    Args:
        capacity: Episodes kept (pymarl2: 5000); the oldest is dropped first.
        team_reward: "mean" (default, the project's team return) or "sum" over
            agents of the per-agent rewards.
        seed: Seed of the sampling RNG.
    """

    def __init__(
        self, capacity: int, *, team_reward: str = "mean", seed: int | None = None
    ) -> None:
        if not (isinstance(capacity, int) and capacity >= 1):
            raise ValueError(f"replay capacity must be an int >= 1, got {capacity!r}")
        if team_reward not in TEAM_REWARDS:
            raise ValueError(
                f"team_reward must be one of {TEAM_REWARDS}, got {team_reward!r}"
            )
        self.capacity = capacity
        self.team_reward = team_reward
        self._items: list[_Stored] = []
        self._next = 0
        self._rng = np.random.default_rng(seed)
        #: Episodes ever added.
        self.num_added = 0
        self._shape: tuple | None = None  # (n, L, A, S or None)

    def __len__(self) -> int:
        return len(self._items)

    def add(
        self,
        episodes: Iterable[JointEpisode | Any],
        agent_ids: Sequence[Any] | None = None,
    ) -> int:
        """Adds finished episodes (``JointEpisode`` or RLlib ``MultiAgentEpisode``).

        Args:
            episodes: The episodes.
            agent_ids: Agent order, needed for ``MultiAgentEpisode`` inputs.

        Returns:
            How many were added.
        """
        count = 0
        for ep in episodes:
            if not isinstance(ep, JointEpisode):
                if agent_ids is None:
                    raise ValueError(
                        "EpisodeReplayBuffer.add: agent_ids are needed to convert "
                        f"{type(ep).__name__} episodes"
                    )
                ep = JointEpisode.from_multi_agent_episode(ep, agent_ids)
            self._check_shape(ep)
            item = _Stored(
                obs=ep.obs,
                avail=ep.avail_actions,
                state=ep.state,
                actions=ep.actions,
                reward=ep.team_rewards(self.team_reward),
                terminated=bool(ep.terminated),
                alive=(None if ep.alive is None or ep.alive.all() else ep.alive.copy()),
            )
            if len(self._items) < self.capacity:
                self._items.append(item)
            else:
                self._items[self._next] = item
            self._next = (self._next + 1) % self.capacity
            self.num_added += 1
            count += 1
        return count

    # -- checkpointing ------------------------------------------------------------
    def get_state(self) -> dict[str, Any]:
        """Everything needed to continue exactly: contents, write position, RNG.

        Returns:
            ``{"capacity", "team_reward", "items": [episode dicts, oldest slot
            first], "next", "num_added", "shape", "rng"}`` (numpy arrays and plain
            Python values; the arrays are the buffer's own, not copies).
        """
        return {
            "capacity": self.capacity,
            "team_reward": self.team_reward,
            "items": [
                {f.name: getattr(it, f.name) for f in dataclasses.fields(_Stored)}
                for it in self._items
            ],
            "next": self._next,
            "num_added": self.num_added,
            "shape": self._shape,
            "rng": self._rng.bit_generator.state,
        }

    def set_state(self, state: dict[str, Any]) -> None:
        """Restores :meth:`get_state`'s output.

        Raises:
            ValueError: If the state was saved with another capacity or team-reward
                mode than this buffer's (a checkpoint of an incompatible config).
        """
        for key in ("capacity", "team_reward"):
            if state[key] != getattr(self, key):
                raise ValueError(
                    f"replay checkpoint has {key}={state[key]!r} but this buffer has "
                    f"{key}={getattr(self, key)!r}: restore into an algorithm built "
                    "with the checkpoint's config"
                )
        if state["items"] and "alive" not in state["items"][0]:
            raise ValueError(
                "replay checkpoint was written by an rsp_rllib that stored the raw "
                "observation similarity per episode instead of the alive mask; "
                "restore it with that version, or start a new run"
            )
        self._items = [_Stored(**it) for it in state["items"]]
        self._next = int(state["next"])
        self.num_added = int(state["num_added"])
        self._shape = None if state["shape"] is None else tuple(state["shape"])
        self._rng = np.random.default_rng()
        self._rng.bit_generator.state = state["rng"]

    def _check_shape(self, ep: JointEpisode) -> None:
        shape = (
            ep.obs.shape[1],
            ep.obs.shape[2],
            ep.avail_actions.shape[2],
            None if ep.state is None else ep.state.shape[1],
        )
        if self._shape is None:
            self._shape = shape
        elif shape != self._shape:
            raise ValueError(
                f"EpisodeReplayBuffer: episode shapes (n, L, A, S) = {shape} differ "
                f"from the buffer's {self._shape}"
            )

    def sample(self, batch_size: int) -> dict[str, np.ndarray]:
        """``batch_size`` distinct episodes, padded to the longest one (T).

        Returns:
            ``obs`` ``[B, T+1, n, L]``, ``avail_actions`` ``[B, T+1, n, A]`` (padding:
            all ones), ``state`` ``[B, T+1, S]`` (if stored), ``actions``
            ``[B, T, n]`` int64, ``reward`` ``[B, T]``, ``terminated`` ``[B, T]``
            (1.0 at the last step of a terminated episode), ``filled`` ``[B, T]``
            (1.0 where the episode has a step), ``alive`` bool ``[B, T+1, n]`` (only
            when a sampled episode had a dead agent),
            ``lengths`` ``[B]`` int64. Each episode's final observation sits at its
            own index ``lengths[b]``.

        Raises:
            ValueError: If ``batch_size`` exceeds the episodes stored.
        """
        if not 1 <= batch_size <= len(self._items):
            raise ValueError(
                f"cannot sample {batch_size} episodes from a buffer holding "
                f"{len(self._items)} (capacity {self.capacity})"
            )
        idx = self._rng.choice(len(self._items), batch_size, replace=False)
        items = [self._items[i] for i in idx]
        return pad_episodes(items)


def pad_episodes(items: Sequence[_Stored]) -> dict[str, np.ndarray]:
    """Stacks stored episodes into the padded batch ``EpisodeReplayBuffer.sample``."""
    b = len(items)
    lengths = np.array([it.actions.shape[0] for it in items], np.int64)
    t = int(lengths.max())
    first = items[0]
    n, L = first.obs.shape[1:]
    a = first.avail.shape[2]
    if (lengths == t).all():  # Fast path: equal lengths, plain stacks.
        out = {
            OBS: np.stack([it.obs for it in items]),
            AVAIL: np.stack([it.avail for it in items]),
            ACTIONS: np.stack([it.actions for it in items]),
            REWARD: np.stack([it.reward for it in items]),
            FILLED: np.ones((b, t), np.float32),
        }
        if first.state is not None:
            out[STATE] = np.stack([it.state for it in items])
    else:
        out = {
            OBS: np.zeros((b, t + 1, n, L), np.float32),
            AVAIL: np.ones((b, t + 1, n, a), np.float32),
            ACTIONS: np.zeros((b, t, n), np.int64),
            REWARD: np.zeros((b, t), np.float32),
            FILLED: np.zeros((b, t), np.float32),
        }
        if first.state is not None:
            out[STATE] = np.zeros((b, t + 1, first.state.shape[1]), np.float32)
        for i, it in enumerate(items):
            n_t = it.actions.shape[0]
            out[OBS][i, : n_t + 1] = it.obs
            out[AVAIL][i, : n_t + 1] = it.avail
            out[ACTIONS][i, :n_t] = it.actions
            out[REWARD][i, :n_t] = it.reward
            out[FILLED][i, :n_t] = 1.0
            if it.state is not None:
                out[STATE][i, : n_t + 1] = it.state
    if any(it.alive is not None for it in items):
        # Padding and all-alive episodes: every agent alive.
        out[ALIVE] = np.ones((b, t + 1, n), bool)
        for i, it in enumerate(items):
            if it.alive is not None:
                out[ALIVE][i, : it.alive.shape[0]] = it.alive
    term = np.zeros((b, t), np.float32)
    for i, it in enumerate(items):
        if it.terminated:
            term[i, lengths[i] - 1] = 1.0
    out[TERMINATED] = term
    out[LENGTHS] = lengths
    return out
