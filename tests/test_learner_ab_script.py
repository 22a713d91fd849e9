"""scripts/learner_ab.py: its table and its argument errors (the A/B runs
themselves build algorithms: the script is run by hand, results/README.md)."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from tests.file_modules import load_file

SCRIPT = Path(__file__).resolve().parent.parent / "scripts" / "learner_ab.py"


@pytest.fixture(scope="module")
def ab():
    return load_file(SCRIPT, "learner_ab")


def _result(seconds: float, loss: float = 1.5, checksum: str = "2.0") -> dict:
    return {
        "env_steps": 100,
        "losses": [{"shared/loss": loss}],
        "weights_checksum": checksum,
        "s_per_update": seconds,
    }


def test_table_gives_ratios_medians_and_whether_the_numbers_agree(ab):
    args = argparse.Namespace(task="smax/3m", updates=5, rounds=3, seed=0, note="")
    results = {
        "qmix": [
            (_result(0.6), _result(0.4)),
            (_result(0.5), _result(0.5)),
            (_result(0.9), _result(0.3)),
        ],
        "qmix-rsp": [(_result(0.5), _result(0.5, checksum="2.1"))],
    }
    text = ab.table(args, "abc1234", "0.1.0+gdef", results)
    lines = text.splitlines()
    assert lines[0] == "# qmix, qmix-rsp learner update: abc1234 against 0.1.0+gdef"
    assert "| qmix | 100 | 0 | 0.600 | 0.400 | 1.50 | yes |" in lines
    assert "| qmix | | median | 0.600 | 0.400 | 1.50 | |" in lines
    # Other weights after the same losses: not the same numbers.
    assert "| qmix-rsp | 100 | 0 | 0.500 | 0.500 | 1.00 | NO |" in lines


def test_train_table_gives_speed_ratios_and_whether_the_runs_agree(ab):
    args = argparse.Namespace(
        task="smax/3m", train=40000, rounds=2, seed=1, note="", base_set=[], new_set=[]
    )

    def run(speed: float, ret: str = "1.5") -> dict:
        return {
            "env_steps": 40000,
            "numbers": [ret, "0.5", "2.0"],
            "env_steps_per_s": speed,
        }

    results = {"mappo": [(run(1000), run(1500)), (run(1200), run(1200, "1.6"))]}
    lines = ab.train_table(args, "abc1234", "0.1.0+gdef", results).splitlines()
    assert lines[0] == "# mappo training: abc1234 against 0.1.0+gdef"
    assert "--train 40000 --rounds 2 --seed 1" in lines[2]
    assert "| mappo | 40000 | 0 | 1000 | 1500 | 1.50 | yes |" in lines
    assert "| mappo | 40000 | 1 | 1200 | 1200 | 1.00 | NO |" in lines
    assert "| mappo | | median | 1100 | 1350 | 1.23 | |" in lines
    args.new_set = ["learner_threads=2"]
    lines = ab.train_table(args, "abc1234", "0.1.0+gdef", results).splitlines()
    assert "--seed 1 --new-set learner_threads=2`" in lines[2]


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        ([], "--base REV is required"),
        (["--base", "HEAD", "--updates", "0"], "--updates must be >= 1"),
        (["--base", "HEAD", "--train", "0"], "--train must be >= 1 env steps"),
        (["--base", "no-such-revision-xyz"], "is not a commit of this repository"),
        (["--base", "HEAD", "--new-set", "lr=1"], "--new-set applies to --train"),
        (
            ["--base", "HEAD", "--train", "10", "--base-set", "lr"],
            "--base-set takes KEY=VALUE, got 'lr'",
        ),
    ],
)
def test_bad_arguments_are_named(ab, argv, message, capsys):
    with pytest.raises(SystemExit):
        ab.main(argv)
    assert message in capsys.readouterr().err
