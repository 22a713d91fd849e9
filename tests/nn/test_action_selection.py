import pytest
import torch

from rsp_rllib.nn.action_selection import (
    epsilon_greedy,
    linear_epsilon,
    masked_argmax,
    random_available,
)


def test_masked_argmax_never_picks_unavailable_actions():
    q = torch.tensor([[5.0, 1.0, 2.0], [0.0, 9.0, -1.0]])
    avail = torch.tensor([[0.0, 1.0, 1.0], [1.0, 0.0, 1.0]])
    assert masked_argmax(q, avail).tolist() == [2, 0]
    assert masked_argmax(q, None).tolist() == [0, 1]


def test_row_without_available_action_falls_back_to_all():
    q = torch.tensor([[1.0, 3.0]])
    assert masked_argmax(q, torch.zeros(1, 2)).tolist() == [1]


@pytest.mark.parametrize("epsilon", [0.0, 0.5, 1.0])
def test_epsilon_greedy_respects_masks(epsilon):
    g = torch.Generator().manual_seed(0)
    q = torch.randn(2000, 5, generator=g)
    avail = (torch.rand(2000, 5, generator=g) > 0.5).float()
    avail[:, 3] = 1.0  # At least one available action per row.
    a = epsilon_greedy(q, avail, epsilon, generator=g)
    assert (avail.gather(1, a.unsqueeze(1)) == 1).all()
    greedy = masked_argmax(q, avail)
    frac_greedy = (a == greedy).float().mean().item()
    if epsilon == 0.0:
        assert frac_greedy == 1.0
    elif epsilon == 1.0:
        assert frac_greedy < 0.6


def test_random_available_is_uniform_over_available():
    g = torch.Generator().manual_seed(0)
    avail = torch.tensor([[1.0, 0.0, 1.0, 0.0]]).repeat(4000, 1)
    a = random_available(avail, g)
    counts = torch.bincount(a, minlength=4)
    assert counts[1] == 0 and counts[3] == 0
    assert abs(counts[0].item() - 2000) < 200


def test_linear_epsilon():
    assert linear_epsilon(0, 1.0, 0.05, 100_000) == 1.0
    assert linear_epsilon(50_000, 1.0, 0.05, 100_000) == pytest.approx(0.525)
    assert linear_epsilon(10**7, 1.0, 0.05, 100_000) == pytest.approx(0.05)
    assert linear_epsilon(5, 1.0, 0.1, 0) == 0.1
