"""Checking a task factory's ``env_config`` against its accepted keys."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any


def merged_env_config(
    task: str, env_config: Mapping[str, Any], defaults: Mapping[str, Any]
) -> dict[str, Any]:
    """``defaults`` updated with ``env_config``.

    Raises:
        ValueError: naming the task, the unknown keys and the accepted ones, if
            ``env_config`` has a key that ``defaults`` does not.
    """
    unknown = sorted(set(env_config) - set(defaults), key=str)
    if unknown:
        raise ValueError(
            f"Unknown env_config key(s) {unknown} for {task}; accepted keys: "
            f"{sorted(defaults)}."
        )
    return {**defaults, **env_config}
