"""QMIX's loss in torch (pymarl2's learner, in order), plus RSP's beta * L_pre.

masks -> Q of taken actions -> double-Q target (argmax of the online network over
available actions, evaluated by the target network) -> mix (online and target
mixer on the state) -> TD(lambda) targets -> 0.5 x masked mean squared TD error
(pymarl2's nq_learner) -> (RSP) preference loss.
Gradient clipping (global norm over agent network and mixer together) and the
optimizer step are RLlib's; target syncing is ``QMIXLearner``'s.
"""

from __future__ import annotations

from typing import Any

import torch
from ray.rllib.core.columns import Columns
from ray.rllib.core.learner.learner import Learner
from ray.rllib.core.learner.torch.torch_learner import TorchLearner
from ray.rllib.utils.annotations import override
from ray.rllib.utils.typing import ModuleID, TensorType

from rsp_rllib import constants as C
from rsp_rllib.algorithms import rsp_core
from rsp_rllib.algorithms.divergence import (
    check_finite_gradients,
    check_finite_loss,
)
from rsp_rllib.algorithms.qmix.qmix_learner import QMIXLearner
from rsp_rllib.algorithms.rsp_core import preference_loss
from rsp_rllib.algorithms.rsp_options import RSPOptions
from rsp_rllib.nn.action_selection import masked_argmax

#: Whether the mixers run on the rows that count only when a batch has padding
#: (:func:`mix_rows`). False: every padded row, as before; kept so that
#: ``scripts/setting_ab.py`` can measure the saving.
MIXER_SKIPS_PADDING = True


def mix_rows(
    mix: Any,
    agent_qs: torch.Tensor,
    state: torch.Tensor | None,
    rows: torch.Tensor,
) -> torch.Tensor:
    """Q_tot ``[B, T']`` of a mixer on the steps where ``rows`` is True, 0 elsewhere.

    SMAX's batches are mostly padding (episodes end long before the step limit
    their batch is padded to), and QMIX's hypernetworks cost the same on a
    padded row as on a real one. With some rows False (and the mixer reading the
    state), those rows are gathered, mixed, and put back into zeros: the same
    values on the rows that count (up to the rounding of matrix products over
    fewer rows), and gradients through them only. Without padding, one pass over
    every row.

    Args:
        mix: A ``MixerModule``'s ``forward_train`` or ``forward_target``.
        agent_qs: ``[B, T', n]`` per-agent values.
        state: ``[B, T', S]`` (may be a strided slice) or None.
        rows: ``[B, T']`` bool, the steps whose Q_tot is used.
    """
    if state is None or not MIXER_SKIPS_PADDING or bool(rows.all()):
        return mix({C.AGENT_QS: agent_qs, C.STATE_KEY: state})[C.Q_TOT]
    b_idx, t_idx = rows.nonzero(as_tuple=True)
    q_tot = mix({C.AGENT_QS: agent_qs[b_idx, t_idx], C.STATE_KEY: state[b_idx, t_idx]})
    return agent_qs.new_zeros(rows.shape).index_put((b_idx, t_idx), q_tot[C.Q_TOT])


def td_lambda_targets(
    rewards: torch.Tensor,
    terminated: torch.Tensor,
    filled: torch.Tensor,
    target_qs: torch.Tensor,
    gamma: float,
    td_lambda: float,
) -> torch.Tensor:
    """TD(lambda) returns of padded episodes; truncation bootstraps, termination not.

    pymarl2's ``build_td_lambda_targets``, with the end of each episode handled per
    episode rather than at the batch's last index:

        G_t = r_t + gamma * (1 - term_t) * ((1 - lambda) * Q_{t+1} + lambda * G'_{t+1})

    where ``G'_{t+1} = G_{t+1}`` while step t+1 belongs to the episode and
    ``Q_{t+1}`` after its last step, so the last step of a truncated episode
    bootstraps fully from the value of its final observation,
    ``G = r + gamma * Q_T``, and that of a terminated episode gets ``G = r``.

    Args:
        rewards: ``[B, T]`` team rewards.
        terminated: ``[B, T]``, 1.0 at a terminal step (never at a truncation).
        filled: ``[B, T]``, 1.0 where the episode has a step.
        target_qs: ``[B, T+1]`` target Q_tot of each step's observation (index
            ``len(episode)`` is the final observation).
        gamma: Discount.
        td_lambda: Lambda in [0, 1] (0: one-step targets, 1: Monte-Carlo with
            bootstrap at truncation).

    Returns:
        ``[B, T]`` targets (0 on padding).
    """
    b, t = rewards.shape
    if (
        target_qs.shape != (b, t + 1)
        or terminated.shape != (b, t)
        or filled.shape
        != (
            b,
            t,
        )
    ):
        raise ValueError(
            f"td_lambda_targets: expected rewards/terminated/filled [B, T] and "
            f"target_qs [B, T+1], got {tuple(rewards.shape)}, "
            f"{tuple(terminated.shape)}, {tuple(filled.shape)}, "
            f"{tuple(target_qs.shape)}"
        )
    out = torch.zeros_like(rewards)
    nxt = target_qs[:, t]
    for s in range(t - 1, -1, -1):
        cont = (1.0 - td_lambda) * target_qs[:, s + 1] + td_lambda * nxt
        g = rewards[:, s] + gamma * (1.0 - terminated[:, s]) * cont
        out[:, s] = g * filled[:, s]
        nxt = torch.where(filled[:, s] > 0, g, target_qs[:, s])
    return out


class QMIXTorchLearner(QMIXLearner, TorchLearner):
    """The QMIX / QMIX-RSP loss on the joint train batch (``build_train_batch``).

    A NaN / inf loss or gradient raises
    ``rsp_rllib.algorithms.divergence.TrainingDivergedError`` (with the TD
    statistics) before the optimizer step.
    """

    @override(TorchLearner)
    def configure_optimizers(self) -> None:
        # One Adam over the agent network and the mixer, as pymarl2 does, so that
        # the gradient clipping (per optimizer) acts on their joint norm.
        params = list(self.get_parameters(self.module[C.SHARED_MODULE_ID]))
        if C.MIXER_MODULE_ID in self.module.keys():
            params += list(self.get_parameters(self.module[C.MIXER_MODULE_ID]))
        self.register_optimizer(
            module_id=C.SHARED_MODULE_ID,
            optimizer=torch.optim.Adam(params),
            params=params,
            lr_or_lr_schedule=self.config.lr,
        )

    @override(TorchLearner)
    def apply_gradients(self, gradients_dict) -> None:
        check_finite_gradients(gradients_dict, algo="QMIX")
        super().apply_gradients(gradients_dict)

    @override(Learner)
    def compute_loss_for_module(
        self,
        *,
        module_id: ModuleID,
        config: Any,
        batch: dict[str, Any],
        fwd_out: dict[str, TensorType],
    ) -> TensorType:
        if module_id != C.SHARED_MODULE_ID:
            raise ValueError(
                f"QMIX trains one agent module {C.SHARED_MODULE_ID!r}; got a batch for "
                f"{module_id!r}"
            )
        mixer = self.module[C.MIXER_MODULE_ID].unwrapped()
        q = fwd_out[C.Q_VALUES]  # [B, T+1, n, A]
        actions = batch[Columns.ACTIONS].long()  # [B, T, n]
        mask = batch[Columns.LOSS_MASK].to(q.dtype)  # [B, T]
        state = batch.get(C.STATE_KEY)  # [B, T+1, S] or None
        t = actions.shape[1]

        chosen = q[:, :t].gather(-1, actions.unsqueeze(-1)).squeeze(-1)  # [B, T, n]
        targets = self.compute_targets(batch=batch, q_online=q, config=config)
        q_tot = mix_rows(
            mixer.forward_train,
            chosen,
            None if state is None or not mixer.mixer.requires_state else state[:, :t],
            mask > 0,
        )  # [B, T]
        td = (q_tot - targets) * mask
        n_valid = mask.sum().clamp(min=1.0)
        # pymarl2's nq_learner: 0.5 * squared TD error, masked mean.
        loss = 0.5 * (td**2).sum() / n_valid

        stats = {
            C.QMIX_LOSS: loss.detach(),
            C.TD_ERROR_ABS: td.detach().abs().sum() / n_valid,
            C.Q_TAKEN_MEAN: (q_tot.detach() * mask).sum() / n_valid,
            C.TARGET_MEAN: (targets * mask).sum() / n_valid,
        }
        if C.GATE in fwd_out:
            loss = loss + self._rsp_loss(
                module_id, config, batch, fwd_out[C.GATE][:, :t], mask, stats
            )
        check_finite_loss(loss, module_id=module_id, algo="QMIX", parts=stats)
        self.metrics.log_dict(stats, key=module_id, window=1)
        return loss

    @torch.no_grad()
    def compute_targets(
        self, *, batch: dict[str, Any], q_online: torch.Tensor, config: Any
    ) -> torch.Tensor:
        """TD(lambda) targets ``[B, T]`` of the joint train batch (no gradient).

        The greedy next action is the argmax over *available* actions of the online
        Q-values (double Q) or of the target ones; the target agent network
        evaluates it and the target mixer mixes it on the state.

        Args:
            batch: The joint train batch (``build_train_batch``), as tensors.
            q_online: The online agent network's ``q_values`` ``[B, T+1, n, A]``.
            config: The algorithm config (``double_q``, ``gamma``, ``td_lambda``).
        """
        agent = self.module[C.SHARED_MODULE_ID].unwrapped()
        mixer = self.module[C.MIXER_MODULE_ID].unwrapped()
        avail = batch[Columns.OBS][C.ACTION_MASK_KEY]  # [B, T+1, n, A]
        rewards = batch[Columns.REWARDS]
        target_q = agent.forward_target(batch)[C.Q_VALUES]  # [B, T+1, n, A]
        select_from = q_online.detach() if config.double_q else target_q
        best = masked_argmax(select_from, avail)  # [B, T+1, n]
        target_max = target_q.gather(-1, best.unsqueeze(-1)).squeeze(-1)
        filled = batch[Columns.LOSS_MASK].to(rewards.dtype)  # [B, T]
        # td_lambda_targets reads Q_tot at steps 1 .. len(episode) only; without
        # padding, every step (one pass, as before).
        used = torch.ones_like(target_max[..., 0], dtype=torch.bool)  # [B, T+1]
        if not bool((filled > 0).all()):
            used[:, 0] = False
            used[:, 1:] = filled > 0
        state = batch.get(C.STATE_KEY)
        target_tot = mix_rows(
            mixer.forward_target,
            target_max,
            state if mixer.mixer.requires_state else None,
            used,
        )  # [B, T+1]
        return td_lambda_targets(
            rewards,
            batch[Columns.TERMINATEDS].to(rewards.dtype),
            filled,
            target_tot,
            config.gamma,
            config.td_lambda,
        )

    def _rsp_loss(
        self,
        module_id: ModuleID,
        config: Any,
        batch: dict[str, Any],
        gate: torch.Tensor,
        mask: torch.Tensor,
        stats: dict[str, Any],
    ) -> torch.Tensor:
        """beta * L_pre with RSP's shared target (``rsp_core``; no gradient in T).

        Args:
            gate: g ``[B, T, n]``.
            mask: ``[B, T]`` valid steps.
        """
        options = RSPOptions.from_algorithm_config(config)
        if options is None or self.rsp_target is None:
            raise ValueError(
                f"module {module_id!r} has an RSP gate but the config has no RSP "
                f"options with a learned gate under "
                f"learner_config_dict[{C.RSP_LEARNER_CONFIG_KEY!r}]; build the "
                "config with QMIXConfig().rsp(...)"
            )
        t, n = gate.shape[1], gate.shape[2]
        alive = batch.get(C.ALIVE)
        with torch.no_grad():
            out = self.rsp_target.compute(
                batch[Columns.OBS][C.OBS_KEY][:, :t],
                None if alive is None else alive[:, :t],
                mask,
            )
        rows = (mask > 0).unsqueeze(-1).expand_as(gate)
        target = out.target.to(gate.dtype).unsqueeze(-1).expand_as(gate)
        l_pre = preference_loss(
            gate.reshape(-1), target.reshape(-1), n, rows.reshape(-1)
        )
        stats.update(
            rsp_core.rsp_metrics(
                gate=gate,
                agent_index=torch.arange(n).expand_as(gate),
                n_agents=n,
                target=target,
                spread=out.spread.unsqueeze(-1).expand_as(gate),
                os=out.os.unsqueeze(-1).expand_as(gate),
                tau=out.tau,
                l_pre=l_pre,
                mask=rows,
            )
        )
        return options.beta * l_pre
