"""The target-by-task table's random-play part on the built-in tasks (no Ray)."""

import pytest

from rsp_rllib.experiments.target_by_task import _task_steps, random_play


def test_random_play_target_follows_observation_similarity():
    same_obs = random_play("builtin/distinct_roles", steps=400)
    distractors = random_play("builtin/same_action", steps=400)
    assert same_obs["T_mean"] > 0.95 and same_obs["x_mean"] < 0.05
    assert distractors["T_mean"] < 0.5 and distractors["x_mean"] > 0.2
    assert same_obs["frac_steps_lt2_alive"] == 0.0
    assert same_obs["informative_features"] == "3/3"


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="random-play steps must be >= 1, got 0"):
        random_play("builtin/same_action", steps=0)
    with pytest.raises(SystemExit, match="'builtin/same_action' is not valid"):
        _task_steps(["builtin/same_action"])
