"""Diverging-loss check shared by the MAPPO and QMIX learners.

A NaN / inf loss would otherwise step the optimizer into NaN weights, and training
would go on with a silently dead model. The learners call :func:`check_finite_loss`
on every minibatch loss before the backward pass and
:func:`check_finite_gradients` before every optimizer step (MAPPO also checks its
ValueNorm statistics); each raises :class:`TrainingDivergedError` (a
``FloatingPointError``), which ends ``Algorithm.train()`` and so the Tune trial,
with a message saying what diverged.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import torch


class TrainingDivergedError(FloatingPointError):
    """The training loss became NaN or infinite."""


def _value(x: Any) -> float:
    return float(x.detach().float().mean()) if torch.is_tensor(x) else float(x)


def check_finite_loss(
    loss: torch.Tensor,
    *,
    module_id: str,
    algo: str,
    parts: Mapping[str, Any] | None = None,
) -> None:
    """Raises ``TrainingDivergedError`` if ``loss`` (a scalar tensor) is NaN / inf.

    Args:
        loss: The total loss of one module and minibatch, shape ``[]``.
        module_id: The module it trains (named in the message).
        algo: "MAPPO" or "QMIX" (named in the message).
        parts: Named loss components / statistics to show (tensors or floats).

    Raises:
        TrainingDivergedError: If the loss is not finite.
    """
    value = float(loss.detach())
    if math.isfinite(value):
        return
    shown = ", ".join(f"{k}={_value(v):.4g}" for k, v in (parts or {}).items())
    raise TrainingDivergedError(
        f"{algo} training diverged: the loss of module {module_id!r} is {value} "
        f"({shown or 'no components'}). No optimizer step was taken. Typical causes: "
        "too high a learning rate, unscaled rewards or observations (very large "
        "values), or no gradient clipping; resume from the last checkpoint with a "
        "lower lr or scaled rewards."
    )


def check_finite_gradients(
    gradients: Mapping[Any, torch.Tensor | None], *, algo: str
) -> None:
    """Raises ``TrainingDivergedError`` if any gradient holds NaN / inf.

    A finite loss can still overflow in the backward pass; clipping an infinite
    norm then writes NaN into every parameter. Checked before the optimizer step.

    Args:
        gradients: ``{param ref: grad}`` as RLlib's ``apply_gradients`` gets them.
        algo: "MAPPO" or "QMIX" (named in the message).

    Raises:
        TrainingDivergedError: If a gradient is not finite.
    """
    grads = [g for g in gradients.values() if g is not None]
    if not grads:
        return
    norms = torch.stack([g.detach().abs().amax() for g in grads])
    if bool(torch.isfinite(norms).all()):
        return
    bad = int((~torch.isfinite(norms)).sum())
    raise TrainingDivergedError(
        f"{algo} training diverged: {bad} of {len(grads)} gradient tensors hold NaN "
        "or inf. No optimizer step was taken. Typical causes: too high a learning "
        "rate or unscaled rewards / observations; resume from the last checkpoint "
        "with a lower lr or scaled rewards."
    )
