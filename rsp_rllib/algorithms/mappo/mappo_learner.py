"""PPO's torch learner plus RSP's preference loss beta * L_pre (Eq. 12)."""

from __future__ import annotations

from typing import Any

import torch
from ray.rllib.algorithms.ppo.torch.ppo_torch_learner import PPOTorchLearner
from ray.rllib.core.columns import Columns
from ray.rllib.evaluation.postprocessing import Postprocessing
from ray.rllib.utils.annotations import override
from ray.rllib.utils.typing import ModuleID, TensorType

from rsp_rllib import constants as C
from rsp_rllib.algorithms import rsp_core
from rsp_rllib.algorithms.divergence import (
    TrainingDivergedError,
    check_finite_gradients,
    check_finite_loss,
)
from rsp_rllib.algorithms.rsp_core import preference_loss
from rsp_rllib.algorithms.rsp_options import RSPOptions
from rsp_rllib.connectors.preference_target import PreferenceTargetConnector

#: Key of the learner connector pipeline's state inside ``Learner.get_state()``.
#: RLlib 2.60's Learner does not checkpoint its learner connector; the
#: ``PreferenceTargetConnector``'s running-median tau history lives there.
LEARNER_CONNECTOR_STATE_KEY = "rsp_learner_connector"

#: Optimizer names when the actor and the critic are optimized apart.
ACTOR_OPTIMIZER, CRITIC_OPTIMIZER = "actor", "critic"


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
        # The learner owns RSP's preference target (one core, rsp_core): its
        # learner-connector piece computes the target with it.
        core = rsp_core.preference_target_from_config(self.config)
        if core is None:
            return
        for piece in getattr(self._learner_connector, "connectors", []):
            if isinstance(piece, PreferenceTargetConnector):
                piece.core = core

    @override(PPOTorchLearner)
    def get_state(self, components=None, *, not_components=None, **kwargs) -> dict:
        state = super().get_state(components, not_components=not_components, **kwargs)
        if self._learner_connector is not None and self._check_component(
            LEARNER_CONNECTOR_STATE_KEY, components, not_components
        ):
            state[LEARNER_CONNECTOR_STATE_KEY] = self._learner_connector.get_state()
        return state

    @override(PPOTorchLearner)
    def set_state(self, state: dict) -> None:
        own = state.get(LEARNER_CONNECTOR_STATE_KEY)
        super().set_state(
            {k: v for k, v in state.items() if k != LEARNER_CONNECTOR_STATE_KEY}
        )
        if own is not None:
            if self._learner_connector is None:
                raise ValueError(
                    "checkpoint holds learner-connector state but this learner has "
                    "no learner connector: restore into an algorithm built with the "
                    "checkpoint's config"
                )
            self._learner_connector.set_state(own)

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
            targets = batch[Postprocessing.VALUE_TARGETS]
            mask = batch.get(Columns.LOSS_MASK)
            self._update_value_norm(
                module_id, module, targets if mask is None else targets[mask]
            )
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
