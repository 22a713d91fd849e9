"""The train batch an algorithm's local learner builds from sampled episodes."""

from __future__ import annotations

from typing import Any

from rsp_rllib import constants as C


def learner_batch(algo: Any, episodes: list) -> tuple[Any, dict]:
    """``(learner, batch)``: the local learner and its learner connector's output for
    ``episodes``, the shared module's part."""
    learner = algo.learner_group._learner
    batch = learner._learner_connector(
        rl_module=learner.module,
        batch={},
        episodes=episodes,
        shared_data={},
        metrics=learner.metrics,
    )
    return learner, batch[C.SHARED_MODULE_ID]
