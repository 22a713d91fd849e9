"""The reproduction report: runs.csv and verdicts computed from a dataset."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from rsp_rllib.experiments.report.reproduction import (
    ABLATIONS,
    CLAIMS,
    FULL_SEEDS,
    GRID,
    RUN_COLUMNS,
    GridPart,
    check_one_setting,
    claims,
    compare,
    progress_table,
    runs_table,
    write_reproduction,
)
from rsp_rllib.experiments.sweeps.dataset import SCHEMA, write_results

COLUMNS = [f.name for f in SCHEMA if f.name != "sweep"]


def _dataset(win: dict[str, float], rsa: dict[str, float], wobble: dict[str, float]):
    """3 seeds x 4 iterations per (task, algo): training RSA rsa[algo] +- wobble,
    final greedy win rate win[algo] + seed noise."""
    rows = []
    for task in ("smax/smacv2_5_units", "grf/academy_3_vs_1_with_keeper"):
        for k, algo in enumerate(win):
            for seed in range(3):
                for it in range(1, 5):
                    row = dict.fromkeys(COLUMNS)
                    row.update(
                        sweep_kind="paper_grid",
                        experiment="e",
                        trial_id=f"{task}-{algo}-{seed}",
                        run=algo,
                        run_index=k,
                        algo=algo,
                        base=algo.split("-")[0],
                        variant="rsp" if "rsp" in algo else "shared+id",
                        task=task,
                        beta=0.1 if "rsp" in algo else None,
                        seed=seed,
                        budget=4000,
                        trial_status="ok",
                        trial_complete=True,
                        iteration=it,
                        env_steps=1000.0 * it,
                        time_total_s=10.0 * it,
                        rsa_mean=rsa[algo] + wobble[algo] * (-1) ** it,
                    )
                    if it in (2, 4):
                        row.update(
                            eval_num_episodes=32,
                            eval_win_rate=win[algo] + 0.01 * seed,
                            eval_episode_return_mean=1.0,
                            eval_rsa_mean=rsa[algo],
                        )
                    rows.append(row)
    return pd.DataFrame(rows, columns=COLUMNS)


WIN = {"mappo": 0.2, "mappo-rsp": 0.6, "qmix": 0.5, "qmix-rsp": 0.5}
RSA = {"mappo": 0.9, "mappo-rsp": 0.5, "qmix": 0.9, "qmix-rsp": 0.5}
WOBBLE = {"mappo": 0.01, "mappo-rsp": 0.01, "qmix": 0.01, "qmix-rsp": 0.01}


def test_runs_table_one_row_per_finished_run():
    df = _dataset(WIN, RSA, WOBBLE).assign(sweep="s")
    df.loc[df["trial_id"].str.endswith("qmix-2"), "trial_complete"] = False
    runs = runs_table(df)
    assert list(runs.columns) == RUN_COLUMNS
    assert len(runs) == 2 * 4 * 3 - 2  # Two unfinished qmix runs left out.
    row = runs[(runs["algo"] == "mappo-rsp") & (runs["seed"] == 1)].iloc[0]
    assert row["eval_win_rate"] == pytest.approx(0.61)  # The last evaluation.
    assert row["env_steps"] == 4000 and row["wall_s"] == 40.0
    assert row["rsa_std_over_iters"] == pytest.approx(0.01)  # Second half: +- 0.01.


def test_verdicts_follow_the_intervals():
    runs = runs_table(_dataset(WIN, RSA, WOBBLE).assign(sweep="s"))
    table = claims(runs, ["smax/smacv2_5_units"], ["grf/academy_3_vs_1_with_keeper"])
    got = {
        (r.claim[0], r.task.split("/")[0], r.base): r.verdict
        for r in table.itertuples()
    }
    assert got[("1", "smax", "mappo")] == "holds"  # RSP wins more, RSA stable.
    assert got[("1", "smax", "qmix")] == "holds"  # Same win rate: matches.
    assert got[("2", "grf", "mappo")] == "holds"  # Wins more, lower RSA.
    assert got[("2", "grf", "qmix")] == "cannot tell"  # Same win rate.
    assert got[("3", "smax", "mappo-rsp")] == "cannot tell"  # No ablation runs.
    assert set(table["claim"]) == set(CLAIMS.values())
    # A drifting base RSA breaks claim 1.
    drift = runs_table(_dataset(WIN, RSA, {**WOBBLE, "mappo": 0.2}).assign(sweep="s"))
    table = claims(drift, ["smax/smacv2_5_units"], [])
    assert table.iloc[0]["verdict"] == "does not hold"


def test_compare_needs_three_seeds_and_separated_intervals():
    assert compare([0.1, 0.2], [0.5, 0.6, 0.7]) == "cannot tell"
    assert compare([0.1, 0.11, 0.12], [0.5, 0.51, 0.52]) == "higher"
    assert compare([0.5, 0.51, 0.52], [0.1, 0.11, 0.12]) == "lower"
    assert compare([0.1, 0.5, 0.9], [0.2, 0.5, 0.8]) == "same"


def test_written_files_and_mixed_betas(tmp_path):
    df = _dataset(WIN, RSA, WOBBLE)
    write_results(df, str(tmp_path / "data"), "repro")
    files = write_reproduction(str(tmp_path / "data"), tmp_path / "out")
    names = sorted(p.name for p in files)
    assert {"runs.csv", "claims.md", "progress.md"} <= set(names)
    assert "smax_smacv2_5_units_curves.pdf" in names
    csv = pd.read_csv(tmp_path / "out/runs.csv")
    assert len(csv) == 24 and np.isfinite(csv["eval_win_rate"]).all()
    md = (tmp_path / "out/claims.md").read_text()
    assert (
        "| holds" in md and "python -m rsp_rllib.experiments.report.reproduction" in md
    )
    mixed = runs_table(df.assign(sweep="s"))
    first = mixed.index[mixed["algo"] == "mappo-rsp"][0]
    mixed.loc[first, "beta"] = 1.0  # One seed with another beta.
    with pytest.raises(ValueError, match="several betas"):
        check_one_setting(mixed)


def test_mixed_settings_are_refused_and_unrecorded_ones_not_compared():
    runs = runs_table(_dataset(WIN, RSA, WOBBLE).assign(sweep="s"))
    qmix = runs.index[runs["algo"] == "qmix"]
    runs.loc[qmix, "settings"] = "{}"
    runs.loc[qmix[0], "settings"] = None  # A run from before the column: not compared.
    check_one_setting(runs)
    runs.loc[qmix[1], "settings"] = '{"overrides": {"reward_scale": 10}}'
    with pytest.raises(ValueError, match="several settings") as err:
        check_one_setting(runs)
    assert "reward_scale" in str(err.value) and "qmix" in str(err.value)


def test_ablations_get_a_figure_of_their_own(tmp_path):
    algos = ["mappo", "mappo-rsp", "mappo-rsp-nopref", "mappo-rsp-nogate"]
    df = _dataset(
        dict.fromkeys(algos, 0.5), dict.fromkeys(algos, 0.6), dict.fromkeys(algos, 0.01)
    )
    df = df[df["task"] == "smax/smacv2_5_units"]
    write_results(df, str(tmp_path / "data"), "repro")
    files = write_reproduction(str(tmp_path / "data"), tmp_path / "out")
    names = {p.name for p in files}
    assert {
        "smax_smacv2_5_units_curves.png",
        "smax_smacv2_5_units_ablation_curves.png",
    } <= names
    from rsp_rllib.experiments.report import reproduction

    figs = {
        p.name: set(rows["algo"])
        for p, rows, _ in reproduction._figures(df, tmp_path, "smax/smacv2_5_units")
    }
    assert figs["smax_smacv2_5_units_curves.png"] == {"mappo", "mappo-rsp"}
    assert figs["smax_smacv2_5_units_ablation_curves.png"] == {
        "mappo-rsp",
        *ABLATIONS["mappo-rsp"],
    }
    # Without ablation runs: the main figure only.
    main_only = df[df["algo"].isin(["mappo", "mappo-rsp"])]
    assert [
        p.name
        for p, _, _ in reproduction._figures(main_only, tmp_path, "smax/smacv2_5_units")
    ] == ["smax_smacv2_5_units_curves.png"]


def _ablation_runs(nogate_final: float, nopref_first: float) -> pd.DataFrame:
    """Full RSP wins 0.6 at both evaluations; no-gate ends at ``nogate_final``;
    no-pref starts at ``nopref_first`` and ends at 0.6."""
    algos = ["mappo-rsp", "mappo-rsp-nogate", "mappo-rsp-nopref"]
    df = _dataset(
        {"mappo-rsp": 0.6, "mappo-rsp-nogate": nogate_final, "mappo-rsp-nopref": 0.6},
        dict.fromkeys(algos, 0.5),
        dict.fromkeys(algos, 0.01),
    )
    early = (df["algo"] == "mappo-rsp-nopref") & (df["iteration"] == 2)
    df.loc[early, "eval_win_rate"] = nopref_first + 0.01 * df.loc[early, "seed"]
    return runs_table(df[df["task"] == "smax/smacv2_5_units"].assign(sweep="s"))


@pytest.mark.parametrize(
    ("nogate_final", "nopref_first", "verdict"),
    [
        (0.2, 0.1, "holds"),
        (0.2, 0.6, "holds in part (weight network"),
        (0.6, 0.1, "holds in part (preference loss"),
        (0.6, 0.6, "cannot tell"),
        (0.9, 0.1, "does not hold"),
        (0.2, 0.9, "does not hold"),
    ],
)
def test_claim3_judges_the_gate_by_the_end_and_the_preference_by_the_curve(
    nogate_final, nopref_first, verdict
):
    runs = _ablation_runs(nogate_final, nopref_first)
    nopref = runs[runs["algo"] == "mappo-rsp-nopref"]
    assert nopref["eval_win_rate"].tolist() == pytest.approx([0.6, 0.61, 0.62])
    assert nopref["eval_win_rate_auc"].iloc[0] == pytest.approx(
        (nopref_first + 0.6) / 2
    )
    row = claims(runs, ["smax/smacv2_5_units"], [])
    got = row[row["base"] == "mappo-rsp"].iloc[0]
    assert got["verdict"].startswith(verdict), got["verdict"]
    assert "eval_win_rate_auc" in got["measured"]


def test_every_slice_command_of_the_grid_is_a_valid_sweep_of_one_run():
    """progress.md's commands parse with the real CLI and plan one trial of the
    cell they stand for (unknown names or flags would fail here, not in a session)."""
    import shlex

    from rsp_rllib.experiments.cli import build_parser
    from rsp_rllib.experiments.sweeps.cli import _plan

    parser = build_parser()
    for part in GRID:
        for task, _ in part.tasks:
            for algo in part.algos:
                cmd = part.slice_command(task, algo, 2)
                argv = shlex.split(cmd)
                assert argv[0] == "rsp-rllib"
                args = parser.parse_args(argv[1:])
                plan = _plan(args.sweep, args)
                assert plan.num_trials == 1
                assert [r.algo for r in plan.runs] == [algo]
                assert plan.tasks == (task,) and plan.seeds == (2,)
                assert plan.budget == part.budget
                assert plan.name.startswith(part.prefix) and plan.name.endswith("-s2")
    assert {p.claim for p in GRID} == {1, 2, 3}
    grf = next(p for p in GRID if p.claim == 2)
    assert "checkpoint_reward=True" in grf.slice_command(*grf.tasks[0][:1], "qmix", 0)


def test_progress_counts_runs_at_the_budget_and_times_what_is_left(tmp_path):
    part = GridPart(
        1, (("smax/3m", "3m"),), ("mappo", "qmix"), 3, 1000, "repro-t", 5000
    )
    runs = pd.DataFrame(
        {
            "env": ["smax/3m"] * 4 + ["smax/8m"],
            "algo": ["mappo", "mappo", "qmix", "qmix", "mappo"],
            "seed": [0, 2, 0, 1, 1],
            # qmix seed 1 stopped short of the budget: not done
            "env_steps": [1000, 1200, 1000, 500, 1000],
            "wall_s": [3600.0, 7200.0, 1800.0, 60.0, 5.0],
        }
    )
    t = progress_table(runs, grid=(part,)).set_index("algo")
    assert t.loc["mappo", "done"] == 2 and t.loc["mappo", "left"] == [1]
    assert t.loc["mappo", "median_wall_h"] == pytest.approx(1.5)
    assert t.loc["mappo", "left_h"] == pytest.approx(1.5)
    assert t.loc["qmix", "done"] == 1 and t.loc["qmix", "left"] == [1, 2]
    assert t.loc["qmix", "left_h"] == pytest.approx(1.0)
    # 5x the budget, FULL_SEEDS seeds, at the cell's median wall time.
    assert t.loc["mappo", "full_core_h"] == pytest.approx(1.5 * 5 * FULL_SEEDS)
    empty = progress_table(runs.iloc[:0], grid=(part,)).set_index("algo")
    assert empty.loc["mappo", "left"] == [0, 1, 2]
    assert np.isnan(empty.loc["mappo", "left_h"])


def test_claim3_stays_on_the_ablation_task_when_other_smax_tasks_have_runs():
    """The ablations run on smacv2_5_units; a run on smacv2_10_units (sorted first)
    once moved claim 3's row there, where no ablation runs exist."""
    runs = _ablation_runs(0.2, 0.2)
    other = runs[runs["algo"] == "mappo-rsp"].assign(env="smax/smacv2_10_units")
    runs = pd.concat([runs, other], ignore_index=True)
    table = claims(runs, ["smax/smacv2_10_units", "smax/smacv2_5_units"], [])
    rows = table[table["claim"] == CLAIMS[3]]
    assert set(rows["task"]) == {"smax/smacv2_5_units"}
    got = rows[rows["base"] == "mappo-rsp"].iloc[0]
    assert got["verdict"].startswith("holds"), got["verdict"]
