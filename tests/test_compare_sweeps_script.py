"""scripts/compare_sweeps.py: its evaluation points, its table and its errors (the
sweeps it compares are run by hand, results/README.md)."""

from __future__ import annotations

import math
from pathlib import Path

import pandas as pd
import pytest

from tests.file_modules import load_file

SCRIPT = Path(__file__).resolve().parent.parent / "scripts" / "compare_sweeps.py"


@pytest.fixture(scope="module")
def cs():
    return load_file(SCRIPT, "compare_sweeps")


def _rows(run, seed, returns, wins, complete=True, task="smax/3m"):
    """A trial's rows: a training row between evaluations (no eval metrics)."""
    out = []
    for i, (ret, win) in enumerate(zip(returns, wins, strict=True)):
        base = {"task": task, "run": run, "seed": seed, "trial_id": f"{run}{seed}"}
        base["trial_complete"] = complete
        out.append(base | {"env_steps": 1000 * i + 500})
        out.append(
            base
            | {
                "env_steps": 1000 * (i + 1) + seed,
                "eval_episode_return_mean": ret,
                "eval_win_rate": win,
            }
        )
    return out


def test_points_are_numbered_per_trial_and_incomplete_trials_dropped(cs):
    df = pd.DataFrame(
        _rows("qmix", 0, [1.0, 2.0], [0.0, 0.5])
        + _rows("qmix", 1, [3.0, 4.0], [0.25, 1.0], complete=False)
    )
    pts = cs.eval_points(df)
    assert pts["seed"].tolist() == [0, 0]
    assert pts["k"].tolist() == [0, 1]
    assert pts["eval_episode_return_mean"].tolist() == [1.0, 2.0]


def test_table_gives_means_stds_and_overlap(cs):
    a = pd.DataFrame(
        _rows("qmix", 0, [1.0, 2.0], [0.0, 0.5])
        + _rows("qmix", 1, [3.0, 2.0], [0.0, 0.5])
    )
    b = pd.DataFrame(
        _rows("qmix", 0, [9.0, 2.0], [0.0, 0.5])
        + _rows("qmix", 1, [9.0, 2.0], [0.0, 0.5])
    )
    t = cs.comparison(a, b, ("A", "B"))
    assert t["k"].tolist() == [0, 1]
    first, second = t.iloc[0], t.iloc[1]
    assert first["eval_episode_return_mean_a"] == 2.0
    assert first["eval_episode_return_mean_a_std"] == 1.0
    assert first["eval_episode_return_mean_b"] == 9.0
    assert not first["eval_episode_return_mean_overlap"]  # 7 apart, spreads 1 + 0.
    assert second["eval_episode_return_mean_overlap"]
    assert first["seeds_a"] == first["seeds_b"] == 2
    assert math.isclose(first["env_steps"], 1000.5)
    text = cs.markdown(t, ("A", "B"), "title")
    assert "## qmix on smax/3m" in text
    assert (
        "| 1,000 | 2 / 2 | 0.00 +- 0.00 | 0.00 +- 0.00 | yes | 2.00 +- 1.00 | "
        "9.00 +- 0.00 | **no** |"
    ) in text


def test_a_task_without_wins_gets_no_verdict_on_them(cs):
    a = pd.DataFrame(_rows("qmix", 0, [1.0], [math.nan], task="mpe/simple_spread"))
    t = cs.comparison(a, a, ("A", "B"))
    assert t["eval_win_rate_overlap"].tolist() == [None]
    assert t["eval_episode_return_mean_overlap"].tolist() == [True]
    assert "| 1,000 | 1 / 1 | - | - | - | 1.00 +- 0.00 | 1.00 +- 0.00 | yes |" in (
        cs.markdown(t, ("A", "B"), "title")
    )


def test_other_runs_in_one_setting_are_named(cs):
    a = pd.DataFrame(_rows("qmix", 0, [1.0], [0.0]))
    b = pd.DataFrame(_rows("mappo", 0, [1.0], [0.0]))
    with pytest.raises(ValueError, match=r"only 'A': \[\('smax/3m', 'qmix'\)\]"):
        cs.comparison(a, b, ("A", "B"))
    none_done = pd.DataFrame(_rows("qmix", 0, [1.0], [0.0], complete=False))
    with pytest.raises(ValueError, match="'B': no complete trial"):
        cs.comparison(a, none_done, ("A", "B"))


def test_missing_results_exit_2_with_the_path(cs, tmp_path, capsys):
    missing = tmp_path / "nothing"
    code = cs.main(
        ["--a", str(missing), "--b", str(missing), "--label-a", "A", "--label-b", "B"]
        + ["--out", str(tmp_path / "out")]
    )
    assert code == 2
    assert str(missing) in capsys.readouterr().err


def test_plot_leaves_out_a_metric_no_run_logged(cs, tmp_path):
    pts = cs.eval_points(
        pd.DataFrame(_rows("qmix", 0, [1.0, 2.0], [math.nan] * 2, task="mpe/x"))
    )
    files = cs.plot((pts, pts), ("A", "B"), "title", tmp_path / "c.png")
    assert [Path(f).name for f in files] == ["c.png", "c.pdf"]
    assert all(Path(f).stat().st_size > 0 for f in files)
