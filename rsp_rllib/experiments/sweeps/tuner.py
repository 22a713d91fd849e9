"""Sweep plan -> Ray Tune experiments (one per Algorithm class) -> ResultGrids.

Each trial is the project's own config for one (algorithm, beta, task, seed),
built by :func:`rsp_rllib.experiments.train.build_config` exactly as ``rsp-rllib train``
builds it, and run by Tune as the harness's one run loop in a function trainable
named after the Algorithm class (``MAPPO``, ``QMIX``; :mod:`.trial`), with the run
folder's verified checkpoints that ``rsp-rllib train`` writes. The runs of a sweep
differ in several config fields at once (sharing mode, RSP options, the task's
wrapper config), so the param space is Tune's own
grid over ``rsp_sweep/run`` x ``rsp_sweep/task`` x ``seed``, and every field that
differs between runs is a ``tune.sample_from`` that reads the value for the
trial's (run, task) from the prebuilt configs (Tune's conditional search space).
The resolved ``rsp_sweep`` dict stays in each trial's config and names the trial
in the results.

Tune packs trials by the resources each Algorithm class asks for
(``Algorithm.default_resource_request``: 1 CPU for a trial with 0 env runners and a
local learner, + 1 CPU per env runner, + ``gpus_per_learner`` GPUs).
"""

from __future__ import annotations

import ast
import dataclasses
import json
import os
import re
from collections.abc import Callable
from typing import Any

from rsp_rllib.experiments.iteration import (
    EVAL_FRESH_KEY,
    PROGRESS_KEY,
    STEPS_KEY,
    TrialResultHook,
)
from rsp_rllib.experiments.run_spec import TrialOptions
from rsp_rllib.experiments.sweeps.grids import Run, SweepPlan
from rsp_rllib.experiments.sweeps.storage import join, list_dir, read_text, write_text
from rsp_rllib.experiments.train import build_config

#: Re-exported: the end-of-iteration rule of every trial lives in
#: ``rsp_rllib.experiments.iteration`` (shared with ``rsp-rllib train``).
__all__ = [
    "EVAL_FRESH_KEY",
    "PROGRESS_KEY",
    "STEPS_KEY",
    "SWEEP_KEY",
    "TrialResultHook",
    "run_sweep",
    "collect_grids",
    "load_plan",
]

#: Key of the sweep's trial description inside each trial's config.
SWEEP_KEY = "rsp_sweep"

#: Tune's compact table: (result key, column header).
METRIC_COLUMNS = {
    "training_iteration": "iter",
    STEPS_KEY: "steps",
    f"{PROGRESS_KEY}/steps_per_s": "steps/s",
    f"{PROGRESS_KEY}/return": "return",
    f"{PROGRESS_KEY}/win": "win",
    f"{PROGRESS_KEY}/rsa": "RSA",
    f"{PROGRESS_KEY}/test_return": "test return",
    f"{PROGRESS_KEY}/test_win": "test win",
    f"{PROGRESS_KEY}/test_rsa": "test RSA",
    "time_total_s": "time (s)",
    f"{PROGRESS_KEY}/eta_s": "ETA (s)",
}
PARAMETER_COLUMNS = {
    f"{SWEEP_KEY}/run": "run",
    f"{SWEEP_KEY}/task": "task",
    "seed": "seed",
}


class _Pick:
    """``tune.sample_from`` function: one config field's value for a (run, task)."""

    def __init__(self, values: dict[str, Any]) -> None:
        self.values = values

    def __call__(self, config: dict[str, Any]) -> Any:
        sweep = config[SWEEP_KEY]
        return self.values[_point(sweep["run"], sweep["task"])]


def _point(run: str, task: str) -> str:
    return f"{run}|{task}"


def trial_config(plan: SweepPlan, run: Run, task: str, seed: int = 0) -> Any:
    """The AlgorithmConfig of one trial (``rsp-rllib train``'s for the same
    options and budget); ``--trunk`` applies to the sweep's MAPPO variants."""
    config = build_config(
        algo=run.algo,
        env=task,
        seed=seed,
        beta=run.beta,
        options=run_options(plan, run),
        eval_every_steps=plan.eval_every,
        budget=plan.budget,
    )
    return config


def run_options(plan: SweepPlan, run: Run) -> TrialOptions:
    """The sweep's trial options as they apply to ``run`` (``--trunk`` only to
    MAPPO variants)."""
    from rsp_rllib.algorithms.registry import get_algorithm

    options = plan.trial
    if options.trunk is not None and get_algorithm(run.algo).base != "mappo":
        options = dataclasses.replace(options, trunk=None)
    return options


def trial_settings(options: TrialOptions) -> str:
    """What a trial ran with beyond its code's defaults, for the dataset's
    ``settings`` column: its env_config, ``--set`` overrides and trunk as sorted
    JSON, the empty ones left out ("{}": the defaults)."""
    settings = {
        "env_config": options.env_config,
        "overrides": options.overrides,
        "trunk": options.trunk,
    }
    return json.dumps(
        {k: v for k, v in settings.items() if v}, sort_keys=True, default=str
    )


@dataclasses.dataclass(frozen=True)
class Experiment:
    """One Tune experiment of a sweep: the runs that share an Algorithm class."""

    name: str
    algo_class: type
    runs: tuple[Run, ...]
    #: Env steps per trial.
    budget: int
    #: Checkpoint every N iterations (and at the end); None: never.
    checkpoint_every: int | None

    @property
    def trainable(self) -> Any:
        """Tune's trainable: the harness's run loop for ``algo_class``
        (:mod:`rsp_rllib.experiments.sweeps.trial`)."""
        from rsp_rllib.experiments.sweeps.trial import trial_trainable

        return trial_trainable(self.algo_class, self.budget, self.checkpoint_every)


def experiments(plan: SweepPlan) -> list[Experiment]:
    """The sweep's Tune experiments (``<name>-<algorithm class>``), in run order."""
    groups: dict[type, list[Run]] = {}
    for run in plan.runs:
        cls = trial_config(plan, run, plan.tasks[0]).algo_class
        groups.setdefault(cls, []).append(run)
    return [
        Experiment(
            f"{plan.name}-{cls.__name__.lower()}",
            cls,
            tuple(runs),
            plan.budget,
            plan.checkpoint_every,
        )
        for cls, runs in groups.items()
    ]


def _same(a: Any, b: Any) -> bool:
    try:
        return bool(a == b)
    except Exception:  # noqa: BLE001 - objects without a usable ==: treat as differing
        return False


def run_metadata(algo: str, task: str) -> dict[str, Any]:
    """What a trial's result rows carry about its algorithm and task, so that
    reading the dataset needs no registry: ``base``, ``variant``,
    ``ideal_return`` and ``ideal_rsa`` (None where the task declares none)."""
    from rsp_rllib.algorithms.registry import get_algorithm
    from rsp_rllib.envs.registry import ideal_values

    variant = get_algorithm(algo)
    ideal = ideal_values(task)
    return {
        "base": variant.base,
        "variant": variant.variant,
        "ideal_return": ideal.get("return"),
        "ideal_rsa": ideal.get("rsa"),
    }


def param_space(plan: SweepPlan, exp: Experiment) -> dict[str, Any]:
    """Tune param space of one experiment (see the module docstring)."""
    from ray import tune

    from rsp_rllib.experiments.code_version import code_version

    version = code_version()
    dicts: dict[str, dict[str, Any]] = {}
    meta: dict[str, dict[str, Any]] = {}
    for run in exp.runs:
        for task in plan.tasks:
            config = trial_config(plan, run, task)
            dicts[_point(run.label, task)] = config.to_dict()
            options = config.rsp_options
            meta[_point(run.label, task)] = {
                "algo": run.algo,
                "run_index": plan.runs.index(run),
                # The beta in force (the default, 0 for no-pref); None where no
                # preference loss exists (no RSP, or no weight network).
                "beta": (
                    float(options.beta)
                    if options is not None and options.gate == "learned"
                    else None
                ),
                "settings": trial_settings(run_options(plan, run)),
                "code_version": version,
                **run_metadata(run.algo, task),
            }
    first = next(iter(dicts.values()))
    keys = set().union(*(d.keys() for d in dicts.values()))
    varying = sorted(
        k
        for k in keys
        if any(k not in d or not _same(d[k], first.get(k)) for d in dicts.values())
    )
    space = {k: v for k, v in first.items() if k not in varying}
    for k in varying:
        space[k] = tune.sample_from(_Pick({p: d.get(k) for p, d in dicts.items()}))
    space["seed"] = tune.grid_search(list(plan.seeds))
    space[SWEEP_KEY] = {
        "sweep": plan.sweep,
        "name": plan.name,
        "experiment": exp.name,
        "budget": plan.budget,
        "run": tune.grid_search([r.label for r in exp.runs]),
        "task": tune.grid_search(list(plan.tasks)),
        **{
            key: tune.sample_from(_Pick({p: m[key] for p, m in meta.items()}))
            for key in next(iter(meta.values()))
        },
    }
    return space


def collect_grids(plan: SweepPlan, storage: str) -> list[Any]:
    """The ResultGrids of the plan's experiments found under ``storage``, read from
    Tune's experiment state without running anything (finished trials, and the
    unfinished ones up to their last reported iteration). Works beside a running
    sweep (Tune rewrites its state every few seconds) and after a kill."""
    from ray import tune

    grids = []
    for exp in experiments(plan):
        path = join(storage, exp.name)
        if tune.Tuner.can_restore(path):
            # Reading needs no param space (only resuming does), so an experiment
            # started by another code version reads too.
            tuner = tune.Tuner.restore(path, trainable=exp.trainable)
            grids.append(tuner.get_results())
    return grids


class ResumeFieldsError(ValueError):
    """An experiment cannot be resumed: this checkout's trial configs have other
    fields than those it was started with."""


#: How Ray 2.60's ``Tuner.restore`` words a param space whose keys differ from the
#: saved one's (``TunerInternal._validate_param_space_on_restore``).
_TUNE_KEYS_MISMATCH = "Invalid `param_space` input to `Tuner.restore()`"


def restore_tuner(path: str, trainable: Any, space: dict[str, Any], **kwargs) -> Any:
    """``tune.Tuner.restore(path, trainable, param_space=space, **kwargs)``.

    Tune resumes an experiment only with a param space of the same keys. A
    sweep's keys are its trial configs' fields, so a checkout that added or
    removed a config field cannot resume an experiment an earlier one started;
    Tune says so by listing some 300 keys twice. This raises a
    :class:`ResumeFieldsError` that names the fields that differ and the code
    version the experiment was started with instead (Tune's other errors pass
    through).
    """
    from ray import tune

    try:
        return tune.Tuner.restore(
            path, trainable=trainable, param_space=space, **kwargs
        )
    except ValueError as e:
        if not str(e).startswith(_TUNE_KEYS_MISMATCH):
            raise
        raise ResumeFieldsError(_keys_mismatch_message(path, str(e))) from None


def _keys_mismatch_message(path: str, tune_message: str) -> str:
    from rsp_rllib.experiments.code_version import code_version

    diff = ""
    found = re.search(r"Got: (\[.*?\])\s*Expected: (\[.*?\])\s*$", tune_message, re.S)
    if found:
        given, saved = (set(ast.literal_eval(g)) for g in found.groups())
        parts = [
            f"{what}: {', '.join(sorted(keys))}"
            for what, keys in (("added", given - saved), ("removed", saved - given))
            if keys
        ]
        diff = f" ({'; '.join(parts)})" if parts else ""
    started = _started_version(path)
    how = _checkout_hint(started)
    return (
        f"cannot resume the experiment at {path}: it was started by rsp_rllib "
        f"{started or '(version not recorded)'}, and this checkout ({code_version()}) "
        f"builds trial configs with other fields{diff}. Tune resumes an experiment "
        "only with the fields it started with: resume it with the code that started "
        f"it ({how}), or start it again under another --name"
    )


def _checkout_hint(version: str | None) -> str:
    """How to get the code of ``version``: ``git checkout <commit>`` when it names
    one (``+g<commit>``)."""
    commit = re.search(r"\+g([0-9a-f]+)", version or "")
    if commit is None:
        return "a checkout of that commit"
    return f"`git checkout {commit.group(1)}`"


def _started_version(path: str) -> str | None:
    """The code version a trial of the experiment at ``path`` recorded in its
    ``params.json`` (None if no trial has one)."""
    versions = started_versions(path)
    return versions[0] if versions else None


def started_versions(path: str) -> list[str]:
    """The code versions the trials of the experiment at ``path`` recorded in
    their ``params.json`` (each trial's first start), each once, in the sorted
    order of the trial folders' names (``list_dir``); empty when there is no
    experiment or no trial recorded one."""
    found: list[str] = []
    for entry in list_dir(path):
        try:
            params = json.loads(read_text(join(entry, "params.json")))
        except (FileNotFoundError, NotADirectoryError, ValueError):
            continue
        version = (params.get(SWEEP_KEY) or {}).get("code_version")
        if version and version not in found:
            found.append(version)
    return found


class ResumeVersionError(ValueError):
    """An experiment's trials were started by other code than this checkout's."""


def check_resume_version(path: str, *, allow_code_change: bool = False) -> str | None:
    """Refuses to resume the experiment at ``path`` with other code than its trials
    started with; returns a warning line to print, or None.

    A resumed trial continues from its checkpoint with this checkout's code, while
    its ``code_version`` (in its results) still names the code it started with: a
    change of behaviour without a new config field (which Tune itself refuses,
    :class:`ResumeFieldsError`) would go unseen in the results. So a trial started
    by another version is a :class:`ResumeVersionError` naming both and the commit
    to resume with, unless ``allow_code_change`` (then a warning). Versions cannot
    be compared when this checkout has uncommitted changes (``.dirty``) or when
    none was recorded (no git checkout, or sweeps older than the field): a warning
    for the first, nothing for the second.
    """
    from rsp_rllib.experiments.code_version import code_version

    current = code_version()
    started = started_versions(path)
    other = [v for v in started if v != current]
    if not other:
        if started and current.endswith(".dirty"):
            return (
                f"[sweep] warning: resuming {path} from a checkout with uncommitted "
                f"changes ({current}): whether its code is the code the trials "
                "started with cannot be told"
            )
        return None
    names = ", ".join(other)
    if allow_code_change:
        return (
            f"[sweep] warning: --allow-code-change: trials of {path} started by "
            f"rsp_rllib {names} continue with this checkout ({current}); their "
            "code_version in the results still names the first"
        )
    how = _checkout_hint(other[0])
    raise ResumeVersionError(
        f"cannot resume the experiment at {path} with this checkout ({current}): "
        f"its trials were started by rsp_rllib {names}, and a resumed trial would "
        "go on with other code while its results name the code it started with. "
        f"Resume it with the code that started it ({how}), pass "
        "--allow-code-change to go on with this checkout, or start it again under "
        "another --name"
    )


def trial_name(trial: Any) -> str:
    """``<run>:<task>:s<seed>`` (Tune's trial name in tables and logs)."""
    s = trial.config[SWEEP_KEY]
    return f"{s['run']}:{s['task']}:s{trial.config['seed']}_{trial.trial_id}"


def trial_dirname(trial: Any) -> str:
    """A short, filesystem-safe trial directory name."""
    return re.sub(r"[^A-Za-z0-9_.=-]+", "_", trial_name(trial))


def plan_path(storage: str, name: str) -> str:
    """Where the plan of sweep ``name`` is saved (for ``--resume``)."""
    return join(storage, f"{name}.plan.json")


def run_sweep(
    plan: SweepPlan,
    *,
    storage: str,
    resume: bool = False,
    max_concurrent: int | None = None,
    max_failures: int = 0,
    report_every_s: float = 30.0,
    on_experiment_done: Callable[[SweepPlan, list[Any]], None] | None = None,
) -> list[Any]:
    """Runs (or resumes) every experiment of ``plan``; Ray must be initialized.

    Args:
        plan: The sweep.
        storage: Tune's storage path: an absolute local path or a URI.
        resume: Continue the experiments found under ``storage`` with
            ``Tuner.restore(..., resume_errored=True)`` (unfinished and errored
            trials resume from their last checkpoint; finished ones are kept);
            start the ones not found. Without it, an existing experiment is an
            error.
        max_concurrent: Tune's ``max_concurrent_trials`` (None = as resources
            allow).
        max_failures: Retries of a failed trial (from its last checkpoint).
        report_every_s: Seconds between Tune's progress tables.
        on_experiment_done: Called with the plan and the ResultGrids so far after
            each experiment (the results are written there).

    Returns:
        One ``ResultGrid`` per experiment.
    """
    from ray import tune

    # Tune's own compact table (CLIReporter) instead of the verbose default.
    os.environ.setdefault("RAY_AIR_NEW_OUTPUT", "0")
    exps = experiments(plan)
    if not resume:
        for exp in exps:
            path = join(storage, exp.name)
            if tune.Tuner.can_restore(path):
                raise FileExistsError(
                    f"experiment {exp.name!r} already exists at {path}: pass "
                    "--resume to continue it, or choose another --name or --storage"
                )
        write_text(plan_path(storage, plan.name), plan.to_json())
    grids = []
    for exp in exps:
        tuner = _tuner(
            plan,
            exp,
            storage,
            resume=resume,
            max_concurrent=max_concurrent,
            max_failures=max_failures,
            report_every_s=report_every_s,
        )
        grid = tuner.fit()
        grids.append(grid)
        if on_experiment_done is not None:
            on_experiment_done(plan, grids)
        expected = len(exp.runs) * len(plan.tasks) * len(plan.seeds)
        ended = sum(
            1
            for r in grid
            if r.error is not None or (r.metrics or {}).get(STEPS_KEY, 0) >= plan.budget
        )
        if ended < expected:
            # Interrupted (e.g. Ctrl-C: Tune saved its state and returned).
            print(
                f"[sweep] {exp.name}: {expected - ended} of {expected} trials did not "
                "finish; stopping here (rerun with --resume to continue)",
                flush=True,
            )
            break
    return grids


def _tuner(
    plan: SweepPlan,
    exp: Experiment,
    storage: str,
    *,
    resume: bool,
    max_concurrent: int | None,
    max_failures: int,
    report_every_s: float,
) -> Any:
    """The Tuner of one experiment: restored when ``resume`` finds it, else new."""
    from ray import tune

    path = join(storage, exp.name)
    if resume and tune.Tuner.can_restore(path):
        print(f"[sweep] resuming {exp.name} from {path}", flush=True)
        # The param space again: Tune keeps its non-primitive values (config
        # classes, the prebuilt configs) only in memory, so trials it had not
        # created yet (with max_concurrent) would get its placeholders instead.
        return restore_tuner(
            path, exp.trainable, param_space(plan, exp), resume_errored=True
        )
    print(
        f"[sweep] starting {exp.name}: {len(exp.runs)} runs x "
        f"{len(plan.tasks)} tasks x {len(plan.seeds)} seeds at {path}",
        flush=True,
    )
    return tune.Tuner(
        exp.trainable,
        param_space=param_space(plan, exp),
        tune_config=tune.TuneConfig(
            max_concurrent_trials=max_concurrent,
            trial_name_creator=trial_name,
            trial_dirname_creator=trial_dirname,
        ),
        run_config=tune.RunConfig(
            name=exp.name,
            storage_path=storage,
            # The trial ends itself at the budget and reports its checkpoints
            # (the run folder, which keeps the one before): Tune keeps the newest.
            checkpoint_config=tune.CheckpointConfig(num_to_keep=1),
            failure_config=tune.FailureConfig(max_failures=max_failures),
            progress_reporter=tune.CLIReporter(
                metric_columns=METRIC_COLUMNS,
                parameter_columns=PARAMETER_COLUMNS,
                max_report_frequency=int(report_every_s),
                max_column_length=40,
                # Explicit: its default depends on Tune's process-wide
                # verbosity, which any earlier Tune run may have lowered.
                print_intermediate_tables=True,
            ),
            verbose=1,
        ),
    )


def load_plan(storage: str, name: str) -> SweepPlan:
    """The plan saved by the first start of sweep ``name`` under ``storage``."""
    path = plan_path(storage, name)
    try:
        text = read_text(path)
    except FileNotFoundError:
        raise FileNotFoundError(
            f"no sweep {name!r} to resume under {storage} (no {path}); start it "
            "without --resume first"
        ) from None
    return SweepPlan.from_json(text)
