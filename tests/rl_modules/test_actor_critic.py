import gymnasium as gym
import numpy as np
import pytest
import torch
from ray.rllib.core.columns import Columns

from rsp_rllib import constants as C
from rsp_rllib.algorithms.rsp_core import preference_loss
from rsp_rllib.rl_modules import (
    IndividualPolicyModule,
    RSPPolicyModule,
    SharedPolicyModule,
)

N_AGENTS, OBS, STATE, ACTS = 3, 6, 10, 4
DICT_SPACE = gym.spaces.Dict(
    {
        C.OBS_KEY: gym.spaces.Box(-np.inf, np.inf, (OBS,), np.float32),
        C.ACTION_MASK_KEY: gym.spaces.Box(0.0, 1.0, (ACTS,), np.float32),
        C.STATE_KEY: gym.spaces.Box(-np.inf, np.inf, (STATE,), np.float32),
    }
)
ACT_SPACE = gym.spaces.Discrete(ACTS)


def make(cls, **model_config):
    torch.manual_seed(0)
    cfg = {
        "n_agents": N_AGENTS,
        "hidden": [16, 16],
        "critic_input": "state",
        **model_config,
    }
    return cls(observation_space=DICT_SPACE, action_space=ACT_SPACE, model_config=cfg)


def batch(b=12, mask=None, obs=None):
    torch.manual_seed(1)
    return {
        Columns.OBS: {
            C.OBS_KEY: torch.randn(b, OBS) if obs is None else obs,
            C.ACTION_MASK_KEY: torch.ones(b, ACTS) if mask is None else mask,
            C.STATE_KEY: torch.randn(b, STATE),
        },
        C.AGENT_INDEX: torch.arange(b) % N_AGENTS,
    }


@pytest.mark.parametrize(
    "cls,cfg",
    [
        (SharedPolicyModule, {}),
        (SharedPolicyModule, {"agent_id_onehot": True}),
        (IndividualPolicyModule, {}),
        (RSPPolicyModule, {}),
        (RSPPolicyModule, {"gate": "none"}),
        (RSPPolicyModule, {"share_trunk": True}),
    ],
)
def test_shapes_values_and_masking(cls, cfg):
    m = make(cls, **cfg)
    mask = torch.ones(12, ACTS)
    mask[:, 0] = 0
    mask[3, 1:] = 0
    mask[3, 0] = 1  # Row 3 has only action 0.
    out = m.forward_train(batch(mask=mask))
    logits = out[Columns.ACTION_DIST_INPUTS]
    assert logits.shape == (12, ACTS)
    assert m.compute_values(batch()).shape == (12,)
    dist = m.get_exploration_action_dist_cls().from_logits(logits)
    samples = torch.stack([dist.sample() for _ in range(50)])
    assert torch.all(samples[:, 3] == 0)
    others = samples[:, [r for r in range(12) if r != 3]]
    assert torch.all(others != 0)
    assert torch.isfinite(dist.entropy()).all()
    if cls is RSPPolicyModule and cfg.get("gate") != "none":
        assert out[C.GATE].shape == (12,)
    else:
        assert C.GATE not in out


def _parts(m, b):
    shared, individual, _, _ = m.mixture_parts(
        b[Columns.OBS][C.OBS_KEY], b[C.AGENT_INDEX]
    )
    return shared, individual


@pytest.mark.parametrize("bias,which", [(-1e4, "shared"), (1e4, "individual")])
def test_rsp_output_equals_shared_at_g0_and_individual_at_g1(bias, which):
    m = make(RSPPolicyModule, agent_id_onehot=True)
    with torch.no_grad():
        m.gate_rest[-1].bias.fill_(bias)
    b = batch()
    logits = m.forward_train(b)[Columns.ACTION_DIST_INPUTS]
    shared, individual = _parts(m, b)
    torch.testing.assert_close(logits, shared if which == "shared" else individual)


def test_rsp_gate_none_is_the_sum():
    m = make(RSPPolicyModule, gate="none", agent_id_onehot=True)
    b = batch()
    shared, individual = _parts(m, b)
    torch.testing.assert_close(
        m.forward_train(b)[Columns.ACTION_DIST_INPUTS], shared + individual
    )


def test_preference_loss_gradient_reaches_gate_not_target():
    m = make(RSPPolicyModule)
    b = batch()
    g = m.forward_train(b)[C.GATE]
    target = torch.full((12,), 0.9, requires_grad=True)
    loss = preference_loss(g, target, N_AGENTS, None)
    loss.backward()
    assert target.grad is None
    gate_params = [*m.gate_rest.parameters(), m.shared.input_layer.linear.weight]
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in gate_params)
    # L_pre only reaches the gate's block of the fused first layer.
    w_grad = m.shared.input_layer.linear.weight.grad
    shared_rows, ind_rows, gate_rows = w_grad.split(m.shared.input_layer.out_dims, 0)
    assert torch.count_nonzero(shared_rows) == 0 and torch.count_nonzero(ind_rows) == 0
    assert torch.count_nonzero(gate_rows) > 0
    # The policy heads do not depend on L_pre.
    assert all(p.grad is None for p in m.individual_heads.parameters())
    expected = N_AGENTS * (g.detach() - 0.9).abs().mean()
    torch.testing.assert_close(loss.detach(), expected)


def test_preference_loss_mask():
    g = torch.tensor([0.0, 1.0, 0.5])
    t = torch.tensor([1.0, 1.0, 0.0])
    mask = torch.tensor([True, True, False])
    assert preference_loss(g, t, 2, mask).item() == pytest.approx(2 * 0.5)


def test_individual_head_a_gets_no_gradient_from_agent_b():
    m = make(RSPPolicyModule)
    b = batch()
    b[C.AGENT_INDEX] = torch.full((12,), 2)
    m.forward_train(b)[Columns.ACTION_DIST_INPUTS].sum().backward()
    w = m.individual_heads.net[0].weight.grad
    assert torch.count_nonzero(w[0]) == 0 and torch.count_nonzero(w[1]) == 0
    assert torch.count_nonzero(w[2]) > 0


def test_box_observation_drop_in():
    space = gym.spaces.Box(-1, 1, (OBS,), np.float32)
    m = RSPPolicyModule(
        observation_space=space,
        action_space=ACT_SPACE,
        model_config={"n_agents": 2, "fcnet_hiddens": [32], "fcnet_activation": "relu"},
    )
    assert m.cfg["hidden"] == [32] and m.cfg["activation"] == "relu"
    b = {Columns.OBS: torch.randn(5, OBS), C.AGENT_INDEX: torch.tensor([0, 1, 0, 1, 0])}
    assert m.forward_exploration(b)[Columns.ACTION_DIST_INPUTS].shape == (5, ACTS)
    assert m.compute_values(b).shape == (5,)


def test_missing_agent_index_column():
    m = make(RSPPolicyModule)
    b = batch()
    del b[C.AGENT_INDEX]
    with pytest.raises(KeyError, match="rsp_agent_index"):
        m.forward_inference(b)


def test_plain_shared_needs_no_agent_index():
    m = make(SharedPolicyModule)
    b = batch()
    del b[C.AGENT_INDEX]
    assert m.forward_inference(b)[Columns.ACTION_DIST_INPUTS].shape == (12, ACTS)


def test_bad_configs():
    box = gym.spaces.Box(-1, 1, (OBS,), np.float32)
    with pytest.raises(ValueError, match="needs a global state"):
        RSPPolicyModule(
            observation_space=box,
            action_space=ACT_SPACE,
            model_config={"n_agents": 2, "critic_input": "state"},
        )
    with pytest.raises(
        ValueError, match=r"model_config\['n_agents'\] must be a positive"
    ):
        RSPPolicyModule(observation_space=box, action_space=ACT_SPACE, model_config={})
    with pytest.raises(ValueError, match="unknown model_config keys"):
        make(RSPPolicyModule, gaet="learned")
    with pytest.raises(ValueError, match="gate must be one of"):
        make(RSPPolicyModule, gate="soft")
    with pytest.raises(ValueError, match="Discrete action spaces only"):
        RSPPolicyModule(
            observation_space=box,
            action_space=gym.spaces.Box(-1, 1, (2,)),
            model_config={"n_agents": 2},
        )


def _seq_batch(b=4, t=6):
    torch.manual_seed(2)
    return {
        Columns.OBS: {
            C.OBS_KEY: torch.randn(b, t, OBS),
            C.ACTION_MASK_KEY: torch.ones(b, t, ACTS),
            C.STATE_KEY: torch.randn(b, t, STATE),
        },
        C.AGENT_INDEX: (torch.arange(b) % N_AGENTS)[:, None].expand(b, t),
    }


@pytest.mark.parametrize(
    "cls,cfg",
    [
        (SharedPolicyModule, {"agent_id_onehot": True}),
        (RSPPolicyModule, {}),
        (RSPPolicyModule, {"share_trunk": True}),
    ],
)
def test_gru_trunk_sequence_equals_step_by_step(cls, cfg):
    """The learner's sequence forward equals the env runner's one-step forwards."""
    m = make(cls, trunk="gru", hidden=[16], **cfg)
    assert m.is_stateful()
    b = _seq_batch()
    init = {k: v.expand(4, -1) for k, v in m.get_initial_state().items()}
    out = m.forward_train({**b, Columns.STATE_IN: init})
    logits = out[Columns.ACTION_DIST_INPUTS]
    assert logits.shape == (4, 6, ACTS)
    assert m.compute_values(b).shape == (4, 6)
    if cls is RSPPolicyModule:
        assert out[C.GATE].shape == (4, 6)
    state, steps = init, []
    for t in range(6):
        step = {
            Columns.OBS: {k: v[:, t : t + 1] for k, v in b[Columns.OBS].items()},
            C.AGENT_INDEX: b[C.AGENT_INDEX][:, t : t + 1],
            Columns.STATE_IN: state,
        }
        o = m.forward_exploration(step)
        steps.append(o[Columns.ACTION_DIST_INPUTS])
        state = o[Columns.STATE_OUT]
    torch.testing.assert_close(torch.cat(steps, 1), logits)
    assert set(state) == set(m.get_initial_state())
    torch.testing.assert_close(state, out[Columns.STATE_OUT])


def test_gru_trunk_rejects_deep_hidden():
    with pytest.raises(ValueError, match="trunk='gru' takes hidden"):
        make(RSPPolicyModule, trunk="gru", hidden=[8, 8, 8])


def test_value_norm_statistics_and_denormalized_values():
    m = make(SharedPolicyModule, value_norm=True)
    b = batch()
    raw = m.critic(b[Columns.OBS][C.STATE_KEY]).squeeze(-1)
    torch.testing.assert_close(m.compute_values(b), raw)  # No stats yet: identity.
    rng = np.random.default_rng(0)
    for _ in range(50):
        m.update_value_norm(
            torch.as_tensor(rng.normal(-20.0, 4.0, 256), dtype=torch.float32)
        )
    mean, std = m.value_norm_stats()
    assert mean.item() == pytest.approx(-20.0, abs=0.3)
    assert std.item() == pytest.approx(4.0, abs=0.3)
    torch.testing.assert_close(m.compute_values(b), raw * std + mean)
    # The statistics are module state: they travel with weights and checkpoints.
    assert {"vn_mean", "vn_mean_sq", "vn_debias"} <= set(m.state_dict())


def test_gate_trained_without_its_loss_warns_loudly(monkeypatch):
    import warnings

    from rsp_rllib.rl_modules import actor_critic

    monkeypatch.setattr(actor_critic, "_WARNED_GATE_WITHOUT_LOSS", set())
    m = make(RSPPolicyModule)
    with pytest.warns(RuntimeWarning, match="WITHOUT its preference loss"):
        m.forward_train(batch())  # RLlib's plain PPO learner: no target column.
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        m.forward_train(batch())  # Once per process.
        actor_critic._WARNED_GATE_WITHOUT_LOSS.clear()
        m.forward_train({**batch(), C.PREF_TARGET: torch.ones(12)})  # With the loss.
        make(RSPPolicyModule, gate="none").forward_train(batch())  # No gate.
