"""scripts/setting_ab.py: its table and its argument errors (the A/B itself builds an
algorithm: the script is run by hand, results/README.md)."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from tests.file_modules import load_file

SCRIPT = Path(__file__).resolve().parent.parent / "scripts" / "setting_ab.py"


@pytest.fixture(scope="module")
def ab():
    return load_file(SCRIPT, "setting_ab")


def test_table_gives_medians_and_ratios_to_the_first_value(ab):
    args = argparse.Namespace(
        algo="qmix",
        task="smax/3m",
        setting="rsp_rllib.rl_modules.q_networks:LENGTH_BUCKETS",
        values=["4", "8"],
        rounds=3,
        seed=0,
        note="quiet",
    )
    text = ab.table(args, 4558, {"4": [1.0, 0.9, 1.2], "8": [0.5, 0.4, 0.6]})
    lines = text.splitlines()
    assert lines[0] == (
        "# qmix learner update on smax/3m: rsp_rllib.rl_modules.q_networks:"
        "LENGTH_BUCKETS"
    )
    assert "| 4 | 1.000 | 1.00 | 3 |" in lines
    assert "| 8 | 0.500 | 2.00 | 3 |" in lines
    assert "(quiet)" in text and "4558 env steps" in text


@pytest.mark.parametrize(
    ("argv", "match"),
    [
        (["--setting", "no_colon", "--values", "1", "2"], "expected MODULE:ATTR"),
        (["--setting", "m:not-an-attr", "--values", "1", "2"], "expected MODULE:ATTR"),
        (["--setting", "m:X", "--values", "1", "(2"], "--values"),
        (["--setting", "m:X", "--values", "1", "abc"], "not Python literals"),
        (["--setting", "m:X", "--values", "1"], "at least two values"),
        (["--setting", "m:X", "--values", "1", "2", "--rounds", "0"], "--rounds"),
    ],
)
def test_bad_arguments_are_named(ab, capsys, argv, match):
    with pytest.raises(SystemExit) as exc:
        ab.main(["--algo", "qmix", "--task", "smax/3m", *argv])
    assert exc.value.code == 2
    assert match in capsys.readouterr().err
