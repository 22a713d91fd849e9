"""QMIX, VDN and QMIX-RSP on RLlib's new API stack (custom Algorithm and Learner).

>>> from rsp_rllib.algorithms.qmix import QMIXConfig
>>> algo = QMIXConfig().task("builtin/same_action").build_algo()
"""

from rsp_rllib.algorithms.qmix.env_runner import QMIXEnvRunner
from rsp_rllib.algorithms.qmix.qmix import QMIX, QMIXConfig
from rsp_rllib.algorithms.qmix.qmix_learner import QMIXLearner, build_train_batch
from rsp_rllib.algorithms.qmix.replay import EpisodeReplayBuffer, JointEpisode
from rsp_rllib.nn.mixers import Mixer, QMixer, VDNMixer

__all__ = [
    "QMIX",
    "EpisodeReplayBuffer",
    "JointEpisode",
    "Mixer",
    "QMIXConfig",
    "QMIXEnvRunner",
    "QMIXLearner",
    "QMixer",
    "VDNMixer",
    "build_train_batch",
]
