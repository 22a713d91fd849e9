"""Choices `rsp-rllib train` / `run_training` make when the user does not."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from rsp_rllib.algorithms import torch_threads
from rsp_rllib.experiments.run_spec import TrialOptions
from rsp_rllib.experiments.train import build_config, default_num_env_runners

REPO = Path(__file__).resolve().parents[1]
TASK = "builtin/same_action"


@pytest.mark.parametrize(
    ("algo", "cpus", "expected"),
    [
        ("qmix", 2, 1),
        ("qmix-rsp", 16, 1),
        ("qmix", 1, 0),  # No second core to sample on.
        ("mappo", 2, 0),
        ("mappo-rsp", 16, 0),
    ],
)
def test_default_env_runners(monkeypatch, algo, cpus, expected):
    monkeypatch.setattr(torch_threads, "usable_cpus", lambda: cpus)
    config = build_config(algo=algo, env=TASK, seed=0)
    assert config.num_env_runners == expected
    assert default_num_env_runners(config) == expected
    # A count the user gives is kept.
    assert (
        build_config(
            algo=algo, env=TASK, seed=0, options=TrialOptions(num_env_runners=0)
        ).num_env_runners
        == 0
    )


def test_qmix_without_sample_ahead_defaults_to_no_runner(monkeypatch):
    monkeypatch.setattr(torch_threads, "usable_cpus", lambda: 2)
    config = build_config(algo="qmix", env=TASK, seed=0)
    config.training(sample_ahead=False)
    assert default_num_env_runners(config) == 0


def test_cli_qmix_trains_with_one_runner_by_default(tmp_path):
    proc = subprocess.run(
        [
            sys.executable, "-m", "rsp_rllib.experiments.cli", "train",
            "--algo", "qmix",
            "--env", TASK, "--env-config", "episode_len=5", "--steps", "400",
            "--eval-every", "0", "--out", str(tmp_path),
        ],
        cwd=REPO, capture_output=True, text=True, timeout=300, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "qmix on builtin/same_action: 1 remote env runner(s)" in proc.stdout
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["num_env_runners"] == 1 and summary["env_steps"] >= 400


def test_qmix_on_smax_makes_pymarl2s_smac_update_cadence_and_reward_scale():
    """One update per 8 new episodes on SMAX (pymarl2's SMAC setting), the team
    reward x10 in the TD targets (SMAC's reward scale) and the time limit as
    terminal (JaxMARL's; on GRF too, as CDS's envs, and on MPE), the library's 4,
    x1 and bootstrapping elsewhere; --set wins over all three. Needs no simulator:
    nothing is built."""
    from rsp_rllib.experiments.train import (
        QMIX_TIME_LIMIT_TERMINAL_FAMILIES,
        SMAC_EPISODES_PER_UPDATE,
        SMAC_REWARD_SCALE,
    )

    assert SMAC_EPISODES_PER_UPDATE == 8 and SMAC_REWARD_SCALE == 10.0
    assert QMIX_TIME_LIMIT_TERMINAL_FAMILIES == ("smax", "grf", "mpe")
    for algo in ("qmix", "qmix-rsp", "vdn", "qmix-rsp-nopref"):
        smax = build_config(algo=algo, env="smax/3m", seed=0)
        assert smax.episodes_per_update == SMAC_EPISODES_PER_UPDATE, algo
        assert smax.reward_scale == SMAC_REWARD_SCALE, algo
        assert smax.time_limit_terminal is True, algo
        # GRF: the time limit terminal (CDS's GRF envs), the library's cadence.
        grf = build_config(algo=algo, env="grf/academy_3_vs_1_with_keeper", seed=0)
        assert (grf.episodes_per_update, grf.reward_scale) == (4, 1.0), algo
        assert grf.time_limit_terminal is True, algo
        # MPE: the time limit terminal (its observations carry no time), the
        # library's cadence.
        mpe = build_config(algo=algo, env="mpe/simple_spread", seed=0)
        assert (mpe.episodes_per_update, mpe.reward_scale) == (4, 1.0), algo
        assert mpe.time_limit_terminal is True, algo
        elsewhere = build_config(algo=algo, env=TASK, seed=0)
        assert (
            elsewhere.episodes_per_update,
            elsewhere.reward_scale,
            elsewhere.time_limit_terminal,
        ) == (4, 1.0, False)
    kept = build_config(
        algo="qmix",
        env="smax/3m",
        seed=0,
        options=TrialOptions(
            overrides={
                "episodes_per_update": 4,
                "reward_scale": 1,
                "time_limit_terminal": False,
            }
        ),
    )
    assert (kept.episodes_per_update, kept.reward_scale, kept.time_limit_terminal) == (
        4,
        1,
        False,
    )
    # MAPPO variants have no such field and are untouched by it.
    assert not hasattr(
        build_config(algo="mappo", env="smax/3m", seed=0), "episodes_per_update"
    )


def test_feed_forward_mappo_on_mpe_standardizes_rewards():
    """MPE's feed-forward MAPPO variants standardize rewards (the evidence:
    results/bench/epymarl_jax_tuning/); rMAPPO, other families and --set keep
    theirs, and the learner then computes advantages with MAPPOAdvantages."""
    from rsp_rllib.experiments.train import REWARD_STANDARDIZED_MAPPO_FAMILIES

    assert REWARD_STANDARDIZED_MAPPO_FAMILIES == ("mpe",)
    for algo in ("mappo", "mappo-rsp", "mappo-rsp-nogate"):
        for env in ("mpe/simple_spread", "mpe/simple_spread_jax"):
            mpe = build_config(algo=algo, env=env, seed=0)
            assert mpe.standardize_rewards and mpe.uses_mappo_advantages, algo
            assert mpe.advantage_estimator == "gae" and mpe.standardize_advantages
        gru = build_config(
            algo=algo,
            env="mpe/simple_spread",
            seed=0,
            options=TrialOptions(trunk="gru"),
        )
        assert gru.is_recurrent and not gru.standardize_rewards, algo
        assert not build_config(algo=algo, env=TASK, seed=0).standardize_rewards
    kept = build_config(
        algo="mappo",
        env="mpe/simple_spread",
        seed=0,
        options=TrialOptions(overrides={"standardize_rewards": False}),
    )
    assert not kept.standardize_rewards and not kept.uses_mappo_advantages


def test_qmix_on_mpe_standardizes_rewards():
    from rsp_rllib.experiments.train import REWARD_STANDARDIZED_QMIX_FAMILIES

    assert REWARD_STANDARDIZED_QMIX_FAMILIES == ("mpe",)
    for algo in ("qmix", "qmix-rsp", "vdn"):
        mpe = build_config(algo=algo, env="mpe/simple_spread_jax", seed=0)
        # No reward scale beside it (validate() would refuse the pair; it also
        # builds the env, which needs the smax extra).
        assert mpe.standardize_rewards and mpe.reward_scale == 1.0, algo
        smax = build_config(algo=algo, env="smax/3m", seed=0)
        assert not smax.standardize_rewards, algo
        assert not build_config(algo=algo, env=TASK, seed=0).standardize_rewards
    kept = build_config(
        algo="qmix",
        env="mpe/simple_spread",
        seed=0,
        options=TrialOptions(overrides={"standardize_rewards": False}),
    )
    assert not kept.standardize_rewards


def test_the_evaluation_interval_follows_an_overridden_train_batch():
    """--set train_batch_size_per_learner=500 makes 500-step iterations: a greedy
    evaluation every 25k env steps is every 50 of them, not every 12 (the interval
    was rounded to the default's 2000-step iteration, so evaluations came every
    6k env steps); an overridden evaluation_interval still wins."""
    kw = {"algo": "mappo", "env": TASK, "seed": 0, "eval_every_steps": 25_000}
    assert build_config(**kw).evaluation_interval == 12  # 2000-step iterations
    small = build_config(
        **kw, options=TrialOptions(overrides={"train_batch_size_per_learner": 500})
    )
    assert small.evaluation_interval == 50
    kept = build_config(
        **kw,
        options=TrialOptions(
            overrides={"train_batch_size_per_learner": 500, "evaluation_interval": 3}
        ),
    )
    assert kept.evaluation_interval == 3


@pytest.mark.parametrize(
    ("overrides", "expected"),
    [
        ({}, "feed-forward"),
        ({"trunk": "gru"}, "gru actor, mlp critic"),
    ],
)
def test_the_summary_names_mappos_networks(overrides, expected):
    from rsp_rllib.experiments.train import _mappo_variant

    config = build_config(algo="mappo", env="builtin/same_action", seed=0)
    for key, value in overrides.items():
        setattr(config, key, value)
    assert _mappo_variant(config) == expected
    assert _mappo_variant(config.recurrent()) == "rMAPPO"
