"""scripts/jaxmarl_qmix_smax.py's test points and table from a canned run record
(no JaxMARL needed)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from tests.file_modules import load_file

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "jaxmarl_qmix_smax.py"


@pytest.fixture(scope="module")
def jq():
    return load_file(SCRIPT)


def _record(jq, seed: int = 0) -> dict:
    # 10 updates of 2,048 env steps, a test every 5 updates (NUM_UPDATES x 0.5);
    # between tests the baseline logs the last test's values again.
    rows, won, ret = [], 0.0, 0.1
    for update in range(1, 11):
        if update % 5 == 0:
            won, ret = update / 20, update / 10
        rows.append({"env_step": 2048.0 * update, "update_steps": float(update),
                     jq.WON: won, jq.RETURN: ret})  # fmt: skip
    config = {"NUM_UPDATES": 10, "TEST_INTERVAL": 0.5, "HIDDEN_SIZE": 64}
    return {"seed": seed, "config": config, "env_steps": 20480.0,
            "env_steps_per_s": 1000.0, "metrics": rows}  # fmt: skip


def test_test_points_follow_the_baselines_rule(jq):
    tests = jq._tests(_record(jq))
    # The test before training, then at updates 5 and 10 only.
    assert tests == [(0.0, 0.0, 0.1), (10240.0, 0.25, 0.5), (20480.0, 0.5, 1.0)]
    assert jq._at(tests, 10000.0, 20480.0) == "0.00"  # the last test at or before
    assert jq._at(tests, 15000.0, 20480.0) == "0.25"
    assert jq._at(tests, 21000.0, 20480.0) == "0.50"  # within the budget's rounding
    assert jq._at(tests, 15000.0, 12000.0) == "-"  # past a run stopped early
    assert jq._at([], 1.0, 10.0) == "-"  # no test yet


def test_a_run_shorter_than_the_test_interval_tests_every_update(jq):
    record = _record(jq)
    record["config"]["TEST_INTERVAL"] = 0.05  # 10 updates x 0.05 < 1
    assert len(jq._tests(record)) == 1 + 10


def test_table_from_run_records(jq, tmp_path):
    (tmp_path / jq.RECORDS).mkdir()
    (tmp_path / jq.RECORDS / "h64-s0.json").write_text(json.dumps(_record(jq)))
    args = argparse.Namespace(map="smacv2_5_units", steps=20480, hidden=64, ours=None)
    text = jq.table(tmp_path, args)
    row = next(line for line in text.splitlines() if line.startswith("| JaxMARL"))
    # win at 20% .. 100% of 20,480 steps; best 0.50; last return 1.00.
    assert row == ("| JaxMARL QMIX | terminal | 0 | 64 | 20480 | 1000 | 0.00 | "
                   "0.00 | 0.25 | 0.25 | 0.50 | 0.50 | 1.00 | - |")  # fmt: skip
    assert (tmp_path / "jaxmarl_qmix.md").read_text() == text


def test_no_runs_is_a_clear_error(jq, tmp_path):
    (tmp_path / jq.RECORDS).mkdir()
    args = argparse.Namespace(map="m", steps=1, hidden=64, ours=None)
    with pytest.raises(SystemExit, match="no runs in"):
        jq.table(tmp_path, args)


def test_this_projects_runs_beside_with_settings_and_last_q(jq, tmp_path):
    from rsp_rllib.experiments.sweeps.dataset import COLUMNS, write_results

    pd = pytest.importorskip("pandas")
    rows = []
    for i in range(1, 5):  # evaluations at 10k and 20k; Q_tot of every iteration
        row = dict.fromkeys(COLUMNS)
        row.update(algo="qmix", task="smax/m", seed=3, iteration=i, run="qmix",
                   env_steps=5000.0 * i, time_total_s=10.0 * i, settings="{}",
                   q_taken_mean=10.0 * i)  # fmt: skip
        if i % 2 == 0:
            row.update(eval_win_rate=i / 10, eval_episode_return_mean=i / 5)
        rows.append(row)
    write_results(pd.DataFrame(rows), str(tmp_path / "ds"), "probe")
    (tmp_path / jq.RECORDS).mkdir()
    (tmp_path / jq.RECORDS / "h64-s0.json").write_text(json.dumps(_record(jq)))
    args = argparse.Namespace(
        map="m", steps=20000, hidden=64, ours=[str(tmp_path / "ds")]
    )
    row = next(
        line for line in jq.table(tmp_path, args).splitlines() if "`probe`" in line
    )
    # wins at 4k / 8k (none yet), 12k / 16k (0.2 from 10k), 20k (0.4); Q_tot 40.
    assert row == (
        "| this project's QMIX (`probe`, settings `{}`) | bootstrap | 3 | 64 | 20000 | "
        "500 | - | - | 0.20 | 0.20 | 0.40 | 0.40 | 0.80 | 40.0 |"
    )


def test_set_casts_to_the_configs_type_and_names_an_unknown_key(jq):
    config = jq.apply_sets({"LR": 5e-5, "HIDDEN_SIZE": 512}, ["HIDDEN_SIZE=64"])
    assert config == {"LR": 5e-5, "HIDDEN_SIZE": 64}
    with pytest.raises(SystemExit, match="'HIDEN_SIZE' is not a key of JaxMARL"):
        jq.apply_sets(config, ["HIDEN_SIZE=64"])


def test_a_missing_checkout_is_named(jq, tmp_path, capsys):
    with pytest.raises(SystemExit) as err:
        jq.main(["--jaxmarl", str(tmp_path / "nowhere"), "--out", str(tmp_path)])
    assert err.value.code == 2
    assert "expected a JaxMARL checkout (with baselines/QLearning)" in (
        capsys.readouterr().err
    )


def test_time_limit_from_the_setting_or_the_code_that_ran(jq):
    """A --set wins; a run with no code version recorded predates the default; a
    recorded commit is placed against the commit that changed the default."""
    import subprocess

    assert jq._time_limit({"time_limit_terminal": True}, None) == "terminal"
    assert jq._time_limit({"time_limit_terminal": False}, "0.1.0+gffff") == "bootstrap"
    assert jq._time_limit({}, None) == "bootstrap"
    assert jq._time_limit({}, "0.1.0") == "bootstrap"
    change = jq.TIME_LIMIT_DEFAULT_COMMIT
    root = Path(jq.__file__).resolve().parent
    known = subprocess.run(
        ["git", "cat-file", "-e", f"{change}^"], cwd=root, capture_output=True
    )
    if known.returncode != 0:
        pytest.skip(f"this checkout lacks commit {change} and its parent (shallow?)")
    parent = subprocess.run(
        ["git", "rev-parse", "--short=12", f"{change}^"],
        cwd=root, capture_output=True, text=True, check=True,
    ).stdout.strip()  # fmt: skip
    assert jq._time_limit({}, f"0.1.0+g{change}") == "terminal"
    assert jq._time_limit({}, f"0.1.0+g{change}.dirty") == "terminal"
    assert jq._time_limit({}, f"0.1.0+g{parent}") == "bootstrap"
    with pytest.raises(SystemExit, match="cannot place code version"):
        jq._time_limit({}, "0.1.0+gzzzzzzz")


def test_run_records_are_not_ignored_by_git(jq):
    """The records are the results: git must not ignore their folder (it once was
    ``runs/``, which the ignore rules keep out, and the records were lost)."""
    import subprocess

    root = Path(jq.__file__).resolve().parent.parent
    path = f"results/qmix/jaxmarl/{jq.RECORDS}/h64-s0.json"
    done = subprocess.run(
        ["git", "check-ignore", "-q", path], cwd=root, capture_output=True
    )
    if done.returncode == 128:
        pytest.skip("not a git checkout")
    assert done.returncode == 1, f"{path} is ignored by git"
