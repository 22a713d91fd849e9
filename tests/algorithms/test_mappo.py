"""Real (short) MAPPO / MAPPO-RSP training on the built-in tasks."""

import numpy as np
import pytest
import torch
from ray.rllib.core.columns import Columns

from rsp_rllib import MAPPO, MAPPOConfig
from rsp_rllib import constants as C
from rsp_rllib.algorithms.registry import ALGORITHMS, get_algorithm
from tests.learner_batch import learner_batch


def small(config: MAPPOConfig, seed: int = 0) -> MAPPOConfig:
    return (
        config.training(
            train_batch_size_per_learner=500, minibatch_size=250, num_epochs=2
        )
        .env_runners(num_envs_per_env_runner=4)
        .debugging(seed=seed)
    )


@pytest.mark.parametrize(
    "name", sorted(n for n, v in ALGORITHMS.items() if v.base == "mappo")
)
def test_every_variant_trains_and_reports_metrics(ray_start, name):
    config = small(get_algorithm(name).build(None).task("builtin/distinct_roles"))
    algo = config.build_algo()
    try:
        result = algo.train()
    finally:
        algo.stop()
    er = result["env_runners"]
    for key in (
        C.RSA_EPISODE_MEAN,
        C.RSA_STEP_MEAN,
        C.OBS_SIM_MEAN,
        C.TEAM_RETURN_MEAN,
        C.EPISODE_LEN_MEAN,
    ):
        assert key in er, key
    assert 1 / 3 - 1e-9 <= er[C.RSA_EPISODE_MEAN] <= 1.0
    assert er[C.EPISODE_LEN_MEAN] == 25
    assert C.WIN_RATE not in er  # This task defines no win.
    learner = result["learners"][C.SHARED_MODULE_ID]
    has_gate = name in ("mappo-rsp", "mappo-rsp-nopref")
    assert (C.PREF_LOSS in learner) == has_gate
    if has_gate:
        for i in range(3):
            assert 0.0 <= learner[C.GATE_MEAN_AGENT.format(i)] <= 1.0
        assert 0.0 <= learner[C.PREF_TARGET_MEAN] <= 1.0
        assert learner[C.PREF_TAU_MEAN] > 0


@pytest.mark.parametrize("trunk", ["mlp", "gru", "rmappo"])
def test_train_batch_logp_matches_sampling_logp(ray_start, trunk):
    """Every column the module reads lines up with the rows it was sampled for."""
    config = MAPPOConfig().task("builtin/distinct_roles").rsp()
    if trunk == "rmappo":
        config = small(config.recurrent())
    else:
        config = small(config.network(trunk=trunk))
    algo = config.build_algo()
    try:
        runner = algo.env_runner
        episodes = runner.sample(num_timesteps=300, random_actions=False)
        learner, batch = learner_batch(algo, episodes)
        module = learner.module[C.SHARED_MODULE_ID]
        with torch.no_grad():
            out = module.forward_train(batch)
        dist = module.get_train_action_dist_cls().from_logits(
            out[Columns.ACTION_DIST_INPUTS]
        )
        logp = dist.logp(batch[Columns.ACTIONS])
        mask = batch[Columns.LOSS_MASK]
        diff = (logp - batch[Columns.ACTION_LOGP])[mask].abs().max().item()
        assert diff < 1e-4
        if trunk != "mlp":
            assert logp.dim() == 2  # [B, T]: sequences of max_seq_len steps.
        result = algo.train()  # And a full PPO update on it.
        assert C.PREF_LOSS in result["learners"][C.SHARED_MODULE_ID]
    finally:
        algo.stop()


def test_rsp_learns_distinct_roles_where_plain_sharing_cannot(ray_start):
    """distinct_roles: ideal return 25; sharing without identity gets <= 25/3."""
    config = MAPPOConfig().task("builtin/distinct_roles").rsp().debugging(seed=3)
    algo = config.build_algo()
    try:
        returns = []
        for _ in range(12):  # 24k env steps.
            returns.append(algo.train()["env_runners"][C.TEAM_RETURN_MEAN])
    finally:
        algo.stop()
    assert max(returns[-3:]) > 25 / 3 * 1.5, returns


def test_algorithm_class_default_config_is_mappo():
    assert isinstance(MAPPO.get_default_config(), MAPPOConfig)


def test_seeded_runs_are_reproducible(ray_start):
    def run():
        algo = small(
            MAPPOConfig().task("builtin/same_action").rsp(), seed=7
        ).build_algo()
        try:
            r = [algo.train() for _ in range(2)][-1]
            w = algo.get_module(C.SHARED_MODULE_ID).state_dict()
            return r["env_runners"][C.TEAM_RETURN_MEAN], {
                k: v.clone() for k, v in w.items()
            }
        finally:
            algo.stop()

    (r1, w1), (r2, w2) = run(), run()
    assert r1 == r2
    for k in w1:
        np.testing.assert_array_equal(w1[k].numpy(), w2[k].numpy())


def test_metrics_visible_in_tune_results(ray_start, tmp_path):
    from ray import tune

    config = small(MAPPOConfig().task("builtin/same_action").rsp())
    tuner = tune.Tuner(
        MAPPO,
        param_space=config,
        run_config=tune.RunConfig(
            stop={"training_iteration": 1}, storage_path=str(tmp_path), verbose=0
        ),
    )
    df = tuner.fit().get_dataframe()
    for col in (
        f"env_runners/{C.RSA_EPISODE_MEAN}",
        f"env_runners/{C.OBS_SIM_MEAN}",
        f"env_runners/{C.TEAM_RETURN_MEAN}",
        f"learners/{C.SHARED_MODULE_ID}/{C.PREF_LOSS}",
    ):
        assert col in df.columns, col


def test_actor_and_critic_have_separate_optimizers(ray_start):
    from rsp_rllib.algorithms.mappo.mappo_learner import (
        ACTOR_OPTIMIZER,
        CRITIC_OPTIMIZER,
    )

    algo = small(MAPPOConfig().task("builtin/same_action").rsp()).build_algo()
    try:
        learner = algo.learner_group._learner
        names = [n for n, _ in learner.get_optimizers_for_module(C.SHARED_MODULE_ID)]
        assert names == [ACTOR_OPTIMIZER, CRITIC_OPTIMIZER]
        module = learner.module[C.SHARED_MODULE_ID]
        (_, critic_opt) = learner.get_optimizers_for_module(C.SHARED_MODULE_ID)[1]
        critic_params = {id(p) for g in critic_opt.param_groups for p in g["params"]}
        assert critic_params == {id(p) for p in module.critic.parameters()}
        stats = algo.train()["learners"][C.SHARED_MODULE_ID]
        assert f"gradients_{ACTOR_OPTIMIZER}_global_norm" in stats
        assert module.vn_debias.item() > 0  # Value normalisation was updated.
    finally:
        algo.stop()


def test_building_an_algorithm_leaves_the_users_process_alone(ray_start):
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        config = MAPPOConfig().task("builtin/same_action").rsp()
        algo = config.build_algo()
        algo.stop()
        assert torch.get_num_threads() == 2  # No process-wide change by default.
        config.tune_process = True  # The CLI's choice: explicit.
        algo = config.build_algo()
        algo.stop()
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(before)
