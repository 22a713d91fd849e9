"""RLlib RLModules with the input/output contract of RLlib's default PPO module."""

from rsp_rllib.rl_modules.actor_critic import (
    IndividualPolicyModule,
    MultiAgentActorCriticModule,
    RSPPolicyModule,
    SharedPolicyModule,
)

__all__ = [
    "IndividualPolicyModule",
    "MultiAgentActorCriticModule",
    "RSPPolicyModule",
    "SharedPolicyModule",
]
