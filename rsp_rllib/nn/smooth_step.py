"""The cubic smooth-step of DSelect-k (Hazimeh et al., 2021)."""

from __future__ import annotations

from typing import TypeVar

import numpy as np
import torch

ArrayT = TypeVar("ArrayT", np.ndarray, torch.Tensor)


def smooth_step(x: ArrayT, gamma: float) -> ArrayT:
    """Cubic smooth-step S(x) of width ``gamma``.

    S(x) = 0 for x <= -gamma/2, 1 for x >= gamma/2, and
    -2/gamma^3 * x^3 + 3/(2*gamma) * x + 1/2 in between. It is continuously
    differentiable, monotone non-decreasing, and reaches exactly 0 and 1.

    Args:
        x: Input of any shape (numpy array or torch tensor).
        gamma: Width of the transition region, > 0.

    Returns:
        S(x), same type, shape and dtype as ``x``.
    """
    if not gamma > 0:
        raise ValueError(f"smooth_step: gamma must be > 0, got {gamma!r}")
    half = gamma / 2.0
    cubic = -2.0 / gamma**3 * x**3 + 3.0 / (2.0 * gamma) * x + 0.5
    if isinstance(x, torch.Tensor):
        return torch.where(
            x <= -half,
            torch.zeros_like(x),
            torch.where(x >= half, torch.ones_like(x), cubic),
        )
    x = np.asarray(x)
    return np.where(x <= -half, 0.0, np.where(x >= half, 1.0, cubic)).astype(
        x.dtype if np.issubdtype(x.dtype, np.floating) else np.float64
    )
