"""The run description (``run_spec.TrialOptions``) is the one source of the trial
options: every field is a flag of ``rsp-rllib train`` and ``rsp-rllib sweep``, is
saved with a sweep's plan and compared on ``--resume``, and is written into
``summary.json`` (``tests/test_cli.py::test_set_overrides_and_standard_logs``)."""

from __future__ import annotations

import argparse
import dataclasses
import json

import pytest

from rsp_rllib.experiments.cli import build_parser
from rsp_rllib.experiments.run_spec import (
    TrialOptions,
    add_trial_arguments,
    trial_options_from_args,
)
from rsp_rllib.experiments.sweeps.cli import _check_same_grid
from rsp_rllib.experiments.sweeps.grids import SweepPlan, plan_sweep

#: A value other than the default for every field.
CHANGED = {
    "env_config": {"episode_len": 7},
    "overrides": {"lr": 0.001},
    "trunk": "gru",
    "num_env_runners": 1,
    "num_envs_per_env_runner": 3,
    "gpus_per_learner": 0.5,
}
#: The command line giving CHANGED.
ARGV = [
    "--env-config", "episode_len=7", "--set", "lr=0.001", "--trunk", "gru",
    "--num-env-runners", "1", "--num-envs-per-env-runner", "3",
    "--gpus-per-learner", "0.5",
]  # fmt: skip


def _subparser(name: str) -> argparse.ArgumentParser:
    sub = next(
        a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction)
    )
    return sub.choices[name]


def test_changed_covers_every_field():
    assert set(CHANGED) == {f.name for f in dataclasses.fields(TrialOptions)}
    assert TrialOptions(**CHANGED) != TrialOptions()


@pytest.mark.parametrize("command", ["train", "sweep"])
def test_every_field_is_a_flag_of_both_commands(command):
    parser = _subparser(command)
    head = ["--algo", "mappo", "--env", "x"] if command == "train" else ["paper_grid"]
    args = parser.parse_args([*head, *ARGV])
    assert trial_options_from_args(args) == TrialOptions(**CHANGED)
    defaults = trial_options_from_args(parser.parse_args(head))
    # A sweep's trials share the node's cores: no env runner unless asked for.
    want = TrialOptions(num_env_runners=0) if command == "sweep" else TrialOptions()
    assert defaults == want


def test_a_new_field_needs_no_other_edit():
    @dataclasses.dataclass(frozen=True)
    class More(TrialOptions):
        new_knob: int | None = dataclasses.field(
            default=None,
            metadata={"help": "a knob", "parse": None, "unset": "off", "argparse": {}},
        )

    parser = argparse.ArgumentParser()
    add_trial_arguments(parser, options=More)
    assert "a knob (default: off)" in parser.format_help()
    got = trial_options_from_args(parser.parse_args(["--new-knob", "4"]), More)
    assert got.new_knob == "4" and got.to_dict()["new_knob"] == "4"


def test_the_plan_saves_every_field_and_resume_compares_it():
    plan = plan_sweep("paper_grid", smoke=True, trial=TrialOptions(**CHANGED))
    saved = json.loads(plan.to_json())["trial"]
    assert saved == TrialOptions(**CHANGED).to_dict()
    assert SweepPlan.from_json(plan.to_json()) == plan
    for name in CHANGED:
        other = dataclasses.replace(plan.trial, **{name: TrialOptions().__dict__[name]})
        given = dataclasses.replace(plan, trial=other)
        with pytest.raises(ValueError, match=f"{name}: saved"):
            _check_same_grid(plan, given)
    _check_same_grid(plan, SweepPlan.from_json(plan.to_json()))


def test_plans_saved_before_trial_options_still_load():
    plan = plan_sweep("paper_grid", smoke=True)
    old = json.loads(plan.to_json())
    old.pop("trial")
    old.update(env_config={"episode_len": 9}, num_env_runners=0, gpus_per_learner=0.0)
    old["num_envs_per_env_runner"] = None
    loaded = SweepPlan.from_json(json.dumps(old))
    assert loaded.trial == TrialOptions(
        env_config={"episode_len": 9}, num_env_runners=0
    )


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"num_env_runners": -1}, "num_env_runners must be None or an integer >= 0"),
        ({"num_envs_per_env_runner": 0}, "num_envs_per_env_runner must be None or"),
        ({"trunk": "lstm"}, "trunk must be 'mlp', 'gru' or None, got 'lstm'"),
        ({"gpus_per_learner": -1.0}, "gpus_per_learner must be a number >= 0"),
    ],
)
def test_bad_options_are_named(kwargs, match):
    with pytest.raises(ValueError, match=match):
        TrialOptions(**kwargs)


def test_bad_command_lines_are_named():
    with pytest.raises(ValueError, match=r"unknown trial options \['nope'\]"):
        TrialOptions.from_dict({"nope": 1})
    args = _subparser("train").parse_args(["--algo", "a", "--env", "b", "--set", "lr"])
    with pytest.raises(argparse.ArgumentTypeError, match="--set expects key=value"):
        trial_options_from_args(args)
    with pytest.raises(ValueError, match=r"defaults for unknown trial options"):
        add_trial_arguments(argparse.ArgumentParser(), defaults={"nope": 0})
