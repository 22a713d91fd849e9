"""ArrayEnvRunner: RLlib's MultiAgentEnvRunner sampling an array-stepped vector env.

RLlib's loop builds per-agent dicts, runs the env-to-module and module-to-env
connector pipelines and appends to every agent's episode at every env step (more
Python per SMAX step than the JAX simulator itself takes; ``results/performance.md``,
"Figures the code's comments cite"). This
runner steps an :class:`~rsp_rllib.envs.vector.ArrayVectorEnv` (N envs as numpy
arrays: SMAX in one JAX call, any other task through
:class:`~rsp_rllib.envs.sequential.SequentialArrayEnv`), runs one batched module forward
pass over all ``N * n`` agent rows per step, samples actions from the module's own
action-distribution class exactly as RLlib's ``GetActions`` connector does, writes
each env's data into preallocated arrays, and builds the ``MultiAgentEpisode``
chunks once per ``sample()`` call from them. The learner gets the same episodes as
from RLlib's runner: observations ``{ACTION_MASK_KEY, OBS_KEY[, STATE_KEY]}``,
actions, rewards, infos (``INFO_ALIVE_KEY`` / ``INFO_WON_KEY`` for SMAX, the envs'
own infos otherwise), and the extra model outputs ``action_dist_inputs``,
``action_logp``, ``weights_seq_no`` (and ``state_out`` for a recurrent module);
ongoing episodes are cut at the end of each call with a one-step lookback, as
RLlib's runner cuts them.

Differences from the parent (documented, tested):

* the env-to-module / module-to-env pipelines are not run while sampling: the
  module input is built directly (observation dict, agent index
  ``rsp_agent_index``, and the recurrent state); a config with a user connector in
  either pipeline is refused with a clear error;
* only ``on_episode_end`` callbacks are made (with ``prev_episode_chunks``), once
  per finished episode;
* ``sample(num_episodes=k)`` starts exactly k episodes (an env idles once k have
  started) and returns them all; RLlib's runner steps every env until k have
  finished and returns those, which favours short episodes;
* every agent acts at every step (the envs raise otherwise); all agents map to one
  module.

As from RLlib's runner, a finished episode is marked terminated for every agent even
when it ended at a time limit (and then also truncated): RLlib 2.60's
``MultiAgentEpisode`` does this whenever all agents are done at the same step, so
PPO's value targets do not bootstrap at time limits (MAPPO's own code does the same
unless ``use_proper_time_limits``).

Everything else (module, weights, state and checkpoints, metrics, episode return
and length statistics) is RLlib's. ``MAPPOConfig`` uses this runner for every task
(``config.array_env = False``: RLlib's loop).
"""

from __future__ import annotations

import logging
import uuid
from typing import Any

import numpy as np
import torch
from ray.rllib.callbacks.utils import make_callback
from ray.rllib.core.columns import Columns
from ray.rllib.env.env_runner import NUM_ENV_STEP_FAILURES_LIFETIME
from ray.rllib.env.multi_agent_env_runner import MultiAgentEnvRunner
from ray.rllib.env.multi_agent_episode import MultiAgentEpisode
from ray.rllib.env.single_agent_episode import SingleAgentEpisode
from ray.rllib.env.utils.infinite_lookback_buffer import InfiniteLookbackBuffer
from ray.rllib.utils.annotations import override
from ray.rllib.utils.metrics import (
    NUM_AGENT_STEPS_SAMPLED,
    NUM_AGENT_STEPS_SAMPLED_LIFETIME,
    NUM_ENV_STEPS_SAMPLED,
    NUM_ENV_STEPS_SAMPLED_LIFETIME,
    NUM_EPISODES,
    NUM_EPISODES_LIFETIME,
    NUM_MODULE_STEPS_SAMPLED,
    NUM_MODULE_STEPS_SAMPLED_LIFETIME,
    WEIGHTS_SEQ_NO,
)

from rsp_rllib import constants as C
from rsp_rllib.algorithms.rllib_private import (
    rewards_box_space,
    user_connector_factories,
)
from rsp_rllib.env_runners.batched_metrics import BatchedMetricsEnvRunner
from rsp_rllib.envs.array_envs import make_array_env
from rsp_rllib.envs.vector import (
    ArrayObs,
    ArrayStep,
    ArrayVectorEnv,
    alive_won_infos,
)
from rsp_rllib.nn.action_selection import random_available

__all__ = [
    "ArrayEnvRunner",
    "log_sampled_counts",
    "make_runner_array_env",
    "restart_envs_or_raise",
    "step_or_restart",
    "to_device",
]

logger = logging.getLogger(__name__)
_ALL = "__all__"


class _Episode:
    """One env's ongoing episode as growing arrays (``t`` steps so far)."""

    def __init__(self, env: ArrayVectorEnv, state_widths: dict[str, int]) -> None:
        self.n = len(env.agent_ids)
        self.L, self.K, self.S = env.obs_dim, env.n_actions, env.state_dim
        self.state_widths = state_widths
        self._alloc(128)
        self.start(None, None)

    def _alloc(self, cap: int) -> None:
        n, L, K, S = self.n, self.L, self.K, self.S
        self.cap = cap
        self.obs = np.zeros((cap + 1, n, L), np.float32)
        self.avail = np.ones((cap + 1, n, K), np.float32)
        self.state = None if S is None else np.zeros((cap + 1, S), np.float32)
        self.alive = np.ones((cap + 1, n), bool)
        self.won = np.zeros(cap + 1, bool)
        self.actions = np.zeros((cap, n), np.int64)
        self.rewards = np.zeros((cap, n), np.float64)
        self.logp = np.zeros((cap, n), np.float32)
        self.dist = np.zeros((cap, n, K), np.float32)
        self.seq_no = np.zeros(cap, np.int64)
        self.h = {
            k: np.zeros((cap, n, w), np.float32) for k, w in self.state_widths.items()
        }

    def grow(self) -> None:
        old = {k: getattr(self, k) for k in ("obs", "avail", "state", "alive", "won")}
        old_steps = {
            k: getattr(self, k)
            for k in ("actions", "rewards", "logp", "dist", "seq_no")
        }
        old_h = self.h
        t = self.t
        self._alloc(self.cap * 2)
        for k, v in old.items():
            if v is not None:
                getattr(self, k)[: t + 1] = v[: t + 1]
        for k, v in old_steps.items():
            getattr(self, k)[:t] = v[:t]
        for k, v in old_h.items():
            self.h[k][:t] = v[:t]

    def start(
        self, o: ArrayObs | None, row: int | None, infos: dict | None = None
    ) -> None:
        """Begins a new episode at the observation ``o[row]``."""
        self.t = 0
        self.t0 = 0
        self.id_ = uuid.uuid4().hex
        self.infos: list[dict] | None = None if infos is None else [infos]
        if o is not None:
            self.write_obs(0, o, row, False)

    def write_obs(self, t: int, o: ArrayObs, row: int, won: bool) -> None:
        self.obs[t] = o.obs[row]
        self.avail[t] = o.avail[row]
        if self.state is not None:
            self.state[t] = o.state[row]
        self.alive[t] = o.alive[row]
        self.won[t] = won


class ArrayEnvRunner(BatchedMetricsEnvRunner):
    """Samples an array-stepped vector env in bulk (see the module docstring).

    With ``config.array_env = False`` it is :class:`BatchedMetricsEnvRunner`
    (RLlib's loop over RLlib's vector env).
    """

    @override(MultiAgentEnvRunner)
    def __init__(self, config: Any, **kwargs: Any) -> None:
        self._use_arrays = bool(getattr(config, "array_env", True))
        if self._use_arrays:
            _check_config(config)
        super().__init__(config=config, **kwargs)
        self._episodes: list[_Episode] | None = None
        self._explore_mode: bool | None = None
        self._setup_layout()

    # -- env ------------------------------------------------------------------------
    @override(MultiAgentEnvRunner)
    def make_env(self) -> None:
        if not self._use_arrays:
            super().make_env()
            return
        make_runner_array_env(self)
        self._episodes = None

    def _setup_layout(self) -> None:
        env = self.env
        if env is None or not self._use_arrays:
            return
        self._agent_ids = list(env.agent_ids)
        n, num = len(self._agent_ids), env.num_envs
        self._agent_index = torch.arange(n).repeat(num)
        self._module_id = C.SHARED_MODULE_ID
        module = None if self.module is None else self.module[self._module_id]
        self._recurrent = bool(module is not None and module.is_stateful())
        init = module.get_initial_state() if self._recurrent else {}
        self._init_state = {k: v.reshape(-1).float() for k, v in init.items()}
        self._state_widths = {k: int(v.numel()) for k, v in self._init_state.items()}
        self._cur: ArrayObs | None = None
        self._h: dict[str, torch.Tensor] = {}

    # -- episodes -------------------------------------------------------------------
    def _reset_all(self, explore: bool) -> None:
        env = self.env
        seed = self._seed if self._needs_initial_reset else None
        self._needs_initial_reset = False
        o = env.reset_arrays(seed)
        infos = env.reset_infos()
        self._episodes = [
            _Episode(env, self._state_widths) for _ in range(env.num_envs)
        ]
        for i, ep in enumerate(self._episodes):
            ep.start(o, i, None if infos is None else infos[i])
        self._cur = o
        rows = env.num_envs * len(self._agent_ids)
        self._h = {k: v.repeat(rows, 1) for k, v in self._init_state.items()}
        self._explore_mode = explore

    def _infos_of(self, ep: _Episode, s: int) -> dict:
        if ep.infos is not None:
            return ep.infos[s]
        won = bool(ep.won[s]) if self.env.reports_won else None
        return alive_won_infos(self._agent_ids, ep.alive[s], won)

    def _chunk(self, ep: _Episode, t1: int, terminated: bool, truncated: bool):
        """The episode's data from ``ep.t0`` to ``t1`` as a MultiAgentEpisode.

        Numpy episodes (RLlib's default ``episodes_to_numpy``) are assembled from
        the arrays directly (``_numpy_chunk``); otherwise, and for a chunk without
        a step, RLlib's constructor builds them from per-step dicts, as its runner
        does (``_dict_chunk``). Both give the same episodes (test)."""
        if self.config.episodes_to_numpy and t1 > ep.t0:
            return self._numpy_chunk(ep, t1, terminated, truncated)
        return self._dict_chunk(ep, t1, terminated, truncated)

    def _episode_header(
        self, ep: _Episode, terminated: bool, truncated: bool
    ) -> dict[str, Any]:
        """MultiAgentEpisode's arguments other than the data, for the chunk of
        ``ep`` from ``ep.t0`` (a lookback step when it continues a chunk)."""
        ids = self._agent_ids
        done = {**dict.fromkeys(ids, True), _ALL: True}
        return dict(
            id_=ep.id_,
            observation_space=self.env.single_observation_space,
            action_space=self.env.single_action_space,
            terminateds=dict(done) if terminated else False,
            truncateds=dict(done) if truncated else False,
            env_t_started=ep.t0,
            agent_t_started=dict.fromkeys(ids, ep.t0),
            len_lookback_buffer=1 if ep.t0 > 0 else 0,
            agent_module_ids=dict.fromkeys(ids, self._module_id),
            agent_to_module_mapping_fn=self.config.policy_mapping_fn,
        )

    def _numpy_chunk(
        self, ep: _Episode, t1: int, terminated: bool, truncated: bool
    ) -> MultiAgentEpisode:
        """``_dict_chunk(...).to_numpy()`` without the per-step dicts: each agent's
        buffers are copies of its slices of the episode's arrays (the dtypes
        RLlib's ``to_numpy`` gives them), every agent acting at every step."""
        ids = self._agent_ids
        t0 = ep.t0
        lb = 1 if t0 > 0 else 0
        obs_rows, act_rows = slice(t0 - lb, t1 + 1), slice(t0 - lb, t1)
        episode = MultiAgentEpisode(**self._episode_header(ep, terminated, truncated))
        # What RLlib's constructor sets from the per-step data it is given.
        episode.env_t = t1
        agent_t = list(range(t0 - lb, t1 + 1))
        infos = [self._infos_of(ep, s) for s in range(t0 - lb, t1 + 1)]
        seq_no = ep.seq_no[act_rows]
        for j, aid in enumerate(ids):
            obs = {
                C.ACTION_MASK_KEY: ep.avail[obs_rows, j].copy(),
                C.OBS_KEY: ep.obs[obs_rows, j].copy(),
            }
            if ep.state is not None:
                obs[C.STATE_KEY] = ep.state[obs_rows].copy()
            extra = {
                Columns.ACTION_DIST_INPUTS: ep.dist[act_rows, j].copy(),
                Columns.ACTION_LOGP: ep.logp[act_rows, j].copy(),
                WEIGHTS_SEQ_NO: seq_no.copy(),
            }
            if ep.h:
                extra[Columns.STATE_OUT] = {
                    k: v[act_rows, j].copy() for k, v in ep.h.items()
                }
            episode.agent_episodes[aid] = SingleAgentEpisode(
                agent_id=aid,
                module_id=self._module_id,
                multi_agent_episode_id=ep.id_,
                observations=InfiniteLookbackBuffer(obs, lookback=lb),
                observation_space=episode.observation_space.get(aid),
                infos=InfiniteLookbackBuffer(
                    [step.get(aid, {}) for step in infos], lookback=lb
                ),
                actions=InfiniteLookbackBuffer(
                    ep.actions[act_rows, j].copy(), lookback=lb
                ),
                action_space=episode.action_space.get(aid),
                rewards=InfiniteLookbackBuffer(
                    ep.rewards[act_rows, j].copy(),
                    lookback=lb,
                    space=rewards_box_space(),
                ),
                extra_model_outputs={
                    k: InfiniteLookbackBuffer(v, lookback=lb) for k, v in extra.items()
                },
                terminated=terminated,
                truncated=truncated,
                t_started=t0,
                len_lookback_buffer=lb,
            )
            episode.env_t_to_agent_t[aid] = InfiniteLookbackBuffer(
                list(agent_t), lookback=lb
            )
        return episode

    def _dict_chunk(self, ep: _Episode, t1: int, terminated: bool, truncated: bool):
        """The chunk built by RLlib's MultiAgentEpisode from per-step dicts."""
        ids = self._agent_ids
        t0 = ep.t0
        lb = 1 if t0 > 0 else 0
        s0 = t0 - lb
        has_state = ep.state is not None
        observations, infos = [], []
        for s in range(s0, t1 + 1):
            st = ep.state[s] if has_state else None
            step = {}
            for j, aid in enumerate(ids):
                d = {C.ACTION_MASK_KEY: ep.avail[s, j], C.OBS_KEY: ep.obs[s, j]}
                if has_state:
                    d[C.STATE_KEY] = st
                step[aid] = d
            observations.append(step)
            infos.append(self._infos_of(ep, s))
        actions, rewards, extras = [], [], []
        for s in range(s0, t1):
            actions.append(dict(zip(ids, ep.actions[s].tolist(), strict=True)))
            rewards.append(dict(zip(ids, ep.rewards[s].tolist(), strict=True)))
            seq = int(ep.seq_no[s])
            extra = {}
            for j, aid in enumerate(ids):
                e = {
                    Columns.ACTION_DIST_INPUTS: ep.dist[s, j],
                    Columns.ACTION_LOGP: ep.logp[s, j],
                    WEIGHTS_SEQ_NO: seq,
                }
                if ep.h:
                    e[Columns.STATE_OUT] = {k: v[s, j] for k, v in ep.h.items()}
                extra[aid] = e
            extras.append(extra)
        episode = MultiAgentEpisode(
            observations=observations,
            infos=infos,
            actions=actions,
            rewards=rewards,
            extra_model_outputs=extras,
            **self._episode_header(ep, terminated, truncated),
        )
        return episode.to_numpy() if self.config.episodes_to_numpy else episode

    def _finish(self, i: int, ep: _Episode, truncated: bool) -> MultiAgentEpisode:
        # RLlib's runner builds episodes step by step, and its MultiAgentEpisode
        # marks every agent terminated once all agents are done at the same step,
        # truncation included (so PPO does not bootstrap at a time limit). The same
        # episodes here: terminated, and truncated when the env says so.
        episode = self._chunk(ep, ep.t, True, truncated)
        make_callback(
            "on_episode_end",
            callbacks_objects=self._callbacks,
            callbacks_functions=self.config.callbacks_on_episode_end,
            kwargs=dict(
                episode=episode,
                prev_episode_chunks=self._ongoing_episodes_for_metrics.get(
                    episode.id_, []
                ),
                env_runner=self,
                metrics_logger=self.metrics,
                env=self.env,
                rl_module=self.module,
                env_index=i,
            ),
        )
        self._done_episodes_for_metrics.append(episode)
        return episode

    # -- acting ---------------------------------------------------------------------
    def _act(self, explore: bool, random_actions: bool, env_ts: int):
        """Actions ``[N, n]`` and their (logp ``[N, n]``, dist inputs ``[N, n, K]``,
        state_out per key ``[N, n, H]``) for the current observations."""
        o = self._cur
        num, n = o.obs.shape[:2]
        avail = torch.from_numpy(o.avail).view(num * n, -1)
        K = avail.shape[-1]
        if random_actions or self.module is None:
            actions = random_available(avail)
            logits = torch.where(avail > 0, 0.0, torch.finfo(torch.float32).min)
            logp = torch.log_softmax(logits, -1).gather(-1, actions[:, None])[:, 0]
            return (
                actions.numpy().reshape(num, n),
                logp.numpy().reshape(num, n),
                logits.numpy().reshape(num, n, K),
                {},
            )
        module = self.module[self._module_id]
        obs = {
            C.ACTION_MASK_KEY: avail,
            C.OBS_KEY: torch.from_numpy(o.obs).view(num * n, -1),
        }
        if o.state is not None:
            obs[C.STATE_KEY] = torch.from_numpy(o.state).repeat_interleave(n, 0)
        batch = {Columns.OBS: obs, C.AGENT_INDEX: self._agent_index}
        if self._recurrent:
            # A time rank of 1, as RLlib's AddTimeDimToBatchAndZeroPad adds it.
            batch = {
                Columns.OBS: {k: v[:, None] for k, v in obs.items()},
                C.AGENT_INDEX: self._agent_index[:, None],
                Columns.STATE_IN: self._h,
            }
        device = self._device
        if device is not None and torch.device(device).type != "cpu":
            batch = to_device(batch, device)
        if module.training:
            module.eval()
        with torch.no_grad():
            if explore:
                steps = self._global_env_steps(env_ts)
                out = module._forward_exploration(batch, t=steps)
                dist_cls = module.get_exploration_action_dist_cls()
            else:
                out = module._forward_inference(batch)
                dist_cls = module.get_inference_action_dist_cls()
            logits = out[Columns.ACTION_DIST_INPUTS]
            if self._recurrent:
                logits = logits[:, 0]
            if Columns.ACTIONS in out:
                actions = out[Columns.ACTIONS].reshape(num * n)
                logp = out.get(Columns.ACTION_LOGP)
            else:
                dist = dist_cls.from_logits(logits)
                if not explore:
                    dist = dist.to_deterministic()
                actions = dist.sample()
                logp = dist.logp(actions)
        state_out = {}
        if self._recurrent:
            self._h = {k: v.detach().cpu() for k, v in out[Columns.STATE_OUT].items()}
            state_out = {k: v.numpy().reshape(num, n, -1) for k, v in self._h.items()}
        logp_np = (
            np.zeros((num, n), np.float32)
            if logp is None
            else logp.detach().cpu().numpy().reshape(num, n)
        )
        return (
            actions.detach().cpu().numpy().reshape(num, n),
            logp_np,
            logits.detach().cpu().numpy().reshape(num, n, -1),
            state_out,
        )

    def _global_env_steps(self, in_call: int) -> int:
        runners = self.config.num_env_runners or 1
        return (self.num_env_steps_sampled_lifetime // runners + in_call) * runners

    # -- the loop -------------------------------------------------------------------
    @override(MultiAgentEnvRunner)
    def _sample(
        self,
        *,
        num_timesteps: int | None = None,
        num_episodes: int | None = None,
        explore: bool,
        random_actions: bool = False,
        force_reset: bool = False,
    ) -> list[MultiAgentEpisode]:
        if not self._use_arrays:
            return super()._sample(
                num_timesteps=num_timesteps,
                num_episodes=num_episodes,
                explore=explore,
                random_actions=random_actions,
                force_reset=force_reset,
            )
        by_episodes = num_episodes is not None
        if (
            by_episodes
            or force_reset
            or self._episodes is None
            or self._needs_initial_reset
            or self._explore_mode != explore
        ):
            self._reset_all(explore)
        env = self.env
        num, n = env.num_envs, len(self._agent_ids)
        active = np.ones(num, bool)
        started = num
        if by_episodes:
            active[num_episodes:] = False
            started = int(active.sum())
        done_episodes: list[MultiAgentEpisode] = []
        env_ts = 0
        seq_no = self._weights_seq_no
        while (
            (len(done_episodes) < num_episodes)
            if by_episodes
            else (env_ts < num_timesteps)
        ):
            actions, logp, dist, state_out = self._act(explore, random_actions, env_ts)
            res, restarted = step_or_restart(
                self, actions, active, explore, num_episodes, len(done_episodes)
            )
            if res is None:
                started = restarted
                continue
            done = res.done
            reset_rows = np.cumsum(done) - 1
            for i in np.flatnonzero(active):
                ep = self._episodes[i]
                t = ep.t
                if t >= ep.cap:
                    ep.grow()
                ep.actions[t] = actions[i]
                ep.logp[t] = logp[i]
                ep.dist[t] = dist[i]
                ep.seq_no[t] = seq_no
                for k, v in state_out.items():
                    ep.h[k][t] = v[i]
                ep.rewards[t] = res.reward[i]
                ep.t = t + 1
                won = bool(res.won[i]) if res.won is not None else False
                ep.write_obs(t + 1, res.obs, i, won)
                if ep.infos is not None or res.infos is not None:
                    if ep.infos is None:
                        ep.infos = [self._infos_of(ep, s) for s in range(t + 1)]
                    ep.infos.append(
                        res.infos[i]
                        if res.infos is not None
                        else self._infos_of(ep, t + 1)
                    )
                env_ts += 1
                if done[i]:
                    done_episodes.append(self._finish(i, ep, bool(res.truncated[i])))
                    row = int(reset_rows[i])
                    reset_info = (
                        None if res.reset_infos is None else res.reset_infos[row]
                    )
                    ep.start(res.reset, row, reset_info)
                    if by_episodes and started >= num_episodes:
                        active[i] = False
                    else:
                        started += 1
            self._cur = res.next_obs()
            if self._recurrent:
                self._reset_state_rows(done, n)
        chunks: list[MultiAgentEpisode] = []
        if by_episodes:
            self._episodes = None  # Every env restarts on the next call.
        else:
            for ep in self._episodes:
                if ep.t > ep.t0:
                    chunk = self._chunk(ep, ep.t, False, False)
                    self._ongoing_episodes_for_metrics[ep.id_].append(chunk)
                    chunks.append(chunk)
                    ep.t0 = ep.t
        log_sampled_counts(
            self.metrics, env_ts, len(done_episodes), self._agent_ids, self._module_id
        )
        return done_episodes + chunks

    def _reset_state_rows(self, done: np.ndarray, n: int) -> None:
        if not done.any():
            return
        rows = np.repeat(done, n)
        idx = torch.from_numpy(np.flatnonzero(rows))
        for k, v in self._h.items():
            v[idx] = self._init_state[k]

    def _on_env_step_failure(self, err: Exception, explore: bool) -> None:
        restart_envs_or_raise(self, err, explore)


def step_or_restart(
    runner: Any,
    actions: np.ndarray,
    active: np.ndarray,
    explore: bool,
    num_episodes: int | None,
    n_done: int,
) -> tuple[ArrayStep | None, int]:
    """One array step of the runner's active envs.

    On an env failure the runner restarts its envs (or raises:
    ``runner._on_env_step_failure``) and ``active`` is set again in place: every env,
    or in episode mode the envs still needed for ``num_episodes`` (``n_done``
    finished). Returns ``(the step, 0)``, or ``(None, episodes started)`` after a
    restart.
    """
    try:
        return runner.env.step_arrays(actions, None if active.all() else active), 0
    except Exception as err:  # noqa: BLE001 - any env error
        runner._on_env_step_failure(err, explore)
        active[:] = True
        if num_episodes is None:
            return None, len(active)
        active[num_episodes - n_done :] = False
        return None, n_done + int(active.sum())


def restart_envs_or_raise(runner: Any, err: Exception, explore: bool) -> None:
    """RLlib's ``restart_failed_sub_environments`` for a runner with its own loop:
    count the failure, then re-create the envs and drop the episodes in progress
    (``make_env``, ``_setup_layout``, ``_reset_all``), or raise when the option is
    off."""
    runner.metrics.log_value(NUM_ENV_STEP_FAILURES_LIFETIME, 1, reduce="lifetime_sum")
    name = type(runner).__name__
    if not runner.config.restart_failed_sub_environments:
        raise RuntimeError(
            f"{name}: an env step failed and restart_failed_sub_environments is off "
            "(set config.fault_tolerance(restart_failed_sub_environments=True) to "
            f"re-create the envs and go on): {err!r}"
        ) from err
    logger.exception(
        "%s: env step failed; re-creating the envs and dropping the episodes in "
        "progress: %r",
        name,
        err,
    )
    runner.make_env()
    runner._setup_layout()
    runner._reset_all(explore)


def make_runner_array_env(runner: Any) -> None:
    """Replaces ``runner.env`` with the :func:`make_array_env` of its config (the
    old one closed) and calls ``on_environment_created``, as RLlib's ``make_env``
    does for its vector env."""
    if runner.env is not None:
        try:
            runner.env.close()
        except Exception as err:  # noqa: BLE001 - closing is best effort
            logger.warning("closing the previous env failed: %r", err)
        runner.env = None
    config = runner.config
    wrapper_config = dict(config.env_config or {})
    runner.env = make_array_env(
        wrapper_config,
        config.num_envs_per_env_runner,
        workers=getattr(config, "env_workers", None),
        num_env_runners=config.num_env_runners or 0,
    )
    runner.num_envs = runner.env.num_envs
    runner._needs_initial_reset = True
    make_callback(
        "on_environment_created",
        callbacks_objects=runner._callbacks,
        callbacks_functions=config.callbacks_on_environment_created,
        kwargs=dict(
            env_runner=runner,
            metrics_logger=runner.metrics,
            env=runner.env,
            env_context=wrapper_config,
        ),
    )


def log_sampled_counts(
    metrics: Any, env_ts: int, episodes: int, agent_ids: list[Any], module_id: str
) -> None:
    """Logs one sample call's env / agent / module step and episode counts (each
    agent acts at every env step), as RLlib's runner logs them step by step."""
    log = metrics.log_value
    log(NUM_ENV_STEPS_SAMPLED, env_ts, reduce="sum")
    log(
        NUM_ENV_STEPS_SAMPLED_LIFETIME,
        env_ts,
        reduce="lifetime_sum",
        with_throughput=True,
    )
    if episodes:
        log(NUM_EPISODES, episodes, reduce="sum")
        log(NUM_EPISODES_LIFETIME, episodes, reduce="lifetime_sum")
    for aid in agent_ids:
        log((NUM_AGENT_STEPS_SAMPLED, str(aid)), env_ts, reduce="sum")
        log((NUM_AGENT_STEPS_SAMPLED_LIFETIME, str(aid)), env_ts, reduce="lifetime_sum")
    n_rows = env_ts * len(agent_ids)
    log((NUM_MODULE_STEPS_SAMPLED, module_id), n_rows, reduce="sum")
    log((NUM_MODULE_STEPS_SAMPLED_LIFETIME, module_id), n_rows, reduce="lifetime_sum")


def _check_config(config: Any) -> None:
    from rsp_rllib.envs.wrappers import RSPMultiAgentEnv

    if config.env is not RSPMultiAgentEnv:
        raise ValueError(
            "ArrayEnvRunner samples the tasks of rsp_rllib (config.task(name)); got "
            f"config.env={config.env!r}. Use RLlib's MultiAgentEnvRunner (or "
            "rsp_rllib.env_runners.BatchedMetricsEnvRunner) for other envs."
        )
    # MARLConfigMixin wraps the user's env-to-module factory (if any) in its own.
    factories = user_connector_factories(config)
    user_e2m, user_m2e = factories["env_to_module"], factories["module_to_env"]
    if user_e2m is not None or user_m2e is not None:
        raise ValueError(
            "ArrayEnvRunner builds the module input and samples the actions itself, "
            "so it cannot run env-to-module / module-to-env connectors; this config "
            f"has env_to_module_connector={user_e2m!r}, module_to_env_connector="
            f"{user_m2e!r}. Set config.array_env = False (RLlib's sampling loop) to "
            "run them."
        )
    if set(config.policies) != {C.SHARED_MODULE_ID}:
        raise ValueError(
            "ArrayEnvRunner maps every agent to the one module "
            f"{C.SHARED_MODULE_ID!r}; got policies {sorted(config.policies)}"
        )


def to_device(batch: Any, device: Any) -> Any:
    """A nested dict of tensors moved to ``device``."""
    if isinstance(batch, dict):
        return {k: to_device(v, device) for k, v in batch.items()}
    return batch.to(device)
