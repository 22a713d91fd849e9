"""Factories for the Multi-Agent Particle Environments (``mpe2`` package).

``mpe2`` is imported lazily inside each factory so that importing
:mod:`rsp_rllib.envs` stays cheap.
"""

from __future__ import annotations

from typing import Any

from pettingzoo import ParallelEnv

from rsp_rllib.envs.env_config import merged_env_config

__all__ = ["SIMPLE_SPREAD_DEFAULTS", "simple_spread"]

#: Accepted ``env_config`` keys of :func:`simple_spread` and their defaults.
SIMPLE_SPREAD_DEFAULTS: dict[str, Any] = {
    "N": 3,
    "local_ratio": 0.5,
    "max_cycles": 25,
}


def simple_spread(env_config: dict[str, Any]) -> ParallelEnv:
    """Builds MPE ``simple_spread_v3`` as a PettingZoo ``ParallelEnv``.

    ``N`` agents must cover ``N`` landmarks while avoiding collisions. Discrete
    actions (``Discrete(5)``); with ``N=3`` each agent observes float32 ``[18]`` and
    ``env.state()`` is float32 ``[54]``. The task has no win condition. Episodes are
    truncated after ``max_cycles`` steps.

    Args:
        env_config: Overrides of :data:`SIMPLE_SPREAD_DEFAULTS` (``N``,
            ``local_ratio``, ``max_cycles``).

    Returns:
        ``mpe2.simple_spread_v3.parallel_env(N=..., local_ratio=...,
        max_cycles=..., continuous_actions=False)`` without its two checking
        wrappers: PettingZoo's ``aec_to_parallel`` of the ``raw_env``. The
        order-enforcing and action-bounds wrappers are a large share of a step's
        time (results/bench/mpe_wrapper_cost.md);
        :class:`~rsp_rllib.envs.RSPMultiAgentEnv` resets before stepping and
        rejects actions outside the action space itself. Same observations,
        rewards and seeding (tested).

    Raises:
        ValueError: If ``env_config`` has a key other than the accepted ones.
        ImportError: If ``mpe2`` is not installed.
    """
    kwargs = merged_env_config("mpe/simple_spread", env_config, SIMPLE_SPREAD_DEFAULTS)
    try:
        from mpe2 import simple_spread_v3
    except ImportError as err:
        raise ImportError(
            "mpe/simple_spread needs the mpe2 package: `pip install mpe2`. (The "
            "Multi-Agent Particle Environments moved from pettingzoo.mpe to the "
            "separate mpe2 package.)"
        ) from err
    from pettingzoo.utils.conversions import aec_to_parallel

    return aec_to_parallel(simple_spread_v3.raw_env(**kwargs, continuous_actions=False))
