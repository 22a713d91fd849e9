"""rsp_rllib: RSP (Revising Shared Policy) for cooperative multi-agent RL on RLlib.

Importing this package has no side effects beyond registering the built-in task
specs. Main entry points:

* ``rsp_rllib.MAPPOConfig`` / ``rsp_rllib.MAPPO``: MAPPO with ``.rsp(...)``;
* ``rsp_rllib.QMIXConfig`` / ``rsp_rllib.QMIX``: QMIX (or VDN with
  ``mixer=rsp_rllib.VDNMixer``) with ``.rsp(...)``;
* ``rsp_rllib.enable_rsp(config, ...)``: revise an existing multi-agent PPOConfig;
* ``rsp_rllib.RSPPolicyModule`` / ``rsp_rllib.RSPRecurrentQModule``: the RLModules
  themselves (MAPPO's actor-critic, QMIX's GRU Q-network);
* ``rsp_rllib.RSPMetricsCallback``: RSA / os / win-rate metrics.
"""

from rsp_rllib.algorithms.mappo import MAPPO, MAPPOConfig, RSPPPOTorchLearner
from rsp_rllib.algorithms.qmix import QMIX, QMIXConfig, QMixer, VDNMixer
from rsp_rllib.algorithms.rsp_options import RSPOptions
from rsp_rllib.callbacks import RSPMetricsCallback
from rsp_rllib.enable import enable_rsp
from rsp_rllib.rl_modules import (
    IndividualPolicyModule,
    RSPPolicyModule,
    RSPRecurrentQModule,
    SharedPolicyModule,
    SharedRecurrentQModule,
)

__version__ = "0.1.0"

__all__ = [
    "MAPPO",
    "IndividualPolicyModule",
    "MAPPOConfig",
    "QMIX",
    "QMIXConfig",
    "QMixer",
    "RSPMetricsCallback",
    "RSPOptions",
    "RSPPPOTorchLearner",
    "RSPPolicyModule",
    "RSPRecurrentQModule",
    "SharedPolicyModule",
    "SharedRecurrentQModule",
    "VDNMixer",
    "enable_rsp",
]
