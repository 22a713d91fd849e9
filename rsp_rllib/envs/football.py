"""Google Research Football (``gfootball``) academy tasks as PettingZoo envs.

One agent per controlled left player (``number_of_left_players_agent_controls`` =
the scenario's agent count), ``simple115v2`` observations (float32 ``[115]`` per
agent), all 19 default actions valid, and the global state as in pymarl2's GRF
setup: the agents' observations concatenated (float32 ``[n * 115]``). The
simple115v2 vectors are already global views of the pitch; agents' vectors differ
only in the "active player" one-hot (features 97-107), so the observation
similarity ``os`` of these tasks is low by construction.

Rewards: ``scoring`` (+1 when the left team scores, -1 when it concedes) and, with
``checkpoint_reward=True``, gfootball's dense checkpoint reward (up to +0.1 for
each of 10 distance rings to the goal, per agent, collected while the agent's
player holds the ball). Every agent receives the same team reward: the mean over
agents of gfootball's per-agent rewards (which, with scoring only, is exactly the
goal reward).

Episodes end as gfootball ends them (a goal, the ball going out of play, a change
of possession: ``terminated``) or after ``time_limit`` steps (pymarl2's 150) or the
scenario's ``game_duration`` (400 frames) without such an event (``truncated``).
Every agent's info carries ``INFO_WON_KEY``: True from the step the left team
scores (win = scored).

Seeding: ``reset(seed=s)`` seeds a numpy generator from which every episode draws
gfootball's ``game_engine_random_seed`` (and, from its parity as gfootball itself
does, ``reverse_team_processing``); ``reset()`` without a seed continues that
stream. Given the seed and the actions, episodes are reproducible within one
process and across processes (tested). gfootball's ``deterministic`` scenario flag
(off in the academy scenarios) is left as the scenario sets it.

The old ``gym`` API (gym 0.25, which gfootball needs) stays inside this module:
gfootball is imported lazily in the factories, so importing this module needs only
the core dependencies, and a missing gfootball raises :class:`FootballMissingError`
naming the ``football`` extra and ``make football``. gfootball's logs go to a
temporary directory and no dumps or videos are written.
"""

from __future__ import annotations

import tempfile
import time
import warnings
from collections.abc import Callable
from typing import Any

import gymnasium
import numpy as np
from pettingzoo import ParallelEnv

from rsp_rllib.constants import INFO_WON_KEY
from rsp_rllib.envs.env_config import merged_env_config

__all__ = [
    "FOOTBALL_DEFAULTS",
    "FOOTBALL_EXTRA",
    "FOOTBALL_MAKE_TARGET",
    "GRF_SCENARIOS",
    "FootballMissingError",
    "GRFParallelEnv",
    "football_factory",
    "import_gfootball",
    "simulator_steps_per_second",
]

#: Scenario name -> number of controlled left players (= agents), as in pymarl2.
GRF_SCENARIOS: dict[str, int] = {
    "academy_3_vs_1_with_keeper": 3,
    "academy_counterattack_hard": 4,
    "academy_pass_and_shoot_with_keeper": 2,
    "academy_counterattack_easy": 4,
}

#: Accepted ``env_config`` keys of the grf tasks and their defaults.
FOOTBALL_DEFAULTS: dict[str, Any] = {
    # Steps per episode before truncation (pymarl2's GRF time_limit).
    "time_limit": 150,
    # Add gfootball's dense checkpoint reward to the scoring reward.
    "checkpoint_reward": False,
}

#: The pip extra and the make target that install gfootball.
FOOTBALL_EXTRA = "football"
FOOTBALL_MAKE_TARGET = "make football"

#: gfootball's observation representation used by every task.
REPRESENTATION = "simple115v2"
#: Features per agent of ``simple115v2``.
OBS_DIM = 115
#: Size of gfootball's default action set.
N_ACTIONS = 19
#: Bound of the engine seeds drawn per episode (gfootball draws from [0, 2e9]).
_MAX_ENGINE_SEED = 2_000_000_000


class FootballMissingError(ImportError):
    """Raised when a grf task is built but ``gfootball`` is not installed."""


def import_gfootball(task: str = "The grf tasks") -> Any:
    """Imports ``gfootball.env`` (and with it the old ``gym``).

    Args:
        task: What needs it (for the error message).

    Returns:
        The ``gfootball.env`` module.

    Raises:
        FootballMissingError: If gfootball (or gym) cannot be imported; the message
            names the ``football`` extra and the make target that builds it.
    """
    try:
        import gfootball.env as football_env
    except ImportError as err:
        raise FootballMissingError(
            f"{task} requires the {FOOTBALL_EXTRA!r} extra, but gfootball cannot be "
            f"imported ({err}). Build and install it with `{FOOTBALL_MAKE_TARGET}` "
            "(installs the Debian build packages, builds the gfootball 2.10.2 wheel "
            "once into a cache outside the repo, then installs "
            f"'.[{FOOTBALL_EXTRA}]'); see docs/install.md."
        ) from err
    return football_env


def _check_scenario(scenario: str) -> int:
    """Returns the agent count of ``scenario``; ValueError for an unknown one."""
    if scenario not in GRF_SCENARIOS:
        raise ValueError(
            f"Unknown GRF scenario {scenario!r}; expected one of "
            f"{sorted(GRF_SCENARIOS)}."
        )
    return GRF_SCENARIOS[scenario]


def _create_raw_env(
    scenario: str, n_agents: int, checkpoint_reward: bool, logdir: str
) -> Any:
    """Creates gfootball's gym env (no dumps, no rendering, logs in ``logdir``).

    Returns:
        The gym env: obs float32 ``[n_agents, 115]``, actions
        ``MultiDiscrete([19] * n_agents)``, per-agent rewards ``[n_agents]``.
    """
    football_env = import_gfootball(f"grf/{scenario}")
    with warnings.catch_warnings():
        # gym 0.25's notices about its old step API, which gfootball uses.
        warnings.simplefilter("ignore", DeprecationWarning)
        return football_env.create_environment(
            env_name=scenario,
            representation=REPRESENTATION,
            rewards="scoring,checkpoints" if checkpoint_reward else "scoring",
            number_of_left_players_agent_controls=n_agents,
            logdir=logdir,
            write_goal_dumps=False,
            write_full_episode_dumps=False,
            write_video=False,
            render=False,
            dump_frequency=0,
        )


class GRFParallelEnv(ParallelEnv):
    """A gfootball academy scenario as a PettingZoo ``ParallelEnv``.

    Attributes:
        scenario: gfootball scenario name (a key of :data:`GRF_SCENARIOS`).
        time_limit: Steps before an episode is truncated.
        checkpoint_reward: Whether the dense checkpoint reward is added.
        possible_agents: ``["player_0", ..., "player_{n-1}"]``.
        observation_spaces: ``{agent: Box(float32, [115])}``.
        action_spaces: ``{agent: Discrete(19)}``.
        state_space: ``Box(float32, [n * 115])``.
    """

    metadata = {"name": "grf_v0", "render_modes": [], "is_parallelizable": True}

    def __init__(
        self,
        scenario: str,
        time_limit: int = FOOTBALL_DEFAULTS["time_limit"],
        checkpoint_reward: bool = FOOTBALL_DEFAULTS["checkpoint_reward"],
    ) -> None:
        """Creates the gfootball env.

        Args:
            scenario: A key of :data:`GRF_SCENARIOS`.
            time_limit: Positive number of steps before truncation.
            checkpoint_reward: Add gfootball's checkpoint reward.

        Raises:
            ValueError: For an unknown scenario or a non-positive ``time_limit``.
            TypeError: If ``checkpoint_reward`` is not a bool.
            FootballMissingError: If gfootball is not installed.
        """
        n = _check_scenario(scenario)
        if isinstance(time_limit, bool) or not isinstance(time_limit, int | np.integer):
            raise ValueError(
                f"time_limit must be a positive int, got {time_limit!r} of type "
                f"{type(time_limit).__name__}."
            )
        if time_limit <= 0:
            raise ValueError(f"time_limit must be a positive int, got {time_limit}.")
        if not isinstance(checkpoint_reward, bool | np.bool_):
            raise TypeError(
                f"checkpoint_reward must be a bool, got {checkpoint_reward!r}."
            )
        self.scenario = scenario
        self.time_limit = int(time_limit)
        self.checkpoint_reward = bool(checkpoint_reward)
        # gfootball's logdir (no dumps are written); removed by close().
        self._logdir = tempfile.TemporaryDirectory(prefix="rsp_rllib_grf_")
        self._env = _create_raw_env(
            scenario, n, self.checkpoint_reward, self._logdir.name
        )
        # gfootball's Config: the keys set here are read when a scenario is built
        # (scenario_builder), i.e. at every reset.
        self._config = self._env.unwrapped._config

        self.possible_agents: list[str] = [f"player_{i}" for i in range(n)]
        self.agents: list[str] = []
        obs_space = gymnasium.spaces.Box(-np.inf, np.inf, (OBS_DIM,), np.float32)
        act_space = gymnasium.spaces.Discrete(N_ACTIONS)
        self.observation_spaces = dict.fromkeys(self.possible_agents, obs_space)
        self.action_spaces = dict.fromkeys(self.possible_agents, act_space)
        self.state_space = gymnasium.spaces.Box(
            -np.inf, np.inf, (n * OBS_DIM,), np.float32
        )
        self._rng = np.random.default_rng()
        self._obs = np.zeros((n, OBS_DIM), np.float32)
        self._t = 0
        self._won = False
        self._done = True

    def observation_space(self, agent: str) -> gymnasium.spaces.Box:
        """Float32 ``[115]`` simple115v2 observation of ``agent``."""
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> gymnasium.spaces.Discrete:
        """``Discrete(19)``: gfootball's default action set."""
        return self.action_spaces[agent]

    def state(self) -> np.ndarray:
        """The global state: the agents' observations concatenated, ``[n * 115]``."""
        return self._obs.reshape(-1).copy()

    def _obs_dict(self) -> dict[str, np.ndarray]:
        """``{agent: float32 [115]}`` row views of the last observation."""
        return {a: self._obs[i] for i, a in enumerate(self.possible_agents)}

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        """Starts an episode.

        Args:
            seed: Seeds the stream of engine seeds (``None`` continues it).
            options: Unused (accepted for the PettingZoo API).

        Returns:
            ``({agent: float32 [115]}, {agent: {INFO_WON_KEY: False}})``.
        """
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        engine_seed = int(self._rng.integers(0, _MAX_ENGINE_SEED))
        self._config.update(
            {
                "game_engine_random_seed": engine_seed,
                "reverse_team_processing": bool(engine_seed % 2),
            }
        )
        self._obs = np.asarray(self._env.reset(), dtype=np.float32).reshape(
            len(self.possible_agents), OBS_DIM
        )
        self.agents = list(self.possible_agents)
        self._t = 0
        self._won = False
        self._done = False
        return self._obs_dict(), {a: {INFO_WON_KEY: False} for a in self.agents}

    def step(
        self, actions: dict[str, Any]
    ) -> tuple[
        dict[str, np.ndarray],
        dict[str, float],
        dict[str, bool],
        dict[str, bool],
        dict[str, dict[str, Any]],
    ]:
        """Steps gfootball with every agent's action.

        Args:
            actions: ``{agent: int in [0, 19)}`` for every live agent.

        Returns:
            ``(obs, rewards, terminations, truncations, infos)``; every agent gets
            the team reward; infos carry ``INFO_WON_KEY`` and ``"score_reward"``.
            After the last step ``agents`` is empty.

        Raises:
            RuntimeError: If called when no episode is running (reset first).
            ValueError: If ``actions`` does not hold exactly the live agents or an
                action is outside ``[0, 19)``.
        """
        if self._done:
            raise RuntimeError(
                f"step() called on grf/{self.scenario} with no running episode; "
                "call reset() first."
            )
        if set(actions) != set(self.agents):
            raise ValueError(
                f"grf/{self.scenario} needs one action for each of {self.agents}, "
                f"got actions for {sorted(actions, key=str)}."
            )
        joint = []
        for a in self.possible_agents:
            act = actions[a]
            if not (0 <= int(act) < N_ACTIONS) or int(act) != act:
                raise ValueError(
                    f"Action {act!r} of {a!r} is not an integer in [0, {N_ACTIONS})."
                )
            joint.append(int(act))
        obs, rew, done, info = self._env.step(joint)
        self._t += 1
        self._obs = np.asarray(obs, dtype=np.float32).reshape(self._obs.shape)
        score = float(info.get("score_reward", 0.0))
        team = float(np.mean(rew))
        if score > 0:
            self._won = True
        # gfootball ends an episode on a goal, out of play or possession change
        # (terminated), or at the scenario's game_duration (a time limit). A goal
        # on the last frame still terminates.
        engine_timeout = (
            bool(done)
            and score == 0
            and int(self._env.unwrapped.observation()[0]["steps_left"]) <= 0
        )
        terminated = bool(done) and not engine_timeout
        truncated = not terminated and (engine_timeout or self._t >= self.time_limit)
        agents = self.possible_agents
        rewards = dict.fromkeys(agents, team)
        terms = dict.fromkeys(agents, terminated)
        truncs = dict.fromkeys(agents, truncated)
        infos = {a: {INFO_WON_KEY: self._won, "score_reward": score} for a in agents}
        if terminated or truncated:
            self._done = True
            self.agents = []
        return self._obs_dict(), rewards, terms, truncs, infos

    def close(self) -> None:
        """Closes gfootball (its engine goes back to gfootball's pool)."""
        env = getattr(self, "_env", None)
        if env is not None:
            env.close()
            self._env = None
            self._logdir.cleanup()


def football_factory(scenario: str) -> Callable[[dict[str, Any]], ParallelEnv]:
    """Returns the registry factory of ``grf/<scenario>``.

    Args:
        scenario: A key of :data:`GRF_SCENARIOS`.

    Returns:
        ``env_config -> GRFParallelEnv(scenario, **env_config)``; ``env_config``
        keys are those of :data:`FOOTBALL_DEFAULTS`.
    """
    _check_scenario(scenario)

    def make(env_config: dict[str, Any]) -> ParallelEnv:
        merged = merged_env_config(f"grf/{scenario}", env_config, FOOTBALL_DEFAULTS)
        return GRFParallelEnv(scenario, **merged)

    make.__name__ = make.__qualname__ = f"grf_{scenario}"
    make.__doc__ = f"Builds ``GRFParallelEnv({scenario!r}, **env_config)``."
    return make


def simulator_steps_per_second(scenario: str, seconds: float, seed: int = 0) -> float:
    """Raw gfootball speed: joint env steps/s under uniform random actions.

    Calls gfootball's own gym env directly (no PettingZoo or RLlib wrapper), with
    the same settings as the tasks (simple115v2, scoring reward, one agent per
    controlled player), resetting at episode ends. Construction and the first
    reset are not timed.

    Args:
        scenario: A key of :data:`GRF_SCENARIOS`.
        seconds: Positive wall time to run for.
        seed: Seeds the random actions and the engine.

    Returns:
        Joint env steps per second.

    Raises:
        ValueError: For an unknown scenario or non-positive ``seconds``.
        FootballMissingError: If gfootball is not installed.
    """
    n = _check_scenario(scenario)
    if not seconds > 0:
        raise ValueError(f"seconds must be positive, got {seconds!r}.")
    rng = np.random.default_rng(seed)
    with tempfile.TemporaryDirectory(prefix="rsp_rllib_grf_") as logdir:
        env = _create_raw_env(scenario, n, False, logdir)
        try:
            env.unwrapped._config.update({"game_engine_random_seed": int(seed)})
            env.reset()
            steps = 0
            start = time.perf_counter()
            while (elapsed := time.perf_counter() - start) < seconds:
                _, _, done, _ = env.step(rng.integers(0, N_ACTIONS, n).tolist())
                steps += 1
                if done:
                    env.reset()
        finally:
            env.close()
    return steps / elapsed
