"""rsp_rllib: RSP (Revising Shared Policy) for cooperative multi-agent RL on RLlib.

Importing this package is cheap and has no side effects: each entry point below
is imported on first use. Main entry points:

* ``rsp_rllib.MAPPOConfig`` / ``rsp_rllib.MAPPO``: MAPPO with ``.rsp(...)``;
* ``rsp_rllib.QMIXConfig`` / ``rsp_rllib.QMIX``: QMIX (or VDN with
  ``mixer=rsp_rllib.VDNMixer``) with ``.rsp(...)``;
* ``rsp_rllib.enable_rsp(config, ...)``: revise an existing multi-agent PPOConfig;
* ``rsp_rllib.RSPPolicyModule`` / ``rsp_rllib.RSPRecurrentQModule``: the RLModules
  themselves (MAPPO's actor-critic, QMIX's GRU Q-network);
* ``rsp_rllib.RSPMetricsCallback``: RSA / os / win-rate metrics;
* ``rsp_rllib.load_module`` / ``rsp_rllib.greedy_actions``: a trained module from a
  checkpoint and its greedy actions, without Ray.
"""

import importlib
from typing import Any

#: Public name -> module defining it; imported on first access (PEP 562), so
#: ``import rsp_rllib`` loads neither torch nor ray.rllib until one is used.
_EXPORTS = {
    "MAPPO": "rsp_rllib.algorithms.mappo",
    "MAPPOConfig": "rsp_rllib.algorithms.mappo",
    "RSPPPOTorchLearner": "rsp_rllib.algorithms.mappo",
    "QMIX": "rsp_rllib.algorithms.qmix",
    "QMIXConfig": "rsp_rllib.algorithms.qmix",
    "QMixer": "rsp_rllib.algorithms.qmix",
    "VDNMixer": "rsp_rllib.algorithms.qmix",
    "RSPOptions": "rsp_rllib.algorithms.rsp_options",
    "RSPMetricsCallback": "rsp_rllib.callbacks",
    "enable_rsp": "rsp_rllib.enable",
    "greedy_actions": "rsp_rllib.checkpoints",
    "load_module": "rsp_rllib.checkpoints",
    "IndividualPolicyModule": "rsp_rllib.rl_modules",
    "RSPPolicyModule": "rsp_rllib.rl_modules",
    "RSPRecurrentQModule": "rsp_rllib.rl_modules",
    "SharedPolicyModule": "rsp_rllib.rl_modules",
    "SharedRecurrentQModule": "rsp_rllib.rl_modules",
}


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'rsp_rllib' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted([*globals(), *_EXPORTS])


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
    "greedy_actions",
    "load_module",
]
