"""Testbed bench: dispatch by task family, merging of result files, run summaries."""

from __future__ import annotations

import json

import pandas as pd
import pytest

from rsp_rllib.envs import football, smax
from rsp_rllib.experiments import bench_testbeds as bt


def test_simulator_module_dispatches_by_family():
    assert bt.simulator_module("smax/smacv2_5_units") is smax
    assert bt.simulator_module("grf/academy_3_vs_1_with_keeper") is football
    with pytest.raises(ValueError, match=r"family 'mpe' has no simulator benchmark"):
        bt.simulator_module("mpe/simple_spread")


def test_wrapped_steps_per_second_runs_the_wrapper():
    assert bt.wrapped_steps_per_second("builtin/same_action", 0.2) > 0
    with pytest.raises(ValueError, match="seconds must be positive"):
        bt.wrapped_steps_per_second("builtin/same_action", 0.0)


def test_merge_replaces_only_the_measured_rows(tmp_path):
    path = tmp_path / "train.csv"
    pd.DataFrame(
        {
            "env": ["grf/a", "smax/b", "smax/b", "smax/b"],
            "algo": ["qmix", "qmix", "mappo", "qmix"],
            "num_env_runners": [0, 0, 0, 1],
            "env_steps_per_s": [1, 2, 3, 4],
        }
    ).to_csv(path, index=False)
    new = pd.DataFrame(
        {
            "env": ["smax/b"],
            "algo": ["qmix"],
            "num_env_runners": [0],
            "env_steps_per_s": [5],
        }
    )
    keys = ["env", "algo", "num_env_runners"]
    merged = bt._merge(path, new, keys)
    # The same task's other algorithms and runner counts stay.
    assert sorted(merged[[*keys, "env_steps_per_s"]].itertuples(index=False)) == [
        ("grf/a", "qmix", 0, 1),
        ("smax/b", "mappo", 0, 3),
        ("smax/b", "qmix", 0, 5),
        ("smax/b", "qmix", 1, 4),
    ]
    assert bt._merge(tmp_path / "missing.csv", new, keys).equals(new)


def _fake_run(root, algo: str, seed: int, finished: bool = True) -> None:
    d = root / algo / f"seed{seed}"
    d.mkdir(parents=True)
    prog = pd.DataFrame(
        {
            "env": "smax/3m",
            "algo": algo,
            "seed": seed,
            "iteration": [1, 2],
            "env_steps": [100.0, 200.0],
            "win_rate": [0.0, 0.5 + seed / 10],
            "rsa_mean": [0.6, 0.7],
            "episode_return_mean": [0.1, 0.4],
            "iter_env_steps_per_s": [50.0, 70.0],
            "eval_win_rate": [float("nan"), 1.0],
            "eval_rsa_mean": [float("nan"), 0.9],
            "eval_episode_return_mean": [float("nan"), 1.5],
        }
    )
    prog.to_parquet(d / "progress.parquet", index=False)
    if finished:
        summary = {
            "env": "smax/3m",
            "algo": algo,
            "seed": seed,
            "env_steps": 200,
            "win_rate": 0.5 + seed / 10,
            "rsa_mean": 0.7,
            "episode_return_mean": 0.4,
            "env_config": {},
        }
        (d / "summary.json").write_text(json.dumps(summary))


def test_summarize_runs_writes_tables_and_curves(tmp_path):
    runs = tmp_path / "smax_runs" / "runs"
    for seed in (0, 1):
        _fake_run(runs, "qmix", seed)
    _fake_run(runs, "mappo", 0, finished=False)  # Unfinished: left out.
    summaries = bt.summarize_runs(runs, "t", "Test runs")
    assert len(summaries) == 2
    out = tmp_path / "smax_runs"
    table = (out / "t.md").read_text()
    assert "0.550 +- 0.050" in table  # Win rate over the two seeds.
    assert (out / "t_curves.png").stat().st_size > 0
    assert len(pd.read_parquet(out / "t_progress.parquet")) == 4
    assert len(pd.read_csv(out / "t.csv")) == 2
    with pytest.raises(ValueError, match="No finished runs"):
        bt.summarize_runs(tmp_path / "empty", "t", "x")


def test_summarize_runs_at_a_common_budget(tmp_path):
    runs = tmp_path / "smax_runs" / "runs"
    for seed in (0, 1):
        _fake_run(runs, "qmix", seed)
    full = bt.summarize_runs(runs, "t", "Test runs", at_steps=200)
    assert full["win_rate"].tolist() == pytest.approx([0.25, 0.3])  # Mean of 2 its.
    assert full["eval_win_rate"].tolist() == [1.0, 1.0]
    assert full["env_steps_per_s"].tolist() == [60.0, 60.0]
    early = bt.summarize_runs(runs, "t", "Test runs", at_steps=150)
    assert early["env_steps"].tolist() == [100.0, 100.0]
    assert early["win_rate"].tolist() == [0.0, 0.0]
    assert "eval_win_rate" not in early  # No evaluation within 150 steps.
    assert "at 150 env steps" in (tmp_path / "smax_runs" / "t.md").read_text()
