"""Command-line options of a sweep: ``rsp-rllib sweep NAME`` and ``tune_sweeps/*.py``.

Both call :func:`run_from_args` with the same options, so a script in
``tune_sweeps/`` is the same thing as the subcommand.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import os
import sys
from pathlib import Path
from typing import Any

from rsp_rllib.experiments.options import nonneg_float, nonneg_int, positive_int
from rsp_rllib.experiments.run_spec import add_trial_arguments, trial_options_from_args
from rsp_rllib.experiments.sweeps.grids import (
    NAME_RE,
    SWEEPS,
    TRIAL_RUNNER,
    SweepPlan,
    plan_sweep,
)
from rsp_rllib.experiments.sweeps.storage import absolute, join

#: Tune's conventional storage folder.
DEFAULT_STORAGE = "~/ray_results"
#: The results dataset's folder under the storage path (unless --results).
RESULTS_DIRNAME = "rsp_results"

#: Plan fields that define the grid (compared on --resume), besides every trial
#: option (``SweepPlan.trial``).
_GRID_FIELDS = (
    "sweep",
    "runs",
    "tasks",
    "seeds",
    "budget",
    "eval_every",
    "checkpoint_every",
)


def _name(s: str) -> str:
    if not NAME_RE.match(s):
        raise argparse.ArgumentTypeError(
            f"--name must be letters, digits, '_', '.', '-' (a folder and partition "
            f"name), got {s!r}"
        )
    return s


def add_sweep_arguments(p: argparse.ArgumentParser) -> None:
    """The options of one sweep (everything but its name)."""
    _add_grid_arguments(p)
    # Trials share the node's cores: no remote env runner unless asked for.
    add_trial_arguments(p, defaults={"num_env_runners": 0})
    _add_running_arguments(p)


def _add_grid_arguments(p: argparse.ArgumentParser) -> None:
    """What the sweep crosses and how long each trial runs."""
    p.add_argument(
        "--smoke", action="store_true", help="the small size (minutes on 2 cores)"
    )
    p.add_argument(
        "--name",
        type=_name,
        default=None,
        help="name of this sweep run (experiments and results partition); "
        "default NAME or NAME-smoke",
    )
    p.add_argument("--algos", nargs="+", default=None, help="algorithm names")
    p.add_argument("--tasks", nargs="+", default=None, help="task names")
    p.add_argument("--seeds", type=positive_int, default=None, help="number of seeds")
    p.add_argument(
        "--first-seed",
        type=nonneg_int,
        default=0,
        metavar="SEED",
        help="seeds run SEED .. SEED + seeds - 1 (adds seeds to an earlier sweep "
        "as a sweep of its own name)",
    )
    p.add_argument(
        "--betas",
        nargs="+",
        type=nonneg_float("--betas"),
        default=None,
        help="preference-loss weights for the RSP variants",
    )
    p.add_argument(
        "--budget", type=positive_int, default=None, help="env steps per trial"
    )
    p.add_argument(
        "--eval-every",
        type=positive_int,
        default=None,
        metavar="STEPS",
        help="greedy evaluation (32 episodes) every STEPS env steps and at the end",
    )
    p.add_argument(
        "--checkpoint-every",
        type=positive_int,
        default=None,
        metavar="ITERS",
        help="checkpoint every ITERS iterations (and at the end)",
    )


def _add_running_arguments(p: argparse.ArgumentParser) -> None:
    """Where the sweep runs and keeps its files, resuming and collecting."""
    p.add_argument(
        "--storage",
        default=DEFAULT_STORAGE,
        metavar="PATH_OR_URI",
        help="Tune storage: a local path or a URI such as s3://bucket/prefix "
        f"(default {DEFAULT_STORAGE})",
    )
    p.add_argument(
        "--results",
        default=None,
        metavar="PATH_OR_URI",
        help=f"results dataset (default STORAGE/{RESULTS_DIRNAME})",
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue an interrupted sweep from its checkpoints (same options)",
    )
    p.add_argument(
        "--allow-code-change",
        action="store_true",
        help="with --resume: continue trials that another code version (commit) "
        "started with this checkout's code (refused without it)",
    )
    p.add_argument(
        "--collect",
        action="store_true",
        help="run nothing: write the results dataset from what the sweep's Tune "
        "storage holds so far (beside a running sweep, or after a kill; same "
        "options as the sweep)",
    )
    p.add_argument(
        "--max-concurrent",
        type=positive_int,
        default=None,
        help="most trials at once (default: as the cluster's resources allow)",
    )
    p.add_argument(
        "--max-failures", type=nonneg_int, default=0, help="retries of a failed trial"
    )
    p.add_argument(
        "--num-cpus",
        type=positive_int,
        default=None,
        help="CPUs of the local Ray started when no cluster is given (default all)",
    )
    p.add_argument(
        "--address",
        default=None,
        help="Ray cluster to join (default: $RAY_ADDRESS, as inside `ray job "
        "submit`, else a new local Ray)",
    )
    p.add_argument(
        "--report-every",
        type=float,
        default=30.0,
        metavar="SECONDS",
        help="seconds between Tune's progress tables",
    )


def _plan(sweep: str, args: argparse.Namespace) -> SweepPlan:
    return plan_sweep(
        sweep,
        smoke=args.smoke,
        name=args.name,
        algos=args.algos,
        tasks=args.tasks,
        seeds=args.seeds,
        first_seed=args.first_seed,
        betas=args.betas,
        budget=args.budget,
        eval_every=args.eval_every,
        checkpoint_every=args.checkpoint_every,
        trial=trial_options_from_args(args),
    )


def _check_same_grid(saved: SweepPlan, given: SweepPlan) -> None:
    def fields(plan: SweepPlan) -> dict[str, Any]:
        d = dataclasses.asdict(plan)
        return {**{k: d[k] for k in _GRID_FIELDS}, **plan.trial.to_dict()}

    a, b = fields(saved), fields(given)
    diff = {k: (a[k], b[k]) for k in a if a[k] != b[k]}
    if diff:
        lines = "; ".join(
            f"{k}: saved {v[0]!r}, given {v[1]!r}" for k, v in diff.items()
        )
        raise ValueError(
            f"--resume: the options differ from those sweep {saved.name!r} was "
            f"started with ({lines}); rerun the original command with --resume"
        )


def _check_trial_runner(saved: SweepPlan) -> None:
    """A sweep whose trials Tune ran another way resumes only with the code that
    started it (its checkpoints and Tune state are of that kind)."""
    if saved.trial_runner != TRIAL_RUNNER:
        raise ValueError(
            f"--resume: sweep {saved.name!r} was started by an older rsp_rllib "
            f"(its trials run as {saved.trial_runner!r}, this version runs them as "
            f"{TRIAL_RUNNER!r}: the run loop of sweeps/trial.py); resume it with "
            "the version that started it (each trial's code_version in its "
            "results), or start it again under another --name (--collect still "
            "reads it)"
        )


def _check_code_versions(plan: SweepPlan, storage: str, allow: bool) -> None:
    """Each experiment's trials resume only with the code they started with, or
    with ``--allow-code-change`` (a warning); before Ray starts."""
    from rsp_rllib.experiments.sweeps.tuner import check_resume_version, experiments

    for exp in experiments(plan):
        warning = check_resume_version(join(storage, exp.name), allow_code_change=allow)
        if warning:
            print(warning, file=sys.stderr, flush=True)


def oversubscription_warning(args: argparse.Namespace) -> str | None:
    """A warning line when a local Ray is to be started with more CPUs
    (``--num-cpus``) than this machine has; None otherwise (or on a cluster)."""
    if args.address or os.environ.get("RAY_ADDRESS") or not args.num_cpus:
        return None
    cores = os.cpu_count() or 1
    if args.num_cpus <= cores:
        return None
    return (
        f"[sweep] warning: --num-cpus {args.num_cpus} is more than this machine's "
        f"{cores} CPUs: trials will share cores (their env steps/s are not "
        "comparable with a run of one trial per core)"
    )


def _init_ray(plan: SweepPlan, args: argparse.Namespace) -> bool:
    """Joins the given cluster or starts a local Ray (False if already running),
    then checks that every trial fits it (a trial that cannot would stay pending
    forever)."""
    import ray

    from rsp_rllib.experiments.cluster import check_fits, init_ray, trial_resources
    from rsp_rllib.experiments.sweeps.tuner import trial_config
    from rsp_rllib.experiments.train import validated

    warning = None if ray.is_initialized() else oversubscription_warning(args)
    if warning:
        print(warning, file=sys.stderr, flush=True)
    started = init_ray(args.address, num_cpus=args.num_cpus)
    try:
        check_fits(
            {
                f"{run.label} on {task}": trial_resources(
                    validated(trial_config(plan, run, task))
                )
                for run in plan.runs
                for task in plan.tasks
            }
        )
    except BaseException:
        if started:
            ray.shutdown()
        raise
    return started


def _error(message: Any) -> int:
    print(f"rsp-rllib sweep: error: {message}", file=sys.stderr)
    return 2


def run_from_args(sweep: str, args: argparse.Namespace) -> int:
    """Plans, runs (or resumes) and collects a sweep; returns the exit status."""
    from rsp_rllib.experiments.sweeps.tuner import load_plan

    storage = absolute(args.storage)
    results = absolute(args.results) if args.results else join(storage, RESULTS_DIRNAME)
    try:
        plan = _plan(sweep, args)  # Validates every name and number first.
        if args.allow_code_change and not args.resume:
            raise ValueError("--allow-code-change applies to --resume only")
        if args.resume or args.collect:
            saved = load_plan(storage, plan.name)
            _check_same_grid(saved, plan)
            if args.resume:
                _check_trial_runner(saved)
                _check_code_versions(saved, storage, args.allow_code_change)
            plan = saved
    except (ValueError, FileNotFoundError, argparse.ArgumentTypeError) as e:
        return _error(e)
    print(
        f"[sweep] {plan.name}: {plan.num_trials} trials ({len(plan.runs)} runs x "
        f"{len(plan.tasks)} tasks x {len(plan.seeds)} seeds), {plan.budget} env "
        f"steps each; storage {storage}; results {results}",
        flush=True,
    )
    import torch

    torch.set_num_threads(1)
    if args.collect:
        return _collect_only(plan, storage, results)
    from rsp_rllib.experiments.cluster import ClusterError
    from rsp_rllib.experiments.run_folder import RunFolderError
    from rsp_rllib.experiments.sweeps.tuner import ResumeFieldsError
    from rsp_rllib.experiments.train import SettingsError

    try:
        df, path = _run_locked(plan, args, storage, results)
    except (
        FileExistsError,
        RunFolderError,
        ClusterError,
        SettingsError,
        ResumeFieldsError,
    ) as e:
        return _error(e)
    return _report_end(plan, df, path, storage, results)


def _run_locked(
    plan: SweepPlan, args: argparse.Namespace, storage: str, results: str
) -> tuple[Any, str]:
    """Runs the sweep under its storage's lock, writing the results dataset after
    each experiment; returns the last dataset written and its path."""
    import ray

    from rsp_rllib.experiments.run_folder import run_lock
    from rsp_rllib.experiments.sweeps.dataset import write_results
    from rsp_rllib.experiments.sweeps.results import collect
    from rsp_rllib.experiments.sweeps.storage import is_uri
    from rsp_rllib.experiments.sweeps.tuner import run_sweep

    written: dict[str, Any] = {}

    def save(plan: SweepPlan, grids: list[Any]) -> None:
        written["df"] = collect(grids)
        written["path"] = write_results(written["df"], results, plan.name)

    # One sweep per local storage and name at a time (a URI has no local lock).
    lock = (
        contextlib.nullcontext()
        if is_uri(storage)
        else run_lock(Path(storage), f".{plan.name}.sweep.lock")
    )
    started = False
    try:
        with lock:
            started = _init_ray(plan, args)
            run_sweep(
                plan,
                storage=storage,
                resume=args.resume,
                max_concurrent=args.max_concurrent,
                max_failures=args.max_failures,
                report_every_s=args.report_every,
                on_experiment_done=save,
            )
    finally:
        if started:
            ray.shutdown()
    return written["df"], written["path"]


def _report_end(plan: SweepPlan, df: Any, path: str, storage: str, results: str) -> int:
    """Prints what finished; 0 if every trial did, else 1."""
    trials = df.groupby("trial_id").agg(
        complete=("trial_complete", "first"), status=("trial_status", "first")
    )
    good = (trials["status"] == "ok") & trials["complete"]
    n_ok = int(good.sum())
    bad = sorted(trials.index[~good])
    if n_ok < plan.num_trials:
        print(
            f"[sweep] {plan.name}: {plan.num_trials - n_ok} trials failed or did not "
            f"finish (with rows: {bad}); Tune's logs are under {storage}; rerun "
            "with --resume to continue them",
            file=sys.stderr,
        )
    print(
        f"[sweep] {plan.name}: {n_ok}/{plan.num_trials} trials complete, "
        f"{len(df)} rows -> {path}\n"
        f"[sweep] report: rsp-rllib report {results}",
        flush=True,
    )
    return 0 if n_ok == plan.num_trials else 1


def _collect_only(plan: SweepPlan, storage: str, results: str) -> int:
    """``--collect``: the dataset from Tune's storage, nothing run."""
    from rsp_rllib.experiments.sweeps.dataset import write_results
    from rsp_rllib.experiments.sweeps.results import collect
    from rsp_rllib.experiments.sweeps.tuner import collect_grids

    grids = collect_grids(plan, storage)
    if not grids:
        return _error(f"no experiment of sweep {plan.name!r} under {storage}")
    df = collect(grids)
    path = write_results(df, results, plan.name)
    trials = df.groupby("trial_id")["trial_complete"].first()
    print(
        f"[sweep] {plan.name}: collected {len(trials)} trials "
        f"({int(trials.sum())} complete of {plan.num_trials}), {len(df)} rows -> "
        f"{path}",
        flush=True,
    )
    return 0


def main(sweep: str, argv: list[str] | None = None) -> int:
    """Entry point of ``tune_sweeps/<sweep>.py``."""
    p = argparse.ArgumentParser(
        prog=f"tune_sweeps/{sweep}.py", description=SWEEPS[sweep].description
    )
    add_sweep_arguments(p)
    return run_from_args(sweep, p.parse_args(argv))
