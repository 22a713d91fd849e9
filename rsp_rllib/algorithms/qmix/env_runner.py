"""QMIXEnvRunner: RLlib's MultiAgentEnvRunner with a lean joint-episode sampling loop.

Why a custom loop: QMIX needs whole episodes with all agents aligned per timestep
and a GRU state per (env, agent). RLlib's generic loop runs the connector pipelines,
per-agent episode bookkeeping and per-step metrics for every env step (Python that
costs more than QMIX's own step; ``results/performance.md``); this loop instead
stacks all envs' and agents' observations into one ``[num_envs * n_agents, ...]``
batch per step, runs one batched GRU step, and writes each env's data into
preallocated numpy arrays. A finished episode is returned as a
:class:`~rsp_rllib.algorithms.qmix.replay.JointEpisode` and, once, as an RLlib
``MultiAgentEpisode`` for the callbacks (``on_episode_end``) and RLlib's own episode
metrics. Everything else (env creation, module, weights, state, checkpointing,
``get_metrics``) is the parent's.

Sampling semantics:

* ``sample(num_episodes=k)`` (the training default, ``batch_mode=
  "complete_episodes"``: k = ``num_envs_per_env_runner``): all envs reset; each env
  plays episodes until k have been started, then idles; returns exactly k whole
  episodes (no partial episode is discarded, none is biased towards short ones).
* ``sample(num_timesteps=m)``: steps all envs until m env steps were taken and
  returns the episodes that finished; ongoing episodes continue in the next call.
* Differences from the parent: env-to-module / module-to-env connector pipelines
  are not run while sampling (the module input is built directly: raw obs, action
  mask, agent index, GRU state); only ``on_episode_end`` callbacks are made
  (``on_episode_start`` / ``on_episode_step`` are not); every agent must act at
  every timestep (ValueError otherwise).
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np
import torch
from ray.rllib.callbacks.utils import make_callback
from ray.rllib.core.columns import Columns
from ray.rllib.env.multi_agent_env_runner import MultiAgentEnvRunner
from ray.rllib.env.multi_agent_episode import MultiAgentEpisode
from ray.rllib.utils.annotations import override
from ray.rllib.utils.metrics import (
    NUM_ENV_STEPS_SAMPLED_LIFETIME,
)

from rsp_rllib import constants as C
from rsp_rllib.algorithms.qmix.replay import JointEpisode
from rsp_rllib.env_runners.array_runner import (
    log_sampled_counts,
    make_runner_array_env,
    restart_envs_or_raise,
    step_or_restart,
    to_device,
)
from rsp_rllib.envs.array_envs import has_own_array_env
from rsp_rllib.envs.vector import ArrayObs, ArrayVectorEnv, alive_won_infos
from rsp_rllib.metrics import alive_from_infos
from rsp_rllib.nn.action_selection import random_available

_ALL = "__all__"
logger = logging.getLogger(__name__)


class _Rollout:
    """Growing per-env arrays of the ongoing episode (t = steps taken so far)."""

    def __init__(self, n: int, obs_dim: int, n_actions: int, state_dim: int | None):
        self.n, self.obs_dim, self.n_actions, self.state_dim = (
            n,
            obs_dim,
            n_actions,
            state_dim,
        )
        self._alloc(64)
        self.t = 0
        self.infos: list[Any] = []

    def _alloc(self, cap: int) -> None:
        n = self.n
        self.cap = cap
        self.obs = np.zeros((cap + 1, n, self.obs_dim), np.float32)
        self.avail = np.ones((cap + 1, n, self.n_actions), np.float32)
        self.state = (
            None
            if self.state_dim is None
            else np.zeros((cap + 1, self.state_dim), np.float32)
        )
        self.actions = np.zeros((cap, n), np.int64)
        self.rewards = np.zeros((cap, n), np.float32)

    def grow(self) -> None:
        old = (self.obs, self.avail, self.state, self.actions, self.rewards)
        self._alloc(self.cap * 2)
        t = self.t
        self.obs[: t + 1] = old[0][: t + 1]
        self.avail[: t + 1] = old[1][: t + 1]
        if self.state is not None:
            self.state[: t + 1] = old[2][: t + 1]
        self.actions[:t] = old[3][:t]
        self.rewards[:t] = old[4][:t]

    def joint_episode(self, terminated: bool, agent_ids: list[Any]) -> JointEpisode:
        t = self.t
        alive = np.stack(
            [
                alive_from_infos(
                    [step.get(aid, {}) for step in self.infos], C.INFO_ALIVE_KEY
                )
                for aid in agent_ids
            ],
            axis=1,
        )
        return JointEpisode(
            obs=self.obs[: t + 1].copy(),
            avail_actions=self.avail[: t + 1].copy(),
            state=None if self.state is None else self.state[: t + 1].copy(),
            actions=self.actions[:t].copy(),
            rewards=self.rewards[:t].copy(),
            terminated=terminated,
            truncated=not terminated,
            infos=self.infos,
            alive=None if alive.all() else alive,
        )


class QMIXEnvRunner(MultiAgentEnvRunner):
    """Vectorized sampler of whole joint episodes (see the module docstring).

    Returns lists of :class:`~rsp_rllib.algorithms.qmix.replay.JointEpisode` (which
    implement ``len``, ``env_steps()`` and ``agent_steps()`` like RLlib episodes).
    """

    @override(MultiAgentEnvRunner)
    def __init__(self, config: Any, **kwargs: Any) -> None:
        super().__init__(config=config, **kwargs)
        self._rollouts: list[_Rollout] | None = None
        self._rollout_explore: bool | None = None
        self._steps_since_sync = 0
        self._setup_layout()

    @override(MultiAgentEnvRunner)
    def make_env(self) -> None:
        """SMAX tasks and ``mpe/simple_spread_jax``: one JAX vector env (all envs in
        one JAX call per step); GRF tasks: the envs in worker processes
        (:class:`~rsp_rllib.envs.football_pool.FootballPoolEnv`); other tasks:
        RLlib's vector env."""
        if not _array_task(self.config):
            super().make_env()
            return
        make_runner_array_env(self)

    def _setup_layout(self) -> None:
        self._envs = [] if self.env is None else list(self.env.envs)
        self._array = isinstance(self.env, ArrayVectorEnv)
        if not self._envs:
            return
        first = self._envs[0].unwrapped
        ids = getattr(self.config, "agent_ids", None) or list(first.possible_agents)
        self._agent_ids = list(ids)
        n = len(self._agent_ids)
        space = first.get_observation_space(self._agent_ids[0])
        self._dict_obs = hasattr(space, "spaces")
        raw = space[C.OBS_KEY] if self._dict_obs else space
        self._obs_dim = int(np.prod(raw.shape))
        self._n_actions = int(first.get_action_space(self._agent_ids[0]).n)
        self._has_state = self._dict_obs and C.STATE_KEY in space.spaces
        self._state_dim = (
            int(np.prod(space[C.STATE_KEY].shape)) if self._has_state else None
        )
        self._has_mask = self._dict_obs and C.ACTION_MASK_KEY in space.spaces
        num = len(self._envs)
        self._cur_obs = np.zeros((num, n, self._obs_dim), np.float32)
        self._cur_avail = np.ones((num, n, self._n_actions), np.float32)
        self._agent_index = torch.arange(n).repeat(num)
        #: Each env-agent's previous action (-1 at an episode's first step): the
        #: agent network's last-action input (QMIXConfig obs_last_action).
        self._last_actions = np.full((num, n), -1, np.int64)
        self._module_id = C.SHARED_MODULE_ID

    # -- state ----------------------------------------------------------------------
    @override(MultiAgentEnvRunner)
    def set_state(self, state: dict[str, Any]) -> None:
        super().set_state(state)
        if NUM_ENV_STEPS_SAMPLED_LIFETIME in state:
            self._steps_since_sync = 0

    def _global_env_steps(self, in_call: int = 0) -> int:
        """Env steps of all runners so far (for epsilon), as RLlib's runner counts.

        The lifetime count synced by the algorithm after each iteration, plus this
        runner's steps since then times the number of runners.
        """
        mine = self._steps_since_sync + in_call
        return int(self.num_env_steps_sampled_lifetime) + mine * max(
            1, self.config.num_env_runners or 0
        )

    # -- episodes -------------------------------------------------------------------
    def _write_obs(self, i: int, obs: dict[Any, Any], where: int) -> None:
        """Writes env i's observations into its rollout (at ``where``) and the batch."""
        if len(obs) != len(self._agent_ids):
            missing = [a for a in self._agent_ids if a not in obs]
            raise ValueError(
                "QMIX needs every agent to observe and act at every timestep until "
                f"the episode ends; agents {missing} got no observation at step "
                f"{where} (got {sorted(obs, key=str)})"
            )
        ro = self._rollouts[i]
        if self._dict_obs:
            for j, aid in enumerate(self._agent_ids):
                d = obs[aid]
                ro.obs[where, j] = d[C.OBS_KEY]
                if self._has_mask:
                    ro.avail[where, j] = d[C.ACTION_MASK_KEY]
            if self._has_state:
                ro.state[where] = obs[self._agent_ids[0]][C.STATE_KEY]
        else:
            for j, aid in enumerate(self._agent_ids):
                ro.obs[where, j] = np.asarray(obs[aid]).reshape(-1)
        self._cur_obs[i] = ro.obs[where]
        self._cur_avail[i] = ro.avail[where]

    def _write_array_obs(self, i: int, o: ArrayObs, row: int, where: int) -> None:
        """Writes row ``row`` of array observations into env i's rollout."""
        ro = self._rollouts[i]
        ro.obs[where] = o.obs[row]
        ro.avail[where] = o.avail[row]
        if ro.state is not None:
            ro.state[where] = o.state[row]
        self._cur_obs[i] = ro.obs[where]
        self._cur_avail[i] = ro.avail[where]

    def _array_infos(self, o: ArrayObs, row: int, won: bool) -> dict:
        won_flag = won if self.env.reports_won else None
        return alive_won_infos(self._agent_ids, o.alive[row], won_flag)

    def _start_array_episode(self, i: int, o: ArrayObs, row: int, infos: Any) -> None:
        ro = self._rollouts[i]
        ro.t = 0
        ro.infos = [infos if infos is not None else self._array_infos(o, row, False)]
        self._write_array_obs(i, o, row, 0)
        self._last_actions[i] = -1
        n = len(self._agent_ids)
        for h in self._h.values():
            h[i * n : (i + 1) * n] = 0.0

    def _reset_env(self, i: int, seed: int | None) -> None:
        obs, infos = self._envs[i].reset(seed=seed)
        ro = self._rollouts[i]
        ro.t = 0
        ro.infos = [infos]
        self._write_obs(i, obs, 0)
        self._last_actions[i] = -1
        n = len(self._agent_ids)
        for h in self._h.values():
            h[i * n : (i + 1) * n] = 0.0

    def _reset_all(self, explore: bool) -> None:
        n = len(self._agent_ids)
        num = len(self._envs)
        self._rollouts = [
            _Rollout(n, self._obs_dim, self._n_actions, self._state_dim)
            for _ in range(num)
        ]
        module = self.module[self._module_id] if self.module is not None else None
        if module is not None:
            init = module.get_initial_state()
            self._h = {
                k: v.reshape(1, -1).repeat(num * n, 1).to(torch.float32)
                for k, v in init.items()
            }
        else:
            self._h = {}
        seed = self._seed if self._needs_initial_reset else None
        if self._array:
            o = self.env.reset_arrays(seed)
            infos = self.env.reset_infos()
            for i in range(num):
                self._start_array_episode(i, o, i, None if infos is None else infos[i])
        else:
            for i in range(num):
                self._reset_env(i, None if seed is None else seed + i)
        self._needs_initial_reset = False
        self._rollout_explore = explore

    def _to_rllib_episode(self, ro: _Rollout, terminated: bool) -> MultiAgentEpisode:
        """The finished episode as an RLlib MultiAgentEpisode (callbacks, metrics)."""
        ids = self._agent_ids
        t = ro.t
        if self._dict_obs:
            observations = []
            for s in range(t + 1):
                st = ro.state[s] if self._has_state else None
                step = {}
                for j, aid in enumerate(ids):
                    d = {C.OBS_KEY: ro.obs[s, j]}
                    if self._has_mask:
                        d[C.ACTION_MASK_KEY] = ro.avail[s, j]
                    if st is not None:
                        d[C.STATE_KEY] = st
                    step[aid] = d
                observations.append(step)
        else:
            observations = [
                {aid: ro.obs[s, j] for j, aid in enumerate(ids)} for s in range(t + 1)
            ]
        actions = ro.actions[:t].tolist()
        rewards = ro.rewards[:t].tolist()
        env = self._envs[0].unwrapped
        flags = dict.fromkeys(ids, True)
        return MultiAgentEpisode(
            observations=observations,
            actions=[dict(zip(ids, a, strict=True)) for a in actions],
            rewards=[dict(zip(ids, r, strict=True)) for r in rewards],
            infos=ro.infos,
            terminateds={**flags, _ALL: True} if terminated else False,
            truncateds=False if terminated else {**flags, _ALL: True},
            observation_space=env.observation_space,
            action_space=env.action_space,
            len_lookback_buffer=0,
            agent_to_module_mapping_fn=self.config.policy_mapping_fn,
        )

    def _finish(self, i: int, terminated: bool) -> JointEpisode:
        ro = self._rollouts[i]
        joint = ro.joint_episode(terminated, self._agent_ids)
        ma_episode = self._to_rllib_episode(ro, terminated)
        self._done_episodes_for_metrics.append(ma_episode)
        make_callback(
            "on_episode_end",
            callbacks_objects=self._callbacks,
            callbacks_functions=self.config.callbacks_on_episode_end,
            kwargs=dict(
                episode=ma_episode,
                prev_episode_chunks=[],
                env_runner=self,
                metrics_logger=self.metrics,
                env=self.env.unwrapped,
                rl_module=self.module,
                env_index=i,
            ),
        )
        return joint

    # -- acting ---------------------------------------------------------------------
    def _actions(self, explore: bool, random_actions: bool, env_ts: int) -> np.ndarray:
        num, n = self._cur_obs.shape[:2]
        avail = torch.from_numpy(self._cur_avail).view(num * n, -1)
        if random_actions or self.module is None:
            actions = random_available(avail).numpy().reshape(num, n)
            self._last_actions[:] = actions
            return actions
        module = self.module[self._module_id]
        obs = {C.OBS_KEY: torch.from_numpy(self._cur_obs).view(num * n, -1)}
        if self._has_mask:
            obs[C.ACTION_MASK_KEY] = avail
        if not self._dict_obs:
            obs = obs[C.OBS_KEY]
        batch = {
            Columns.OBS: obs,
            C.AGENT_INDEX: self._agent_index,
            C.LAST_ACTION: torch.from_numpy(self._last_actions.reshape(-1).copy()),
            Columns.STATE_IN: self._h,
        }
        device = self._device
        if device is not None and torch.device(device).type != "cpu":
            batch = to_device(batch, device)
        # TorchRLModule.forward_exploration / forward_inference only wrap these in
        # eval mode, walking every submodule twice per call; this runner's module
        # never trains, so it is put in eval mode once.
        if module.training:
            module.eval()
        with torch.no_grad():
            if explore:
                out = module._forward_exploration(
                    batch, t=self._global_env_steps(env_ts)
                )
            else:
                out = module._forward_inference(batch)
        self._h = {k: v.detach().cpu() for k, v in out[Columns.STATE_OUT].items()}
        actions = out[Columns.ACTIONS].cpu().numpy().reshape(num, n)
        self._last_actions[:] = actions
        return actions

    # -- the loop ---------------------------------------------------------------------
    @override(MultiAgentEnvRunner)
    def _sample(
        self,
        *,
        num_timesteps: int | None = None,
        num_episodes: int | None = None,
        explore: bool,
        random_actions: bool = False,
        force_reset: bool = False,
    ) -> list[JointEpisode]:
        if not self._envs:
            raise ValueError(f"{type(self).__name__} has no env to sample from")
        by_episodes = num_episodes is not None
        if (
            by_episodes
            or force_reset
            or self._rollouts is None
            or self._rollout_explore != explore
        ):
            self._reset_all(explore)
        num = len(self._envs)
        active = np.ones(num, bool)
        started = 0
        if by_episodes:
            active[num_episodes:] = False
            started = int(active.sum())
        done_episodes: list[JointEpisode] = []
        loop = self._array_loop if self._array else self._env_loop
        env_ts = loop(
            explore,
            random_actions,
            num_episodes,
            num_timesteps,
            active,
            started,
            done_episodes,
        )
        if by_episodes:
            self._rollouts = None  # All envs finished; reset on the next call.
        self._steps_since_sync += env_ts
        self._log_sample_metrics(env_ts, len(done_episodes))
        return done_episodes

    def _env_loop(
        self,
        explore: bool,
        random_actions: bool,
        num_episodes: int | None,
        num_timesteps: int | None,
        active: np.ndarray,
        started: int,
        done_episodes: list[JointEpisode],
    ) -> int:
        """``_sample``'s loop over RLlib's vector env: each active env stepped with
        its own dict call. Returns the env steps taken."""
        by_episodes = num_episodes is not None
        ids = self._agent_ids
        env_ts = 0
        while (
            (len(done_episodes) < num_episodes)
            if by_episodes
            else (env_ts < num_timesteps)
        ):
            actions = self._actions(explore, random_actions, env_ts)
            for i in np.flatnonzero(active):
                ro = self._rollouts[i]
                if ro.t >= ro.cap:
                    ro.grow()
                a = actions[i]
                try:
                    obs, rew, term, trunc, infos = self._envs[i].step(
                        dict(zip(ids, a.tolist(), strict=True))
                    )
                except Exception as err:  # noqa: BLE001 - any env error
                    self._on_env_step_failure(err, explore)
                    # Every episode in progress is gone; those already finished
                    # are kept. Start over on fresh envs.
                    active[:] = True
                    if by_episodes:
                        missing = num_episodes - len(done_episodes)
                        active[missing:] = False
                        started = len(done_episodes) + int(active.sum())
                    break
                t = ro.t
                ro.actions[t] = a
                ro.rewards[t] = [rew.get(aid, 0.0) for aid in ids]
                ro.t = t + 1
                ro.infos.append(infos)
                env_ts += 1
                terminated = bool(term.get(_ALL, False))
                if terminated or trunc.get(_ALL, False):
                    self._write_obs(i, obs, t + 1)
                    done_episodes.append(self._finish(i, terminated))
                    if by_episodes and started >= num_episodes:
                        active[i] = False
                    else:
                        started += 1
                        self._reset_env(i, None)
                else:
                    self._write_obs(i, obs, t + 1)
        return env_ts

    def _array_loop(
        self,
        explore: bool,
        random_actions: bool,
        num_episodes: int | None,
        num_timesteps: int | None,
        active: np.ndarray,
        started: int,
        done_episodes: list[JointEpisode],
    ) -> int:
        """``_sample``'s loop over an :class:`ArrayVectorEnv`: one array step of all
        (active) envs per iteration. Returns the env steps taken."""
        by_episodes = num_episodes is not None
        env_ts = 0
        while (
            (len(done_episodes) < num_episodes)
            if by_episodes
            else (env_ts < num_timesteps)
        ):
            actions = self._actions(explore, random_actions, env_ts)
            res, restarted = step_or_restart(
                self, actions, active, explore, num_episodes, len(done_episodes)
            )
            if res is None:
                started = restarted
                continue
            done = res.done
            reset_rows = np.cumsum(done) - 1
            for i in np.flatnonzero(active):
                ro = self._rollouts[i]
                if ro.t >= ro.cap:
                    ro.grow()
                t = ro.t
                ro.actions[t] = actions[i]
                ro.rewards[t] = res.reward[i]
                ro.t = t + 1
                won = bool(res.won[i]) if res.won is not None else False
                ro.infos.append(
                    res.infos[i]
                    if res.infos is not None
                    else self._array_infos(res.obs, i, won)
                )
                self._write_array_obs(i, res.obs, i, t + 1)
                env_ts += 1
                if done[i]:
                    done_episodes.append(self._finish(i, bool(res.terminated[i])))
                    if by_episodes and started >= num_episodes:
                        active[i] = False
                    else:
                        started += 1
                        row = int(reset_rows[i])
                        self._start_array_episode(
                            i,
                            res.reset,
                            row,
                            None if res.reset_infos is None else res.reset_infos[row],
                        )
        return env_ts

    def _on_env_step_failure(self, err: Exception, explore: bool) -> None:
        """RLlib's ``restart_failed_sub_environments`` (see
        :func:`~rsp_rllib.env_runners.array_runner.restart_envs_or_raise`)."""
        restart_envs_or_raise(self, err, explore)

    def _log_sample_metrics(self, env_ts: int, episodes: int) -> None:
        log_sampled_counts(
            self.metrics, env_ts, episodes, self._agent_ids, self._module_id
        )


def _array_task(config: Any) -> bool:
    """Whether QMIX samples the config's task as one array env (SMAX, GRF,
    ``mpe/simple_spread_jax``)."""
    from rsp_rllib.envs.wrappers import RSPMultiAgentEnv

    if config.env is not RSPMultiAgentEnv or not getattr(config, "array_env", True):
        return False
    return has_own_array_env(str((config.env_config or {}).get("env", "")))
