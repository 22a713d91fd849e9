"""The env-runner / worker-node scaling run (rsp_rllib.experiments.node_scaling)."""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import pandas as pd
import pytest

from rsp_rllib.experiments import node_scaling as ns

BIN = Path(sys.executable).parent


def test_the_cluster_holds_every_placement_at_once():
    # All runs are built before the rounds: every runner's CPU and resource fit.
    cpus = dict(ns.WORKERS)
    left = {n: {"CPU": float(c), **ns.NODE_RESOURCES[n]} for n, c in cpus.items()}
    for p in ns.PLACEMENTS:
        for _ in range(p.runners):
            node = next(
                n
                for n, r in left.items()
                if r.get(p.resource, 0) >= 1 and r["CPU"] >= 1
            )
            left[node]["CPU"] -= 1
            left[node][p.resource] -= 1
    assert all(v >= 0 for r in left.values() for v in r.values())
    # "spread" exists once per node, so its two runners land on two nodes.
    assert sum(r.get("spread", 0) for r in ns.NODE_RESOURCES.values()) == 2
    assert all(r.get("spread") == 1 for r in ns.NODE_RESOURCES.values())


def _rows(per_iter: dict[str, float]) -> pd.DataFrame:
    return pd.DataFrame(
        {
            "algo": "mappo",
            "placement": p,
            "env_steps_per_s": 1000 / s,
            "sample_s": 0.6,
            "learn_s": 0.4,
            "batch_env_steps": 1000.0,
        }
        for p, s in per_iter.items()
    )


def test_extrapolation_is_the_stated_model():
    df = _rows(
        {
            "0 runners": 0.8,
            "1 runner": 1.0,
            "2 runners, 1 node": 0.7,
            "2 runners, 2 nodes": 0.75,
        }
    )
    m = ns.extrapolate(df, (1, 2, 4)).set_index("remote_env_runners_on_as_many_nodes")
    assert m.loc[1, "t_cross_s"] == pytest.approx(0.05)
    assert m.loc[1, "model_env_steps_per_s"] == pytest.approx(1000 / (0.4 + 0.6))
    assert m.loc[4, "model_env_steps_per_s"] == pytest.approx(
        1000 / (0.4 + 0.6 / 4 + 0.05)
    )
    assert list(m["bound_env_steps_per_s"]) == pytest.approx([1000 / 0.4] * 3)
    # Crossing nodes never makes the model faster.
    faster = _rows(
        {
            "0 runners": 0.8,
            "1 runner": 1.0,
            "2 runners, 1 node": 0.7,
            "2 runners, 2 nodes": 0.6,
        }
    )
    assert ns.extrapolate(faster, (2,))["t_cross_s"].iloc[0] == 0.0


def test_bad_names_end_before_a_cluster_starts(capsys):
    assert ns.main(["--task", "no/such", "--out", "unused"]) == 2
    assert "no/such" in capsys.readouterr().err
    assert ns.main(["--algos", "nosuch"]) == 2
    assert "nosuch" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        ns.main(["--rounds", "0"])
    assert "--rounds must be >= 1, got 0" in capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("ray", path=str(BIN)) is None, reason="no ray CLI")
def test_runners_land_where_asked_and_every_row_is_written(tmp_path):
    rc = ns.main(
        [
            "--task",
            "builtin/distinct_roles",
            "--algos",
            "mappo",
            "--rounds",
            "1",
            "--out",
            str(tmp_path),
        ]
    )
    assert rc == 0
    df = pd.read_parquet(tmp_path / "scaling.parquet")
    nodes = dict(zip(df["placement"], df["runner_nodes"].fillna(""), strict=True))
    assert nodes == {
        "0 runners": "",
        "1 runner": "worker_b",
        "2 runners, 1 node": "worker_a,worker_a",
        "2 runners, 2 nodes": "worker_a,worker_b",
    }
    assert (df["env_steps_per_s"] > 0).all() and (df["learn_s"] > 0).all()
    assert "--join" not in (tmp_path / "scaling.md").read_text()
