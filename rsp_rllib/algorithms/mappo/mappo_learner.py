"""PPO's torch learner plus RSP's preference loss beta * L_pre (Eq. 12)."""

from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F
from ray.rllib.algorithms.ppo.ppo import (
    LEARNER_RESULTS_KL_KEY,
    LEARNER_RESULTS_VF_EXPLAINED_VAR_KEY,
    LEARNER_RESULTS_VF_LOSS_UNCLIPPED_KEY,
)
from ray.rllib.algorithms.ppo.torch.ppo_torch_learner import PPOTorchLearner
from ray.rllib.connectors.learner import GeneralAdvantageEstimation
from ray.rllib.core.columns import Columns
from ray.rllib.core.learner.learner import ENTROPY_KEY, POLICY_LOSS_KEY, VF_LOSS_KEY
from ray.rllib.evaluation.postprocessing import Postprocessing
from ray.rllib.utils.annotations import override
from ray.rllib.utils.torch_utils import explained_variance
from ray.rllib.utils.typing import ModuleID, TensorType

from rsp_rllib import constants as C
from rsp_rllib.algorithms import rsp_core
from rsp_rllib.algorithms.divergence import (
    TrainingDivergedError,
    check_finite_gradients,
    check_finite_loss,
)
from rsp_rllib.algorithms.rllib_private import learner_connector
from rsp_rllib.algorithms.rsp_core import preference_loss
from rsp_rllib.algorithms.rsp_options import RSPOptions
from rsp_rllib.connectors.mappo_advantages import MAPPOAdvantages
from rsp_rllib.connectors.preference_target import PreferenceTargetConnector

#: Key of the learner connector pipeline's state inside ``Learner.get_state()``.
#: RLlib 2.60's Learner does not checkpoint its learner connector; the
#: ``PreferenceTargetConnector``'s running-median tau history lives there.
LEARNER_CONNECTOR_STATE_KEY = "rsp_learner_connector"

#: Optimizer names when the actor and the critic are optimized apart.
ACTOR_OPTIMIZER, CRITIC_OPTIMIZER = "actor", "critic"
#: Value losses: RLlib's squared error, or rMAPPO's Huber loss.
VALUE_LOSSES = ("mse", "huber")


def rmappo_value_loss(
    values: torch.Tensor,
    old_values: torch.Tensor,
    targets: torch.Tensor,
    *,
    kind: str,
    clip: float | None,
    huber_delta: float,
) -> torch.Tensor:
    """rMAPPO's value loss per row (``R_MAPPO.cal_value_loss`` before its mean).

    All three tensors in the critic's units (normalized with value normalisation).
    ``clip``: the prediction moves at most ``clip`` from ``old_values`` in the
    clipped term and the loss is the max of the clipped and unclipped terms (None:
    the unclipped term). ``kind``: "huber" (delta ``huber_delta``) or "mse" (half
    the squared error, as rMAPPO's ``mse_loss``).

    One deliberate difference: rMAPPO's ``huber_loss`` gives 0 for errors below
    ``-huber_delta`` (it tests ``e > d`` for the linear part); this is the
    symmetric Huber loss (``torch.nn.functional.huber_loss``), equal to it
    everywhere else.
    """

    def loss(pred: torch.Tensor) -> torch.Tensor:
        if kind == "huber":
            return F.huber_loss(pred, targets, reduction="none", delta=huber_delta)
        return 0.5 * (targets - pred) ** 2

    unclipped = loss(values)
    if clip is None:
        return unclipped
    clipped = old_values + (values - old_values).clamp(-clip, clip)
    return torch.max(unclipped, loss(clipped))


class RSPPPOTorchLearner(PPOTorchLearner):
    """PPOTorchLearner whose loss adds ``beta * L_pre`` for modules with a gate.

    Works for any module that returns ``rsp_gate`` from its train forward pass and
    whose train batch carries ``rsp_pref_target`` (``PreferenceTargetConnector``).
    Modules without a gate (baselines, the gate-free ablation) train as plain PPO.
    RSP options come from ``config.learner_config_dict["rsp"]``.

    Every minibatch loss, every gradient and the ValueNorm statistics are checked:
    NaN / inf raises ``rsp_rllib.algorithms.divergence.TrainingDivergedError``
    before the optimizer step (the trial stops with a message instead of training
    a NaN model).

    Its state (checkpoints) includes the learner connector pipeline's state, so
    the ``PreferenceTargetConnector``'s tau history survives save / restore (RLlib
    2.60's ``Learner`` does not save connector state).

    For this package's actor-critic modules it also does what MAPPO does (unless
    ``learner_config_dict["rsp_separate_optimizers"]`` is False, as ``enable_rsp``
    sets by default): the actor and the critic get separate Adam optimizers (so
    gradient clipping applies to each apart, and a large value loss cannot shrink
    the policy's step), and with ``value_norm`` the running value-target statistics
    are updated per minibatch.
    """

    @override(PPOTorchLearner)
    def build(self) -> None:
        super().build()
        pipeline = learner_connector(self)
        if getattr(self.config, "uses_mappo_advantages", False) and (
            pipeline is not None
        ):
            # rMAPPO's loss needs the critic's outputs at sampling time, and its
            # advantage statistics leave dead agents out; EPyMARL's advantages
            # are other options of the same piece. PPOLearner.build() just
            # appended RLlib's GAE piece; this one computes the same and more.
            pipeline.remove(GeneralAdvantageEstimation)
            pipeline.append(MAPPOAdvantages(**self.config.mappo_advantages_kwargs()))
        # The learner owns RSP's preference target (one core, rsp_core): its
        # learner-connector piece computes the target with it.
        core = rsp_core.preference_target_from_config(self.config)
        if core is None:
            return
        for piece in getattr(pipeline, "connectors", []):
            if isinstance(piece, PreferenceTargetConnector):
                piece.core = core

    @override(PPOTorchLearner)
    def get_state(self, components=None, *, not_components=None, **kwargs) -> dict:
        state = super().get_state(components, not_components=not_components, **kwargs)
        pipeline = learner_connector(self)
        if pipeline is not None and self._check_component(
            LEARNER_CONNECTOR_STATE_KEY, components, not_components
        ):
            state[LEARNER_CONNECTOR_STATE_KEY] = pipeline.get_state()
        return state

    @override(PPOTorchLearner)
    def set_state(self, state: dict) -> None:
        own = state.get(LEARNER_CONNECTOR_STATE_KEY)
        super().set_state(
            {k: v for k, v in state.items() if k != LEARNER_CONNECTOR_STATE_KEY}
        )
        if own is not None:
            pipeline = learner_connector(self)
            if pipeline is None:
                raise ValueError(
                    "checkpoint holds learner-connector state but this learner has "
                    "no learner connector: restore into an algorithm built with the "
                    "checkpoint's config"
                )
            pipeline.set_state(own)

    @override(PPOTorchLearner)
    def configure_optimizers_for_module(self, module_id: ModuleID, config=None):
        module = self._module[module_id]
        critic = getattr(module, "critic", None)
        separate = (self.config.learner_config_dict or {}).get(
            C.SEPARATE_OPTIMIZERS_KEY, True
        )
        if critic is None or not separate:
            return super().configure_optimizers_for_module(module_id, config)
        critic_ids = {id(p) for p in critic.parameters()}
        actor = [p for p in self.get_parameters(module) if id(p) not in critic_ids]
        for name, params in (
            (ACTOR_OPTIMIZER, actor),
            (CRITIC_OPTIMIZER, list(critic.parameters())),
        ):
            self.register_optimizer(
                module_id=module_id,
                optimizer_name=name,
                optimizer=torch.optim.Adam(params),
                params=params,
                lr_or_lr_schedule=config.lr,
            )

    @override(PPOTorchLearner)
    def compute_loss_for_module(
        self,
        *,
        module_id: ModuleID,
        config: Any,
        batch: dict[str, Any],
        fwd_out: dict[str, TensorType],
    ) -> TensorType:
        module = self.module[module_id].unwrapped()
        if getattr(module, "cfg", {}).get("value_norm"):
            # All valid rows, dead agents' too, as rMAPPO's ValueNorm update.
            targets = batch[Postprocessing.VALUE_TARGETS]
            mask = batch.get(Columns.LOSS_MASK)
            self._update_value_norm(
                module_id, module, targets if mask is None else targets[mask]
            )
        if getattr(config, "death_masking", False):
            batch = _death_masked(batch, module_id)
        if getattr(config, "value_loss", "mse") != "mse" or (
            getattr(config, "value_clip", None) is not None
        ):
            loss = self._rmappo_loss(module_id, module, config, batch, fwd_out)
        else:
            loss = super().compute_loss_for_module(
                module_id=module_id, config=config, batch=batch, fwd_out=fwd_out
            )
        if C.GATE not in fwd_out:
            check_finite_loss(loss, module_id=module_id, algo="MAPPO", parts={})
            return loss
        options = RSPOptions.from_algorithm_config(config)
        if options is None:
            raise ValueError(
                f"module {module_id!r} has an RSP gate but the config has no RSP "
                f"options under learner_config_dict[{C.RSP_LEARNER_CONFIG_KEY!r}]; "
                "build the config with MAPPOConfig().rsp(...) or rsp_rllib.enable_rsp"
            )
        if C.PREF_TARGET not in batch:
            raise KeyError(
                f"train batch of module {module_id!r} lacks {C.PREF_TARGET!r}: add "
                "rsp_rllib.connectors.PreferenceTargetConnector to the learner pipeline"
            )
        mask = batch.get(Columns.LOSS_MASK)
        gate = fwd_out[C.GATE]
        l_pre = preference_loss(gate, batch[C.PREF_TARGET], module.n_agents, mask)
        self._log_rsp(module_id, module.n_agents, batch, gate, l_pre, mask)
        total = loss + options.beta * l_pre
        check_finite_loss(
            total,
            module_id=module_id,
            algo="MAPPO",
            parts={"ppo_loss": loss, C.PREF_LOSS: l_pre},
        )
        return total

    def _rmappo_loss(self, module_id, module, config, batch, fwd_out) -> TensorType:
        """PPO's clipped surrogate and entropy (as RLlib's) with rMAPPO's value
        loss (``rmappo_value_loss``, in the critic's units), masked means over
        ``Columns.LOSS_MASK`` (valid and, with death masking, alive rows)."""
        if Columns.VF_PREDS not in batch:
            raise KeyError(
                f"train batch of module {module_id!r} lacks {Columns.VF_PREDS!r} "
                "(the critic's outputs at sampling time) that value clipping / the "
                "Huber value loss need: the learner pipeline must end with "
                "rsp_rllib.connectors.MAPPOAdvantages (MAPPOConfig does this)"
            )
        mask = batch.get(Columns.LOSS_MASK)
        if mask is None:
            mask = torch.ones_like(batch[Postprocessing.ADVANTAGES], dtype=torch.bool)
        num_valid = mask.sum().clamp(min=1)

        def mean(x: torch.Tensor) -> torch.Tensor:
            return x[mask].sum() / num_valid

        dist = module.get_train_action_dist_cls().from_logits(
            fwd_out[Columns.ACTION_DIST_INPUTS]
        )
        ratio = torch.exp(
            dist.logp(batch[Columns.ACTIONS]) - batch[Columns.ACTION_LOGP]
        )
        adv = batch[Postprocessing.ADVANTAGES]
        surrogate = torch.min(
            adv * ratio,
            adv * torch.clamp(ratio, 1 - config.clip_param, 1 + config.clip_param),
        )
        entropy = dist.entropy()
        values = module.critic_output(batch)
        targets = module.normalize_values(batch[Postprocessing.VALUE_TARGETS])
        value_loss = rmappo_value_loss(
            values,
            batch[Columns.VF_PREDS],
            targets,
            kind=config.value_loss,
            clip=config.value_clip,
            huber_delta=config.huber_delta,
        )
        entropy_coeff = self.entropy_coeff_schedulers_per_module[
            module_id
        ].get_current_value()
        total = mean(
            -surrogate + config.vf_loss_coeff * value_loss - entropy_coeff * entropy
        )
        self.metrics.log_dict(
            {
                POLICY_LOSS_KEY: -mean(surrogate),
                VF_LOSS_KEY: mean(value_loss),
                LEARNER_RESULTS_VF_LOSS_UNCLIPPED_KEY: mean(value_loss),
                LEARNER_RESULTS_VF_EXPLAINED_VAR_KEY: explained_variance(
                    targets[mask], values[mask]
                ),
                ENTROPY_KEY: mean(entropy),
                LEARNER_RESULTS_KL_KEY: torch.tensor(0.0),
            },
            key=module_id,
            window=1,
        )
        return total

    @override(PPOTorchLearner)
    def apply_gradients(self, gradients_dict) -> None:
        check_finite_gradients(gradients_dict, algo="MAPPO")
        super().apply_gradients(gradients_dict)

    @staticmethod
    def _update_value_norm(module_id: ModuleID, module, targets) -> None:
        """ValueNorm update; on overflow restores the statistics and raises."""
        names = ("vn_mean", "vn_mean_sq", "vn_debias")
        before = {n: getattr(module, n).clone() for n in names}
        module.update_value_norm(targets)
        if all(bool(torch.isfinite(getattr(module, n)).all()) for n in names):
            return
        for n, value in before.items():
            getattr(module, n).copy_(value)
        raise TrainingDivergedError(
            f"MAPPO training diverged: the value-normalisation statistics of module "
            f"{module_id!r} overflowed (value targets up to "
            f"{float(targets.abs().max()):.3g}). No update was applied. Scale the "
            "rewards down (e.g. a reward-scaling env wrapper) and resume from the "
            "last checkpoint."
        )

    def _log_rsp(self, module_id, n_agents, batch, gate, l_pre, mask) -> None:
        stats = rsp_core.rsp_metrics(
            gate=gate,
            agent_index=batch[C.AGENT_INDEX],
            n_agents=n_agents,
            target=batch[C.PREF_TARGET],
            spread=batch[C.REL_SPREAD],
            os=batch[C.OBS_SIMILARITY],
            tau=batch[C.PREF_TAU].reshape(-1)[0],
            l_pre=l_pre,
            mask=mask,
        )
        self.metrics.log_dict(stats, key=module_id, window=1)


def _death_masked(batch: dict[str, Any], module_id: ModuleID) -> dict[str, Any]:
    """The batch with ``Columns.LOSS_MASK`` also false on dead agents' rows."""
    if C.ACTIVE not in batch:
        raise KeyError(
            f"death masking is on but the train batch of module {module_id!r} lacks "
            f"{C.ACTIVE!r}: add rsp_rllib.connectors.ActiveMaskConnector to the "
            "learner pipeline (MAPPOConfig does this)"
        )
    active = batch[C.ACTIVE].bool()
    mask = batch.get(Columns.LOSS_MASK)
    return {**batch, Columns.LOSS_MASK: active if mask is None else mask & active}
