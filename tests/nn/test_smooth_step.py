import numpy as np
import pytest
import torch

from rsp_rllib.nn import smooth_step


@pytest.mark.parametrize("gamma", [0.1, 1.0, 4.0])
def test_exact_zero_and_one_outside_the_band(gamma):
    x = torch.tensor([-10.0, -gamma / 2, -gamma / 2 - 1e-6, gamma / 2, 10.0])
    y = smooth_step(x, gamma)
    assert y.tolist() == [0.0, 0.0, 0.0, 1.0, 1.0]


def test_midpoint_and_monotone():
    x = torch.linspace(-2, 2, 2001)
    y = smooth_step(x, 2.0)
    assert y[1000].item() == pytest.approx(0.5)
    assert torch.all(y[1:] >= y[:-1])
    assert torch.all((y >= 0) & (y <= 1))


def test_continuous_at_band_edges():
    g = 1.0
    eps = 1e-6
    for edge, value in [(-g / 2, 0.0), (g / 2, 1.0)]:
        inside = smooth_step(
            torch.tensor([edge + (eps if value == 0 else -eps)], dtype=torch.float64), g
        )
        assert inside.item() == pytest.approx(value, abs=1e-5)


def test_numpy_matches_torch():
    x = np.linspace(-1, 1, 101)
    np.testing.assert_allclose(
        smooth_step(x, 1.3), smooth_step(torch.from_numpy(x), 1.3).numpy(), atol=1e-12
    )


@pytest.mark.parametrize("gamma", [0.0, -1.0])
def test_bad_gamma(gamma):
    with pytest.raises(ValueError, match="gamma must be > 0"):
        smooth_step(np.zeros(3), gamma)
