import pytest
import torch

from rsp_rllib.nn.recurrent import (
    H_INDIVIDUAL,
    H_SHARED,
    RecurrentQNetwork,
    RSPRecurrentQNetwork,
)


def _state(net, b):
    return {k: v.expand(b, -1) for k, v in net.initial_state().items()}


def test_recurrent_q_network_shapes_and_step_equivalence():
    torch.manual_seed(0)
    net = RecurrentQNetwork(5, 4, 3, hidden=16)
    obs = torch.randn(6, 7, 5)
    idx = torch.arange(3).repeat(2).unsqueeze(1).expand(6, 7)
    q, state, extra = net(obs, idx, _state(net, 6))
    assert q.shape == (6, 7, 4) and state[H_SHARED].shape == (6, 16) and extra == {}
    # Unrolling one step at a time gives the same Q-values (the env-runner path).
    s = _state(net, 6)
    for t in range(7):
        q_t, s, _ = net(obs[:, t : t + 1], idx[:, t : t + 1], s)
        torch.testing.assert_close(q_t[:, 0], q[:, t])


def test_agent_id_onehot_changes_outputs():
    torch.manual_seed(0)
    net = RecurrentQNetwork(5, 4, 3, hidden=16, agent_id_onehot=True)
    obs = torch.randn(1, 2, 5).repeat(3, 1, 1)
    q, _, _ = net(obs, torch.arange(3).unsqueeze(1).expand(3, 2), _state(net, 3))
    assert not torch.allclose(q[0], q[1])
    plain = RecurrentQNetwork(5, 4, 3, hidden=16, agent_id_onehot=False)
    q, _, _ = plain(obs, torch.arange(3).unsqueeze(1).expand(3, 2), _state(plain, 3))
    torch.testing.assert_close(q[0], q[1])


@pytest.mark.parametrize(
    ("share_trunk", "kind"), [(False, "mlp"), (False, "gru"), (True, "mlp")]
)
def test_rsp_network_mixes_shared_and_individual(share_trunk, kind):
    torch.manual_seed(0)
    net = RSPRecurrentQNetwork(
        5, 4, 3, hidden=16, share_trunk=share_trunk, individual_trunk=kind
    )
    # Only a GRU individual trunk has a state of its own.
    assert (H_INDIVIDUAL in net.initial_state()) == (kind == "gru" and not share_trunk)
    obs = torch.randn(6, 3, 5)
    idx = torch.arange(3).repeat(2).unsqueeze(1).expand(6, 3)
    q, state, extra = net(obs, idx, _state(net, 6))
    g = extra["gate"]
    assert q.shape == (6, 3, 4) and g.shape == (6, 3)
    assert ((g >= 0) & (g <= 1)).all()
    # Individual heads: same input, different agents -> different Q (no sharing).
    same = obs[:1].repeat(3, 1, 1)
    q2, _, _ = net(same, torch.arange(3).unsqueeze(1).expand(3, 3), _state(net, 3))
    assert not torch.allclose(q2[0], q2[1])


def test_rsp_network_without_gate_sums():
    torch.manual_seed(0)
    net = RSPRecurrentQNetwork(
        5, 4, 2, hidden=8, gate=False, shared_agent_id=False, individual_trunk="gru"
    )
    obs = torch.randn(2, 3, 5)
    idx = torch.zeros(2, 3, dtype=torch.long)
    q, _, extra = net(obs, idx, _state(net, 2))
    assert extra == {}
    z_shared, z_ind = net.input_layer(obs)
    shared, _, _ = net.shared.q_from_first_layer(z_shared, idx, torch.zeros(2, 8))
    y, _ = net.individual_trunk(z_ind, torch.zeros(2, 8))
    ind = net.individual_heads(y.reshape(6, -1), idx.reshape(6)).view(2, 3, -1)
    torch.testing.assert_close(q, shared + ind)


def test_fused_layout_computes_pymarls_network():
    """Embedding + split first layer == pymarl's fc1(cat(obs, one_hot)) network."""
    torch.manual_seed(0)
    net = RecurrentQNetwork(5, 4, 3, hidden=8)
    obs = torch.randn(6, 4, 5)
    idx = torch.arange(3).repeat(2).unsqueeze(1).expand(6, 4)
    w = torch.cat([net.input_layer.weight, net.agent_embedding.weight.T], 1)
    x = torch.cat([obs, torch.nn.functional.one_hot(idx, 3).float()], -1)
    z = torch.relu(x @ w.T + net.input_layer.bias)
    y, _ = net.trunk.gru(z, torch.zeros(1, 6, 8))
    q, _, _ = net(obs, idx, _state(net, 6))
    torch.testing.assert_close(q, net.head(y))


@pytest.mark.parametrize("share_trunk", [False, True])
def test_rsp_network_parts_each_read_their_block_of_the_fused_layer(share_trunk):
    torch.manual_seed(0)
    net = RSPRecurrentQNetwork(5, 4, 3, hidden=8, share_trunk=share_trunk)
    expected = [8] + ([] if share_trunk else [8]) + [32]
    assert net.input_layer.out_dims == expected
    assert net.shared.input_layer is None  # Its weights live in the fusion.
    obs = torch.randn(3, 2, 5)
    idx = torch.arange(3).unsqueeze(1).expand(3, 2)
    _, _, extra = net(obs, idx, _state(net, 3))
    g_alone = torch.sigmoid(net.gate_rest(net.input_layer(obs)[-1])).squeeze(-1)
    torch.testing.assert_close(extra["gate"], g_alone)


def test_individual_trunk_width_is_configurable():
    net = RSPRecurrentQNetwork(
        5, 4, 3, hidden=16, individual_hidden=8, individual_trunk="gru"
    )
    assert net.initial_state()[H_INDIVIDUAL].shape == (8,)
    q, state, _ = net(
        torch.randn(3, 2, 5),
        torch.arange(3).unsqueeze(1).expand(3, 2),
        _state(net, 3),
    )
    assert q.shape == (3, 2, 4) and state[H_INDIVIDUAL].shape == (3, 8)
    with pytest.raises(ValueError, match="individual_hidden=8 contradicts"):
        RSPRecurrentQNetwork(5, 4, 3, hidden=16, share_trunk=True, individual_hidden=8)


def test_feed_forward_individual_trunk_is_memoryless():
    torch.manual_seed(0)
    net = RSPRecurrentQNetwork(5, 4, 3, hidden=16)  # Default: feed-forward.
    assert set(net.initial_state()) == {H_SHARED}  # No individual GRU state.
    obs = torch.randn(6, 7, 5)
    idx = torch.arange(3).repeat(2).unsqueeze(1).expand(6, 7)
    q, state, extra = net(obs, idx, _state(net, 6))
    assert q.shape == (6, 7, 4) and set(state) == {H_SHARED}
    assert extra["gate"].shape == (6, 7)
    # Step by step (the env-runner path) equals the sequence pass.
    s = _state(net, 6)
    for t in range(7):
        q_t, s, _ = net(obs[:, t : t + 1], idx[:, t : t + 1], s)
        torch.testing.assert_close(q_t[:, 0], q[:, t])
    # The individual features at t depend on o_t only: the trunk is fc -> ReLU ->
    # Linear -> ReLU on the fused first layer's individual part.
    z = net.input_layer(obs)[1]
    y = net.individual_trunk(z)
    torch.testing.assert_close(y[:, 3], net.individual_trunk(z[:, 3]))
    assert isinstance(net.individual_trunk.fc, torch.nn.Linear)


def test_feed_forward_individual_trunk_depth_is_configurable():
    obs = torch.randn(3, 2, 5)
    idx = torch.arange(3).unsqueeze(1).expand(3, 2)
    names = {
        name for name, _ in RSPRecurrentQNetwork(5, 4, 3, hidden=16).named_parameters()
    }
    # The default trunk's parameters keep their names (older checkpoints load).
    assert {"individual_trunk.fc.weight", "individual_trunk.fc.bias"} <= names
    one = RSPRecurrentQNetwork(5, 4, 3, hidden=16, individual_hidden=[8])
    assert one.individual_trunk.fc is None and len(one.individual_trunk.more) == 0
    assert one.input_layer.out_dims == [16, 8, 32]  # Shared, individual, gate.
    z = one.input_layer(obs)[1]
    torch.testing.assert_close(one.individual_trunk(z), torch.relu(z))
    three = RSPRecurrentQNetwork(5, 4, 3, hidden=16, individual_hidden=(8, 12, 6))
    layers = [three.individual_trunk.fc, *three.individual_trunk.more]
    assert [(m.in_features, m.out_features) for m in layers] == [(8, 12), (12, 6)]
    assert three.individual_heads.out_dim == 4
    for net in (one, three):
        q, _, _ = net(obs, idx, _state(net, 3))
        assert q.shape == (3, 2, 4)
    with pytest.raises(ValueError, match="a GRU individual trunk has one width"):
        RSPRecurrentQNetwork(
            5, 4, 3, hidden=16, individual_hidden=[8, 8], individual_trunk="gru"
        )
    for bad in ([], [8, 0], "8", 2.5):
        with pytest.raises(ValueError, match="individual_hidden"):
            RSPRecurrentQNetwork(5, 4, 3, hidden=16, individual_hidden=bad)


def test_individual_trunk_kind_is_checked():
    with pytest.raises(
        ValueError,
        match=r"individual_trunk must be one of \('gru', 'mlp'\), got 'lstm'",
    ):
        RSPRecurrentQNetwork(5, 4, 3, hidden=8, individual_trunk="lstm")


def test_bad_input_shapes():
    net = RecurrentQNetwork(5, 4, 3, hidden=8)
    with pytest.raises(ValueError, match=r"obs must be \[B, T, 5\], got \(2, 5\)"):
        net(torch.zeros(2, 5), torch.zeros(2, dtype=torch.long), _state(net, 2))
    with pytest.raises(ValueError, match=r"agent_index must be \[B, T\]"):
        net(torch.zeros(2, 3, 5), torch.zeros(2, dtype=torch.long), _state(net, 2))


def test_gate_needs_hidden_widths():
    with pytest.raises(ValueError, match="gate_hidden must not be empty"):
        RSPRecurrentQNetwork(5, 4, 3, hidden=8, gate_hidden=())


@pytest.mark.parametrize("rsp", [False, True])
def test_feed_forward_agent_trunk_is_memoryless(rsp):
    """``trunk="mlp"``: each step's Q-values depend on that step's input only (EPyMARL's
    ``use_rnn: False`` agent), the state passes through, and the layers are
    ``fc -> ReLU -> Linear -> ReLU -> head``."""
    torch.manual_seed(0)
    if rsp:
        net = RSPRecurrentQNetwork(5, 4, 3, hidden=16, trunk="mlp")
        plain = net.shared
    else:
        net = plain = RecurrentQNetwork(5, 4, 3, hidden=16, trunk="mlp")
    assert not any("gru" in name for name, _ in net.named_parameters())
    obs = torch.randn(6, 7, 5)
    idx = torch.arange(3).repeat(2).unsqueeze(1).expand(6, 7)
    state = {k: torch.randn(6, v.shape[-1]) for k, v in net.initial_state().items()}
    q, out_state, _ = net(obs, idx, state)
    assert set(out_state) == set(state)
    for k in state:
        torch.testing.assert_close(out_state[k], state[k])
    # Reversed time, another state: the same Q-values step by step.
    q_rev, _, _ = net(
        obs.flip(1), idx, {k: torch.zeros_like(v) for k, v in state.items()}
    )
    torch.testing.assert_close(q_rev.flip(1), q)
    if not rsp:
        first = plain.input_layer(obs) + plain.agent_embedding(idx)
        expected = plain.head(torch.relu(plain.trunk.fc(torch.relu(first))))
        torch.testing.assert_close(q, expected)


def test_agent_trunk_must_be_known():
    with pytest.raises(ValueError, match="trunk must be one of .*'lstm'"):
        RecurrentQNetwork(5, 4, 3, trunk="lstm")
    with pytest.raises(ValueError, match="trunk must be one of .*'lstm'"):
        RSPRecurrentQNetwork(5, 4, 3, trunk="lstm")
