"""The private names of RLlib 2.60 this package relies on, in one place.

RLlib offers no public accessor for these; each function below reads one of them,
and ``tests/algorithms/test_rllib_private.py`` pins every one against the pinned
Ray version, so an upgrade that renames one fails there, not somewhere deep in a
run.

* ``AlgorithmConfig._env_to_module_connector`` / ``._module_to_env_connector`` /
  ``._learner_connector``: where ``config.env_runners(env_to_module_connector=f)``
  and friends store the user's connector factories (``enable_rsp`` chains them
  after its own pieces; ``ArrayEnvRunner`` refuses them with the fix named).
* ``Learner._learner_connector``: the learner's connector pipeline
  (``RSPPPOTorchLearner`` swaps RLlib's GAE piece for ``MAPPOAdvantages`` and
  checkpoints the preference target's running statistics it holds).
* ``ray.tune.registry._global_registry``: the env creators ``register_env`` stored
  (to read a registered env's agents).
* ``AddTimeDimToBatchAndZeroPad._as_learner_connector`` / ``._get_max_seq_len``:
  read by its subclass ``rsp_rllib.connectors.time_dim.FastAddTimeDimToBatchAndZeroPad``
  (which re-implements the piece's learner branch; its tests compare the two pieces'
  batches, so a changed branch upstream fails there too).
* ``ray.rllib.env.single_agent_episode._REWARDS_BOX_SPACE``: the space of an
  episode's rewards buffer (``ArrayEnvRunner`` builds numpy episodes from arrays,
  and its test compares them with the ones RLlib's constructor builds).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

__all__ = [
    "learner_connector",
    "registered_env_creator",
    "rewards_box_space",
    "user_connector_factories",
]


def user_connector_factories(config: Any) -> dict[str, Callable | None]:
    """The user's connector factories of an AlgorithmConfig:
    ``{"env_to_module", "module_to_env", "learner"}`` (None where none is set)."""
    return {
        "env_to_module": config._env_to_module_connector,
        "module_to_env": config._module_to_env_connector,
        "learner": config._learner_connector,
    }


def learner_connector(learner: Any) -> Any:
    """A built Learner's learner-connector pipeline (None without one)."""
    return learner._learner_connector


def registered_env_creator(name: str) -> Callable | None:
    """The creator ``ray.tune.register_env(name, ...)`` stored, None if none."""
    from ray.tune.registry import ENV_CREATOR, _global_registry

    if _global_registry.contains(ENV_CREATOR, name):
        return _global_registry.get(ENV_CREATOR, name)
    return None


def rewards_box_space() -> Any:
    """The gym space RLlib gives a SingleAgentEpisode's rewards buffer."""
    from ray.rllib.env import single_agent_episode

    return single_agent_episode._REWARDS_BOX_SPACE
