"""MAPPO's advantage options (EPyMARL's choices): n-step returns, raw advantages,
standardized rewards."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from ray.rllib.connectors.learner import GeneralAdvantageEstimation
from ray.rllib.core.columns import Columns
from ray.rllib.evaluation.postprocessing import Postprocessing

from rsp_rllib import MAPPOConfig
from rsp_rllib import constants as C
from rsp_rllib.algorithms.mappo.mappo_learner import LEARNER_CONNECTOR_STATE_KEY
from rsp_rllib.algorithms.running_stats import RunningMeanStd
from rsp_rllib.connectors import MAPPOAdvantages
from rsp_rllib.connectors.mappo_advantages import nstep_value_targets
from rsp_rllib.experiments.train import apply_overrides
from tests.learner_batch import learner_batch


def ref_nstep(values, rewards, terminateds, truncateds, gamma, n):
    """A direct loop over each row (the layout of RLlib's compute_value_targets)."""
    size = len(rewards)
    out = np.zeros(size)
    for t in range(size):
        total, k = 0.0, 0
        while True:
            i = t + k
            if i >= size:
                break
            total += gamma**k * rewards[i]
            if terminateds[i]:
                break
            if truncateds[i] or k == n - 1:
                if i + 1 < size:
                    total += gamma ** (k + 1) * values[i + 1]
                break
            k += 1
        out[t] = total
    return out


def _chunks(rng, lengths, terminal):
    """Flat episode chunks, each with RLlib's appended bootstrap step."""
    rewards, values, term, trunc, mask = [], [], [], [], []
    for length, done in zip(lengths, terminal, strict=True):
        rewards += list(rng.normal(size=length)) + [0.0]
        values += list(rng.normal(size=length + 1))
        term += [False] * (length - 1) + [done, False]
        trunc += [False] * (length - 1) + [not done, False]
        mask += [True] * length + [False]
    return (
        np.array(values, np.float32),
        np.array(rewards, np.float32),
        np.array(term, np.float32),
        np.array(trunc, np.float32),
        np.array(mask),
    )


@pytest.mark.parametrize("n", [1, 3, 5, 40])
def test_nstep_targets_match_a_direct_loop(n):
    rng = np.random.default_rng(n)
    values, rewards, term, trunc, mask = _chunks(
        rng, [7, 1, 12, 3, 25], [True, False, False, True, False]
    )
    ours = nstep_value_targets(values, rewards, term, trunc, 0.9, n)
    ref = ref_nstep(values, rewards, term, trunc, 0.9, n)
    np.testing.assert_allclose(ours[mask], ref[mask], rtol=1e-5, atol=1e-5)


def test_one_step_targets_are_gae_with_lambda_zero():
    from ray.rllib.utils.postprocessing.value_predictions import (
        compute_value_targets,
    )

    values, rewards, term, trunc, mask = _chunks(
        np.random.default_rng(0), [5, 9, 2], [False, True, False]
    )
    ours = nstep_value_targets(values, rewards, term, trunc, 0.99, 1)
    gae0 = compute_value_targets(values, rewards, term, trunc, 0.99, 0.0)
    np.testing.assert_allclose(ours[mask], gae0[mask], rtol=1e-5, atol=1e-6)


def test_running_reward_statistics_are_the_streams_mean_and_variance():
    rng = np.random.default_rng(1)
    parts = [rng.normal(3.0, 2.0, size=s) for s in (50, 1, 400, 7)]
    stats = RunningMeanStd()
    for part in parts:
        stats.update(part)
    stats.update(np.zeros(0))  # An empty batch changes nothing.
    stream = np.concatenate(parts)
    assert stats.count == pytest.approx(stream.size, abs=1e-3)
    assert stats.mean == pytest.approx(stream.mean(), rel=1e-5)
    assert stats.var == pytest.approx(stream.var(), rel=1e-4)
    again = RunningMeanStd(*stats.get_state())
    np.testing.assert_allclose(again.standardize(stream), stats.standardize(stream))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"estimator": "vtrace"}, "advantage estimator must be one of"),
        ({"nstep": 0}, "nstep must be an int >= 1, got 0"),
        ({"nstep": True}, "nstep must be an int >= 1, got True"),
    ],
)
def test_the_piece_names_bad_options(kwargs, match):
    with pytest.raises(ValueError, match=match):
        MAPPOAdvantages(gamma=0.99, lambda_=0.95, **kwargs)


@pytest.mark.parametrize(
    ("overrides", "match"),
    [
        ({"advantage_estimator": "td"}, "advantage_estimator must be one of"),
        ({"advantage_nstep": -2}, "advantage_nstep must be an int >= 1"),
        ({"standardize_rewards": "yes"}, "standardize_rewards must be True or"),
    ],
)
def test_bad_settings_through_set_are_named(overrides, match):
    config = MAPPOConfig().task("builtin/same_action")
    apply_overrides(config, overrides)
    with pytest.raises(ValueError, match=match):
        config.validate()


def test_defaults_keep_rllibs_gae_piece_and_options_swap_it():
    config = MAPPOConfig().task("builtin/same_action")
    assert not config.uses_mappo_advantages
    for overrides in (
        {"advantage_estimator": "nstep"},
        {"standardize_advantages": False},
        {"standardize_rewards": True},
    ):
        other = MAPPOConfig().task("builtin/same_action")
        apply_overrides(other, overrides)
        assert other.uses_mappo_advantages, overrides
    assert MAPPOConfig().task("builtin/same_action").recurrent().uses_mappo_advantages


def _epymarl_like(seed: int = 0) -> MAPPOConfig:
    return (
        MAPPOConfig()
        .task("builtin/distinct_roles")
        .advantages(estimator="nstep", nstep=5, standardize=False)
        .advantages(standardize_rewards=True)
        .training(train_batch_size_per_learner=300, minibatch_size=300, num_epochs=1)
        .env_runners(num_envs_per_env_runner=4)
        .debugging(seed=seed)
    )


def test_the_learner_computes_epymarls_advantages_and_checkpoints_the_stats(
    ray_start,
):
    """The pipeline's piece has the options; the batch's advantages are the
    n-step returns of standardized rewards minus the values, not standardized;
    the reward statistics are in the learner's state and come back from it."""
    algo = _epymarl_like().build_algo()
    try:
        learner = algo.learner_group._learner
        pipeline = learner._learner_connector
        pieces = [p for p in pipeline.connectors if isinstance(p, MAPPOAdvantages)]
        assert len(pieces) == 1
        assert not any(
            type(p) is GeneralAdvantageEstimation for p in pipeline.connectors
        )
        piece = pieces[0]
        assert (piece.estimator, piece.nstep) == ("nstep", 5)
        assert not piece.standardize_advantages and piece.standardize_rewards

        episodes = algo.env_runner.sample(num_timesteps=300, random_actions=False)
        _, batch = learner_batch(algo, episodes)
        stats = piece._reward_stats[str(C.SHARED_MODULE_ID)]
        mask = batch[Columns.LOSS_MASK].numpy().astype(bool)
        raw_rewards = batch[Columns.REWARDS].numpy()
        assert stats.count == pytest.approx(mask.sum() + 1e-4)
        assert stats.mean == pytest.approx(raw_rewards[mask].mean(), rel=1e-5)
        module = learner.module[C.SHARED_MODULE_ID].unwrapped()
        with torch.no_grad():
            values = module.denormalize_values(module.critic_output(batch)).numpy()
        ref = ref_nstep(
            values,
            stats.standardize(raw_rewards),
            batch[Columns.TERMINATEDS].numpy(),
            batch[Columns.TRUNCATEDS].numpy(),
            algo.config.gamma,
            5,
        )
        targets = batch[Postprocessing.VALUE_TARGETS].numpy()
        np.testing.assert_allclose(targets[mask], ref[mask], rtol=1e-4, atol=1e-4)
        adv = batch[Postprocessing.ADVANTAGES].numpy()
        np.testing.assert_allclose(
            adv[mask], (ref - values)[mask], rtol=1e-4, atol=1e-4
        )
        assert abs(adv[mask].std() - 1.0) > 1e-3  # not standardized

        state = learner.get_state()[LEARNER_CONNECTOR_STATE_KEY]
        saved = state["MAPPOAdvantages"]["reward_stats"][str(C.SHARED_MODULE_ID)]
        assert saved == stats.get_state()
        piece.set_state({})
        assert piece._reward_stats == {}
        learner.set_state({LEARNER_CONNECTOR_STATE_KEY: state})
        assert piece._reward_stats[str(C.SHARED_MODULE_ID)].get_state() == saved
    finally:
        algo.stop()


def test_epymarls_advantages_learn_a_learnable_task(ray_start):
    """Feed-forward MAPPO with n-step, raw advantages and standardized rewards on
    distinct_roles: ideal return 25, plain sharing <= 25/3."""
    algo = (
        _epymarl_like(seed=3)
        .rsp()
        .training(train_batch_size_per_learner=2000, minibatch_size=1000, num_epochs=5)
        .env_runners(num_envs_per_env_runner=16)
        .build_algo()
    )
    try:
        returns = [algo.train()["env_runners"][C.TEAM_RETURN_MEAN] for _ in range(10)]
    finally:
        algo.stop()
    assert max(returns[-3:]) > 25 / 3 * 1.5, returns
