"""SMAX (JaxMARL's JAX re-implementation of SMAC / SMACv2 battles) as PettingZoo envs.

Tasks ``smax/<scenario>`` wrap jaxmarl's ``HeuristicEnemySMAX`` (the allies are the
agents, the enemy is jaxmarl's scripted heuristic, as in SMAC): one agent per ally
unit (``ally_0`` ... ``ally_{n-1}``), jaxmarl's ``unit_list`` observation per agent
(float32 ``[L]``, in ``[-1, 1]``), the global state ``obs["world_state"]``
(float32 ``[S]``) from :meth:`SMAXParallelEnv.state`, and the available actions
(``env.get_avail_actions``) as PettingZoo's ``{"observation", "action_mask"}``
observation dict. For ``smacv2_5_units``: ``L = 127``, ``S = 120``, 10 actions
(4 moves, stop, 5 attacks). These are not real SMACv2 sizes (SMAX's own
features), so the tasks are called "SMAX smacv2_*".

Dead agents (SMAC style): an ally that dies stays in the episode until it ends; its
observation is all zeros and only the stop action (index 4, jaxmarl's no-op) is
available (an unavailable action is executed as jaxmarl executes it, with no
effect, unless ``strict_actions=True``, SMAC's rule, makes it an error). Every
agent's info carries ``INFO_ALIVE_KEY`` (alive when it observed
this step, i.e. when it chooses its next action) and ``INFO_WON_KEY`` (True from
the step the battle is won: every enemy dead and at least one ally alive, exactly
when jaxmarl pays its win bonus). The metrics callback leaves dead agents out of
RSA and os at each timestep.

Rewards: jaxmarl's team reward (the same for every ally, dead ones included): the
enemies' health lost this step as a fraction of their total, plus
``won_battle_bonus`` (1.0) on a win; at most 2 per episode. Episodes end with
``terminated`` when one side is wiped out, with ``truncated`` after exactly
``max_steps`` steps (100) otherwise (jaxmarl's own ``done`` comes one step later:
it tests the limit before counting the step).

Speed: one env step is one jitted XLA call (the heuristic enemy, jaxmarl's 8 world
sub-steps, observations, state, action masks and the win / alive flags together)
and one transfer of its outputs to numpy. The jitted functions are built once per
process and scenario settings and shared by every env instance (jaxmarl's own
methods compile per instance), so the 16 envs of an env runner compile once.
JAX is restricted to the CPU and one intra-op thread (``JAX_PLATFORMS=cpu`` and
``XLA_FLAGS``, set before jax is first imported, unless already set), so it does
not compete with Ray and torch for the cores, and compiled simulators are kept in
JAX's persistent cache (``JAX_COMPILATION_CACHE_DIR``, default
``~/.cache/rsp_rllib/jax``) so that later processes (env runners, reruns) skip
most of the compilation.

Seeding: ``reset(seed=s)`` starts a JAX key stream ``PRNGKey(s)`` that drives the
scenario draw (SMACv2 unit types and start positions), the enemy and the
simulation; ``reset()`` without a seed continues that stream. Given the seed and
the actions, episodes are reproducible (tested).

jaxmarl (and jax) are imported lazily in the factories, so importing this module
needs only the core dependencies; a missing jaxmarl raises
:class:`SMAXMissingError` naming the ``smax`` extra.
"""

from __future__ import annotations

import functools
import os
import time
from collections.abc import Callable
from typing import Any, ClassVar

import gymnasium
import numpy as np
from pettingzoo import ParallelEnv

from rsp_rllib.constants import (
    INFO_ALIVE_KEY,
    INFO_WON_KEY,
    PZ_ACTION_MASK_KEY,
    PZ_OBSERVATION_KEY,
)
from rsp_rllib.envs.env_config import merged_env_config
from rsp_rllib.envs.jax_vector import (
    JaxVectorEnv,
    joint_actions,
    strong,
    vector_functions,
)
from rsp_rllib.envs.vector import ArrayObs, check_num_envs

__all__ = [
    "SMAX_DEFAULTS",
    "SMAX_EXTRA",
    "SMAX_SCENARIOS",
    "SMAXMissingError",
    "SMAXParallelEnv",
    "SMAXVectorEnv",
    "import_jaxmarl",
    "simulator_steps_per_second",
    "smax_factory",
]

#: Scenario name -> number of allies (= agents), as in jaxmarl's scenario table.
SMAX_SCENARIOS: dict[str, int] = {
    "3m": 3,
    "2s3z": 5,
    "smacv2_5_units": 5,
    "smacv2_10_units": 10,
}

#: Accepted ``env_config`` keys of the smax tasks and their defaults.
SMAX_DEFAULTS: dict[str, Any] = {
    # Steps per episode before truncation (jaxmarl's default).
    "max_steps": 100,
    # Whether the heuristic enemy shoots.
    "enemy_shoots": True,
    # How the heuristic enemy picks targets: "closest" or "random".
    "attack_mode": "closest",
    # Reward for winning the battle, on top of the damage reward.
    "won_battle_bonus": 1.0,
    # Raise on an unavailable action (SMAC's rule) instead of letting jaxmarl
    # execute it (an attack out of range or a dead unit's move does nothing).
    "strict_actions": False,
    # Scale the global state as SMAC scales its state: unit positions by the map's
    # width / height and the unit-type ids by the largest id. jaxmarl's world state
    # has them raw (positions 0-32, ids 0-5; the rest is already in [0, 1] or
    # seconds of weapon cooldown), which a mixer hypernetwork with PyTorch's default
    # init turns into large initial Q_tot values (results/qmix/jaxmarl/README.md).
    "normalize_state": False,
}

#: The pip extra that installs jaxmarl.
SMAX_EXTRA = "smax"
#: Index of jaxmarl's stop action: the only one a dead unit may take (its no-op).
NOOP_ACTION = 4
#: What JAX gets unless the user set these variables before jax was imported: the
#: CPU, one intra-op thread, and a persistent compilation cache in the user's cache
#: folder (a simulator compiles in seconds; from the cache, much faster).
JAX_ENV_DEFAULTS: dict[str, str] = {
    "JAX_PLATFORMS": "cpu",
    "XLA_FLAGS": "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1",
    "JAX_COMPILATION_CACHE_DIR": os.path.join(
        os.path.expanduser("~"), ".cache", "rsp_rllib", "jax"
    ),
}
_ATTACK_MODES = ("closest", "random")


class SMAXMissingError(ImportError):
    """Raised when a smax task is built but ``jaxmarl`` is not installed."""


def import_jaxmarl(task: str = "The smax tasks") -> Any:
    """Imports ``jaxmarl`` (restricting JAX to one CPU thread first).

    Args:
        task: What needs it (for the error message).

    Returns:
        The ``jaxmarl`` module.

    Raises:
        SMAXMissingError: If jaxmarl (or jax) cannot be imported; the message names
            the ``smax`` extra.
    """
    user_set = {name for name in JAX_ENV_DEFAULTS if name in os.environ}
    for name, value in JAX_ENV_DEFAULTS.items():
        os.environ.setdefault(name, value)
    try:
        import jax

        # ``import ray.rllib`` imports flax and with it jax when they are installed,
        # before these variables were set: apply the ones jax reads at import. (XLA
        # reads XLA_FLAGS when its CPU backend starts, at the first computation.)
        for name, option in (
            ("JAX_PLATFORMS", "jax_platforms"),
            ("JAX_COMPILATION_CACHE_DIR", "jax_compilation_cache_dir"),
        ):
            if name not in user_set and getattr(jax.config, option) is None:
                jax.config.update(option, os.environ[name])
        import jaxmarl
    except ImportError as err:
        raise SMAXMissingError(
            f"{task} require the {SMAX_EXTRA!r} extra, but jaxmarl cannot be "
            f"imported ({err}). Install it with `pip install rsp_rllib[{SMAX_EXTRA}]` "
            f"(from a checkout: `pip install -e '.[{SMAX_EXTRA}]'`, or `make "
            f"{SMAX_EXTRA}`)."
        ) from err
    return jaxmarl


def _check_scenario(scenario: Any) -> int:
    """Returns the agent count of ``scenario``; ValueError for an unknown one."""
    if scenario not in SMAX_SCENARIOS:
        raise ValueError(
            f"Unknown SMAX scenario {scenario!r}; expected one of "
            f"{sorted(SMAX_SCENARIOS)}."
        )
    return SMAX_SCENARIOS[scenario]


def _check_bool(name: str, value: Any) -> bool:
    """``value`` as a bool; ValueError naming it unless it is True or False."""
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name}={value!r} is not valid: expected True or False.")
    return bool(value)


def _check_config(
    max_steps: Any,
    enemy_shoots: Any,
    attack_mode: Any,
    won_battle_bonus: Any,
    normalize_state: Any,
) -> tuple[int, bool, str, float, bool]:
    """Validates the scenario settings; ValueError naming the bad value."""
    if isinstance(max_steps, bool) or not isinstance(max_steps, (int, np.integer)):
        raise ValueError(f"max_steps={max_steps!r} is not valid: expected an int >= 1.")
    if max_steps < 1:
        raise ValueError(f"max_steps={max_steps!r} is not valid: expected an int >= 1.")
    enemy_shoots = _check_bool("enemy_shoots", enemy_shoots)
    if attack_mode not in _ATTACK_MODES:
        raise ValueError(
            f"attack_mode={attack_mode!r} is not valid: expected one of "
            f"{list(_ATTACK_MODES)}."
        )
    is_real = isinstance(won_battle_bonus, (int, float, np.integer, np.floating))
    if isinstance(won_battle_bonus, bool) or not is_real:
        raise ValueError(
            f"won_battle_bonus={won_battle_bonus!r} is not valid: expected a finite "
            "number."
        )
    if not np.isfinite(won_battle_bonus):
        raise ValueError(
            f"won_battle_bonus={won_battle_bonus!r} is not valid: expected a finite "
            "number."
        )
    return (
        int(max_steps),
        enemy_shoots,
        str(attack_mode),
        float(won_battle_bonus),
        _check_bool("normalize_state", normalize_state),
    )


class _Simulator:
    """jaxmarl's ``HeuristicEnemySMAX`` with jitted flat reset / step functions.

    Attributes:
        env: The jaxmarl env.
        agents: ``["ally_0", ...]``.
        n_agents: ``n``; ``obs_dim``: ``L``; ``state_dim``: ``S``; ``n_actions``:
            ``K``.
        reset: jitted ``key -> (key, state, outputs)``.
        step: jitted ``(key, state, int32 actions [n]) -> (key, state, outputs)``.

    ``outputs`` is one flat float32 vector ``[n*L + S + n*K + 4 + n]``: obs,
    world_state, avail, (team reward, terminated, truncated, won), alive; split by
    :meth:`to_numpy`.
    """

    def __init__(
        self,
        scenario: str,
        max_steps: int,
        enemy_shoots: bool,
        attack_mode: str,
        won_battle_bonus: float,
        normalize_state: bool,
    ) -> None:
        import_jaxmarl(f"smax/{scenario}")
        import jax
        import jax.numpy as jnp
        from jaxmarl import make
        from jaxmarl.environments.smax import map_name_to_scenario

        env = make(
            "HeuristicEnemySMAX",
            scenario=map_name_to_scenario(scenario),
            max_steps=max_steps,
            enemy_shoots=enemy_shoots,
            attack_mode=attack_mode,
            won_battle_bonus=won_battle_bonus,
        )
        self.env = env
        self.agents: list[str] = list(env.agents)
        self.n_agents = len(self.agents)
        n_allies = env.num_allies
        self.obs_dim = int(env.observation_spaces[self.agents[0]].shape[0])
        self.n_actions = int(env.action_spaces[self.agents[0]].n)
        self.state_dim = int(env.state_size)
        agents = self.agents
        # None: the world state as jaxmarl gives it (the compiled step unchanged).
        state_scale = (
            jnp.asarray(state_scale_vector(env), dtype=jnp.float32)
            if normalize_state
            else None
        )

        def outputs(obs: dict, state: Any, reward: Any) -> tuple:
            inner = state.state
            alive = inner.unit_alive
            allies_alive = alive[:n_allies]
            enemies_dead = ~alive[n_allies:]
            battle_over = ~allies_alive.any() | enemies_dead.all()
            won = enemies_dead.all() & allies_alive.any()
            # jaxmarl checks its step limit before counting the step (its episodes
            # last max_steps + 1 steps); here they last exactly max_steps.
            timeout = inner.step >= max_steps
            avail = env.get_avail_actions(state)
            world_state = obs["world_state"].reshape(-1)
            # One flat float32 vector: a single device-to-numpy transfer per step
            # (a transfer per array, eight of them, cost far more).
            parts = (
                jnp.stack([obs[a] for a in agents]).reshape(-1),
                world_state if state_scale is None else world_state * state_scale,
                jnp.stack([avail[a] for a in agents]).reshape(-1),
                jnp.stack(
                    [
                        jnp.asarray(reward),
                        battle_over,
                        timeout & ~battle_over,
                        won,
                    ]
                ).astype(jnp.float32),
                allies_alive,
            )
            return jnp.concatenate([p.astype(jnp.float32) for p in parts])

        def reset(key: Any) -> tuple:
            key, sub = jax.random.split(key)
            obs, state = env.reset(sub)
            state = strong(state)
            out = outputs(obs, state, 0.0)
            return key, state, out

        def step(key: Any, state: Any, actions: Any) -> tuple:
            key, sub = jax.random.split(key)
            act = {a: actions[i] for i, a in enumerate(agents)}
            obs, state, rewards, _, _ = env.step_env(sub, state, act)
            state = strong(state)
            out = outputs(obs, state, rewards[agents[0]])
            return key, state, out

        self.reset = jax.jit(reset)
        self.step = jax.jit(step)
        self._key_fn = jax.random.PRNGKey
        n, L, S, K = self.n_agents, self.obs_dim, self.state_dim, self.n_actions
        self._ends = np.cumsum([n * L, S, n * K, 4, n])
        self.out_dim = int(self._ends[-1])
        self._raw_reset, self._raw_step = reset, step
        self._vector: tuple | None = None

    def vector_functions(self) -> tuple:
        """:func:`~rsp_rllib.envs.jax_vector.vector_functions` of :attr:`reset` and
        :attr:`step` (built once)."""
        if self._vector is None:
            term_at = (
                self.n_agents * self.obs_dim
                + self.state_dim
                + (self.n_agents * self.n_actions)
                + 1
            )
            self._vector = vector_functions(self._raw_reset, self._raw_step, term_at)
        return self._vector

    def split_numpy(self, flat: np.ndarray) -> tuple:
        """Splits outputs ``[M, D]`` (numpy): ``(obs [M, n, L], state [M, S],
        avail [M, n, K], reward [M], terminated [M], truncated [M], won [M],
        alive [M, n])``."""
        obs, state, avail, scalars, alive = (
            np.array(part)  # A copy: a JAX output seen from numpy is read-only.
            for part in np.split(flat, self._ends[:-1], axis=1)
        )
        m, n = flat.shape[0], self.n_agents
        return (
            obs.reshape(m, n, self.obs_dim),
            state,
            avail.reshape(m, n, self.n_actions),
            scalars[:, 0],
            scalars[:, 1] > 0.5,
            scalars[:, 2] > 0.5,
            scalars[:, 3] > 0.5,
            alive > 0.5,
        )

    def key(self, seed: int) -> Any:
        """Returns ``jax.random.PRNGKey(seed)``."""
        return self._key_fn(seed)

    def to_numpy(self, out: Any) -> tuple:
        """Moves a jitted call's flat output to numpy and splits it.

        Returns:
            ``(obs float32 [n, L], world_state float32 [S], avail int8 [n, K],
            team reward float, terminated bool, truncated bool, won bool,
            alive bool [n])``.
        """
        flat = np.asarray(out)
        obs, state, avail, scalars, alive = np.split(flat, self._ends[:-1])
        n = self.n_agents
        return (
            obs.reshape(n, self.obs_dim),
            state,
            avail.reshape(n, self.n_actions).astype(np.int8),
            float(scalars[0]),
            bool(scalars[1]),
            bool(scalars[2]),
            bool(scalars[3]),
            alive > 0.5,
        )


@functools.cache
def _simulator(
    scenario: str,
    max_steps: int,
    enemy_shoots: bool,
    attack_mode: str,
    won_battle_bonus: float,
    normalize_state: bool,
) -> _Simulator:
    """The process-wide simulator of one scenario setting (compiled once)."""
    return _Simulator(
        scenario,
        max_steps,
        enemy_shoots,
        attack_mode,
        won_battle_bonus,
        normalize_state,
    )


def state_scale_vector(env: Any) -> np.ndarray:
    """Factors ``[S]`` on jaxmarl's world state for ``normalize_state``.

    jaxmarl's layout: per unit (allies, then enemies) ``[health, x, y, cooldown,
    unit-type bits...]``, then every unit's team and its unit-type id. Positions are
    divided by the map's width / height and the type ids by the largest id."""
    env = getattr(env, "_env", env)  # HeuristicEnemySMAX wraps the SMAX of all units
    n_units = int(env.num_agents)
    n_features = len(env.own_features)
    scale = np.ones(int(env.state_size), np.float64)
    if scale.size != n_units * (n_features + 2):
        raise ValueError(
            f"jaxmarl's world state has {scale.size} entries, expected "
            f"{n_units} units x ({n_features} features + 2): its layout changed; "
            "normalize_state cannot be applied"
        )
    per_unit = scale[: n_units * n_features].reshape(n_units, n_features)
    per_unit[:, env.own_features.index("position_x")] = 1.0 / env.map_width
    per_unit[:, env.own_features.index("position_y")] = 1.0 / env.map_height
    n_types = len(env.unit_type_health)
    scale[n_units * (n_features + 1) :] = 1.0 / max(n_types - 1, 1)
    return scale


class SMAXParallelEnv(ParallelEnv):
    """One SMAX battle against jaxmarl's heuristic enemy, as a PettingZoo env.

    See the module docstring for observations, state, masks, rewards, dead agents
    and seeding.

    Attributes:
        scenario: The jaxmarl scenario name.
        possible_agents: ``["ally_0", ..., "ally_{n-1}"]``; ``agents``: all of them
            during an episode (dead ones included), none once it is over.
        n_agents, obs_dim, state_dim, n_actions: ``n``, ``L``, ``S``, ``K``.
        state_space: float32 ``Box [S]``.
    """

    metadata: ClassVar[dict[str, Any]] = {
        "name": "smax_v0",
        "render_modes": [],
        "is_parallelizable": True,
    }

    def __init__(
        self,
        scenario: str = "smacv2_5_units",
        *,
        max_steps: int = SMAX_DEFAULTS["max_steps"],
        enemy_shoots: bool = SMAX_DEFAULTS["enemy_shoots"],
        attack_mode: str = SMAX_DEFAULTS["attack_mode"],
        won_battle_bonus: float = SMAX_DEFAULTS["won_battle_bonus"],
        strict_actions: bool = SMAX_DEFAULTS["strict_actions"],
        normalize_state: bool = SMAX_DEFAULTS["normalize_state"],
    ) -> None:
        """Builds (or reuses) the jitted simulator and the spaces.

        Args:
            scenario: A key of :data:`SMAX_SCENARIOS`.
            max_steps: Steps per episode before truncation (>= 1).
            enemy_shoots: Whether the heuristic enemy shoots.
            attack_mode: The enemy's targeting, ``"closest"`` or ``"random"``.
            won_battle_bonus: Reward for a win on top of the damage reward.
            strict_actions: Raise on an action whose mask entry is 0 (SMAC's rule).
                Off by default: jaxmarl defines every action in ``[0, K)`` (an
                unavailable attack or a dead unit's move has no effect), and
                RLlib's env check steps with unmasked random actions.
            normalize_state: Scale the world state as SMAC does (positions by the
                map size, unit-type ids by the largest id); off by default.

        Raises:
            ValueError: On an unknown scenario or an invalid setting.
            SMAXMissingError: If jaxmarl is not installed.
        """
        super().__init__()
        _check_scenario(scenario)
        settings = _check_config(
            max_steps, enemy_shoots, attack_mode, won_battle_bonus, normalize_state
        )
        self.strict_actions = _check_bool("strict_actions", strict_actions)
        self.scenario = scenario
        self.render_mode = None
        self._sim = _simulator(scenario, *settings)
        sim = self._sim
        self.n_agents, self.obs_dim = sim.n_agents, sim.obs_dim
        self.state_dim, self.n_actions = sim.state_dim, sim.n_actions
        self.possible_agents: list[str] = list(sim.agents)
        self.agents: list[str] = []
        obs_space = gymnasium.spaces.Dict(
            {
                PZ_OBSERVATION_KEY: gymnasium.spaces.Box(
                    -1.0, 1.0, (self.obs_dim,), np.float32
                ),
                PZ_ACTION_MASK_KEY: gymnasium.spaces.Box(
                    0, 1, (self.n_actions,), np.int8
                ),
            }
        )
        act_space = gymnasium.spaces.Discrete(self.n_actions)
        self.observation_spaces = dict.fromkeys(self.possible_agents, obs_space)
        self.action_spaces = dict.fromkeys(self.possible_agents, act_space)
        self.state_space = gymnasium.spaces.Box(
            -np.inf, np.inf, (self.state_dim,), np.float32
        )
        self._key: Any = None
        self._state: Any = None
        self._world_state: np.ndarray | None = None
        self._avail: np.ndarray | None = None

    def observation_space(self, agent: str) -> gymnasium.spaces.Dict:
        """Returns ``Dict(observation: Box [L], action_mask: Box int8 [K])``."""
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> gymnasium.spaces.Discrete:
        """Returns ``Discrete(K)``."""
        return self.action_spaces[agent]

    def state(self) -> np.ndarray:
        """Returns jaxmarl's ``world_state``: float32 ``[S]`` (a copy).

        Raises:
            RuntimeError: If reset() was never called.
        """
        if self._world_state is None:
            raise RuntimeError("call reset() before state().")
        return self._world_state.copy()

    def _unpack(self, out: tuple) -> tuple:
        """Stores the state parts of a jitted call's outputs; returns the rest."""
        obs, world_state, avail, reward, term, trunc, won, alive = self._sim.to_numpy(
            out
        )
        self._world_state = world_state
        self._avail = avail
        obs_dict = {
            a: {PZ_OBSERVATION_KEY: obs[i], PZ_ACTION_MASK_KEY: avail[i]}
            for i, a in enumerate(self.possible_agents)
        }
        infos = {
            a: {INFO_ALIVE_KEY: bool(alive[i]), INFO_WON_KEY: won}
            for i, a in enumerate(self.possible_agents)
        }
        return obs_dict, reward, term, trunc, infos

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, dict[str, np.ndarray]], dict[str, dict[str, Any]]]:
        """Starts a new battle (new unit types and positions in SMACv2 scenarios).

        Args:
            seed: Starts the key stream ``PRNGKey(seed)``; ``None`` continues the
                current stream (a fresh random one on the first reset).
            options: Ignored.

        Returns:
            ``(obs, infos)``: ``{agent: {"observation": float32 [L],
            "action_mask": int8 [K]}}`` and ``{agent: {INFO_ALIVE_KEY: True,
            INFO_WON_KEY: False}}``.
        """
        if seed is not None:
            self._key = self._sim.key(int(seed))
        elif self._key is None:
            entropy = np.random.SeedSequence().generate_state(1)[0]
            self._key = self._sim.key(int(entropy) & 0x7FFFFFFF)
        self._key, self._state, out = self._sim.reset(self._key)
        obs, _, _, _, infos = self._unpack(out)
        self.agents = list(self.possible_agents)
        return obs, infos

    def step(
        self, actions: dict[str, Any]
    ) -> tuple[
        dict[str, dict[str, np.ndarray]],
        dict[str, float],
        dict[str, bool],
        dict[str, bool],
        dict[str, dict[str, Any]],
    ]:
        """Steps the battle with one available action per agent.

        Args:
            actions: ``{agent: int in [0, K)}`` for every agent (dead ones: 4).

        Returns:
            ``(obs, rewards, terminations, truncations, infos)`` keyed by agent:
            observations as in :meth:`reset`, the team reward (the same float for
            every agent), True for every agent at the end of the battle (wipe-out)
            / at the step limit, and ``{INFO_ALIVE_KEY, INFO_WON_KEY}``.

        Raises:
            RuntimeError: If the episode is over (or never started).
            ValueError: If an agent's action is missing, extra, outside ``[0, K)``
                or, with ``strict_actions``, not available (the message names the
                agent, the action and the available ones).
        """
        agents = self.possible_agents
        acts = joint_actions(bool(self.agents), agents, actions)
        bad = (acts < 0) | (acts >= self.n_actions)
        if self.strict_actions and not bad.any():
            bad = self._avail[np.arange(len(agents)), acts] == 0
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise ValueError(
                f"Action {actions[agents[i]]!r} of agent {agents[i]!r} is not "
                f"available in {self.scenario!r}: expected one of "
                f"{np.flatnonzero(self._avail[i]).tolist()} (integers in "
                f"[0, {self.n_actions}) whose action_mask entry is 1)."
            )
        self._key, self._state, out = self._sim.step(
            self._key, self._state, acts.astype(np.int32)
        )
        obs, reward, term, trunc, infos = self._unpack(out)
        rewards = dict.fromkeys(agents, reward)
        terminations = dict.fromkeys(agents, term)
        truncations = dict.fromkeys(agents, trunc)
        if term or trunc:
            self.agents = []
        return obs, rewards, terminations, truncations, infos

    def close(self) -> None:
        """Drops the episode's JAX state (the compiled simulator stays cached)."""
        self._state = None


class SMAXVectorEnv(JaxVectorEnv):
    """``N`` SMAX battles stepped by one jitted, vmapped JAX call per step.

    The same battles as ``N`` :class:`SMAXParallelEnv` (env ``i`` seeded with
    ``seed + i``, as RLlib seeds its sub-envs; a finished battle is reset with the
    next key of its own stream, as ``reset()`` without a seed does), given the same
    actions: tested step by step. One call per step does every env's step, the
    reset of those whose battle ended, and one transfer of all outputs to numpy.
    Observations are those of :class:`~rsp_rllib.envs.RSPMultiAgentEnv` over a
    SMAX task (observation, float32 action mask and, unless ``with_state=False``,
    jaxmarl's world state); infos carry ``INFO_ALIVE_KEY`` and ``INFO_WON_KEY``.

    Args:
        scenario: A key of :data:`SMAX_SCENARIOS`.
        num_envs: ``N >= 1``.
        with_state: Whether observations carry the world state.
        **settings: The keys of :data:`SMAX_DEFAULTS`.

    Raises:
        ValueError: On an unknown scenario, a bad setting or ``num_envs < 1``.
        SMAXMissingError: If jaxmarl is not installed.
    """

    reports_won = True
    obs_low, obs_high = -1.0, 1.0

    def __init__(
        self,
        scenario: str = "smacv2_5_units",
        num_envs: int = 16,
        *,
        with_state: bool = True,
        **settings: Any,
    ) -> None:
        super().__init__()
        _check_scenario(scenario)
        check_num_envs(num_envs)
        merged = merged_env_config(f"smax/{scenario}", settings, SMAX_DEFAULTS)
        self.strict_actions = _check_bool(
            "strict_actions", merged.pop("strict_actions")
        )
        config = _check_config(**merged)
        self.scenario = scenario
        self.task_name = f"smax/{scenario}"
        sim = _simulator(scenario, *config)
        self.agent_ids = list(sim.agents)
        self.obs_dim, self.n_actions = sim.obs_dim, sim.n_actions
        self.with_state = bool(with_state)
        self.state_dim = sim.state_dim if self.with_state else None
        self._init_jax(sim, num_envs, *sim.vector_functions())
        self._build_spaces()

    @classmethod
    def from_wrapper_config(
        cls, wrapper_config: dict[str, Any], num_envs: int
    ) -> SMAXVectorEnv:
        """From :class:`~rsp_rllib.envs.RSPMultiAgentEnv`'s config of a smax task."""
        task = str(wrapper_config["env"])
        scenario = task.split("/", 1)[1]
        with_state = wrapper_config.get("with_state", True)
        if with_state not in (True, False, "auto"):
            raise ValueError(
                f"with_state must be True, False or 'auto', got {with_state!r}"
            )
        return cls(
            scenario,
            num_envs,
            with_state=bool(with_state),
            **dict(wrapper_config.get("env_config") or {}),
        )

    def _arrays(self, flat: np.ndarray) -> tuple:
        obs, state, avail, reward, term, trunc, won, alive = self._sim.split_numpy(flat)
        o = ArrayObs(obs, avail, state if self.with_state else None, alive)
        team = np.repeat(reward[:, None].astype(np.float32), len(self.agent_ids), 1)
        return o, team, term, trunc, won


def smax_factory(scenario: str) -> Callable[[dict[str, Any]], ParallelEnv]:
    """Returns the registry factory of ``smax/<scenario>``.

    Args:
        scenario: A key of :data:`SMAX_SCENARIOS`.

    Returns:
        ``env_config -> SMAXParallelEnv(scenario, **env_config)``; ``env_config``
        keys are those of :data:`SMAX_DEFAULTS`.
    """
    _check_scenario(scenario)

    def make(env_config: dict[str, Any]) -> ParallelEnv:
        # Settings are validated before jaxmarl is imported (a bad value is named
        # even without the extra).
        merged = merged_env_config(f"smax/{scenario}", env_config, SMAX_DEFAULTS)
        return SMAXParallelEnv(scenario, **merged)

    make.__name__ = make.__qualname__ = f"smax_{scenario}"
    make.__doc__ = f"Builds ``SMAXParallelEnv({scenario!r}, **env_config)``."
    return make


def simulator_steps_per_second(
    scenario: str, seconds: float, seed: int = 0, num_envs: int = 1
) -> float:
    """Raw SMAX speed: joint env steps/s under uniform random valid actions.

    Calls jaxmarl's ``HeuristicEnemySMAX`` directly (no PettingZoo or RLlib
    wrapper), with the tasks' default settings: one jitted function draws the
    random available actions, steps and resets finished episodes (``num_envs > 1``:
    the same, vmapped over that many envs). Compilation and the first call are not
    timed; every call's outputs are moved to numpy, as an env runner would need.

    Args:
        scenario: A key of :data:`SMAX_SCENARIOS`.
        seconds: Positive wall time to run for.
        seed: Seeds the JAX key.
        num_envs: Envs stepped at once (vmap); 1 = a single unbatched env.

    Returns:
        Env steps per second (summed over the ``num_envs`` envs).

    Raises:
        ValueError: For an unknown scenario, non-positive ``seconds`` or
            ``num_envs < 1``.
        SMAXMissingError: If jaxmarl is not installed.
    """
    _check_scenario(scenario)
    if not seconds > 0:
        raise ValueError(f"seconds must be positive, got {seconds!r}.")
    if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
        raise ValueError(f"num_envs must be an int >= 1, got {num_envs!r}.")
    import_jaxmarl()
    import jax
    import jax.numpy as jnp
    from jaxmarl import make
    from jaxmarl.environments.smax import map_name_to_scenario

    d = SMAX_DEFAULTS
    env = make(
        "HeuristicEnemySMAX",
        scenario=map_name_to_scenario(scenario),
        max_steps=d["max_steps"],
        enemy_shoots=d["enemy_shoots"],
        attack_mode=d["attack_mode"],
        won_battle_bonus=d["won_battle_bonus"],
    )
    agents = list(env.agents)

    def one(key: Any, state: Any) -> tuple:
        key, k_act, k_step, k_reset = jax.random.split(key, 4)
        avail = env.get_avail_actions(state)
        logits = jnp.where(jnp.stack([avail[a] for a in agents]) > 0, 0.0, -jnp.inf)
        acts = jax.random.categorical(k_act, logits)
        obs, nxt, _, dones, _ = env.step_env(
            k_step, state, {a: acts[i] for i, a in enumerate(agents)}
        )
        _, fresh = env.reset(k_reset)
        nxt = jax.tree.map(
            lambda r, s: jnp.where(dones["__all__"], r, s), strong(fresh), strong(nxt)
        )
        return key, nxt, jnp.stack([obs[a] for a in agents])

    keys = jax.random.split(jax.random.PRNGKey(seed), num_envs)
    if num_envs == 1:
        fn, key = jax.jit(one), keys[0]
        state = strong(jax.jit(env.reset)(key)[1])
    else:
        fn, key = jax.jit(jax.vmap(one)), keys
        state = strong(jax.jit(jax.vmap(env.reset))(keys)[1])
    for _ in range(2):  # Compiles (input and output types are then the same).
        key, state, obs = fn(key, state)
        np.asarray(obs)
    steps = 0
    start = time.perf_counter()
    while (elapsed := time.perf_counter() - start) < seconds:
        key, state, obs = fn(key, state)
        np.asarray(obs)
        steps += num_envs
    return steps / elapsed
