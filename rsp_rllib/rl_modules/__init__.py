"""RLlib RLModules: MAPPO's actor-critics (the input/output contract of RLlib's
default PPO module) and QMIX's GRU agent Q-networks (+ the learner-only mixer)."""

from rsp_rllib.rl_modules.actor_critic import (
    IndividualPolicyModule,
    MultiAgentActorCriticModule,
    RSPPolicyModule,
    SharedPolicyModule,
)
from rsp_rllib.rl_modules.q_networks import (
    MixerModule,
    RecurrentQModule,
    RSPRecurrentQModule,
    SharedRecurrentQModule,
)

__all__ = [
    "IndividualPolicyModule",
    "MixerModule",
    "MultiAgentActorCriticModule",
    "RSPPolicyModule",
    "RSPRecurrentQModule",
    "RecurrentQModule",
    "SharedPolicyModule",
    "SharedRecurrentQModule",
]
