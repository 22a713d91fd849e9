"""One trial's settings: the single source of the options that ``rsp-rllib train``
and every trial of a sweep share.

:class:`TrialOptions` has one field per option, each with its help text and its
command-line spelling in the field's metadata. Both CLIs add their flags with
:func:`add_trial_arguments` and read them back with :func:`trial_options_from_args`;
a sweep's plan stores the options (``SweepPlan.trial``: saved with the sweep,
compared on ``--resume``, applied to every trial), and ``rsp-rllib train`` writes
them into ``summary.json``. Adding an option is one field here plus what it does
in :func:`rsp_rllib.experiments.train.build_config`.

What a sweep crosses (algorithms, tasks, seeds, betas) and how long a run lasts
(steps, evaluation and checkpoint intervals) are not trial options: a sweep sizes
those itself (``rsp_rllib.experiments.sweeps.grids``).
"""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Callable
from typing import Any

from rsp_rllib.experiments.options import int_at_least, nonneg_float, parse_env_config

__all__ = [
    "TrialOptions",
    "add_trial_arguments",
    "trial_options_from_args",
]


def _option(
    default: Any,
    help: str,
    *,
    parse: Callable[[Any], Any] | None = None,
    unset: str | None = None,
    **argparse_kwargs: Any,
) -> Any:
    """A dataclass field with its command line: ``--<name>`` plus
    ``argparse_kwargs``; ``parse`` turns the parsed value into the field's value;
    ``unset`` says what happens when the field is None (shown in ``--help`` when
    None is the parser's default)."""
    meta = {"help": help, "parse": parse, "unset": unset, "argparse": argparse_kwargs}
    if isinstance(default, dict):
        return dataclasses.field(default_factory=dict, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def _pairs(flag: str) -> Callable[[list[str]], dict[str, Any]]:
    def parse(pairs: list[str]) -> dict[str, Any]:
        return parse_env_config(pairs, flag)

    return parse


@dataclasses.dataclass(frozen=True)
class TrialOptions:
    """How one trial is configured beyond its algorithm, task, seed and budget."""

    env_config: dict[str, Any] = _option(
        {},
        "keyword arguments for the task's factory",
        parse=_pairs("--env-config"),
        nargs="*",
        metavar="KEY=VALUE",
    )
    overrides: dict[str, Any] = _option(
        {},
        "set AlgorithmConfig fields, e.g. --set lr=3e-4 gamma=0.95 "
        "train_batch_size_per_learner=4000 (applied last; named in summary.json)",
        parse=_pairs("--set"),
        flag="--set",
        nargs="*",
        metavar="KEY=VALUE",
    )
    trunk: str | None = _option(
        None,
        "MAPPO variants: mlp = feed-forward MAPPO, gru = rMAPPO (GRU actor and "
        "critic, Huber value loss with clipping, death masking)",
        unset="gru on smax/ and grf/ tasks, mlp elsewhere",
        choices=("mlp", "gru"),
    )
    num_env_runners: int | None = _option(
        None,
        "remote env runners per run (each one more CPU)",
        unset="1 for QMIX variants on 2+ CPUs (its sampling then overlaps the "
        "updates), 0 for MAPPO",
        type=int_at_least(0, "--num-env-runners"),
    )
    num_envs_per_env_runner: int | None = _option(
        None,
        "vectorized envs per env runner",
        unset="the algorithm's default",
        type=int_at_least(1, "--num-envs-per-env-runner"),
    )
    gpus_per_learner: float = _option(
        0.0,
        "GPUs of the learner (fractions pack several sweep trials per GPU)",
        type=nonneg_float("--gpus-per-learner"),
    )

    def __post_init__(self) -> None:
        if self.trunk not in (None, "mlp", "gru"):
            raise ValueError(f"trunk must be 'mlp', 'gru' or None, got {self.trunk!r}")
        for name in ("num_env_runners", "num_envs_per_env_runner"):
            value, low = getattr(self, name), int(name == "num_envs_per_env_runner")
            if value is not None and (
                isinstance(value, bool) or not isinstance(value, int) or value < low
            ):
                raise ValueError(
                    f"{name} must be None or an integer >= {low}, got {value!r}"
                )
        if not isinstance(self.gpus_per_learner, (int, float)) or not (
            self.gpus_per_learner >= 0
        ):
            raise ValueError(
                f"gpus_per_learner must be a number >= 0, got {self.gpus_per_learner!r}"
            )

    def to_dict(self) -> dict[str, Any]:
        """The options as JSON-safe values (summary.json, a sweep's plan)."""
        return {k: _jsonable(v) for k, v in dataclasses.asdict(self).items()}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrialOptions:
        """Inverse of :meth:`to_dict`; unknown keys raise ValueError naming them."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ValueError(
                f"unknown trial options {unknown}; expected some of {sorted(names)}"
            )
        return cls(**data)


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    return repr(value)


def _flag(field: dataclasses.Field) -> str:
    return field.metadata["argparse"].get("flag") or "--" + field.name.replace("_", "-")


def add_trial_arguments(
    parser: argparse.ArgumentParser,
    *,
    defaults: dict[str, Any] | None = None,
    options: type[TrialOptions] = TrialOptions,
) -> None:
    """Adds one flag per field of ``options`` to ``parser``.

    Args:
        parser: The subcommand's parser.
        defaults: Field name -> the default this command uses instead of the
            field's (e.g. a sweep's ``num_env_runners=0``).
        options: The options class (a subclass adds its fields' flags too).
    """
    defaults = dict(defaults or {})
    unknown = sorted(set(defaults) - {f.name for f in dataclasses.fields(options)})
    if unknown:
        raise ValueError(f"defaults for unknown trial options {unknown}")
    for field in dataclasses.fields(options):
        meta = field.metadata
        kwargs = {k: v for k, v in meta["argparse"].items() if k != "flag"}
        if field.name in defaults:
            default = defaults[field.name]
        elif field.default_factory is not dataclasses.MISSING:
            default = [] if kwargs.get("nargs") else field.default_factory()
        else:
            default = field.default
        help_text = meta["help"]
        if default is None and meta["unset"]:
            help_text += f" (default: {meta['unset']})"
        elif default not in (None, [], {}):
            help_text += f" (default: {default})"
        parser.add_argument(
            _flag(field), dest=field.name, default=default, help=help_text, **kwargs
        )


def trial_options_from_args(
    args: argparse.Namespace, options: type[TrialOptions] = TrialOptions
) -> TrialOptions:
    """The options parsed by :func:`add_trial_arguments`.

    Raises:
        argparse.ArgumentTypeError: A malformed value (e.g. ``--set lr``), naming
            the flag.
    """
    values = {}
    for field in dataclasses.fields(options):
        value = getattr(args, field.name)
        parse = field.metadata["parse"]
        values[field.name] = parse(value) if parse is not None else value
    return options(**values)
