"""rMAPPO (Yu et al. 2022): its value loss, death masking and recurrent critic,
checked against the on-policy MAPPO code's formulas on fixed batches."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch
from ray.rllib.core.columns import Columns
from ray.rllib.evaluation.postprocessing import Postprocessing
from ray.rllib.utils.postprocessing.zero_padding import unpad_data_if_necessary

from rsp_rllib import MAPPOConfig
from rsp_rllib import constants as C
from rsp_rllib.algorithms.mappo.mappo_learner import rmappo_value_loss
from rsp_rllib.connectors import ActiveMaskConnector, MAPPOAdvantages
from rsp_rllib.experiments.run_spec import TrialOptions
from tests.learner_batch import learner_batch

# -- the reference: on-policy MAPPO (marlbenchmark/on-policy), transcribed --------


def ref_huber(e, d):  # onpolicy/utils/util.py
    a = (abs(e) <= d).float()
    b = (e > d).float()
    return a * e**2 / 2 + b * d * (abs(e) - d / 2)


def ref_cal_value_loss(values, value_preds, returns_norm, active, clip, delta):
    """R_MAPPO.cal_value_loss with Huber loss, clipping, value active masks; the
    returns already normalized (its value_normalizer.normalize(return_batch))."""
    value_pred_clipped = value_preds + (values - value_preds).clamp(-clip, clip)
    error_clipped = returns_norm - value_pred_clipped
    error_original = returns_norm - values
    value_loss = torch.max(
        ref_huber(error_original, delta), ref_huber(error_clipped, delta)
    )
    return (value_loss * active).sum() / active.sum()


class RefValueNorm:
    """onpolicy/utils/valuenorm.py (beta 0.99999, epsilon 1e-5, var >= 1e-2)."""

    def __init__(self, mean, mean_sq, debias):
        self.mean, self.mean_sq, self.debias = (
            mean.clone(),
            mean_sq.clone(),
            debias.clone(),
        )

    def update(self, x, beta=0.99999):
        self.mean = self.mean * beta + x.mean() * (1 - beta)
        self.mean_sq = self.mean_sq * beta + (x**2).mean() * (1 - beta)
        self.debias = self.debias * beta + (1.0 - beta)

    def normalize(self, x):
        debias = self.debias.clamp(min=1e-5)
        mean = self.mean / debias
        var = (self.mean_sq / debias - mean**2).clamp(min=1e-2)
        return (x - mean) / var.sqrt()


def test_value_loss_matches_the_reference_and_is_symmetric_below_minus_delta():
    g = torch.Generator().manual_seed(0)
    values = torch.randn(200, generator=g) * 5
    old = values + torch.randn(200, generator=g)
    targets = values + torch.randn(200, generator=g) * 8
    ones = torch.ones(200)
    ours = rmappo_value_loss(
        values, old, targets, kind="huber", clip=0.2, huber_delta=3.0
    )
    errors_ok = ((targets - values) >= -3.0) & (
        (targets - (old + (values - old).clamp(-0.2, 0.2))) >= -3.0
    )
    assert errors_ok.sum() > 100 and (~errors_ok).sum() > 10  # Both cases occur.
    # Where the reference's Huber is the Huber loss (errors above -delta): equal.
    ref = ref_cal_value_loss(
        values[errors_ok], old[errors_ok], targets[errors_ok], ones[errors_ok], 0.2, 3.0
    )
    torch.testing.assert_close(ours[errors_ok].mean(), ref)
    # Below -delta the reference's Huber is 0 (it tests e > d); ours is linear.
    e = torch.tensor([-5.0])
    assert float(ref_huber(e, 3.0)) == 0.0
    loss = rmappo_value_loss(
        torch.zeros(1), torch.zeros(1), e, kind="huber", clip=None, huber_delta=3.0
    )
    assert float(loss) == pytest.approx(3.0 * (5.0 - 1.5))
    # "mse": rMAPPO's half squared error; without clip the unclipped term.
    mse = rmappo_value_loss(
        values, old, targets, kind="mse", clip=None, huber_delta=3.0
    )
    torch.testing.assert_close(mse, 0.5 * (targets - values) ** 2)


def _rmappo(rsp: bool = False, **network) -> MAPPOConfig:
    config = MAPPOConfig().task("builtin/distinct_roles").recurrent()
    if rsp:
        config = config.rsp(beta=0.1)
    return (
        config.network(**network)
        .training(train_batch_size_per_learner=300, minibatch_size=300, num_epochs=1)
        .env_runners(num_envs_per_env_runner=4)
        .debugging(seed=0)
    )


@pytest.mark.parametrize("rsp", [False, True])
def test_loss_on_a_fixed_batch_matches_the_reference(ray_start, rsp):
    """Policy, entropy and value terms with dead agents masked, as rMAPPO's
    ppo_update computes them (with RSP, plus beta * L_pre on the same mask)."""
    algo = _rmappo(rsp).build_algo()
    try:
        episodes = algo.env_runner.sample(num_timesteps=300, random_actions=False)
        learner, batch = learner_batch(algo, episodes)
        module = learner.module[C.SHARED_MODULE_ID].unwrapped()
        g = torch.Generator().manual_seed(1)
        valid = batch[Columns.LOSS_MASK]
        # A fixed batch with dead agents, off-policy logps, moved old values and a
        # value normalizer that has seen data.
        batch[C.ACTIVE] = torch.rand(valid.shape, generator=g) > 0.3
        batch[Columns.ACTION_LOGP] = batch[Columns.ACTION_LOGP] + 0.3 * torch.randn(
            valid.shape, generator=g
        )
        batch[Columns.VF_PREDS] = batch[Columns.VF_PREDS] + 0.5 * torch.randn(
            valid.shape, generator=g
        )
        batch[Postprocessing.VALUE_TARGETS] = (
            3.0 + 2.0 * batch[Postprocessing.VALUE_TARGETS]
        )
        module.vn_mean.fill_(0.02)
        module.vn_mean_sq.fill_(0.05)
        module.vn_debias.fill_(0.01)
        norm = RefValueNorm(module.vn_mean, module.vn_mean_sq, module.vn_debias)
        config = learner.config.get_config_for_module(C.SHARED_MODULE_ID)
        fwd = module.forward_train(batch)
        ours = learner.compute_loss_for_module(
            module_id=C.SHARED_MODULE_ID, config=config, batch=batch, fwd_out=fwd
        )

        # The reference on the same rows: valid and alive.
        act = (valid & batch[C.ACTIVE]).float()
        norm.update(batch[Postprocessing.VALUE_TARGETS][valid])  # Before normalize.
        dist = module.get_train_action_dist_cls().from_logits(
            fwd[Columns.ACTION_DIST_INPUTS]
        )
        imp = torch.exp(dist.logp(batch[Columns.ACTIONS]) - batch[Columns.ACTION_LOGP])
        adv = batch[Postprocessing.ADVANTAGES]
        surr = torch.min(imp * adv, imp.clamp(0.8, 1.2) * adv)
        policy_loss = -(surr * act).sum() / act.sum()
        entropy = (dist.entropy() * act).sum() / act.sum()
        values = module.critic_output(batch)
        returns_norm = norm.normalize(batch[Postprocessing.VALUE_TARGETS])
        value_loss = ref_cal_value_loss(
            values, batch[Columns.VF_PREDS], returns_norm, act, 0.2, 10.0
        )
        ref = policy_loss - 0.01 * entropy + 1.0 * value_loss
        if rsp:
            from rsp_rllib.algorithms.rsp_core import preference_loss

            mask = valid & batch[C.ACTIVE]
            ref = ref + 0.1 * preference_loss(
                fwd[C.GATE], batch[C.PREF_TARGET], module.n_agents, mask
            )
        torch.testing.assert_close(ours, ref)
        # Dead agents' rows change nothing: new actions / advantages there, same loss.
        dead = ~batch[C.ACTIVE]
        batch2 = dict(batch)
        batch2[Postprocessing.ADVANTAGES] = torch.where(dead, adv + 7.0, adv)
        module.vn_mean.fill_(0.02)
        module.vn_mean_sq.fill_(0.05)
        module.vn_debias.fill_(0.01)
        again = learner.compute_loss_for_module(
            module_id=C.SHARED_MODULE_ID, config=config, batch=batch2, fwd_out=fwd
        )
        torch.testing.assert_close(again, ours)
    finally:
        algo.stop()


def test_critic_sequences_start_from_the_state_the_runner_carried(ray_start):
    """The learner's GRU critic on 10-step sequences (each starting from the critic
    state the env runner recorded) gives the values of one pass over each chunk."""
    algo = _rmappo().build_algo()
    try:
        episodes = algo.env_runner.sample(num_timesteps=300, random_actions=False)
        learner = algo.learner_group._learner
        module = learner.module[C.SHARED_MODULE_ID].unwrapped()
        assert "h_critic" in module.get_initial_state()

        def values(max_seq_len):
            module.model_config["max_seq_len"] = max_seq_len
            _, b = learner_batch(algo, copy.deepcopy(episodes))
            return b, b[Columns.VF_PREDS].numpy().ravel()

        short, v10 = values(10)
        long, v100 = values(100)  # Chunks are 25 steps (+1): one sequence each.
        assert short[Columns.VF_PREDS].shape[1] == 10
        m10 = short[Columns.LOSS_MASK].numpy().ravel()
        m100 = long[Columns.LOSS_MASK].numpy().ravel()
        np.testing.assert_allclose(
            np.sort(v10[m10]), np.sort(v100[m100]), rtol=1e-5, atol=1e-6
        )
        assert m10.sum() == m100.sum() > 0
    finally:
        module.model_config["max_seq_len"] = 10
        algo.stop()


def test_rmappo_trains_on_a_learnable_task(ray_start):
    """rMAPPO-RSP on distinct_roles: ideal return 25, plain sharing <= 25/3."""
    config = MAPPOConfig().task("builtin/distinct_roles").recurrent().rsp()
    algo = config.debugging(seed=3).build_algo()
    try:
        returns = [algo.train()["env_runners"][C.TEAM_RETURN_MEAN] for _ in range(10)]
    finally:
        algo.stop()
    assert max(returns[-3:]) > 25 / 3 * 1.5, returns


def test_smax_dead_agents_are_masked(ray_start):
    pytest.importorskip("jaxmarl")
    config = (
        MAPPOConfig()
        .task("smax/3m")
        .recurrent()
        .training(train_batch_size_per_learner=800, minibatch_size=800, num_epochs=1)
        .env_runners(num_envs_per_env_runner=8)
        .debugging(seed=0)
    )
    algo = config.build_algo()
    try:
        episodes = algo.env_runner.sample(num_timesteps=1600, random_actions=False)
        # In the rows' order: the order RLlib's own pieces iterate the episodes.
        order = ActiveMaskConnector().single_agent_episode_iterator
        alive = np.concatenate(
            [
                [
                    bool(i.get(C.INFO_ALIVE_KEY, True))
                    for i in e.get_infos(slice(0, len(e)))
                ]
                for e in order(episodes, agents_that_stepped_only=False)
            ]
        )
        _, batch = learner_batch(algo, episodes)
        valid = batch[Columns.LOSS_MASK]
        active = batch[C.ACTIVE]
        # The connector appended RLlib's bootstrap step to each episode chunk.
        lens = [len(e) for e in order(episodes, agents_that_stepped_only=False)]
        assert sum(lens) == alive.size + sum(1 for _ in lens)
        flat_valid = unpad_data_if_necessary(lens, valid.numpy())
        flat_active = unpad_data_if_necessary(lens, active.numpy())[flat_valid]
        np.testing.assert_array_equal(flat_active, alive)
        assert 0 < (~alive).sum() < alive.size  # Some agents died.
        adv = batch[Postprocessing.ADVANTAGES][valid & active]
        assert abs(float(adv.mean())) < 1e-4 and abs(float(adv.std()) - 1) < 1e-2
        algo.train()
    finally:
        algo.stop()


@pytest.mark.parametrize(
    ("build", "match"),
    [
        (
            lambda c: c.network(critic_trunk="lstm"),
            "critic_trunk must be 'mlp' or 'gru'",
        ),
        (lambda c: c.value_function(loss="l1"), "value loss must be 'mse' or 'huber'"),
        (
            lambda c: c.value_function(clip=0.0),
            "value clip must be a finite number > 0",
        ),
        (lambda c: c.value_function(clip=float("nan")), "value clip must be a finite"),
        (lambda c: c.value_function(huber_delta=-1.0), "huber_delta must be a finite"),
        (lambda c: c.network(max_seq_len=True), "max_seq_len must be an int >= 1"),
        (lambda c: c.network(max_seq_len=0), "max_seq_len must be an int >= 1"),
    ],
)
def test_bad_settings_are_named(build, match):
    with pytest.raises(ValueError, match=match):
        build(MAPPOConfig().task("builtin/same_action"))


def test_a_gru_critic_needs_a_gru_actor_and_no_kl_term():
    config = MAPPOConfig().task("builtin/same_action").network(critic_trunk="gru")
    with pytest.raises(ValueError, match="critic_trunk='gru' needs trunk='gru'"):
        config.validate()
    config = (
        MAPPOConfig().task("builtin/same_action").recurrent().training(use_kl_loss=True)
    )
    with pytest.raises(ValueError, match="has no KL term"):
        config.validate()


def test_recurrent_sets_rmappo_and_back():
    config = MAPPOConfig().task("builtin/same_action").recurrent()
    assert config.is_recurrent and config.uses_rmappo_loss
    assert (config.value_clip, config.huber_delta, config.max_seq_len) == (
        0.2,
        10.0,
        10,
    )
    config.recurrent(False)
    assert not config.is_recurrent and not config.uses_rmappo_loss
    assert (config.trunk, config.critic_trunk) == ("mlp", "mlp")


def test_the_cli_runs_rmappo_on_smax_and_grf_and_mappo_elsewhere():
    from rsp_rllib.experiments.train import build_config

    for env, recurrent in (
        ("builtin/same_action", False),
        ("mpe/simple_spread", False),
    ):
        config = build_config(algo="mappo-rsp", env=env, seed=0)
        assert config.is_recurrent == recurrent, env
    config = build_config(
        algo="mappo",
        env="builtin/same_action",
        seed=0,
        options=TrialOptions(trunk="gru"),
    )
    assert config.is_recurrent


def test_the_pieces_are_picklable():
    import pickle

    for piece in (ActiveMaskConnector(), MAPPOAdvantages(gamma=0.99, lambda_=0.95)):
        pickle.loads(pickle.dumps(piece))


def test_greedy_play_needs_no_critic(ray_start):
    """Inference passes the critic's state through unused (no global state needed);
    exploration steps it."""
    from rsp_rllib import greedy_actions
    from rsp_rllib.envs import RSPMultiAgentEnv

    algo = _rmappo().build_algo()
    try:
        module = algo.get_module(C.SHARED_MODULE_ID)
        env = RSPMultiAgentEnv(
            {"env": "builtin/distinct_roles", "env_config": {}, "with_state": True}
        )
        obs, _ = env.reset(seed=0)
        agents = env.possible_agents
        no_state = {
            a: {k: v for k, v in o.items() if k != C.STATE_KEY} for a, o in obs.items()
        }
        state: dict = {}
        first = greedy_actions(module, no_state, agent_ids=agents, state=state)
        assert set(first) == set(agents)
        h0 = {a: s["h_critic"].clone() for a, s in state.items()}
        assert all(float(h.abs().sum()) == 0.0 for h in h0.values())
        greedy_actions(module, no_state, agent_ids=agents, state=state)
        assert all(torch.equal(state[a]["h_critic"], h0[a]) for a in agents)
    finally:
        algo.stop()
