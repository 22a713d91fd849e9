import pytest
import torch

from rsp_rllib.nn import MLP, GateNetwork, PerAgentMLP, mix_outputs


def test_mlp_shapes():
    assert MLP(5, [8, 8], 3)(torch.zeros(4, 5)).shape == (4, 3)
    trunk = MLP(5, [8, 6])
    assert trunk(torch.zeros(4, 5)).shape == (4, 6) and trunk.out_dim == 6


def test_mlp_rejects_bad_activation():
    with pytest.raises(ValueError, match="unknown activation 'gelu2'"):
        MLP(3, [4], 2, activation="gelu2")


def test_per_agent_mlp_rows_use_their_agents_network():
    torch.manual_seed(0)
    net = PerAgentMLP(4, [8], 3, n_agents=3)
    x = torch.randn(6, 4)
    idx = torch.tensor([0, 1, 2, 2, 1, 0])
    out = net(x, idx)
    for b in range(6):
        alone = net(x[b : b + 1], idx[b : b + 1])
        torch.testing.assert_close(out[b], alone[0])
    # Same input, different agents -> different outputs (no sharing).
    same = net(x[:1].repeat(3, 1), torch.arange(3))
    assert not torch.allclose(same[0], same[1])


def test_per_agent_linear_head_equals_each_agents_own_layer():
    torch.manual_seed(0)
    net = PerAgentMLP(4, [], 3, n_agents=3)
    x = torch.randn(7, 4)
    idx = torch.tensor([2, 0, 1, 1, 0, 2, 2])
    lin = net.net[0]
    expected = torch.stack(
        [x[b] @ lin.weight[idx[b]] + lin.bias[idx[b], 0] for b in range(7)]
    )
    torch.testing.assert_close(net(x, idx), expected)


def test_individual_head_gets_no_gradient_from_other_agents():
    torch.manual_seed(0)
    net = PerAgentMLP(4, [], 3, n_agents=3)
    x = torch.randn(10, 4)
    idx = torch.full((10,), 1)
    net(x, idx).sum().backward()
    w = net.net[0].weight.grad  # [n_agents, in, out]
    assert torch.count_nonzero(w[0]) == 0 and torch.count_nonzero(w[2]) == 0
    assert torch.count_nonzero(w[1]) > 0


def test_per_agent_mlp_shape_errors():
    net = PerAgentMLP(4, [], 3, n_agents=2)
    with pytest.raises(ValueError, match="expected x"):
        net(torch.zeros(5, 4), torch.zeros(4, dtype=torch.long))


def test_gate_in_unit_interval():
    g = GateNetwork(5, [8])(torch.randn(100, 5) * 100)
    assert g.shape == (100,) and torch.all((g >= 0) & (g <= 1))


def test_mixture_endpoints_and_sum():
    s, i = torch.randn(4, 3), torch.randn(4, 3)
    torch.testing.assert_close(mix_outputs(s, i, torch.zeros(4)), s)
    torch.testing.assert_close(mix_outputs(s, i, torch.ones(4)), i)
    torch.testing.assert_close(mix_outputs(s, i, None), s + i)
    torch.testing.assert_close(
        mix_outputs(s, i, torch.full((4,), 0.25)), 0.75 * s + 0.25 * i
    )
    with pytest.raises(ValueError, match="same shape"):
        mix_outputs(s, torch.zeros(4, 2), None)


def test_split_linear_from_linears_keeps_weights_and_checks_widths():
    from torch import nn

    from rsp_rllib.nn import SplitLinear

    a, b = nn.Linear(4, 3), nn.Linear(4, 2)
    fused = SplitLinear.from_linears([a, b])
    x = torch.randn(5, 4)
    out_a, out_b = fused(x)
    torch.testing.assert_close(out_a, a(x))
    torch.testing.assert_close(out_b, b(x))
    with pytest.raises(ValueError, match=r"same input width, got in_features \[3, 4\]"):
        SplitLinear.from_linears([a, nn.Linear(3, 2)])
