"""``mpe/simple_spread_jax``: MPE simple_spread stepped by JaxMARL (the ``smax`` extra).

The same task as ``mpe/simple_spread`` (:mod:`rsp_rllib.envs.mpe`, PettingZoo's
``mpe2``): jaxmarl's ``MPE_simple_spread_v3`` has mpe2's physics, observations,
per-agent rewards (``local_ratio``) and start distribution, so from the same
positions and actions both give the same episodes (tested against mpe2 step by
step). What differs is the random stream: a seed draws other start positions here
than in mpe2, so seeded runs of the two tasks are different runs of the same task.
The global state is the agents' observations concatenated, as mpe2's ``state()``.
Episodes are truncated after exactly ``max_cycles`` steps (jaxmarl's own ``done``
comes one step later: it tests the limit before counting the step).

:class:`SpreadJaxVectorEnv` steps N episodes in one jitted, vmapped call per step
(what the env runners sample from: :func:`rsp_rllib.envs.array_envs.make_array_env`);
:class:`SpreadJaxParallelEnv` is one of them as a PettingZoo env (for evaluation
and RLlib's own runners). JAX setup and the persistent compilation cache are those
of :mod:`rsp_rllib.envs.smax`.
"""

from __future__ import annotations

import functools
from typing import Any, ClassVar

import gymnasium
import numpy as np
from pettingzoo import ParallelEnv

from rsp_rllib.envs.env_config import merged_env_config
from rsp_rllib.envs.jax_vector import (
    JaxVectorEnv,
    joint_actions,
    strong,
    vector_functions,
)
from rsp_rllib.envs.mpe import SIMPLE_SPREAD_DEFAULTS
from rsp_rllib.envs.smax import import_jaxmarl
from rsp_rllib.envs.vector import ArrayObs, check_num_envs

__all__ = [
    "SIMPLE_SPREAD_JAX_TASK",
    "SpreadJaxParallelEnv",
    "SpreadJaxVectorEnv",
    "simple_spread_jax",
]

SIMPLE_SPREAD_JAX_TASK = "mpe/simple_spread_jax"


def _check_settings(N: Any, local_ratio: Any, max_cycles: Any) -> tuple:
    for name, value in (("N", N), ("max_cycles", max_cycles)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
            raise ValueError(
                f"{SIMPLE_SPREAD_JAX_TASK}: {name} must be an int >= 1, got {value!r}"
            )
        if value < 1:
            raise ValueError(
                f"{SIMPLE_SPREAD_JAX_TASK}: {name} must be an int >= 1, got {value!r}"
            )
    if isinstance(local_ratio, bool) or not isinstance(
        local_ratio, (int, float, np.floating)
    ):
        raise ValueError(
            f"{SIMPLE_SPREAD_JAX_TASK}: local_ratio must be a number in "
            f"[0, 1], got {local_ratio!r}"
        )
    if not 0.0 <= float(local_ratio) <= 1.0:
        raise ValueError(
            f"{SIMPLE_SPREAD_JAX_TASK}: local_ratio must be in [0, 1], "
            f"got {local_ratio!r}"
        )
    return int(N), float(local_ratio), int(max_cycles)


class _Simulator:
    """jaxmarl's ``MPE_simple_spread_v3`` with jitted flat reset / step functions.

    ``out`` is one float32 vector ``[n*L + n + 2]``: the observations, the
    per-agent rewards, terminated (always 0) and truncated.
    """

    def __init__(self, N: int, local_ratio: float, max_cycles: int) -> None:
        import_jaxmarl(SIMPLE_SPREAD_JAX_TASK)
        import jax
        import jax.numpy as jnp
        from jaxmarl import make

        # jaxmarl's step limit is never reached: truncation is computed below.
        env = make(
            "MPE_simple_spread_v3",
            num_agents=N,
            num_landmarks=N,
            local_ratio=local_ratio,
            max_steps=max_cycles + 1,
        )
        self.env = env
        self.agents: list[str] = list(env.agents)
        self.n_agents = n = len(self.agents)
        self.obs_dim = L = int(env.observation_spaces[self.agents[0]].shape[0])
        self.n_actions = int(env.action_spaces[self.agents[0]].n)
        agents = self.agents

        def outputs(obs: dict, state: Any, rewards: Any) -> Any:
            parts = (
                jnp.stack([obs[a] for a in agents]).reshape(-1),
                rewards,
                jnp.zeros(1),
                (state.step >= max_cycles).reshape(1),
            )
            return jnp.concatenate([p.astype(jnp.float32) for p in parts])

        def reset(key: Any) -> tuple:
            key, sub = jax.random.split(key)
            obs, state = env.reset(sub)
            state = strong(state)
            return key, state, outputs(obs, state, jnp.zeros(n))

        def step(key: Any, state: Any, actions: Any) -> tuple:
            key, sub = jax.random.split(key)
            act = {a: actions[i] for i, a in enumerate(agents)}
            obs, state, rewards, _, _ = env.step_env(sub, state, act)
            state = strong(state)
            return (
                key,
                state,
                outputs(obs, state, jnp.stack([rewards[a] for a in agents])),
            )

        self._ends = np.cumsum([n * L, n, 1, 1])
        self.out_dim = int(self._ends[-1])
        self.vector = vector_functions(reset, step, term_at=n * L + n)
        self._key_fn = jax.random.PRNGKey

    def key(self, seed: int) -> Any:
        """Returns ``jax.random.PRNGKey(seed)``."""
        return self._key_fn(seed)

    def split_numpy(self, flat: np.ndarray) -> tuple:
        """Outputs ``[M, D]`` -> ``(obs [M, n, L], reward [M, n], terminated [M],
        truncated [M])``."""
        obs, reward, term, trunc = np.split(flat, self._ends[:-1], axis=1)
        m = flat.shape[0]
        return (
            # Copies: a JAX output seen from numpy is read-only.
            np.array(obs).reshape(m, self.n_agents, self.obs_dim),
            np.array(reward),
            term[:, 0] > 0.5,
            trunc[:, 0] > 0.5,
        )


@functools.cache
def _simulator(N: int, local_ratio: float, max_cycles: int) -> _Simulator:
    """The process-wide simulator of one setting (compiled once)."""
    return _Simulator(N, local_ratio, max_cycles)


class SpreadJaxVectorEnv(JaxVectorEnv):
    """``N`` simple_spread episodes stepped by one jitted, vmapped JAX call per step.

    The same episodes as ``N`` :class:`SpreadJaxParallelEnv` (env ``i`` seeded with
    ``seed + i``) given the same actions (tested). Observations are those of
    :class:`~rsp_rllib.envs.RSPMultiAgentEnv` over the task (observation, an
    all-ones action mask and, unless ``with_state=False``, the concatenated
    observations as the global state).

    Args:
        num_envs: ``N >= 1``.
        with_state: Whether observations carry the global state.
        **settings: The keys of :data:`~rsp_rllib.envs.mpe.SIMPLE_SPREAD_DEFAULTS`.

    Raises:
        ValueError: On an unknown or invalid setting or ``num_envs < 1``.
        SMAXMissingError: If jaxmarl is not installed.
    """

    def __init__(
        self, num_envs: int = 16, *, with_state: bool = True, **settings: Any
    ) -> None:
        super().__init__()
        check_num_envs(num_envs)
        merged = merged_env_config(
            SIMPLE_SPREAD_JAX_TASK, settings, SIMPLE_SPREAD_DEFAULTS
        )
        sim = _simulator(*_check_settings(**merged))
        self.task_name = SIMPLE_SPREAD_JAX_TASK
        self.agent_ids = list(sim.agents)
        self.obs_dim, self.n_actions = sim.obs_dim, sim.n_actions
        self.with_state = bool(with_state)
        self.state_dim = sim.n_agents * sim.obs_dim if self.with_state else None
        self._init_jax(sim, num_envs, *sim.vector)
        self._build_spaces()
        n = sim.n_agents
        self._avail = np.ones((self.num_envs, n, self.n_actions), np.float32)
        self._alive = np.ones((self.num_envs, n), bool)

    @classmethod
    def from_wrapper_config(
        cls, wrapper_config: dict[str, Any], num_envs: int
    ) -> SpreadJaxVectorEnv:
        """From :class:`~rsp_rllib.envs.RSPMultiAgentEnv`'s config of the task."""
        with_state = wrapper_config.get("with_state", True)
        if with_state not in (True, False, "auto"):
            raise ValueError(
                f"with_state must be True, False or 'auto', got {with_state!r}"
            )
        return cls(
            num_envs,
            with_state=bool(with_state),
            **dict(wrapper_config.get("env_config") or {}),
        )

    def _arrays(self, flat: np.ndarray) -> tuple:
        obs, reward, term, trunc = self._sim.split_numpy(flat)
        m = obs.shape[0]
        state = obs.reshape(m, -1) if self.with_state else None
        o = ArrayObs(obs, self._avail[:m].copy(), state, self._alive[:m].copy())
        return o, reward, term, trunc, None


class SpreadJaxParallelEnv(ParallelEnv):
    """One ``mpe/simple_spread_jax`` episode as a PettingZoo env (mpe2's spaces:
    float32 ``Box [L]`` observations, ``Discrete(5)``, ``state()`` float32
    ``[n*L]``).

    Seeding: ``reset(seed=s)`` starts the JAX key stream ``PRNGKey(s)``;
    ``reset()`` continues it (a fresh random stream the first time).

    Args:
        **settings: The keys of :data:`~rsp_rllib.envs.mpe.SIMPLE_SPREAD_DEFAULTS`.
    """

    metadata: ClassVar[dict[str, Any]] = {
        "name": "simple_spread_jax_v0",
        "render_modes": [],
        "is_parallelizable": True,
    }

    def __init__(self, **settings: Any) -> None:
        super().__init__()
        self._vec = SpreadJaxVectorEnv(1, with_state=True, **settings)
        self.render_mode = None
        self.possible_agents: list[str] = list(self._vec.agent_ids)
        self.agents: list[str] = []
        L, K = self._vec.obs_dim, self._vec.n_actions
        box = gymnasium.spaces.Box(-np.inf, np.inf, (L,), np.float32)
        self.observation_spaces = dict.fromkeys(self.possible_agents, box)
        self.action_spaces = {
            a: gymnasium.spaces.Discrete(K) for a in self.possible_agents
        }
        self.state_space = gymnasium.spaces.Box(
            -np.inf, np.inf, (len(self.possible_agents) * L,), np.float32
        )
        self._state: np.ndarray | None = None

    def observation_space(self, agent: str) -> gymnasium.spaces.Box:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> gymnasium.spaces.Discrete:
        return self.action_spaces[agent]

    def state(self) -> np.ndarray:
        """The agents' observations concatenated: float32 ``[n*L]`` (a copy)."""
        if self._state is None:
            raise RuntimeError("call reset() before state().")
        return self._state.copy()

    def _obs(self, o: ArrayObs) -> dict[str, np.ndarray]:
        self._state = o.state[0].copy()
        return {a: o.obs[0, j].copy() for j, a in enumerate(self.possible_agents)}

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict]]:
        obs = self._obs(self._vec.reset_arrays(seed))
        self.agents = list(self.possible_agents)
        return obs, {a: {} for a in self.agents}

    def step(self, actions: dict[str, Any]) -> tuple:
        """Steps with one action in ``[0, 5)`` per agent.

        Raises:
            RuntimeError: If the episode is over (or never started).
            ValueError: If an agent's action is missing, extra or out of range.
        """
        agents = self.possible_agents
        acts = joint_actions(bool(self.agents), agents, actions)
        res = self._vec.step_arrays(acts[None])
        obs = self._obs(res.obs)
        rewards = {a: float(res.reward[0, j]) for j, a in enumerate(agents)}
        term, trunc = bool(res.terminated[0]), bool(res.truncated[0])
        if term or trunc:
            self.agents = []
        return (
            obs,
            rewards,
            dict.fromkeys(agents, term),
            dict.fromkeys(agents, trunc),
            {a: {} for a in agents},
        )

    def close(self) -> None:
        pass


def simple_spread_jax(env_config: dict[str, Any]) -> ParallelEnv:
    """Builds ``mpe/simple_spread_jax`` (:class:`SpreadJaxParallelEnv`).

    Args:
        env_config: Overrides of :data:`~rsp_rllib.envs.mpe.SIMPLE_SPREAD_DEFAULTS`
            (``N``, ``local_ratio``, ``max_cycles``), validated before jaxmarl is
            imported.

    Raises:
        ValueError: On an unknown key or an invalid value.
        SMAXMissingError: If jaxmarl is not installed (names the ``smax`` extra).
    """
    merged = merged_env_config(
        SIMPLE_SPREAD_JAX_TASK, env_config, SIMPLE_SPREAD_DEFAULTS
    )
    _check_settings(**merged)
    return SpreadJaxParallelEnv(**merged)
