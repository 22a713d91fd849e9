"""Framework-agnostic QMIX learner logic: target syncing, train batch, RSP target.

The torch loss lives in ``torch/qmix_torch_learner.py``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from ray.rllib.core.columns import Columns
from ray.rllib.core.learner.learner import Learner
from ray.rllib.core.learner.utils import update_target_network
from ray.rllib.core.rl_module.apis import TargetNetworkAPI
from ray.rllib.policy.sample_batch import MultiAgentBatch, SampleBatch
from ray.rllib.utils.annotations import override
from ray.rllib.utils.metrics import (
    NUM_ENV_STEPS_SAMPLED_LIFETIME,
    NUM_EPISODES_LIFETIME,
)

from rsp_rllib import constants as C
from rsp_rllib.algorithms import rsp_core
from rsp_rllib.algorithms.qmix import replay as R

#: Key of the QMIX learner's own state inside ``Learner.get_state()``.
_STATE_KEY = "qmix_learner"


def build_train_batch(
    sample: dict[str, np.ndarray],
    *,
    time_limit_terminal: bool = False,
    reward_scale: float = 1.0,
) -> MultiAgentBatch:
    """The learner's joint train batch from ``EpisodeReplayBuffer.sample()``.

    ``reward_scale`` multiplies the team rewards (QMIX's ``reward_scale``).

    With ``time_limit_terminal`` the last step of every episode counts as terminal
    (truncated ones too: no bootstrap from their final state).

    One row per episode under the agent module id (see ``rsp_rllib.constants``):
    ``Columns.OBS`` ``{OBS_KEY: [B, T+1, n, L], ACTION_MASK_KEY: [B, T+1, n, A]}``,
    ``STATE_KEY`` ``[B, T+1, S]`` (when stored), ``Columns.ACTIONS`` ``[B, T, n]``,
    ``Columns.REWARDS`` ``[B, T]``, ``Columns.TERMINATEDS`` ``[B, T]``,
    ``Columns.LOSS_MASK`` ``[B, T]`` and, when a sampled episode had a dead agent,
    ``rsp_alive`` ``[B, T+1, n]``.
    """
    terminated = sample[R.TERMINATED]
    if time_limit_terminal:
        terminated = terminated.copy()
        lengths = sample[R.LENGTHS]
        terminated[np.arange(lengths.shape[0]), lengths - 1] = 1.0
    data: dict[str, Any] = {
        Columns.OBS: {C.OBS_KEY: sample[R.OBS], C.ACTION_MASK_KEY: sample[R.AVAIL]},
        Columns.ACTIONS: sample[R.ACTIONS],
        Columns.REWARDS: (
            sample[R.REWARD]
            if reward_scale == 1.0
            else (sample[R.REWARD] * np.float32(reward_scale))
        ),
        Columns.TERMINATEDS: terminated,
        Columns.LOSS_MASK: sample[R.FILLED],
    }
    if R.ALIVE in sample:
        data[C.ALIVE] = sample[R.ALIVE]
    if R.STATE in sample:
        data[C.STATE_KEY] = sample[R.STATE]
    return MultiAgentBatch(
        {C.SHARED_MODULE_ID: SampleBatch(data)},
        env_steps=int(sample[R.LENGTHS].sum()),
    )


class QMIXLearner(Learner):
    """Creates and syncs target networks; keeps RSP's preference target.

    Target networks (agent network and mixer, both ``TargetNetworkAPI``) are
    copied from the main networks every ``config.target_update_interval`` episodes
    sampled (pymarl's rule, counted from ``timesteps[NUM_EPISODES_LIFETIME]`` that
    ``QMIX.training_step`` passes to ``update()``).
    """

    @override(Learner)
    def build(self) -> None:
        super().build()
        self.module.foreach_module(
            lambda mid, mod: (
                mod.make_target_networks()
                if isinstance(mod, TargetNetworkAPI)
                else None
            )
        )
        self._last_target_update_episode = 0
        self._num_target_updates = 0
        #: RSP's preference target and its running statistics (None without RSP).
        self.rsp_target = rsp_core.preference_target_from_config(self.config)

    @override(Learner)
    def rl_module_required_apis(self) -> list[type]:
        return [TargetNetworkAPI]

    def update_target_networks(self) -> None:
        """Copies every main network into its target (tau = 1)."""
        for mid in self.module.keys():
            module = self.module[mid].unwrapped()
            if isinstance(module, TargetNetworkAPI):
                for main, target in module.get_target_network_pairs():
                    update_target_network(main_net=main, target_net=target, tau=1.0)
        self._num_target_updates += 1

    @override(Learner)
    def after_gradient_based_update(self, *, timesteps: dict[str, Any]) -> None:
        super().after_gradient_based_update(timesteps=timesteps)
        episodes = int(timesteps.get(NUM_EPISODES_LIFETIME, 0))
        interval = self.config.target_update_interval
        if episodes - self._last_target_update_episode >= interval:
            self.update_target_networks()
            self._last_target_update_episode = episodes
        module = self.module[C.SHARED_MODULE_ID].unwrapped()
        env_steps = timesteps.get(NUM_ENV_STEPS_SAMPLED_LIFETIME, 0) or 0
        self.metrics.log_dict(
            {
                C.EPSILON: module.epsilon_at(env_steps),
                C.NUM_TARGET_UPDATES: self._num_target_updates,
            },
            key=C.SHARED_MODULE_ID,
            window=1,
        )

    @override(Learner)
    def get_state(self, components=None, *, not_components=None, **kwargs) -> dict:
        state = super().get_state(components, not_components=not_components, **kwargs)
        state[_STATE_KEY] = {
            "last_target_update_episode": self._last_target_update_episode,
            "num_target_updates": self._num_target_updates,
        }
        if self.rsp_target is not None:
            state[_STATE_KEY]["pref_target"] = self.rsp_target.get_state()
        return state

    @override(Learner)
    def set_state(self, state: dict) -> None:
        own = state.get(_STATE_KEY)
        super().set_state({k: v for k, v in state.items() if k != _STATE_KEY})
        if own is not None:
            self._last_target_update_episode = int(own["last_target_update_episode"])
            self._num_target_updates = int(own["num_target_updates"])
            if self.rsp_target is not None:
                if "pref_target" not in own:
                    raise ValueError(
                        "QMIX checkpoint holds no RSP preference-target state (it "
                        "was written without RSP, or by an older rsp_rllib): "
                        "restore into an algorithm built with the checkpoint's "
                        "config"
                    )
                self.rsp_target.set_state(own["pref_target"])
