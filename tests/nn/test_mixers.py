import pytest
import torch

from rsp_rllib.nn.mixers import Mixer, QMixer, VDNMixer


def test_qmixer_is_monotone_in_every_agent_q():
    torch.manual_seed(0)
    mixer = QMixer(4, 10)
    qs = torch.randn(64, 7, 4, requires_grad=True)
    state = torch.randn(64, 7, 10)
    q_tot = mixer(qs, state)
    assert q_tot.shape == (64, 7)
    (grad,) = torch.autograd.grad(q_tot.sum(), qs)
    assert (grad >= 0).all()
    assert (grad > 0).any()


def test_qmixer_computes_pymarls_bmm_mixer():
    """Same numbers as pymarl2's QMixer.forward (bmm over [B*T, 1, n])."""
    torch.manual_seed(0)
    mixer = QMixer(3, 6).double()
    qs = torch.randn(5, 4, 3, dtype=torch.double)
    state = torch.randn(5, 4, 6, dtype=torch.double)
    q = qs.view(-1, 1, 3)
    s = state.view(-1, 6)
    w1 = torch.abs(mixer.hyper_w1(s)).view(-1, 3, 32)
    b1 = mixer.hyper_b1(s).view(-1, 1, 32)
    hidden = torch.nn.functional.elu(torch.bmm(q, w1) + b1)
    w2 = torch.abs(mixer.hyper_w2(s)).view(-1, 32, 1)
    v = mixer.value(s).view(-1, 1, 1)
    expected = (torch.bmm(hidden, w2) + v).view(5, 4)
    torch.testing.assert_close(mixer(qs, state), expected)


def test_qmixer_bias_depends_on_state():
    torch.manual_seed(0)
    mixer = QMixer(2, 3)
    qs = torch.zeros(2, 2)
    out = mixer(qs, torch.randn(2, 3))
    assert not torch.allclose(out[0], out[1])


def test_qmixer_keeps_pymarl2_sizes():
    mixer = QMixer(3, 54)
    assert mixer.embed_dim == 32
    assert mixer.hyper_w1[0].out_features == 64
    assert mixer.hyper_w1[2].out_features == 3 * 32


def test_vdn_is_the_sum_and_needs_no_state():
    qs = torch.randn(5, 6, 3)
    torch.testing.assert_close(VDNMixer(3)(qs), qs.sum(-1))
    assert not VDNMixer.requires_state


@pytest.mark.parametrize(
    ("qs", "state", "match"),
    [
        (
            torch.zeros(4, 5, 2),
            torch.zeros(4, 5, 6),
            r"agent_qs .*n_agents=3.*\(4, 5, 2\)",
        ),
        (torch.zeros(4, 5, 3), torch.zeros(4, 6, 6), r"state .*\(4, 5\).*\(4, 6, 6\)"),
        (torch.zeros(4, 5, 3), torch.zeros(4, 5, 7), r"state .*\(6,\).*\(4, 5, 7\)"),
        (torch.zeros(4, 5, 3), None, r"needs the global state"),
    ],
)
def test_qmixer_shape_errors_name_the_shapes(qs, state, match):
    with pytest.raises(ValueError, match=match):
        QMixer(3, 6)(qs, state)


def test_vdn_checks_agent_count():
    with pytest.raises(ValueError, match=r"n_agents=3.*\(2, 4\)"):
        VDNMixer(3)(torch.zeros(2, 4))


def test_bad_constructor_arguments():
    with pytest.raises(ValueError, match="state_dim must be >= 1"):
        QMixer(3, 0)
    with pytest.raises(ValueError, match="embed_dim"):
        QMixer(3, 4, embed_dim=0)
    with pytest.raises(ValueError, match="n_agents"):
        VDNMixer(0)


def test_base_class_needs_mix():
    class Broken(Mixer):
        pass

    with pytest.raises(NotImplementedError):
        Broken(2, 3)(torch.zeros(1, 2), torch.zeros(1, 3))
