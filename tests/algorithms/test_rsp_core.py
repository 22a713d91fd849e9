"""RSP's shared core: relative spread, target, running statistics, metrics."""

import math

import numpy as np
import pytest
import torch

from rsp_rllib import constants as C
from rsp_rllib.algorithms.rsp_core import (
    PreferenceTarget,
    preference_target_from_config,
    rsp_metrics,
)
from rsp_rllib.algorithms.rsp_options import RSPOptions


def test_identical_observations_give_full_individual_target():
    rng = np.random.default_rng(0)
    base = rng.normal(size=(50, 1, 6))
    obs = np.repeat(base, 4, axis=1)  # Every agent sees the same.
    out = PreferenceTarget(0.25, 0.5).compute(obs)
    np.testing.assert_allclose(out.spread, 0.0, atol=1e-6)
    np.testing.assert_allclose(out.target, 1.0)


def test_independent_observations_give_shared_target_and_scale_free_spread():
    rng = np.random.default_rng(1)
    n = 3
    obs = rng.normal(size=(4000, n, 5))
    out = PreferenceTarget(0.25, 0.5).compute(obs)
    # E[across-agent std] / sigma for independent normals, n = 3: about 0.72 of
    # sqrt((n-1)/n); check the mean lies well past tau + gamma / 2 = 0.5.
    assert float(out.spread.mean()) > 0.55
    assert float(out.target.mean()) < 0.02
    scaled = PreferenceTarget(0.25, 0.5).compute(obs * 1000.0 + 7.0)
    np.testing.assert_allclose(scaled.spread, out.spread, rtol=1e-4)


def test_constant_features_are_left_out_and_all_constant_gives_documented_target():
    rng = np.random.default_rng(2)
    informative = rng.normal(size=(20, 3, 2))
    padded = np.concatenate([informative, np.full((20, 3, 4), 5.0)], axis=-1)
    a = PreferenceTarget(0.25, 0.5).compute(informative)
    b = PreferenceTarget(0.25, 0.5).compute(padded)
    np.testing.assert_allclose(b.spread, a.spread, rtol=1e-5)
    const = PreferenceTarget(0.25, 0.5).compute(np.ones((10, 3, 4)))
    assert not torch.isnan(const.target).any()
    np.testing.assert_array_equal(const.spread, 0.0)
    np.testing.assert_array_equal(const.target, 1.0)  # smooth_step(tau) = 1 here.


def test_running_statistics_merge_equals_one_pass_and_survive_state():
    rng = np.random.default_rng(3)
    obs = rng.normal(loc=2.0, scale=3.0, size=(30, 4, 5))
    one = PreferenceTarget(0.25, 0.5)
    one.compute(obs)
    parts = PreferenceTarget(0.25, 0.5)
    for chunk in np.array_split(obs, 4):
        parts.compute(chunk)
    # float32 inputs: agree with a float64 one-pass std to float32 precision.
    np.testing.assert_allclose(parts.sigma(), obs.reshape(-1, 5).std(0), rtol=1e-6)
    np.testing.assert_allclose(one.sigma(), parts.sigma(), rtol=1e-10)
    clone = PreferenceTarget(0.25, 0.5)
    clone.set_state(parts.get_state())
    probe = rng.normal(size=(7, 4, 5))
    np.testing.assert_array_equal(
        clone.compute(probe, update=False).target,
        parts.compute(probe, update=False).target,
    )


def test_statistics_equal_a_float64_pass_over_the_alive_rows():
    # The running statistics use only alive rows, in float64: they equal numpy's
    # mean / std of exactly those rows to float64 rounding, whatever dead agents hold.
    rng = np.random.default_rng(7)
    obs = rng.normal(loc=3.0, scale=2.0, size=(40, 5, 6)).astype(np.float32)
    alive = rng.random((40, 5)) > 0.3
    obs[~alive] = 1e6
    target = PreferenceTarget(0.25, 0.5)
    target.compute(obs, alive)
    rows = obs[alive].astype(np.float64)
    np.testing.assert_allclose(target._mean.numpy(), rows.mean(0), rtol=1e-12)
    np.testing.assert_allclose(target.sigma().numpy(), rows.std(0), rtol=1e-12)
    assert target._count == alive.sum()


def test_a_non_contiguous_slice_gives_what_its_copy_gives():
    # QMIX-RSP hands the target a time slice of the padded train batch; its valid
    # rows are gathered from the view, never from a copy of the padded whole.
    rng = np.random.default_rng(8)
    obs = torch.as_tensor(rng.normal(size=(4, 9, 3, 5)), dtype=torch.float32)
    alive = torch.as_tensor(rng.random((4, 9, 3)) > 0.2)
    valid = torch.ones(4, 9, dtype=torch.bool)
    valid[1, 4:] = valid[3, 2:] = False
    view = obs[:, :7]
    assert not view.is_contiguous()
    a, b = PreferenceTarget(0.25, 0.5), PreferenceTarget(0.25, 0.5)
    out_a = a.compute(view, alive[:, :7], valid[:, :7])
    out_b = b.compute(view.contiguous(), alive[:, :7].contiguous(), valid[:, :7])
    for field in ("os", "spread", "target"):
        assert torch.equal(getattr(out_a, field), getattr(out_b, field)), field
    assert torch.equal(a.sigma(), b.sigma())
    assert out_a.target.shape == (4, 7)


@pytest.mark.parametrize("tau", [0.25, "median"])
def test_chunked_passes_give_what_one_pass_gives(monkeypatch, tau):
    """A 10-agent SMAX batch is computed a few MB at a time: chunks of 3 rows give
    the same os, x and T, bit for bit, and the same statistics to float64
    rounding, over batches that merge into running statistics (padding, dead
    agents, a non-contiguous slice)."""
    from rsp_rllib.algorithms import rsp_core

    rng = np.random.default_rng(11)
    full = torch.as_tensor(
        rng.normal(2.0, 3.0, size=(6, 10, 4, 7)), dtype=torch.float32
    )
    view = full[:, :9]  # As QMIX-RSP hands it: a time slice of the batch.
    alive = torch.as_tensor(rng.random((6, 9, 4)) > 0.3)
    valid = torch.ones(6, 9, dtype=torch.bool)
    valid[2, 5:] = valid[4, 1:] = False
    rows = 4 * 7 * 4  # Bytes of one row's observations.
    outs = {}
    for chunk_bytes in (3 * rows, 1 << 30):
        monkeypatch.setattr(rsp_core, "CHUNK_BYTES", chunk_bytes)
        core = PreferenceTarget(tau, 0.5)
        first = core.compute(view, alive, valid)
        second = core.compute(view * 0.5 + 1.0, alive, None)  # No padding.
        outs[chunk_bytes] = (core, first, second)
    (a, *outs_a), (b, *outs_b) = outs.values()
    for out_a, out_b in zip(outs_a, outs_b, strict=True):
        for field in ("os", "spread", "target"):
            assert torch.equal(getattr(out_a, field), getattr(out_b, field)), field
        assert out_a.tau == out_b.tau
    np.testing.assert_allclose(a._mean, b._mean, rtol=1e-12)
    np.testing.assert_allclose(a.sigma(), b.sigma(), rtol=1e-12)
    # And numpy's two-pass statistics of exactly the alive valid rows of both.
    x = np.concatenate(
        [
            view.numpy()[(alive & valid[..., None]).numpy()],
            (view * 0.5 + 1.0).numpy()[alive.numpy()],
        ]
    ).astype(np.float64)
    np.testing.assert_allclose(a.sigma().numpy(), x.std(0), rtol=1e-12)
    assert a._count == x.shape[0]


def test_padding_and_dead_agents_stay_out_of_the_statistics():
    rng = np.random.default_rng(4)
    obs = rng.normal(size=(2, 6, 3, 4))
    valid = np.ones((2, 6), bool)
    valid[1, 3:] = False
    padded = obs.copy()
    padded[1, 3:] = 1e6  # Padding garbage must not move sigma.
    a = PreferenceTarget(0.25, 0.5)
    out_a = a.compute(padded, valid=valid)
    b = PreferenceTarget(0.25, 0.5)
    out_b = b.compute(obs[valid])
    np.testing.assert_allclose(a.sigma(), b.sigma(), rtol=1e-10)
    # The valid rows get what they get alone; padding rows get x = os = 0.
    for field in ("os", "spread", "target"):
        got = getattr(out_a, field)
        np.testing.assert_allclose(got[valid], getattr(out_b, field), rtol=1e-6)
    assert (out_a.spread[~valid] == 0).all() and (out_a.os[~valid] == 0).all()
    alive = np.ones((6, 3), bool)
    alive[:, 2] = False
    c = PreferenceTarget(0.25, 0.5).compute(obs[0], alive)
    d = PreferenceTarget(0.25, 0.5).compute(obs[0][:, :2])
    np.testing.assert_allclose(c.spread, d.spread, rtol=1e-5)
    nobody = PreferenceTarget(0.25, 0.5).compute(obs[0], np.zeros((6, 3), bool) | alive)
    assert not torch.isnan(nobody.target).any()


def test_median_threshold_follows_the_spread():
    rng = np.random.default_rng(5)
    core = PreferenceTarget("median", 0.5, tau_window=1000)
    out = core.compute(rng.normal(size=(400, 3, 4)))
    assert out.tau == pytest.approx(float(np.median(out.spread.numpy())), rel=1e-6)
    assert abs(float(out.target.mean()) - 0.5) < 0.1
    clone = PreferenceTarget("median", 0.5, tau_window=1000)
    clone.set_state(core.get_state())
    with pytest.raises(ValueError, match="no running median"):
        PreferenceTarget("median", 0.5).set_state(
            PreferenceTarget(0.1, 0.5).get_state()
        )


def test_old_checkpoint_state_is_a_clear_error():
    with pytest.raises(ValueError, match="raw os"):
        PreferenceTarget(0.25, 0.5).set_state({"history": np.zeros(3), "count": 0})


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"tau": None}, r"tau must be a finite number or 'median'.*got None"),
        ({"tau": float("nan")}, r"tau must be a finite number, got nan"),
        ({"tau": "mean"}, r"got 'mean'"),
        ({"gamma": 0.0}, r"gamma .* must be a finite number > 0, got 0.0"),
        ({"gamma": float("inf")}, r"got inf"),
        ({"beta": -0.1}, r"beta must be >= 0, got -0.1"),
    ],
)
def test_bad_options_name_the_value(kwargs, match):
    with pytest.raises(ValueError, match=match):
        RSPOptions(**kwargs)


def test_from_config_none_without_a_learned_gate():
    class Cfg:
        learner_config_dict = {
            C.RSP_LEARNER_CONFIG_KEY: RSPOptions(gate="none").to_dict()
        }

    assert preference_target_from_config(Cfg()) is None
    Cfg.learner_config_dict = {C.RSP_LEARNER_CONFIG_KEY: RSPOptions().to_dict()}
    core = preference_target_from_config(Cfg())
    assert (core.tau, core.gamma) == (0.25, 0.5)


def test_metrics_quantiles_per_agent_and_correlation():
    n, t = 2, 50
    target = torch.linspace(0, 1, t).repeat(n)
    gate = 0.2 + 0.5 * target  # Perfectly correlated with T.
    idx = torch.arange(n).repeat_interleave(t)
    gate = gate + 0.1 * idx  # Agent 1 higher.
    mask = torch.ones(n * t, dtype=torch.bool)
    mask[:5] = False
    stats = rsp_metrics(
        gate=gate,
        agent_index=idx,
        n_agents=n,
        target=target,
        spread=torch.zeros(n * t),
        os=torch.zeros(n * t),
        tau=0.25,
        l_pre=torch.tensor(0.3),
        mask=mask,
    )
    kept_t = target[mask]
    assert float(stats[C.PREF_TARGET_P10]) == pytest.approx(
        float(torch.quantile(kept_t, 0.1)), rel=1e-5
    )
    assert float(stats[C.GATE_MEAN_AGENT.format(1)]) > float(
        stats[C.GATE_MEAN_AGENT.format(0)]
    )
    assert 0.9 < float(stats[C.GATE_TARGET_CORR]) <= 1.0
    flat = rsp_metrics(
        gate=torch.full((4,), 0.5),
        agent_index=torch.zeros(4),
        n_agents=1,
        target=torch.ones(4),
        spread=torch.zeros(4),
        os=torch.zeros(4),
        tau=0.25,
        l_pre=torch.tensor(0.0),
    )
    assert math.isnan(float(flat[C.GATE_TARGET_CORR]))
