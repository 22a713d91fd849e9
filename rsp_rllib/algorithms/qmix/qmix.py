"""QMIXConfig / QMIX: pymarl2's fine-tuned QMIX on RLlib's new API stack, RSP a switch.

QMIX (Rashid et al., 2018) learns one shared GRU Q-network for all agents and a
monotonic mixer Q_tot = f(Q_1..Q_n; s) on the global state, trained end to end on
the team reward with TD(lambda) targets from target networks. This implementation
follows pymarl2's fine-tuned QMIX (Hu et al., 2021); ``.rsp(...)`` swaps the agent
network for RSP's revised shared Q-network and adds beta * L_pre to the loss.

Pieces (data flows one way):

* ``QMIXEnvRunner``: vectorized envs, one batched GRU step per env step,
  epsilon-greedy over available actions; returns whole ``JointEpisode``\\ s.
* ``EpisodeReplayBuffer``: the last ``replay_capacity`` episodes; padded batches.
* ``QMIXTorchLearner``: double-Q TD(lambda) loss through the mixer, one Adam over
  agent network + mixer, global-norm clipping, target sync every
  ``target_update_interval`` episodes.
* Modules: the agent network (``"shared"``, ``SharedRecurrentQModule`` or
  ``RSPRecurrentQModule``) and a learner-only ``"mixer"`` (``MixerModule``).
"""

from __future__ import annotations

import time
from typing import Any

import gymnasium as gym
import numpy as np
import ray
import torch
from ray.rllib.algorithms.algorithm import Algorithm
from ray.rllib.algorithms.algorithm_config import AlgorithmConfig, NotProvided
from ray.rllib.core import COMPONENT_LEARNER, COMPONENT_RL_MODULE
from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
from ray.rllib.core.rl_module.rl_module import RLModuleSpec
from ray.rllib.execution.rollout_ops import synchronous_parallel_sample
from ray.rllib.utils.annotations import override
from ray.rllib.utils.metrics import (
    ENV_RUNNER_RESULTS,
    ENV_RUNNER_SAMPLING_TIMER,
    LEARNER_RESULTS,
    LEARNER_UPDATE_TIMER,
    NUM_ENV_STEPS_SAMPLED_LIFETIME,
    NUM_EPISODES_LIFETIME,
    REPLAY_BUFFER_ADD_DATA_TIMER,
    REPLAY_BUFFER_SAMPLE_TIMER,
    SYNCH_WORKER_WEIGHTS_TIMER,
    TIMERS,
    WEIGHTS_SEQ_NO,
)

from rsp_rllib import constants as C
from rsp_rllib.algorithms.allocator import tune_malloc, tune_process
from rsp_rllib.algorithms.checks import (
    check_bool,
    check_int,
    check_positive,
    check_positive_or_schedule,
    check_range,
)
from rsp_rllib.algorithms.marl_config import MARLConfigMixin
from rsp_rllib.algorithms.qmix import replay as R
from rsp_rllib.algorithms.qmix.env_runner import QMIXEnvRunner
from rsp_rllib.algorithms.qmix.qmix_learner import build_train_batch
from rsp_rllib.algorithms.qmix.replay import (
    TEAM_REWARDS,
    EpisodeReplayBuffer,
    JointEpisode,
)
from rsp_rllib.algorithms.running_stats import RunningMeanStd
from rsp_rllib.algorithms.torch_threads import (
    check_learner_threads,
    default_learner_threads,
    torch_threads,
)
from rsp_rllib.callbacks import RSPMetricsCallback
from rsp_rllib.nn.mixers import Mixer, QMixer
from rsp_rllib.nn.recurrent import AGENT_TRUNKS
from rsp_rllib.rl_modules.q_networks import (
    MixerModule,
    RSPRecurrentQModule,
    SharedRecurrentQModule,
)

#: Tag of the sample requests in flight (``QMIXConfig.training(sample_ahead=True)``).
_SAMPLE_TAG = "qmix_sample"


def _tune_learner_process(threads: int) -> None:
    """Runs in a remote learner's process: its torch threads and allocator."""
    torch.set_num_threads(threads)
    tune_malloc()


def _sample_with_metrics(runner: Any, state: Any = None) -> tuple[list[Any], Any]:
    """Runs on a remote env runner: the latest weights (when given), then one sample
    and the metrics that go with it."""
    if state is not None:
        runner.set_state(state)
    return runner.sample(), runner.get_metrics()


#: Agent-network modes: the plain shared network or RSP's revised shared one.
SHARING_MODES = ("shared", "rsp")
#: Seconds to wait when no env runner returned samples (see training_step).
NO_SAMPLE_BACKOFF_S = 0.5


class QMIXConfig(MARLConfigMixin, AlgorithmConfig):
    """Config of QMIX / VDN / QMIX-RSP. Defaults: pymarl2's fine-tuned QMIX.

    Defaults (the one place they are set): GRU agent network, hidden 64, with the
    agent-ID one-hot; ``QMixer`` (embed 32, hypernet hidden 64, abs weights,
    state-dependent biases); double Q; TD(lambda) with lambda 0.6, gamma 0.99;
    Adam lr 1e-3; gradient clip 10 (global norm over agent network + mixer);
    epsilon 1.0 -> 0.05 linearly over 100k env steps; replay of 5000 whole
    episodes; batches of 128 episodes; one update per 4 new episodes (see below);
    target networks copied every 200 episodes; 8 vectorized envs per env runner;
    team reward = mean over agents.

    [decision] ``episodes_per_update=4``: pymarl2 makes one update per runner call
    of 8 episodes (``batch_size_run=8``), tuned for SMAC. On 25-step MPE episodes
    that starves the learner: on mpe/simple_spread (seed 0, 100k env steps) it
    ended at a greedy return of -33 / -26 (lr 1e-3 / 5e-4; random play: -27) with
    Q-values drifting to -47 / -66, while one update per 4 episodes reached -19
    with stable Q. One 128-episode update per 4 episodes is also the learner work
    per env step of EPyMARL's default (a 32-episode update per episode).

    Example:
        >>> from rsp_rllib.algorithms.qmix import QMIXConfig, VDNMixer
        >>> config = (
        ...     QMIXConfig()
        ...     .task("builtin/distinct_roles")
        ...     .training(mixer=VDNMixer)  # VDN instead of the QMIX mixer
        ...     .rsp(beta=0.1)  # RSP's revised shared Q-network
        ... )
        >>> algo = config.build_algo()
    """

    def __init__(self, algo_class: type | None = None) -> None:
        super().__init__(algo_class=algo_class or QMIX)
        # RLlib settings with QMIX values.
        self.lr = 1e-3
        self.gamma = 0.99
        self.grad_clip = 10.0
        self.grad_clip_by = "global_norm"
        self.num_env_runners = 0
        self.num_envs_per_env_runner = 8
        self.batch_mode = "complete_episodes"
        self.min_sample_timesteps_per_iteration = 1000
        self.env_runner_cls = QMIXEnvRunner
        self.callbacks(RSPMetricsCallback)
        self._init_marl()
        # QMIX settings (``.training()``).
        self.td_lambda = 0.6
        self.double_q = True
        self.mixer: type = QMixer
        self.mixer_config: dict[str, Any] = {}
        self.rnn_hidden_dim = 64
        self.agent_trunk = "gru"
        self.epsilon_start = 1.0
        self.epsilon_finish = 0.05
        self.epsilon_anneal_steps = 100_000
        self.replay_capacity = 5000
        self.train_batch_episodes = 128
        self.episodes_per_update = 4
        self.target_update_interval = 200
        self.team_reward = "mean"
        self.reward_scale = 1.0
        self.standardize_rewards = False
        self.time_limit_terminal = False
        self.obs_last_action = True
        self.checkpoint_replay = True
        self.learner_threads = None
        self.sample_ahead = True
        # Agent-network settings (``.sharing()`` / ``.rsp()``).
        self.sharing_mode = "shared"
        self.agent_id_onehot = True

    def _needs_state(self) -> bool:
        mixer = self.mixer
        return not (
            isinstance(mixer, type)
            and issubclass(mixer, Mixer)
            and not mixer.requires_state
        )

    # -- builder methods --------------------------------------------------------
    @override(AlgorithmConfig)
    def training(
        self,
        *,
        td_lambda: float = NotProvided,
        double_q: bool = NotProvided,
        mixer: type = NotProvided,
        mixer_config: dict[str, Any] = NotProvided,
        rnn_hidden_dim: int = NotProvided,
        agent_trunk: str = NotProvided,
        epsilon_start: float = NotProvided,
        epsilon_finish: float = NotProvided,
        epsilon_anneal_steps: int = NotProvided,
        replay_capacity: int = NotProvided,
        train_batch_episodes: int = NotProvided,
        episodes_per_update: float = NotProvided,
        target_update_interval: int = NotProvided,
        team_reward: str = NotProvided,
        reward_scale: float = NotProvided,
        standardize_rewards: bool = NotProvided,
        time_limit_terminal: bool = NotProvided,
        obs_last_action: bool = NotProvided,
        checkpoint_replay: bool = NotProvided,
        learner_threads: int | None = NotProvided,
        sample_ahead: bool = NotProvided,
        **kwargs: Any,
    ) -> QMIXConfig:
        """QMIX's training settings (plus RLlib's: ``lr``, ``gamma``, ``grad_clip``).

        Args:
            td_lambda: Lambda of the TD(lambda) targets, in [0, 1].
            double_q: Select the target action with the online network.
            mixer: A ``rsp_rllib.nn.mixers.Mixer`` subclass: ``QMixer`` (QMIX) or
                ``VDNMixer`` (VDN), or your own (constructor
                ``(n_agents, state_dim, **mixer_config)``).
            mixer_config: Keyword arguments of the mixer, e.g.
                ``{"embed_dim": 32, "hypernet_hidden": 64}`` for ``QMixer``.
            rnn_hidden_dim: Width of the agent network's fc layer and GRU.
            agent_trunk: "gru" (pymarl's agent network, the default) or "mlp"
                (feed-forward, ``fc -> ReLU -> Linear -> ReLU -> fc``, EPyMARL's
                QMIX with ``use_rnn: False``): for tasks whose observation holds
                what the agent needs. Its update skips the GRU's sequential
                passes. RSP's shared network takes the same trunk.
            epsilon_start: Exploration rate at env step 0.
            epsilon_finish: Exploration rate after the anneal.
            epsilon_anneal_steps: Env steps of the linear anneal.
            replay_capacity: Whole episodes kept in the replay buffer.
            train_batch_episodes: Episodes per gradient update.
            episodes_per_update: New episodes sampled per gradient update (may be
                fractional: 0.5 = two updates per episode).
            target_update_interval: Episodes between target-network copies.
            team_reward: "mean" or "sum" over agents of their rewards.
            reward_scale: Factor on the team reward in the TD targets only (the
                reported returns stay the env's); pymarl's SMAC setting scales a
                battle's reward to at most 20 and JaxMARL's Q-learning baselines
                multiply SMAX's by ``REW_SCALE``. Default 1.0.
            standardize_rewards: Standardize the team rewards in the TD targets by
                a running mean and variance, updated with each train batch's
                valid steps before it is used (EPyMARL's QMIX default,
                ``standardise_rewards``; checkpointed). Default False; not with a
                ``reward_scale`` other than 1.
            time_limit_terminal: Treat an episode cut by the env's time limit
                (truncated) as terminal: no bootstrap from its last state. Default
                False (bootstrap, as pymarl / EPyMARL). For tasks whose observation
                and state carry no time, the bootstrapped values drift towards the
                infinite-horizon value; see results/qmix/mpe_diagnosis.md.
            obs_last_action: Feed the agent network its previous action (one-hot,
                zeros at an episode's first step) with the observation, as
                pymarl2's fine-tuned QMIX does (default True).
            checkpoint_replay: Save the replay buffer's contents in checkpoints
                (default True; False keeps checkpoints small, and a restored run
                refills the buffer before it trains again).
            learner_threads: Torch intra-op threads during gradient updates (the
                samplers keep 1); None: the usable CPUs not sampling meanwhile
                (``sample_ahead`` runners), at most 2. With a remote learner
                (``num_learners=1``) they are set in its process.
            sample_ahead: With remote env runners, start their next sample before
                the updates, so that sampling and learning overlap; each sample
                then comes from weights one iteration older ([decision] default
                True: QMIX learns off-policy from a replay of 5000 episodes).
                False: sample, then update, as pymarl does.
        """
        super().training(**kwargs)
        given = {
            "td_lambda": td_lambda,
            "double_q": double_q,
            "mixer": mixer,
            "mixer_config": mixer_config,
            "rnn_hidden_dim": rnn_hidden_dim,
            "agent_trunk": agent_trunk,
            "epsilon_start": epsilon_start,
            "epsilon_finish": epsilon_finish,
            "epsilon_anneal_steps": epsilon_anneal_steps,
            "replay_capacity": replay_capacity,
            "train_batch_episodes": train_batch_episodes,
            "episodes_per_update": episodes_per_update,
            "target_update_interval": target_update_interval,
            "team_reward": team_reward,
            "reward_scale": reward_scale,
            "standardize_rewards": standardize_rewards,
            "time_limit_terminal": time_limit_terminal,
            "obs_last_action": obs_last_action,
            "checkpoint_replay": checkpoint_replay,
            "learner_threads": learner_threads,
            "sample_ahead": sample_ahead,
        }
        for key, value in given.items():
            if value is not NotProvided:
                setattr(self, key, dict(value) if key == "mixer_config" else value)
        if mixer is not NotProvided:
            _check_mixer(mixer)
            if self.task_name is not None:
                self.env_config = self._wrapper_config()
        return self

    def sharing(
        self,
        mode: str = NotProvided,
        *,
        agent_id_onehot: bool = NotProvided,
        agent_ids: list[Any] = NotProvided,
    ) -> QMIXConfig:
        """The agent network.

        Args:
            mode: "shared" (one GRU Q-network) or "rsp" (prefer ``.rsp(...)``).
            agent_id_onehot: Feed the agent-ID one-hot to the shared network
                (pymarl2's default; False for the "no ID" baseline).
            agent_ids: Ordered agent ids; default: the env's ``possible_agents``.
        """
        self._set_sharing(mode, SHARING_MODES, agent_id_onehot, agent_ids)
        return self

    # -- validation -------------------------------------------------------------
    @override(AlgorithmConfig)
    def validate(self) -> None:
        # Before RLlib's checks: its schedule parser fails with a TypeError on a
        # malformed lr schedule.
        check_positive_or_schedule("lr", self.lr)
        super().validate()
        _check_mixer(self.mixer)
        if not isinstance(self.mixer_config, dict):
            raise ValueError(f"mixer_config must be a dict, got {self.mixer_config!r}")
        check_range("td_lambda", self.td_lambda, 0.0, 1.0)
        check_range("gamma", self.gamma, 0.0, 1.0)
        check_range("epsilon_start", self.epsilon_start, 0.0, 1.0)
        check_range("epsilon_finish", self.epsilon_finish, 0.0, 1.0)
        if self.epsilon_finish > self.epsilon_start:
            raise ValueError(
                f"epsilon schedule must not increase: epsilon_finish="
                f"{self.epsilon_finish} > epsilon_start={self.epsilon_start}"
            )
        for name in (
            "epsilon_anneal_steps",
            "replay_capacity",
            "train_batch_episodes",
            "target_update_interval",
            "rnn_hidden_dim",
        ):
            check_int(
                name, getattr(self, name), 0 if name == "epsilon_anneal_steps" else 1
            )
        if self.agent_trunk not in AGENT_TRUNKS:
            raise ValueError(
                f"agent_trunk must be one of {AGENT_TRUNKS}, got {self.agent_trunk!r}"
            )
        if self.train_batch_episodes > self.replay_capacity:
            raise ValueError(
                f"train_batch_episodes={self.train_batch_episodes} is larger than the "
                f"replay buffer's capacity replay_capacity={self.replay_capacity}"
            )
        check_positive("episodes_per_update", self.episodes_per_update)
        check_bool("obs_last_action", self.obs_last_action)
        check_bool("time_limit_terminal", self.time_limit_terminal)
        check_positive("reward_scale", self.reward_scale)
        check_bool("standardize_rewards", self.standardize_rewards)
        if self.standardize_rewards and self.reward_scale != 1.0:
            raise ValueError(
                f"standardize_rewards=True and reward_scale={self.reward_scale}: "
                "standardized rewards have no scale to set; use one of the two"
            )
        if self.team_reward not in TEAM_REWARDS:
            raise ValueError(
                f"team_reward must be one of {TEAM_REWARDS}, got {self.team_reward!r}"
            )
        check_bool("checkpoint_replay", self.checkpoint_replay)
        if self.sharing_mode not in SHARING_MODES:
            raise ValueError(
                f"QMIX sharing mode must be one of {SHARING_MODES}, got "
                f"{self.sharing_mode!r}"
            )
        if (self.sharing_mode == "rsp") != (self.rsp_options is not None):
            raise ValueError(
                f"sharing mode {self.sharing_mode!r} and RSP options "
                f"{self.rsp_options} disagree: use .rsp(...) / .rsp(enabled=False)"
            )
        check_learner_threads(self.learner_threads)
        check_bool("sample_ahead", self.sample_ahead)
        if self.num_learners > 1:
            raise ValueError(
                f"QMIX supports num_learners 0 or 1, got {self.num_learners} (the "
                "joint episode batch is not sharded across learners)"
            )
        if self.batch_mode != "complete_episodes":
            raise ValueError(
                "QMIX replays whole episodes: batch_mode must be 'complete_episodes', "
                f"got {self.batch_mode!r}"
            )
        self._validate_marl()

    # -- what the algorithm is built from --------------------------------------
    def module_class_and_config(self) -> tuple[type, dict[str, Any]]:
        """The agent-network RLModule class and its model_config."""
        model_config: dict[str, Any] = {
            "n_agents": len(self.get_agent_ids()),
            "hidden": int(self.rnn_hidden_dim),
            "agent_trunk": self.agent_trunk,
            "agent_id_onehot": self.agent_id_onehot,
            "obs_last_action": self.obs_last_action,
            "epsilon_start": float(self.epsilon_start),
            "epsilon_finish": float(self.epsilon_finish),
            "epsilon_anneal_steps": int(self.epsilon_anneal_steps),
        }
        if self.sharing_mode == "rsp":
            return RSPRecurrentQModule, {
                **model_config,
                **self.rsp_options.model_config(),
            }
        return SharedRecurrentQModule, model_config

    @override(AlgorithmConfig)
    def get_default_rl_module_spec(self) -> RLModuleSpec:
        module_class, model_config = self.module_class_and_config()
        return RLModuleSpec(module_class=module_class, model_config=model_config)

    @override(AlgorithmConfig)
    def get_multi_rl_module_spec(self, *, inference_only: bool = False, **kwargs):
        """The agent network plus, for learners, the learner-only mixer module."""
        spec: MultiRLModuleSpec = super().get_multi_rl_module_spec(
            inference_only=inference_only, **kwargs
        )
        if inference_only or C.MIXER_MODULE_ID in spec.rl_module_specs:
            return spec
        agent_spec = spec.rl_module_specs[C.SHARED_MODULE_ID]
        obs_space = agent_spec.observation_space
        if self.mixer.requires_state:
            if not (
                isinstance(obs_space, gym.spaces.Dict)
                and C.STATE_KEY in obs_space.spaces
            ):
                raise ValueError(
                    f"the {self.mixer.__name__} mixer needs the global state, but the "
                    f"agents' observation space has none: {obs_space}. Use a task "
                    "whose env implements state() (RSPMultiAgentEnv with_state=True) "
                    "or a mixer that reads no state (VDNMixer)"
                )
            state_space = obs_space[C.STATE_KEY]
        else:
            state_space = gym.spaces.Box(-np.inf, np.inf, (0,), np.float32)
        spec.add_modules(
            {
                C.MIXER_MODULE_ID: RLModuleSpec(
                    module_class=MixerModule,
                    observation_space=state_space,
                    action_space=agent_spec.action_space,
                    learner_only=True,
                    model_config={
                        "mixer_class": self.mixer,
                        "n_agents": len(self.get_agent_ids()),
                        "mixer_config": dict(self.mixer_config),
                    },
                )
            }
        )
        return spec

    @override(AlgorithmConfig)
    def get_default_learner_class(self) -> type:
        from rsp_rllib.algorithms.qmix.torch.qmix_torch_learner import QMIXTorchLearner

        return QMIXTorchLearner


class QMIX(Algorithm):
    """QMIX / VDN / QMIX-RSP: sample whole episodes, replay them, train, sync.

    One ``training_step``: each env runner plays one episode per env; the
    episodes go into the replay buffer; once it holds ``train_batch_episodes``
    episodes, one gradient update per ``episodes_per_update`` new episodes; then
    the agent network's weights go to the env runners.
    """

    @classmethod
    @override(Algorithm)
    def get_default_config(cls) -> QMIXConfig:
        return QMIXConfig()

    @override(Algorithm)
    def setup(self, config: Any) -> None:
        # Sampling: small per-step batches, where extra intra-op threads only add
        # overhead (measured); the updates get learner_threads (torch_threads). In
        # a process of ours only (tune_process).
        tune_process(config.tune_process)
        super().setup(config)
        config = self.config
        overlapping = config.num_env_runners if config.sample_ahead else 0
        self._learner_threads = config.learner_threads or default_learner_threads(
            busy=overlapping
        )
        if self.config.num_learners:  # A remote learner: set once in its process.
            n = self._learner_threads
            self.learner_group.foreach_learner(lambda _l: _tune_learner_process(n))
        self.replay = EpisodeReplayBuffer(
            self.config.replay_capacity,
            team_reward=self.config.team_reward,
            seed=self.config.seed,
        )
        self._agent_ids = self.config.get_agent_ids()
        self._updates_owed = 0.0
        #: Running reward statistics (``standardize_rewards``), else None.
        self._reward_stats = RunningMeanStd() if config.standardize_rewards else None
        # Remote env runners with a sample request in flight (sample_ahead).
        self._sampling: set[int] = set()

    @override(Algorithm)
    def training_step(self) -> None:
        config = self.config
        with self.metrics.log_time((TIMERS, ENV_RUNNER_SAMPLING_TIMER)):
            if config.num_env_runners and config.sample_ahead:
                episodes, runner_results = self._sample_ahead()
            else:
                episodes, runner_results = synchronous_parallel_sample(
                    worker_set=self.env_runner_group,
                    concat=True,
                    sample_timeout_s=config.sample_timeout_s,
                    _uses_new_env_runners=True,
                    _return_metrics=True,
                )
        self.metrics.aggregate(runner_results, key=ENV_RUNNER_RESULTS)
        if not episodes and config.num_env_runners:
            # No runner answered (failed, timed out, or being restarted): wait a
            # little instead of spinning on the CPUs that the restart needs.
            time.sleep(NO_SAMPLE_BACKOFF_S)
            return
        with self.metrics.log_time((TIMERS, REPLAY_BUFFER_ADD_DATA_TIMER)):
            finished = [e for e in episodes if isinstance(e, JointEpisode) or e.is_done]
            added = self.replay.add(finished, agent_ids=self._agent_ids)
        self.metrics.log_value(
            (C.REPLAY_RESULTS, C.REPLAY_NUM_EPISODES), len(self.replay), window=1
        )
        if len(self.replay) < config.train_batch_episodes:
            return
        self._updates_owed += added / config.episodes_per_update
        n_updates = int(self._updates_owed)
        self._updates_owed -= n_updates
        timesteps = {
            NUM_ENV_STEPS_SAMPLED_LIFETIME: self.metrics.peek(
                (ENV_RUNNER_RESULTS, NUM_ENV_STEPS_SAMPLED_LIFETIME), default=0
            ),
            NUM_EPISODES_LIFETIME: self.replay.num_added,
        }
        if n_updates:
            with torch_threads(self._learner_threads):
                for _ in range(n_updates):
                    self._update(timesteps)
            with self.metrics.log_time((TIMERS, SYNCH_WORKER_WEIGHTS_TIMER)):
                self.env_runner_group.sync_weights(
                    from_worker_or_learner_group=self.learner_group,
                    policies=[C.SHARED_MODULE_ID],
                    inference_only=True,
                )

    def _sample_ahead(self) -> tuple[list[Any], list[Any]]:
        """Collects the remote runners' samples and starts their next ones at once.

        The next samples then run while this process updates the networks; the
        weights synced after the updates reach each runner after its sample in
        flight (an actor runs its calls in order), so a sample comes from the
        weights of one iteration earlier than in synchronous sampling. Waits up
        to ``sample_timeout_s`` for every runner in flight: with one runner, or
        runners that all answer in time, the order of calls and data is the same
        in every run.
        """
        group = self.env_runner_group
        healthy = set(group.healthy_worker_ids())
        self._sampling &= healthy  # A failed runner's request is gone with it.
        self._start_samples(sorted(healthy - self._sampling))
        ready = group.fetch_ready_async_reqs(
            tags=_SAMPLE_TAG, timeout_seconds=self.config.sample_timeout_s
        )
        answered = [actor_id for actor_id, _ in ready]
        self._sampling -= set(answered)
        self._start_samples(sorted(set(answered) & set(group.healthy_worker_ids())))
        episodes = [ep for _, (eps, _) in ready for ep in eps]
        return episodes, [metrics for _, (_, metrics) in ready]

    def _start_samples(self, actor_ids: list[int]) -> None:
        """Starts a sample on each runner, with the learner's current weights.

        The weights travel with the request: RLlib's ``sync_weights`` allows one
        ``set_state`` request in flight per runner and drops the next one, and with
        a sample in flight its request waits behind it, so under load a runner could
        miss syncs and sample from weights several iterations old.
        """
        if actor_ids:
            state = self.learner_group.get_state(
                components=f"{COMPONENT_LEARNER}/{COMPONENT_RL_MODULE}/"
                f"{C.SHARED_MODULE_ID}",
                inference_only=True,
            )[COMPONENT_LEARNER]
            state = {
                k: v
                for k, v in state.items()
                if k in (COMPONENT_RL_MODULE, WEIGHTS_SEQ_NO)
            }
            self.env_runner_group.foreach_env_runner_async(
                _sample_with_metrics,
                tag=_SAMPLE_TAG,
                kwargs={"state": ray.put(state)},
                remote_worker_ids=actor_ids,
            )
            self._sampling |= set(actor_ids)

    def _update(self, timesteps: dict[str, Any]) -> None:
        """One gradient update on a batch sampled from the replay."""
        config = self.config
        with self.metrics.log_time((TIMERS, REPLAY_BUFFER_SAMPLE_TIMER)):
            batch = build_train_batch(
                self._standardized(self.replay.sample(config.train_batch_episodes)),
                time_limit_terminal=config.time_limit_terminal,
                reward_scale=config.reward_scale,
            )
        with self.metrics.log_time((TIMERS, LEARNER_UPDATE_TIMER)):
            learner_results = self.learner_group.update(
                batch=batch, timesteps=timesteps
            )
        self.metrics.aggregate(learner_results, key=LEARNER_RESULTS)

    def _standardized(self, sample: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The sample with its rewards standardized (``standardize_rewards``:
        the running statistics first take in its valid steps, as EPyMARL's
        ``QLearner.train``); padded steps stay 0."""
        if self._reward_stats is None:
            return sample
        filled = sample[R.FILLED].astype(bool)
        self._reward_stats.update(sample[R.REWARD][filled])
        rewards = self._reward_stats.standardize(sample[R.REWARD]) * filled
        return {**sample, R.REWARD: rewards.astype(np.float32)}

    @override(Algorithm)
    def get_state(self, *args: Any, **kwargs: Any) -> dict[str, Any]:
        """RLlib's state plus QMIX's own: update credit and the replay buffer.

        Target networks are module state (saved with the learner group), and the
        epsilon schedule is a function of the lifetime env-step count (saved with
        the env runners' and the algorithm's metrics), so both come back with
        RLlib's own state. [decision] The replay buffer (contents, write position,
        sampling RNG) is saved too, unless ``checkpoint_replay=False``: a restored
        run then samples the same batches as an uninterrupted one. With the
        defaults (5000 episodes) that is tens of MB on MPE.
        """
        state = super().get_state(*args, **kwargs)
        own: dict[str, Any] = {
            "updates_owed": self._updates_owed,
            "episodes_added": self.replay.num_added,
        }
        if self.config.checkpoint_replay:
            own["replay"] = self.replay.get_state()
        if self._reward_stats is not None:
            own["reward_stats"] = self._reward_stats.get_state()
        state["qmix"] = own
        return state

    @override(Algorithm)
    def set_state(self, state: dict[str, Any]) -> None:
        own = state.get("qmix")
        super().set_state(state)
        if own is not None:
            self._updates_owed = float(own["updates_owed"])
            if "replay" in own:
                self.replay.set_state(own["replay"])
            self.replay.num_added = int(own["episodes_added"])
            if self._reward_stats is not None and "reward_stats" in own:
                self._reward_stats = RunningMeanStd(*own["reward_stats"])


def _check_mixer(mixer: Any) -> None:
    if not (isinstance(mixer, type) and issubclass(mixer, Mixer)):
        raise ValueError(
            f"unknown mixer {mixer!r}: pass a subclass of rsp_rllib.nn.mixers.Mixer "
            "(the class, e.g. QMixer or VDNMixer, not a string or an instance)"
        )
