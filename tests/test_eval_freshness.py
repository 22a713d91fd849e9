"""Evaluation metrics belong to the iteration that evaluated.

RLlib's results repeat the last evaluation's metrics in every later iteration;
``rsp-rllib train``'s progress rows, its final evaluation and the sweeps' hook
must not take a repeat for a new evaluation.
"""

from __future__ import annotations

import math

import pandas as pd

from rsp_rllib.experiments.iteration import (
    EVAL_EPISODES,
    EVAL_FRESH_KEY,
    PROGRESS_KEY,
    TrialResultHook,
    evaluation_episodes,
    flatten_result,
)
from rsp_rllib.experiments.run_spec import TrialOptions
from rsp_rllib.experiments.train import build_config, run_training

TASK = "builtin/same_action"


def test_progress_rows_carry_only_their_own_evaluation(ray_start, tmp_path):
    # MAPPO samples 2000 env steps per iteration; eval every 3000 -> every 2nd.
    summary = run_training(
        algo="mappo", env=TASK, steps=8000, seed=0, out=tmp_path,
        eval_every_steps=3000, verbose=False, options=TrialOptions(num_env_runners=0),
    )  # fmt: skip
    df = pd.read_parquet(tmp_path / "progress.parquet")
    assert df["env_steps"].tolist() == [2000, 4000, 6000, 8000]
    assert df["eval_num_episodes"].isna().tolist() == [True, False, True, False]
    assert summary["eval_return_mean"] == df["eval_episode_return_mean"].iloc[-1]
    # Evaluation time is counted in the iterations that evaluated, and only there.
    assert [t > 0 for t in df["eval_time_s"]] == [False, True, False, True]
    assert summary["eval_time_s"] == df["eval_time_s"].sum()
    assert summary["eval_time_s"] < summary["train_time_s"]


def test_a_resumed_run_does_not_take_a_repeat_for_an_evaluation(ray_start, tmp_path):
    # Evaluation every 2nd iteration (2000 env steps each). The first run stops
    # at 4000 right after an evaluation; the resumed run's first iteration (6000)
    # repeats it in RLlib's result and must be left out.
    kw = dict(algo="mappo", env=TASK, seed=0, out=tmp_path, eval_every_steps=4000,
              verbose=False, checkpoint_every=1,
              options=TrialOptions(num_env_runners=0))  # fmt: skip
    run_training(steps=4000, **kw)
    summary = run_training(steps=8000, resume=True, **kw)
    df = pd.read_parquet(tmp_path / "progress.parquet")
    assert df["env_steps"].tolist() == [2000, 4000, 6000, 8000]
    assert df["eval_num_episodes"].isna().tolist() == [True, False, True, False]
    assert summary["eval_return_mean"] == df["eval_episode_return_mean"].iloc[-1]


def test_train_and_sweeps_share_the_end_of_iteration_rule():
    from rsp_rllib.experiments.sweeps.grids import plan_sweep
    from rsp_rllib.experiments.sweeps.tuner import trial_config

    plan = plan_sweep("paper_grid", smoke=True, algos=["mappo"], tasks=[TASK])
    trial = trial_config(plan, plan.runs[0], TASK)
    single = build_config(algo="mappo", env=TASK, seed=0, budget=plan.budget,
                          eval_every_steps=plan.eval_every,
                          options=plan.trial)  # fmt: skip
    hook = TrialResultHook(plan.budget)
    for config in (trial, single):
        assert config.callbacks_on_train_result == hook
        assert config.callbacks_on_algorithm_init == TrialResultHook.sync
        assert config.callbacks_on_checkpoint_loaded == TrialResultHook.sync
        assert config.callbacks_on_evaluate_start == TrialResultHook.evaluation_started
        assert config.callbacks_on_evaluate_end == TrialResultHook.evaluation_ended
    assert (
        build_config(algo="mappo", env=TASK, seed=0).callbacks_on_train_result is None
    )


def test_sweep_hook_evaluates_the_final_policy_at_the_budget(ray_start):
    config = build_config(
        algo="mappo",
        env=TASK,
        seed=0,
        eval_every_steps=4000,
        options=TrialOptions(num_env_runners=0),
    )
    algo = config.build_algo()
    try:
        hook, fresh, episodes = TrialResultHook(6000), [], []
        for _ in range(3):  # 2000 env steps each; RLlib evaluates the 2nd.
            result = algo.train()
            hook(algorithm=algo, result=result)
            fresh.append(result[EVAL_FRESH_KEY])
            episodes.append(evaluation_episodes(algo))
        # The 3rd iteration repeats the 2nd's evaluation; at the budget the hook
        # evaluates again, so the trial's last row is the final policy's.
        assert fresh == [True, True, True]
        assert episodes == [0, EVAL_EPISODES, 2 * EVAL_EPISODES]
        assert "test_return" in result[PROGRESS_KEY]

        # Before the budget, a repeat is marked stale and left out (the 4th
        # iteration evaluates, the 5th repeats it).
        hook = TrialResultHook(10**9)
        for expected in (True, False):
            result = algo.train()
            hook(algorithm=algo, result=result)
            assert result[EVAL_FRESH_KEY] is expected
            assert ("test_return" in result[PROGRESS_KEY]) is expected
        assert result["evaluation"]["env_runners"]["num_episodes"] == EVAL_EPISODES
        assert flatten_result(result, eval_fresh=False)["eval_num_episodes"] is None
        assert evaluation_episodes(algo) == 3 * EVAL_EPISODES
    finally:
        algo.stop()


def test_evaluation_episodes_is_zero_before_any_evaluation(ray_start):
    algo = build_config(
        algo="mappo",
        env=TASK,
        seed=0,
        eval_every_steps=None,
        options=TrialOptions(num_env_runners=0),
    ).build_algo()
    try:
        assert evaluation_episodes(algo) == 0.0
        algo.train()
        assert evaluation_episodes(algo) == 0.0
        assert not math.isnan(evaluation_episodes(algo))
    finally:
        algo.stop()


def test_stop_algorithm_leaves_no_empty_folder_in_ray_results(ray_start):
    import os
    import shutil

    from rsp_rllib.experiments.iteration import stop_algorithm

    opts = TrialOptions(num_env_runners=0)
    algo = build_config(algo="mappo", env=TASK, seed=0, options=opts).build_algo()
    logdir = algo.logdir  # Tune's Trainable made it under ~/ray_results.
    assert os.path.isdir(logdir) and not os.listdir(logdir)
    stop_algorithm(algo)
    assert not os.path.exists(logdir)
    # A folder something was written to is kept.
    algo = build_config(algo="mappo", env=TASK, seed=0, options=opts).build_algo()
    logdir = algo.logdir
    try:
        with open(os.path.join(logdir, "kept.txt"), "w") as f:
            f.write("x")
        stop_algorithm(algo)
        assert os.path.isfile(os.path.join(logdir, "kept.txt"))
    finally:
        shutil.rmtree(logdir, ignore_errors=True)
