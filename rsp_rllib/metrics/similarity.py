"""RSA (Rate of Same Action) and observation similarity os^t."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np


def rsa(actions: np.ndarray, alive: np.ndarray | None = None) -> np.ndarray:
    """Rate of Same Action per timestep: J^t = m / n.

    m is the largest number of agents taking the same action at t, n the number of
    (alive) agents. Values lie in {1/n, ..., 1}.

    Args:
        actions: Integer joint actions ``[T, n]`` (or ``[n]`` for one timestep).
        alive: Optional bool ``[T, n]`` (or ``[n]``); dead agents are excluded from
            both m and n. A timestep with no alive agent gets NaN.

    Returns:
        float64 ``[T]`` (or a 0-d array for a single timestep).
    """
    a = np.asarray(actions)
    single = a.ndim == 1
    if single:
        a = a[None]
    if a.ndim != 2:
        raise ValueError(f"rsa: expected actions [T, n], got shape {a.shape}")
    if not np.issubdtype(a.dtype, np.integer):
        raise ValueError(f"rsa: actions must be integers, got dtype {a.dtype}")
    if alive is None:
        live = np.ones(a.shape, dtype=bool)
    else:
        live = np.asarray(alive, dtype=bool).reshape(a.shape)
    # Pairwise equality among alive agents; the largest group size is the row max
    # of "how many alive agents share my action", taken over alive agents.
    same = (a[:, :, None] == a[:, None, :]) & live[:, None, :]
    counts = np.where(live, same.sum(-1), 0)
    n = live.sum(-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.where(n > 0, counts.max(-1) / np.maximum(n, 1), np.nan)
    return out[0] if single else out


def observation_similarity(
    obs: np.ndarray, alive: np.ndarray | None = None
) -> np.ndarray:
    """Observation similarity os^t: mean over features of the std across agents.

    Stack the n agents' observations into an n x L matrix, take the population
    standard deviation of each column across agents and average over the L columns.
    Lower means more similar.

    Args:
        obs: ``[T, n, L]`` (or ``[n, L]`` for one timestep).
        alive: Optional bool ``[T, n]``; dead agents are left out of the std.

    Returns:
        float64 ``[T]`` (or 0-d for a single timestep).
    """
    x = np.asarray(obs, dtype=np.float64)
    single = x.ndim == 2
    if single:
        x = x[None]
    if x.ndim != 3:
        raise ValueError(f"observation_similarity: expected [T, n, L], got {x.shape}")
    if alive is None:
        return (x.std(axis=1).mean(-1))[0] if single else x.std(axis=1).mean(-1)
    w = np.asarray(alive, dtype=np.float64).reshape(x.shape[:2])[..., None]
    n = w.sum(1)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = (x * w).sum(1) / n
        var = (((x - mean[:, None]) ** 2) * w).sum(1) / n
    out = np.sqrt(var).mean(-1)
    return out[0] if single else out


def alive_from_infos(infos: Sequence[Any], key: str) -> np.ndarray:
    """bool ``[T]``: each info's ``key`` flag (True where a task sets none).

    SMAC-style tasks keep dead agents in the episode and say ``{key: False}`` in
    their per-step info; every other task counts as all alive.
    """
    return np.fromiter(
        (bool(i.get(key, True)) if isinstance(i, dict) else True for i in infos),
        dtype=bool,
        count=len(infos),
    )
