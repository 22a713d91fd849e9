"""scripts/epymarl_side_by_side.py's table from canned run files (no EPyMARL needed)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.file_modules import load_file

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "epymarl_side_by_side.py"


@pytest.fixture(scope="module")
def sbs():
    return load_file(SCRIPT)


def _run(out: Path, side: str, seed: int, sps: float, evals, tag=None) -> None:
    record = {"side": side, "algo": "mappo", "seed": seed, "budget": 50_000,
              "env_steps_per_s": sps, "test_episodes": 32, "evals": evals,
              "tag": tag}  # fmt: skip
    runs = out / "run_records"
    runs.mkdir(parents=True, exist_ok=True)
    (runs / f"{side}-mappo{'-' + tag if tag else ''}-s{seed}.json").write_text(
        json.dumps(record)
    )


def test_interpolation_inside_and_outside_the_evaluations(sbs):
    evals = [[0, -30.0], [20_000, -20.0], [40_000, -10.0]]
    assert sbs._at(evals, 10_000) == pytest.approx(-25.0)
    assert sbs._at(evals, 40_000) == pytest.approx(-10.0)
    assert sbs._at(evals, 50_000) is None  # Past the last evaluation: no guess.


def test_table_means_over_seeds_and_ratio_to_epymarl(sbs, tmp_path):
    for seed, (a, b) in enumerate([(-20.0, -22.0), (-22.0, -24.0)]):
        _run(tmp_path, "epymarl", seed, 400.0, [[0, -30.0], [50_000, a]])
        _run(tmp_path, "ours", seed, 1000.0, [[0, -30.0], [50_000, b]])
    _run(tmp_path, "ours", 0, 900.0, [[0, -30.0], [50_000, -19.0]], tag="b500")
    df = sbs.table(tmp_path, 25_000)
    assert sorted(df["side"].unique()) == ["EPyMARL", "rsp_rllib", "rsp_rllib (b500)"]
    md = sbs.markdown(df, 25_000)
    header = next(line for line in md.splitlines() if line.startswith("| measure"))
    assert header == "| measure | EPyMARL | rsp_rllib | rsp_rllib (b500) |"
    assert "| training env steps/s | 400 +- 0 (2) | 1000 +- 0 (2) (2.50x) |" in md
    # At 50k: EPyMARL -21 +- 1, ours -23 +- 1 (2 seeds each), b500 one seed.
    assert "| greedy return at 50k | -21.00 +- 1.00 (2) | -23.00 +- 1.00 (2) |" in md
    assert (tmp_path / "side_by_side.csv").is_file()


def test_bad_steps_argument_is_named(sbs):
    with pytest.raises(Exception, match="--steps 'qmix=x': expected ALGO=N"):
        sbs._steps(["qmix=x"])


def test_sides_runs_only_the_named_side_and_skips_finished_runs(
    sbs, tmp_path, monkeypatch
):
    import argparse

    done = []
    monkeypatch.setattr(
        sbs, "_one", lambda args, side, algo, seed, steps, path: done.append(path.name)
    )
    _run(tmp_path, "ours", 3, 1000.0, [[0, -30.0]])  # ours, seed 3: finished
    args = argparse.Namespace(
        out=str(tmp_path), first_seed=3, seeds=2, seed_stride=1, algos=["mappo"],
        tag=None,
        steps={"mappo": 50_000}, sides=["ours"],
    )  # fmt: skip
    sbs.run_all(args)
    assert done == ["ours-mappo-s4.json"]
    done.clear()
    sbs.run_all(argparse.Namespace(**{**vars(args), "sides": ["epymarl", "ours"]}))
    # Seed 3 EPyMARL first, seed 4 this project first (alternating), seed 3 ours kept.
    assert done == [
        "epymarl-mappo-s3.json",
        "ours-mappo-s4.json",
        "epymarl-mappo-s4.json",
    ]


def test_seed_stride_spaces_the_seeds(sbs, tmp_path, monkeypatch):
    import argparse

    done = []
    monkeypatch.setattr(
        sbs, "_one", lambda args, side, algo, seed, steps, path: done.append(seed)
    )
    args = argparse.Namespace(
        out=str(tmp_path), first_seed=1, seeds=3, seed_stride=16, algos=["mappo"],
        tag=None, steps={"mappo": 50_000}, sides=["ours"],
    )  # fmt: skip
    sbs.run_all(args)
    assert done == [1, 17, 33]


def test_a_bad_seed_stride_is_named(sbs, capsys):
    with pytest.raises(SystemExit):
        sbs.main(["--table-only", "--seed-stride", "0"])
    assert "--seeds 3 and --seed-stride 0: both must be >= 1" in capsys.readouterr().err


def test_the_jax_task_needs_a_tag(sbs, capsys):
    with pytest.raises(SystemExit):
        sbs.main(
            [
                "--task",
                "mpe/simple_spread_jax",
                "--epymarl",
                "E",
                "--epymarl-python",
                "P",
            ]
        )
    assert "--set and --task need --tag NAME" in capsys.readouterr().err


def test_table_only_takes_the_runs_flags_without_a_tag(sbs, monkeypatch, tmp_path):
    """``--table-only`` runs nothing, so a results README's ``$S --table-only`` with
    ``--task`` in ``$S`` just rewrites the table."""
    written = []
    monkeypatch.setattr(sbs, "table", lambda out, every: written.append(out) or None)
    monkeypatch.setattr(sbs, "markdown", lambda df, every: "table")
    monkeypatch.setattr(sbs, "plot", lambda df, path: None)
    out = tmp_path / "bench"
    out.mkdir()
    args = ["--task", "mpe/simple_spread_jax", "--out", str(out), "--table-only"]
    assert sbs.main(args) == 0
    assert written == [out] and (out / "side_by_side.md").read_text() == "table"
