"""Action selection from Q-values with availability masks (plain torch, no Ray)."""

from __future__ import annotations

import torch


def _available(q: torch.Tensor, avail: torch.Tensor | None) -> torch.Tensor:
    """Bool ``[..., A]`` of usable actions; a row with none available allows all."""
    if avail is None:
        return torch.ones_like(q, dtype=torch.bool)
    if avail.shape != q.shape:
        raise ValueError(
            f"avail_actions {tuple(avail.shape)} must match q {tuple(q.shape)}"
        )
    ok = avail > 0
    return ok | ~ok.any(-1, keepdim=True)


def masked_argmax(q: torch.Tensor, avail: torch.Tensor | None) -> torch.Tensor:
    """Greedy action among the available ones.

    Args:
        q: Q-values ``[..., A]``.
        avail: 1/0 (or bool) availability ``[..., A]``, or None (all available).
            A row with no available action is treated as all available.

    Returns:
        int64 ``[...]``: argmax of q over available actions (never an unavailable
        one unless the row has none).
    """
    ok = _available(q, avail)
    return q.masked_fill(~ok, float("-inf")).argmax(-1)


def random_available(
    avail: torch.Tensor, generator: torch.Generator | None = None
) -> torch.Tensor:
    """A uniformly random available action per row.

    Args:
        avail: 1/0 availability ``[..., A]``; a row with none allows all.
        generator: Optional torch RNG.

    Returns:
        int64 ``[...]``.
    """
    ok = _available(avail, avail).to(torch.float32)
    flat = ok.reshape(-1, ok.shape[-1])
    return torch.multinomial(flat, 1, generator=generator).view(ok.shape[:-1])


def epsilon_greedy(
    q: torch.Tensor,
    avail: torch.Tensor | None,
    epsilon: float,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """pymarl's epsilon-greedy: with probability epsilon a random available action.

    Args:
        q: Q-values ``[..., A]``.
        avail: Availability ``[..., A]`` or None.
        epsilon: Exploration rate in [0, 1].
        generator: Optional torch RNG.

    Returns:
        int64 ``[...]``; unavailable actions are never chosen.
    """
    greedy = masked_argmax(q, avail)
    if epsilon <= 0.0:
        return greedy
    mask = torch.ones_like(q) if avail is None else avail
    rand = random_available(mask, generator)
    pick = torch.rand(greedy.shape, generator=generator, device=q.device) < epsilon
    return torch.where(pick, rand, greedy)


def linear_epsilon(t: float, start: float, finish: float, anneal_steps: int) -> float:
    """Linear decay from ``start`` to ``finish`` over ``anneal_steps``, then flat.

    Args:
        t: Env steps sampled so far.
        start: Epsilon at t = 0.
        finish: Epsilon from ``t = anneal_steps`` on.
        anneal_steps: Length of the decay (0: ``finish`` from the start).
    """
    if anneal_steps <= 0:
        return float(finish)
    frac = min(max(float(t), 0.0) / anneal_steps, 1.0)
    return float(start + (finish - start) * frac)
