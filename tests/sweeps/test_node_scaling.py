"""The env-runner / worker-node scaling run (rsp_rllib.experiments.node_scaling)."""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import pandas as pd
import pytest

from rsp_rllib.experiments import node_scaling as ns

BIN = Path(sys.executable).parent


@pytest.mark.parametrize("n_algos", [1, 2, 3])
def test_the_cluster_holds_every_placement_of_every_algorithm_at_once(n_algos):
    # All runs are built before the rounds: every runner's CPU and resource fit,
    # and "spread" puts one algorithm's two runners on two nodes.
    workers, resources = ns.cluster_layout(n_algos)
    left = {n: {"CPU": float(c), **resources[n]} for n, c in workers}
    for i in range(n_algos):
        for p in ns.PLACEMENTS:
            used = []
            for _ in range(p.runners):
                key = f"{p.resource}_{i}"
                node = next(
                    n for n, r in left.items() if r.get(key, 0) >= 1 and r["CPU"] >= 1
                )
                left[node]["CPU"] -= 1
                left[node][key] -= 1
                used.append(node)
            assert len(set(used)) == p.nodes
    assert all(v >= 0 for r in left.values() for v in r.values())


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
