"""MAPPOConfig / MAPPO: RLlib's PPO with one shared policy module for all agents.

MAPPO (Yu et al., 2022) = PPO with a shared actor, a centralized critic on the global
state, GAE and action masking. Here the actor and the critic live in one RLModule
mapped to every agent (``rsp_rllib.rl_modules``); the critic reads
``obs["state"]`` from ``rsp_rllib.envs.RSPMultiAgentEnv``. ``.rsp(...)`` swaps the
actor for RSP's revised shared policy and adds beta * L_pre to the loss.
"""

from __future__ import annotations

from typing import Any

from ray.rllib.algorithms.algorithm_config import NotProvided
from ray.rllib.algorithms.ppo import PPO, PPOConfig
from ray.rllib.core.rl_module.rl_module import RLModuleSpec
from ray.rllib.utils.annotations import override

from rsp_rllib.algorithms.allocator import tune_process
from rsp_rllib.algorithms.checks import (
    check_bool,
    check_int,
    check_non_negative,
    check_positive,
    check_positive_or_schedule,
    check_range,
)
from rsp_rllib.algorithms.marl_config import MARLConfigMixin
from rsp_rllib.algorithms.wiring import LearnerFactory, prepend_pieces
from rsp_rllib.callbacks import RSPMetricsCallback
from rsp_rllib.connectors.mappo_advantages import ESTIMATORS
from rsp_rllib.connectors.time_dim import use_fast_time_dim
from rsp_rllib.env_runners import ArrayEnvRunner
from rsp_rllib.rl_modules import (
    IndividualPolicyModule,
    RSPPolicyModule,
    SharedPolicyModule,
)

#: Policy-sharing modes (BenchMARL-style: sharing is a flag, not a copied file).
SHARING_MODES = ("shared", "none", "rsp")


class MAPPOConfig(MARLConfigMixin, PPOConfig):
    """PPOConfig for cooperative multi-agent tasks with one shared policy module.

    Defaults follow MAPPO's small-task settings (Yu et al. 2022) rather than
    RLlib's single-agent PPO defaults: lr 5e-4, gamma 0.99, GAE lambda 0.95, clip
    0.2, 5 epochs, 2 minibatches, entropy 0.01, no KL term, grad clip 10, 64x64 tanh
    networks, a centralized critic on the global state, 16 vectorized envs per
    runner, sampled by :class:`~rsp_rllib.env_runners.ArrayEnvRunner`.

    Example:
        >>> config = (
        ...     MAPPOConfig()
        ...     .task("builtin/distinct_roles")
        ...     .rsp(beta=0.1)
        ... )
        >>> algo = config.build_algo()
    """

    def __init__(self, algo_class: type | None = None) -> None:
        super().__init__(algo_class=algo_class or MAPPO)
        self.lr = 5e-4
        self.gamma = 0.99
        self.lambda_ = 0.95
        self.clip_param = 0.2
        self.num_epochs = 5
        self.train_batch_size_per_learner = 2000
        self.minibatch_size = 1000
        self.entropy_coeff = 0.01
        self.use_kl_loss = False
        self.vf_clip_param = float("inf")
        self.grad_clip = 10.0
        self.num_env_runners = 0
        self.num_envs_per_env_runner = 16
        # 25 steps per env and sample call. With 2+ remote env runners RLlib's
        # batch-size check asks for rollout_fragment_length="auto" (its error says
        # so); "auto" is not the default because a checkpoint restored with it
        # counted one sample call fewer in num_env_steps_sampled_lifetime (test).
        self.rollout_fragment_length = 25
        # Samples the array-stepped vector envs and builds the episodes in bulk
        # (``array_env = False``: RLlib's loop, counters logged once per sample).
        self.env_runner_cls = ArrayEnvRunner
        self.callbacks(RSPMetricsCallback)
        self._init_marl()
        # MARL settings (set through the builder methods below).
        self.sharing_mode = "shared"
        self.agent_id_onehot = True
        self.centralized_critic = True
        self.hidden = [64, 64]
        self.trunk = "mlp"
        self.critic_trunk = "mlp"
        self.value_norm = True
        self.max_seq_len = 20
        # rMAPPO's value loss and death masking (off: RLlib's PPO loss).
        self.value_loss = "mse"
        self.value_clip: float | None = None
        self.huber_delta = 10.0
        self.death_masking = False
        # Advantages (EPyMARL's MAPPO's choices through .advantages(...)).
        self.advantage_estimator = "gae"
        self.advantage_nstep = 5
        self.standardize_advantages = True
        self.standardize_rewards = False

    def _needs_state(self) -> bool:
        return self.centralized_critic

    # -- builder methods --------------------------------------------------------
    def sharing(
        self,
        mode: str = NotProvided,
        *,
        agent_id_onehot: bool = NotProvided,
        centralized_critic: bool = NotProvided,
        agent_ids: list[Any] = NotProvided,
    ) -> MAPPOConfig:
        """How the policy is shared.

        Args:
            mode: "shared" (one network), "none" (one network per agent) or "rsp"
                (RSP's revised shared policy; prefer ``.rsp(...)``).
            agent_id_onehot: Feed the agent-ID one-hot to the shared network.
            centralized_critic: Critic on the env's global state (MAPPO) instead of
                the agent's own observation (IPPO-style).
            agent_ids: Ordered agent ids; default: the env's ``possible_agents``.
        """
        self._set_sharing(mode, SHARING_MODES, agent_id_onehot, agent_ids)
        if centralized_critic is not NotProvided:
            self.centralized_critic = bool(centralized_critic)
            if self.task_name is not None:
                self.env_config = self._wrapper_config()
        return self

    def network(
        self,
        *,
        hidden: list[int] = NotProvided,
        trunk: str = NotProvided,
        critic_trunk: str = NotProvided,
        max_seq_len: int = NotProvided,
        value_norm: bool = NotProvided,
    ) -> MAPPOConfig:
        """Actor / critic networks.

        Args:
            hidden: Hidden widths (actor trunks and critic). With ``trunk="gru"``:
                ``[fc_width]`` or ``[fc_width, gru_width]``.
            trunk: "mlp", or "gru" (fc -> GRU actor trunks; a stateful module
                trained on sequences of ``max_seq_len`` steps).
            critic_trunk: "mlp" (an MLP on the global state), or "gru" (rMAPPO's
                fc -> GRU critic; needs ``trunk="gru"``).
            max_seq_len: Training sequence length of a GRU trunk.
            value_norm: MAPPO's value normalisation (the critic predicts values
                normalized by running statistics of the value targets).
        """
        if critic_trunk is not NotProvided:
            if critic_trunk not in ("mlp", "gru"):
                raise ValueError(
                    f"critic_trunk must be 'mlp' or 'gru', got {critic_trunk!r}"
                )
            self.critic_trunk = critic_trunk
        if hidden is not NotProvided:
            if not hidden or any(int(w) < 1 for w in hidden):
                raise ValueError(f"hidden must be positive widths, got {hidden!r}")
            self.hidden = [int(w) for w in hidden]
        if trunk is not NotProvided:
            if trunk not in ("mlp", "gru"):
                raise ValueError(f"trunk must be 'mlp' or 'gru', got {trunk!r}")
            self.trunk = trunk
        if max_seq_len is not NotProvided:
            check_int("max_seq_len", max_seq_len, 1)
            self.max_seq_len = int(max_seq_len)
        if value_norm is not NotProvided:
            self.value_norm = bool(value_norm)
        return self

    def value_function(
        self,
        *,
        loss: str = NotProvided,
        clip: float | None = NotProvided,
        huber_delta: float = NotProvided,
    ) -> MAPPOConfig:
        """The critic's loss: RLlib's PPO value loss, or rMAPPO's (Yu et al. 2022).

        Args:
            loss: "mse" (squared error) or "huber" (rMAPPO's default, on the
                normalized values with value normalisation).
            clip: rMAPPO's value clipping: the new prediction may move at most
                ``clip`` from the one at sampling time in the clipped term, and the
                loss is the larger of the clipped and unclipped terms (rMAPPO: 0.2,
                the policy's clip). None: no clipping. Either "huber" or a clip
                switches to this package's rMAPPO loss (half squared error for
                "mse", as rMAPPO); RLlib's ``vf_clip_param`` then does not apply.
            huber_delta: The Huber loss's delta (rMAPPO: 10).
        """
        if loss is not NotProvided:
            if loss not in ("mse", "huber"):
                raise ValueError(f"value loss must be 'mse' or 'huber', got {loss!r}")
            self.value_loss = loss
        if clip is not NotProvided:
            if clip is not None:
                check_positive("value clip", clip)
            self.value_clip = None if clip is None else float(clip)
        if huber_delta is not NotProvided:
            check_positive("huber_delta", huber_delta)
            self.huber_delta = float(huber_delta)
        return self

    def advantages(
        self,
        *,
        estimator: str = NotProvided,
        nstep: int = NotProvided,
        standardize: bool = NotProvided,
        standardize_rewards: bool = NotProvided,
    ) -> MAPPOConfig:
        """How advantages and value targets are computed
        (``rsp_rllib.connectors.MAPPOAdvantages``).

        Args:
            estimator: "gae" (RLlib's GAE with ``lambda_``) or "nstep" (``nstep``-step
                returns, as EPyMARL's MAPPO, bootstrapped from the critic at
                sampling time).
            nstep: Steps of the "nstep" returns (EPyMARL: 5).
            standardize: Standardize the advantages per batch (RLlib, rMAPPO) or
                use them as they are (EPyMARL).
            standardize_rewards: Standardize rewards by a running mean and
                variance before the targets are computed (EPyMARL's default).

        Any setting other than the defaults (gae, standardized advantages, raw
        rewards) makes the learner use ``MAPPOAdvantages`` in place of RLlib's
        GAE piece; the same fields can be set with ``--set``.
        """
        if estimator is not NotProvided:
            self.advantage_estimator = estimator
        if nstep is not NotProvided:
            self.advantage_nstep = nstep
        if standardize is not NotProvided:
            self.standardize_advantages = bool(standardize)
        if standardize_rewards is not NotProvided:
            self.standardize_rewards = bool(standardize_rewards)
        self._check_advantages()
        return self

    def _check_advantages(self) -> None:
        if self.advantage_estimator not in ESTIMATORS:
            raise ValueError(
                f"advantage_estimator must be one of {ESTIMATORS}, got "
                f"{self.advantage_estimator!r}"
            )
        check_int("advantage_nstep", self.advantage_nstep, 1)
        check_bool("standardize_advantages", self.standardize_advantages)
        check_bool("standardize_rewards", self.standardize_rewards)

    def death_mask(self, enabled: bool = True) -> MAPPOConfig:
        """rMAPPO's death masking: a dead agent's steps (its ``alive`` info False,
        as SMAX reports) count in neither the policy, value and entropy terms nor
        the advantage statistics. A no-op on tasks where no agent dies."""
        self.death_masking = bool(enabled)
        return self

    def recurrent(self, enabled: bool = True) -> MAPPOConfig:
        """rMAPPO, the recurrent MAPPO of Yu et al. 2022 (what the paper's MAPPO
        baselines ran on SMAC-like and GRF tasks): GRU actor and GRU critic (fc 64
        -> GRU 64), training sequences of 10 steps (their data_chunk_length),
        Huber value loss (delta 10) with value clipping 0.2, death masking.

        ``enabled=False`` goes back to the feed-forward MAPPO defaults.
        """
        if enabled:
            self.network(hidden=[64, 64], trunk="gru", critic_trunk="gru")
            self.network(max_seq_len=10)
            self.value_function(loss="huber", clip=0.2, huber_delta=10.0)
            return self.death_mask(True)
        self.network(hidden=[64, 64], trunk="mlp", critic_trunk="mlp", max_seq_len=20)
        self.value_function(loss="mse", clip=None)
        return self.death_mask(False)

    @property
    def is_recurrent(self) -> bool:
        """Whether this is rMAPPO (``recurrent()``'s settings)."""
        return (
            self.trunk == "gru"
            and self.critic_trunk == "gru"
            and self.value_loss == "huber"
            and self.death_masking
        )

    # -- validation -------------------------------------------------------------
    @override(PPOConfig)
    def validate(self) -> None:
        # Before RLlib's checks: its schedule parser fails with a TypeError on a
        # malformed lr schedule.
        check_positive_or_schedule("lr", self.lr)
        super().validate()
        # What RLlib's PPOConfig.validate() lets through and PPO cannot train with.
        check_range("gamma", self.gamma, 0.0, 1.0)
        check_range("lambda_", self.lambda_, 0.0, 1.0)
        check_int("num_epochs", self.num_epochs, 1)
        if self.minibatch_size is not None:
            check_int("minibatch_size", self.minibatch_size, 1)
        if self.train_batch_size_per_learner is not None:
            check_int(
                "train_batch_size_per_learner", self.train_batch_size_per_learner, 1
            )
        check_positive("clip_param", self.clip_param)
        check_non_negative("vf_loss_coeff", self.vf_loss_coeff)
        self._check_advantages()
        if self.sharing_mode not in SHARING_MODES:
            raise ValueError(
                f"sharing mode must be one of {SHARING_MODES}, got "
                f"{self.sharing_mode!r}"
            )
        if (self.sharing_mode == "rsp") != (self.rsp_options is not None):
            raise ValueError(
                f"sharing mode {self.sharing_mode!r} and RSP options "
                f"{self.rsp_options} disagree: use .rsp(...) / .rsp(enabled=False)"
            )
        self._validate_marl()
        if self.critic_trunk == "gru" and self.trunk != "gru":
            raise ValueError(
                "critic_trunk='gru' needs trunk='gru' (the critic trains on the "
                "actor's sequences); use .recurrent() for rMAPPO"
            )
        if self.use_kl_loss and (self.value_loss != "mse" or self.value_clip):
            raise ValueError(
                "the rMAPPO value loss (.value_function(loss='huber') or a value "
                "clip) has no KL term: set training(use_kl_loss=False)"
            )

    # -- what the algorithm is built from --------------------------------------
    def module_class_and_config(self) -> tuple[type, dict[str, Any]]:
        """The RLModule class and model_config for the current sharing mode."""
        model_config: dict[str, Any] = {
            "n_agents": len(self.get_agent_ids()),
            "hidden": list(self.hidden),
            "critic_input": "state" if self.centralized_critic else "obs",
            "agent_id_onehot": self.agent_id_onehot,
            "trunk": self.trunk,
            "critic_trunk": self.critic_trunk,
            "max_seq_len": self.max_seq_len,
            "value_norm": self.value_norm,
        }
        if self.sharing_mode == "shared":
            return SharedPolicyModule, model_config
        if self.sharing_mode == "none":
            model_config["agent_id_onehot"] = False
            return IndividualPolicyModule, model_config
        return RSPPolicyModule, {**model_config, **self.rsp_options.model_config()}

    @override(PPOConfig)
    def get_default_rl_module_spec(self) -> RLModuleSpec:
        module_class, model_config = self.module_class_and_config()
        return RLModuleSpec(module_class=module_class, model_config=model_config)

    @override(PPOConfig)
    def get_default_learner_class(self) -> type:
        from rsp_rllib.algorithms.mappo.mappo_learner import RSPPPOTorchLearner

        return RSPPPOTorchLearner

    @override(PPOConfig)
    def build_learner_connector(
        self, input_observation_space, input_action_space, device=None
    ):
        """RLlib's pipeline (the user's pieces, then RLlib's defaults) with the
        agent index, the alive mask (death masking) and the preference target in
        front, and RLlib's time-dim piece as ``FastAddTimeDimToBatchAndZeroPad``
        (the same rows for recurrent modules, fewer Python steps)."""
        rsp = self.rsp_options if self.sharing_mode == "rsp" else None
        ours = LearnerFactory(self.get_agent_ids(), rsp, active_mask=self.death_masking)
        pipeline = super().build_learner_connector(
            input_observation_space, input_action_space, device
        )
        # The same time-dim rows as RLlib's piece, padded column-wise (rMAPPO).
        return prepend_pieces(use_fast_time_dim(pipeline), ours())

    @property
    def uses_rmappo_loss(self) -> bool:
        """Whether the learner runs rMAPPO's value loss / death masking (and
        ``MAPPOAdvantages`` instead of RLlib's GAE piece)."""
        return bool(self.death_masking or self.value_loss != "mse" or self.value_clip)

    @property
    def uses_mappo_advantages(self) -> bool:
        """Whether the learner computes advantages with ``MAPPOAdvantages`` (the
        rMAPPO loss needs it; so do the non-default ``.advantages(...)``)."""
        return self.uses_rmappo_loss or (
            self.advantage_estimator != "gae"
            or not self.standardize_advantages
            or self.standardize_rewards
        )

    def mappo_advantages_kwargs(self) -> dict[str, Any]:
        """``MAPPOAdvantages``'s arguments from this config."""
        return {
            "gamma": self.gamma,
            "lambda_": self.lambda_,
            "estimator": self.advantage_estimator,
            "nstep": self.advantage_nstep,
            "standardize_advantages": self.standardize_advantages,
            "standardize_rewards": self.standardize_rewards,
        }


class MAPPO(PPO):
    """PPO whose default config is ``MAPPOConfig``."""

    @classmethod
    @override(PPO)
    def get_default_config(cls) -> MAPPOConfig:
        return MAPPOConfig()

    @override(PPO)
    def setup(self, config: Any) -> None:
        # One torch thread and the malloc thresholds, in a process of ours only.
        tune_process(config.tune_process)
        super().setup(config)
