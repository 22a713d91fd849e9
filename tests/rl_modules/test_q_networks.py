"""The QMIX module's train-pass input groups (plain torch, no Ray)."""

from __future__ import annotations

import torch

from rsp_rllib.rl_modules.q_networks import _JointInputs, merge_equal_lengths


def _inputs(lengths: list[int], t1: int) -> _JointInputs:
    """Joint inputs of episodes with ``lengths`` steps, padded to ``t1 - 1``."""
    b, n, obs_dim = len(lengths), 3, 5
    mask = (torch.arange(t1 - 1)[None, :] < torch.tensor(lengths)[:, None]).float()
    x = torch.randn(b, t1, n, obs_dim)
    return _JointInputs(x, None, mask, {"h": torch.zeros(1, 4)}, 2)


def test_equal_length_episodes_run_as_one_ungathered_group():
    """MPE: every episode as long as the batch, so one group, no gather."""
    inputs = _inputs([25] * 16, 26)
    assert len(inputs.groups) == 1
    episodes, rows, _, _ = inputs.groups[0]
    assert episodes is None and tuple(rows.shape) == (16 * 3, 26, 5)


def test_mixed_lengths_keep_their_groups_and_merge_equal_neighbours():
    # 16 episodes, 4 buckets of 4: the two shortest buckets both last 5 steps.
    lengths = [4] * 8 + [9] * 4 + [19] * 4
    inputs = _inputs(lengths, 20)
    spans = [(int(e.numel()), r.shape[1]) for e, r, _, _ in inputs.groups]
    assert spans == [(8, 5), (4, 10), (4, 20)]
    covered = torch.cat([e for e, _, _, _ in inputs.groups]).sort().values
    assert covered.tolist() == list(range(16))


def test_merge_keeps_unequal_groups_and_a_partial_full_length_group():
    a, b_, c = torch.tensor([0, 1]), torch.tensor([2, 3]), torch.tensor([4])
    assert [
        (g.tolist(), t) for g, t in merge_equal_lengths([(a, 3), (b_, 7)], 4, 7)
    ] == [
        ([0, 1], 3),
        ([2, 3], 7),
    ]
    merged = merge_equal_lengths([(a, 7), (b_, 7)], 5, 7)  # Episode 4 missing.
    assert [(g.tolist(), t) for g, t in merged] == [([0, 1, 2, 3], 7)]
    assert merge_equal_lengths([(a, 7), (b_, 7), (c, 7)], 5, 7) == [(None, 7)]
