"""TD(lambda) targets: hand-computed cases, truncation vs termination, padding."""

import pytest
import torch

from rsp_rllib.algorithms.qmix.torch import td_lambda_targets

GAMMA, LAMBDA = 0.9, 0.5


def _targets(r, term, filled, q, lam=LAMBDA):
    t = lambda x: torch.tensor(x, dtype=torch.float64)  # noqa: E731
    return td_lambda_targets(t(r), t(term), t(filled), t(q), GAMMA, lam)


def test_hand_computed_truncated_terminated_and_padded():
    out = _targets(
        r=[[1, 2, 3], [1, 2, 0], [1, 2, 0]],
        term=[[0, 0, 0], [0, 1, 0], [0, 0, 0]],
        filled=[[1, 1, 1], [1, 1, 0], [1, 1, 0]],
        q=[[10, 20, 30, 40], [10, 20, 30, 99], [10, 20, 30, 99]],
    )
    # Row 0: truncated at full length 3: bootstrap from Q_3 = 40.
    #   G2 = 3 + .9 * 40 = 39;  G1 = 2 + .9 * (.5 * 30 + .5 * 39) = 33.05
    #   G0 = 1 + .9 * (.5 * 20 + .5 * 33.05) = 24.8725
    # Row 1: terminated after 2 steps: no bootstrap, padding ignored.
    #   G1 = 2;  G0 = 1 + .9 * (.5 * 20 + .5 * 2) = 10.9
    # Row 2: truncated after 2 steps: bootstrap from its own final obs Q_2 = 30
    #   (not from the padded Q_3 = 99).
    #   G1 = 2 + .9 * 30 = 29;  G0 = 1 + .9 * (.5 * 20 + .5 * 29) = 23.05
    expected = [[24.8725, 33.05, 39.0], [10.9, 2.0, 0.0], [23.05, 29.0, 0.0]]
    torch.testing.assert_close(out, torch.tensor(expected, dtype=torch.float64))


def test_lambda_zero_is_one_step_and_one_is_monte_carlo():
    r, term, filled = [[1, 2, 3]], [[0, 0, 0]], [[1, 1, 1]]
    q = [[10, 20, 30, 40]]
    one_step = _targets(r, term, filled, q, lam=0.0)
    torch.testing.assert_close(
        one_step, torch.tensor([[1 + 18.0, 2 + 27.0, 3 + 36.0]], dtype=torch.float64)
    )
    mc = _targets(r, term, filled, q, lam=1.0)
    torch.testing.assert_close(
        mc, torch.tensor([[34.39, 37.1, 39.0]], dtype=torch.float64)
    )


def _pymarl2_td_lambda(rewards, terminated, mask, target_qs, gamma, td_lambda):
    """pymarl2's build_td_lambda_targets (per-agent dim dropped)."""
    ret = target_qs.new_zeros(*target_qs.shape)
    ret[:, -1] = target_qs[:, -1] * (1 - terminated.sum(1))
    for t in range(ret.shape[1] - 2, -1, -1):
        ret[:, t] = td_lambda * gamma * ret[:, t + 1] + mask[:, t] * (
            rewards[:, t]
            + (1 - td_lambda) * gamma * target_qs[:, t + 1] * (1 - terminated[:, t])
        )
    return ret[:, :-1]


def test_matches_pymarl2_on_unpadded_episodes():
    g = torch.Generator().manual_seed(0)
    b, t = 16, 9
    rewards = torch.randn(b, t, generator=g, dtype=torch.float64)
    terminated = torch.zeros(b, t, dtype=torch.float64)
    terminated[::2, -1] = 1.0  # Half end in a terminal state at the last step.
    mask = torch.ones(b, t, dtype=torch.float64)
    target_qs = torch.randn(b, t + 1, generator=g, dtype=torch.float64)
    ours = td_lambda_targets(rewards, terminated, mask, target_qs, 0.99, 0.6)
    ref = _pymarl2_td_lambda(rewards, terminated, mask, target_qs, 0.99, 0.6)
    torch.testing.assert_close(ours, ref)


def test_shape_error():
    with pytest.raises(ValueError, match=r"target_qs \[B, T\+1\]"):
        td_lambda_targets(
            torch.zeros(2, 3),
            torch.zeros(2, 3),
            torch.ones(2, 3),
            torch.zeros(2, 3),
            0.9,
            0.5,
        )
