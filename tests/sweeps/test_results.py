"""Tidy results: Tune rows -> project columns; the partitioned Parquet dataset."""

import math

import pandas as pd
import pytest
from ray.tune import Result

from rsp_rllib.experiments.iteration import flatten_result
from rsp_rllib.experiments.sweeps.dataset import (
    COLUMNS,
    SCHEMA,
    partition_path,
    read_results,
    write_results,
)
from rsp_rllib.experiments.sweeps.results import _regroup, trial_rows


def test_tune_row_reads_like_the_train_result():
    # A row as Tune's metrics_dataframe has it: nested keys joined with "/", and
    # RLlib's own metric names contain "/" too. NaN where a key was not reported.
    flat = {
        "num_env_steps_sampled_lifetime": 4000,
        "env_runners/team/episode_return_mean": 9.5,
        "env_runners/rsa/episode_mean": 0.6,
        "env_runners/team/win_rate": float("nan"),
        "evaluation/env_runners/team/episode_return_mean": 22.0,
        "evaluation/env_runners/num_episodes": 32,
        "learners/shared/policy_loss": -0.1,
        "learners/shared/rsp/gate_mean_agent_1": 0.4,
        "learners/mixer/loss": 7.0,  # Another module's metrics are not read.
        "config/lr": 5e-4,
    }
    row = flatten_result(_regroup(flat))
    assert row["env_steps"] == 4000
    assert row["episode_return_mean"] == 9.5 and row["rsa_mean"] == 0.6
    assert row["win_rate"] is None  # NaN is "not reported".
    assert row["eval_episode_return_mean"] == 22.0
    assert row["eval_num_episodes"] == 32
    assert row["policy_loss"] == -0.1 and "loss" not in row
    assert row["rsp_gate_mean_agent_1"] == 0.4


def _frame(n, **fixed):
    rows = []
    for i in range(n):
        row = dict.fromkeys(COLUMNS)
        row.update(
            sweep_kind="ablation",
            experiment="x-mappo",
            trial_id=f"t{i % 2}",
            run="mappo",
            run_index=0,
            algo="mappo",
            base="mappo",
            variant="shared+id",
            task="builtin/same_action",
            seed=i % 2,
            budget=4000,
            trial_status="ok",
            trial_complete=True,
            iteration=i // 2 + 1,
            env_steps=2000.0 * (i // 2 + 1),
            episode_return_mean=float(i),
        )
        row.update(fixed)
        rows.append(row)
    return pd.DataFrame(rows, columns=COLUMNS)


def test_partitions_read_back_in_one_call(tmp_path):
    root = tmp_path / "rsp_results"
    a = _frame(4)
    b = _frame(2, rsp_gate_mean=0.5, rsp_gate_mean_agents=[0.4, 0.6], beta=0.01)
    write_results(a, str(root), "one")
    path = write_results(b, str(root), "two")
    assert path == partition_path(str(root), "two")
    assert path.endswith("sweep=two/data.parquet")
    # Only the data files: the temp files of the atomic writes are gone.
    assert sorted(p.name for p in root.rglob("*") if p.is_file()) == [
        "data.parquet",
        "data.parquet",
    ]
    df = read_results(str(root))
    assert len(df) == 6
    assert sorted(df["sweep"].unique()) == ["one", "two"]
    # Columns that only the second sweep filled survive (one schema for all).
    two = df[df["sweep"] == "two"]
    assert two["rsp_gate_mean"].eq(0.5).all()
    assert list(two["rsp_gate_mean_agents"].iloc[0]) == [0.4, 0.6]
    assert df[df["sweep"] == "one"]["rsp_gate_mean"].isna().all()
    assert set(COLUMNS) | {"sweep"} == set(df.columns)
    # One partition alone gets its sweep name from the folder.
    one = read_results(str(root / "sweep=one"))
    assert (one["sweep"] == "one").all() and len(one) == 4


def test_rewriting_a_partition_replaces_it(tmp_path):
    write_results(_frame(4), str(tmp_path), "s")
    write_results(_frame(2), str(tmp_path), "s")
    assert len(read_results(str(tmp_path))) == 2


def test_schema_is_fixed():
    assert SCHEMA.field("seed").type == "int64"
    assert SCHEMA.field("beta").type == "double"
    assert SCHEMA.field("trial_complete").type == "bool"


def test_bad_frames_and_paths_are_named(tmp_path):
    with pytest.raises(ValueError, match="lacks columns"):
        write_results(pd.DataFrame({"seed": [0]}), str(tmp_path), "s")
    pd.DataFrame({"x": [1]}).to_parquet(tmp_path / "other.parquet")
    with pytest.raises(ValueError, match="neither a sweep results dataset"):
        read_results(str(tmp_path / "other.parquet"))


def test_nan_is_missing_not_zero(tmp_path):
    df = _frame(2)
    write_results(df, str(tmp_path), "s")
    back = read_results(str(tmp_path))
    assert math.isnan(back["eval_win_rate"].iloc[0])


def test_a_trial_that_never_reported_has_no_rows(tmp_path):
    # What Tune's ResultGrid holds for a trial still pending when interrupted.
    pending = Result(
        metrics={},
        checkpoint=None,
        error=None,
        path=str(tmp_path),
        metrics_dataframe=None,
    )
    assert trial_rows(pending) == []


def test_trial_rows_drop_repeated_evaluations(tmp_path):
    """RLlib repeats the last evaluation in later rows; the hook marks those
    (EVAL_FRESH_KEY False) and the dataset leaves their eval_* empty. Rows of a
    sweep from before the mark (NaN) keep what they report."""
    from rsp_rllib.experiments.sweeps.tuner import EVAL_FRESH_KEY, SWEEP_KEY

    rows = pd.DataFrame(
        {
            "training_iteration": [1, 2, 3, 4],
            "trial_id": "t0",
            "num_env_steps_sampled_lifetime": [2000, 4000, 6000, 8000],
            "time_total_s": [1.0, 2.0, 3.0, 4.0],
            "env_runners/team/episode_return_mean": [1.0, 2.0, 3.0, 4.0],
            "evaluation/env_runners/team/episode_return_mean": [
                float("nan"), 20.0, 20.0, 21.0,
            ],
            "evaluation/env_runners/num_episodes": [float("nan"), 32, 32, 32],
            EVAL_FRESH_KEY: [True, True, False, float("nan")],
        }
    )  # fmt: skip
    sweep = {
        "sweep": "ablation", "experiment": "e", "run": "mappo", "run_index": 0,
        "algo": "mappo", "task": "builtin/same_action", "beta": None,
        "budget": 8000,
    }  # fmt: skip
    result = Result(
        metrics={"config": {SWEEP_KEY: sweep, "seed": 0}},  # Result.config reads it.
        checkpoint=None,
        error=None,
        path=str(tmp_path),
        metrics_dataframe=rows,
    )
    got = [r["eval_episode_return_mean"] for r in trial_rows(result)]
    assert got == [None, 20.0, None, 21.0]


def test_a_partition_written_before_a_metric_was_added_reads_it_as_missing(tmp_path):
    # A partition of an older version (without eval_time_s) beside a new one.
    root = tmp_path / "rsp_results"
    write_results(_frame(2, eval_time_s=1.5), str(root), "new")
    old = root / "sweep=old"
    old.mkdir()
    pd.read_parquet(root / "sweep=new" / "data.parquet").drop(
        columns=["eval_time_s", "settings", "code_version"]
    ).to_parquet(old / "data.parquet")
    df = read_results(str(root))
    assert set(COLUMNS) | {"sweep"} == set(df.columns)
    assert df[df["sweep"] == "old"]["eval_time_s"].isna().all()
    assert df[df["sweep"] == "new"]["eval_time_s"].eq(1.5).all()
    assert df[df["sweep"] == "old"]["settings"].isna().all()  # Not recorded then.
    assert df[df["sweep"] == "old"]["code_version"].isna().all()
    alone = read_results(str(old))
    assert alone["eval_time_s"].isna().all() and len(alone) == 2
