"""One training run: config -> iterations -> progress.parquet + summary.json."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import sys
from pathlib import Path
from typing import Any

import pandas as pd

from rsp_rllib.algorithms.registry import get_algorithm
from rsp_rllib.experiments import run_folder
from rsp_rllib.experiments.files import atomic_write_bytes, atomic_write_parquet
from rsp_rllib.experiments.iteration import (
    EVAL_EPISODES,
    EVAL_FRESH_KEY,
    TrialResultHook,
    flatten_result,
    progress_line,
    stop_algorithm,
)
from rsp_rllib.experiments.run_spec import TrialOptions


class SettingsError(ValueError):
    """A run's settings that RLlib's config validation rejects together (e.g. a
    ``--set`` batch size that the env runners' fragments cannot fill)."""


def validated(config: Any) -> Any:
    """``config`` after RLlib's ``validate()``, its ``ValueError`` as a
    :class:`SettingsError` that says so (the CLIs print it as one line)."""
    try:
        config.validate()
    except ValueError as err:
        raise SettingsError(f"the run's settings do not fit together: {err}") from err
    return config


def global_state_source(config: Any) -> str | None:
    """Where the run's global state comes from (critic / mixer input), or None.

    ``"env.state()"`` for a registered task with a state, else what
    ``RSPMultiAgentEnv`` chose (``"concatenated observations"`` for an env without
    a working ``state()``; the env is built once to find out).
    """
    from rsp_rllib.envs import RSPMultiAgentEnv, list_tasks

    env_config = dict(config.env_config or {})
    if not env_config.get("with_state"):
        return None
    specs = {t.name: t for t in list_tasks()}
    spec = specs.get(env_config.get("env"))
    if spec is not None and spec.has_state:
        return "env.state()"
    env = RSPMultiAgentEnv(env_config)
    try:
        return env.state_source
    finally:
        env.raw_env.close()


def configure_evaluation(config: Any, eval_every_steps: int) -> Any:
    """Greedy evaluation every ``eval_every_steps`` env steps (``EVAL_EPISODES``).

    The interval is rounded to whole iterations: PPO's train batch or QMIX's
    (episodic) minimum sample timesteps per iteration. Evaluation runs on a local
    env runner with exploration off.

    Args:
        config: An ``AlgorithmConfig`` of this package (changed in place).
        eval_every_steps: Env steps between evaluations, >= 1.

    Returns:
        ``config``.
    """
    if eval_every_steps < 1:
        raise ValueError(f"eval_every_steps must be >= 1, got {eval_every_steps}")
    per_iter = max(
        1,
        int(config.train_batch_size_per_learner or 0),
        int(config.min_sample_timesteps_per_iteration or 0),
    )
    return config.evaluation(
        evaluation_interval=max(1, round(eval_every_steps / per_iter)),
        evaluation_duration=EVAL_EPISODES,
        evaluation_duration_unit="episodes",
        evaluation_num_env_runners=0,
        evaluation_config={"explore": False},
    )


def default_num_env_runners(config: Any) -> int:
    """Remote env runners of a run that does not choose: 1 for QMIX with 2+ CPUs.

    [decision] QMIX samples ahead with remote runners (its next sample runs on
    another core while the driver updates), so one runner makes it faster on any
    machine with a second core, with the same learning (speed:
    results/bench/throughput.csv; learning over 3 seeds:
    results/qmix/rsp_trunk_kinds.md, rsp_trunk_kinds_mpe.md). MAPPO samples and
    updates in turn, and one runner made it slower there: 0.
    """
    from rsp_rllib.algorithms.qmix import QMIXConfig
    from rsp_rllib.algorithms.torch_threads import usable_cpus

    if isinstance(config, QMIXConfig) and config.sample_ahead and usable_cpus() >= 2:
        return 1
    return 0


#: [decision] Task families whose MAPPO runs are rMAPPO (GRU actor and critic,
#: Huber value loss with clipping, death masking), as the paper's MAPPO baselines
#: on SMAC-like and GRF tasks (RSP.md, Base methods); feed-forward MAPPO elsewhere.
RECURRENT_MAPPO_FAMILIES = ("smax", "grf")

#: [decision] Task families whose QMIX runs make one update per
#: ``SMAC_EPISODES_PER_UPDATE`` new episodes: pymarl2's SMAC setting (one update
#: per runner call of ``batch_size_run=8`` episodes), as SMAX battles are
#: SMAC-like; elsewhere the library's default (QMIXConfig: 4, chosen on MPE's
#: 25-step episodes). Speed of both settings: results/testbeds/qmix_cadence/.
SMAC_CADENCE_FAMILIES = ("smax",)
SMAC_EPISODES_PER_UPDATE = 8
#: [decision] QMIX's ``reward_scale`` on ``SMAC_CADENCE_FAMILIES``: SMAC scales a
#: battle's team reward to at most 20 (its ``reward_scale_rate``), SMAX's is at most
#: 2, and pymarl2's QMIX hyper-parameters (learning rate, TD lambda, gradient clip)
#: were tuned at SMAC's scale; x10 puts SMAX's TD targets there, as JaxMARL's own
#: Q-learning baselines do on SMAX (their ``REW_SCALE``). The TD targets only:
#: returns and win rates are reported unscaled. Evidence: results/qmix/reward_scale.md.
SMAC_REWARD_SCALE = 10.0
#: [decision] Task families whose QMIX runs treat the episode's time limit as
#: terminal (``time_limit_terminal``). SMAX: as JaxMARL's Q-learning baselines do;
#: bootstrapping there (pymarl2's and the library's default) let Q_tot climb far
#: above any return a battle can give, and QMIX did not learn to win where
#: JaxMARL's QMIX did (evidence: results/qmix/jaxmarl/README.md). GRF: as CDS's
#: pymarl GRF envs do, where the paper's GRF QMIX baselines come from (done at the
#: 150-step limit without pymarl's ``episode_limit`` flag, so pymarl's runner
#: records a terminal step); MAPPO ends its advantages there too (docs/method.md).
#: MPE: its observations carry no time, so bootstrapping through the 25-step limit
#: drove Q towards the infinite-horizon value and QMIX's greedy return fell after
#: ~125k env steps (3 seeds each: with a 50k-step epsilon anneal it collapsed by
#: 200k, with the 100k default it fell by 150k; with the limit terminal neither;
#: evidence: results/bench/epymarl/, results/qmix/time_limit_terminal_mpe.md).
QMIX_TIME_LIMIT_TERMINAL_FAMILIES = ("smax", "grf", "mpe")
#: [decision] Task families whose feed-forward MAPPO runs (RSP or not) standardize
#: rewards by running statistics before the advantages
#: (``MAPPOConfig.advantages(standardize_rewards=True)``, EPyMARL's MAPPO default).
#: MPE: simple_spread's rewards are all negative distance penalties, and
#: bootstrapping through the 25-step limit from a value that sees no time carries
#: their mean along; standardized, MAPPO learned more per env step over 3 seeds,
#: early and late (evidence: results/bench/epymarl_jax_tuning/, ``jax-rewstd``).
#: rMAPPO (SMAX, GRF) keeps the env's rewards, as Yu et al.'s MAPPO does.
REWARD_STANDARDIZED_MAPPO_FAMILIES = ("mpe",)
#: [decision] Task families whose QMIX runs (RSP or not) standardize the team
#: reward in their TD targets by running statistics
#: (``QMIXConfig.training(standardize_rewards=True)``, EPyMARL's QMIX default).
#: MPE: with EPyMARL's epsilon anneal QMIX learned more per env step, most of all
#: early (evidence: results/bench/epymarl_jax_tuning/, ``jax-eps50k-rewstd``).
#: SMAX keeps its reward scale (``SMAC_REWARD_SCALE``), GRF the env's rewards.
REWARD_STANDARDIZED_QMIX_FAMILIES = ("mpe",)


def family_defaults(config: Any, env: str, trunk: str | None = None) -> None:
    """Applies the harness's per-family settings to a fresh registry config:
    rMAPPO for MAPPO variants whose ``trunk`` is "gru" (None: by
    :func:`default_mappo_trunk`), pymarl2's SMAC update cadence and SMAC's reward
    scale for QMIX variants on ``SMAC_CADENCE_FAMILIES``, a terminal time limit
    for them on ``QMIX_TIME_LIMIT_TERMINAL_FAMILIES``, standardized rewards for
    feed-forward MAPPO variants on ``REWARD_STANDARDIZED_MAPPO_FAMILIES`` and for
    QMIX variants on ``REWARD_STANDARDIZED_QMIX_FAMILIES``. The tuned
    examples of those families set the same by hand."""
    family = env.split("/", 1)[0]
    if hasattr(config, "recurrent"):
        if (trunk or default_mappo_trunk(env)) == "gru":
            config.recurrent()
        elif family in REWARD_STANDARDIZED_MAPPO_FAMILIES:
            config.advantages(standardize_rewards=True)
    qmix = hasattr(config, "episodes_per_update")
    if qmix and family in SMAC_CADENCE_FAMILIES:
        config.training(
            episodes_per_update=SMAC_EPISODES_PER_UPDATE,
            reward_scale=SMAC_REWARD_SCALE,
        )
    if qmix and family in QMIX_TIME_LIMIT_TERMINAL_FAMILIES:
        config.training(time_limit_terminal=True)
    if qmix and family in REWARD_STANDARDIZED_QMIX_FAMILIES:
        config.training(standardize_rewards=True)


def default_mappo_trunk(env: str) -> str:
    """ "gru" (rMAPPO) for a task of ``RECURRENT_MAPPO_FAMILIES``, else "mlp"."""
    return "gru" if env.split("/", 1)[0] in RECURRENT_MAPPO_FAMILIES else "mlp"


def build_config(
    *,
    algo: str,
    env: str,
    seed: int,
    beta: float | None = None,
    options: TrialOptions | None = None,
    eval_every_steps: int | None = 20_000,
    budget: int | None = None,
) -> Any:
    """The config of one run, as ``rsp-rllib train`` and the sweeps build it.

    Args:
        algo: Algorithm name (``rsp-rllib list-algos``).
        env: Task name or ``package.module:factory``.
        seed: Seed.
        beta: Preference-loss weight (RSP variants only; None = the default).
        options: The trial's options (:class:`TrialOptions`: env_config, ``--set``
            overrides of AlgorithmConfig fields, applied last, MAPPO's trunk, env
            runners, envs per runner, learner GPUs); None = the defaults.
        eval_every_steps: Greedy evaluation interval in env steps (None = off).
        budget: The run's env steps: attaches the end-of-iteration rule of every
            run (:class:`rsp_rllib.experiments.iteration.TrialResultHook`:
            evaluation freshness, the final policy's evaluation at the budget).
            None leaves it off (a config for hand use).

    Returns:
        The ``AlgorithmConfig`` (not built).

    Raises:
        ValueError: An option that does not apply to ``algo``, or an override
            that is no field of its config, named.
    """
    o = options if options is not None else TrialOptions()
    variant = get_algorithm(algo)
    if beta is not None and not variant.uses_beta:
        raise ValueError(f"--beta applies to RSP variants only, not {algo!r}")
    config = variant.build(beta).task(env, o.env_config).debugging(seed=seed)
    if o.trunk is not None and not hasattr(config, "recurrent"):
        raise ValueError(f"--trunk applies to MAPPO variants only, not {algo!r}")
    family_defaults(config, env, o.trunk)
    num_env_runners = o.num_env_runners
    if num_env_runners is None:
        num_env_runners = default_num_env_runners(config)
    config.env_runners(num_env_runners=num_env_runners)
    config.tune_process = True  # The harness owns its process.
    if o.num_envs_per_env_runner is not None:
        config.env_runners(num_envs_per_env_runner=o.num_envs_per_env_runner)
    if o.gpus_per_learner:
        config.learners(num_gpus_per_learner=o.gpus_per_learner)
    if o.overrides:
        # First so that the evaluation interval is rounded to the iteration these
        # overrides make (a --set train batch), then again to have the last word.
        apply_overrides(config, o.overrides)
    if eval_every_steps is not None:
        configure_evaluation(config, eval_every_steps)
    if budget is not None:
        TrialResultHook(budget).attach(config)
    if o.overrides:
        apply_overrides(config, o.overrides)
    return config


def apply_overrides(config: Any, overrides: dict[str, Any]) -> None:
    """Sets AlgorithmConfig fields by name; ValueError for a name that is none."""
    unknown = sorted(
        k for k in overrides if not hasattr(config, k) or k.startswith("_")
    )
    if unknown:
        raise ValueError(
            f"--set: {unknown} are not fields of {type(config).__name__} (e.g. lr, "
            "gamma, train_batch_size_per_learner, num_epochs, minibatch_size, "
            "entropy_coeff, grad_clip)"
        )
    config.update_from_dict(dict(overrides))


def run_training(
    *,
    algo: str,
    env: str,
    steps: int,
    seed: int,
    out: str | os.PathLike | None,
    beta: float | None = None,
    options: TrialOptions | None = None,
    eval_every_steps: int | None = 20_000,
    verbose: bool = True,
    checkpoint_every: int | None = None,
    resume: bool = False,
    overwrite: bool = False,
) -> dict[str, Any]:
    """Trains ``algo`` on ``env`` for at least ``steps`` env steps.

    Every ``eval_every_steps`` env steps (and once at the end) the policy plays
    ``EVAL_EPISODES`` greedy episodes (no exploration) on a separate env runner;
    those are reported as ``eval_*`` next to the training metrics. ``None``
    disables evaluation. The end-of-iteration rule (evaluation freshness, the
    final evaluation) is the sweeps' (:mod:`rsp_rllib.experiments.iteration`).

    Writes ``out/progress.parquet`` (one row per iteration, rewritten atomically
    after each one, so an interrupted run keeps what it did) and
    ``out/summary.json``. Returns the summary.

    With ``checkpoint_every=N`` the algorithm is saved to ``out/checkpoint`` every N
    iterations and at the end (written beside it, then swapped in, so a kill never
    leaves half a checkpoint). ``resume=True`` continues from ``out/checkpoint``:
    the config must match the checkpoint's structure
    (``rsp_rllib.checkpoints.restore_algorithm``), progress rows after the
    checkpoint's iteration are dropped and trained again, and ``steps`` counts from
    the run's start. QMIX checkpoints hold the replay buffer (tens of MB).

    The folder ``out`` is owned by one run at a time and is never silently reused
    (``rsp_rllib.experiments.run_folder``): a folder holding results needs ``resume`` or
    ``overwrite``; checkpoints are verified before they replace the last good one
    (kept as ``checkpoint.prev``), and a resume falls back to it when the newest
    is damaged. Busy folders, damaged checkpoints and failed writes (a full disk)
    raise ``run_folder.RunFolderError``.
    """
    run = _Run(
        algo=algo,
        variant=get_algorithm(algo),
        env=env,
        seed=seed,
        steps=steps,
        options=options if options is not None else TrialOptions(),
        out_dir=Path(out) if out is not None else None,
        verbose=verbose,
        checkpoint_every=checkpoint_every,
        resume=resume,
    )
    config = build_config(
        algo=algo,
        env=env,
        seed=seed,
        beta=beta,
        options=run.options,
        eval_every_steps=eval_every_steps,
        budget=steps,
    )
    validated(config)
    if run.out_dir is None:
        return run.execute(config)
    with run_folder.run_lock(run.out_dir):
        run_folder.check_start(run.out_dir, resume=resume, overwrite=overwrite)
        return run.execute(config)


@dataclasses.dataclass
class _Run:
    """One ``run_training`` call: what it runs and where its files go."""

    algo: str
    variant: Any
    env: str
    seed: int
    steps: int
    options: TrialOptions
    out_dir: Path | None
    verbose: bool
    checkpoint_every: int | None
    resume: bool

    def __post_init__(self) -> None:
        if isinstance(self.steps, bool) or not isinstance(self.steps, int):
            raise ValueError(f"steps must be an integer >= 1, got {self.steps!r}")
        if self.steps < 1:
            raise ValueError(f"steps must be >= 1, got {self.steps}")
        every = self.checkpoint_every
        if every is not None and not (isinstance(every, int) and every >= 1):
            raise ValueError(
                f"checkpoint_every must be None or an int >= 1, got {every!r}"
            )
        if (every or self.resume) and self.out_dir is None:
            raise ValueError(
                "checkpoint_every / resume need out: the checkpoint lives in "
                "OUT/checkpoint"
            )

    def execute(self, config: Any) -> dict[str, Any]:
        """Trains (inside the run folder's lock) and writes the summary."""
        from rsp_rllib.experiments import loop

        _init_ray(config)
        if self.verbose:
            print(_start_line(self.algo, self.env, self.steps, config), flush=True)
        algorithm = loop.start(config, self.out_dir, resume=self.resume)
        rows = []
        if self.resume:
            progress_file = self.out_dir / "progress.parquet"
            rows = _rows_before(progress_file, algorithm.iteration)
        progress = None
        if self.out_dir is not None:
            beta = None if config.rsp_options is None else config.rsp_options.beta
            progress = _ProgressWriter(
                self.out_dir, self.algo, self.variant, self.env, self.seed, beta
            )
        reporter = _RowReporter(
            rows, int(algorithm.iteration), self.steps, self.verbose, progress
        )
        try:
            loop.iterate(
                algorithm,
                steps=self.steps,
                reporter=reporter,
                folder=self.out_dir,
                checkpoint_every=self.checkpoint_every,
            )
        finally:
            stop_algorithm(algorithm)
            if progress is not None:
                progress.close()
        summary = self._summary(config, rows)
        if self.out_dir is not None:
            path = self.out_dir / "summary.json"
            with run_folder.guard_write(path):
                atomic_write_bytes(path, json.dumps(summary, indent=2).encode())
        return summary

    def _summary(self, config: Any, rows: list[dict[str, Any]]) -> dict[str, Any]:
        from rsp_rllib.experiments.code_version import code_version

        last = rows[-1]
        eval_time = sum(r.get("eval_time_s") or 0.0 for r in rows)
        rsp = config.rsp_options
        options = self.options.to_dict()
        return {
            "algo": self.algo,
            "base": self.variant.base,
            "variant": self.variant.variant,
            "env": self.env,
            "env_config": options["env_config"],
            "seed": self.seed,
            "beta": None if rsp is None else rsp.beta,
            # MAPPO variants: "rMAPPO" or "feed-forward"; None for QMIX variants.
            "mappo_variant": _mappo_variant(config),
            "env_steps": int(last["env_steps"] or 0),
            "iterations": len(rows),
            "episode_return_mean": last["episode_return_mean"],
            "rsa_mean": last["rsa_mean"],
            "win_rate": last["win_rate"],
            "eval_return_mean": last.get("eval_episode_return_mean"),
            "eval_rsa_mean": last.get("eval_rsa_mean"),
            "eval_win_rate": last.get("eval_win_rate"),
            "env_steps_per_s": (last["env_steps"] or 0) / last["time_s"],
            "train_time_s": last["time_s"],
            # Of train_time_s, the seconds spent in greedy evaluation.
            "eval_time_s": eval_time,
            "num_env_runners": config.num_env_runners,
            "num_envs_per_env_runner": config.num_envs_per_env_runner,
            # The --set overrides of config fields (json-safe as given on the CLI).
            "overrides": options["overrides"],
            # The code it ran with (experiments.code_version: version + commit).
            "code_version": code_version(),
            # Every trial option as given (run_spec.TrialOptions; None = the default).
            "options": options,
            # RSP's target and gate in the last iteration (None without a gate).
            "rsp_pref_target_mean": last.get("rsp_pref_target_mean"),
            "rsp_gate_mean": last.get("rsp_gate_mean"),
        }


class _RowReporter:
    """``rsp-rllib train``'s :class:`~rsp_rllib.experiments.loop.Reporter`: one
    progress row per iteration (appended to ``rows``), the progress line, and the
    progress files when the run has a folder."""

    def __init__(self, rows, iteration, steps, verbose, progress) -> None:
        self.rows = rows
        self.iteration = iteration
        self.steps = steps
        self.verbose = verbose
        self.progress = progress
        self.train_time = float(rows[-1]["time_s"]) if rows else 0.0

    def record(self, result: dict[str, Any], seconds: float) -> None:
        self.train_time += seconds
        rows = self.rows
        row = {
            "iteration": self.iteration,
            "time_s": self.train_time,
            **flatten_result(result, eval_fresh=result[EVAL_FRESH_KEY]),
        }
        prev = rows[-1]["env_steps"] if rows else 0.0
        row["iter_env_steps_per_s"] = ((row["env_steps"] or 0) - prev) / seconds
        rows.append(row)
        if self.verbose:
            done = int(row["env_steps"] or 0)
            sps = done / self.train_time if self.train_time > 0 else 0.0
            eta = max(self.steps - done, 0) / sps if sps > 0 else float("nan")
            print(progress_line(self.iteration, row, self.steps, sps, eta), flush=True)
        if self.progress is not None:
            self.progress.write(rows)
        self.iteration += 1

    def after(self, result: dict[str, Any], checkpointed: bool) -> None:
        """Nothing: the row was written before the checkpoint."""


def _init_ray(config: Any) -> None:
    """Joins ``$RAY_ADDRESS`` or starts a local Ray with a CPU per env runner
    (+1); the env runners must fit (``experiments.cluster``: clear errors
    instead of waiting)."""
    from rsp_rllib.experiments.cluster import check_fits, init_ray, trial_resources

    init_ray(None, num_cpus=max(2, config.num_env_runners + 1))
    check_fits({"this run": trial_resources(config, in_driver=True)})


def _mappo_variant(config: Any) -> str | None:
    """MAPPO's networks in words: "rMAPPO" (``recurrent()``'s settings),
    "feed-forward" (MLP actor and critic), else the actor's and critic's trunks
    (e.g. a GRU actor set with ``--set trunk=gru`` and an MLP critic)."""
    if not hasattr(config, "is_recurrent"):
        return None
    if config.is_recurrent:
        return "rMAPPO"
    if config.trunk == "mlp" and config.critic_trunk == "mlp":
        return "feed-forward"
    return f"{config.trunk} actor, {config.critic_trunk} critic"


def _start_line(algo: str, env: str, steps: int, config: Any) -> str:
    """The run's first output line: what runs, how, and its global state."""
    source = global_state_source(config)
    variant = _mappo_variant(config)
    kind = "" if variant is None else f" ({variant})"
    return (
        f"{algo}{kind} on {env}: {config.num_env_runners} remote env runner(s), "
        f"{steps} env steps"
        + ("" if source is None else f", global state from {source}")
    )


#: Sub-folder of ``out`` that holds the run's checkpoint.
CHECKPOINT_DIR = run_folder.CHECKPOINT_DIR
#: The columns a run's progress rows carry about the run itself (first, in order).
_RUN_COLUMNS = (
    "algo",
    "base",
    "variant",
    "env",
    "seed",
    "beta",
    "ideal_return",
    "ideal_rsa",
)


#: Sub-folder of ``out`` with the TensorBoard event files (``tensorboard --logdir``).
TENSORBOARD_DIR = "tb"


class _ProgressWriter:
    """A run's progress files: ``progress.parquet`` and ``progress.csv`` (all rows,
    atomic) and the newest row's scalars to TensorBoard (``OUT/tb``, tensorboardX:
    train / eval / rsp groups against env steps). Write errors name the path."""

    def __init__(self, out_dir: Path, algo, variant, env, seed, beta) -> None:
        self.out_dir = out_dir
        self._frame_args = (algo, variant, env, seed, beta)
        self._tb: Any = None

    def write(
        self, rows: list[dict[str, Any]], tensorboard_keys: set[str] | None = None
    ) -> None:
        """All ``rows`` to the files; the last one (only ``tensorboard_keys`` of
        it, when given) to TensorBoard."""
        df = _frame(rows, *self._frame_args)
        path = self.out_dir / "progress.parquet"
        with run_folder.guard_write(path):
            atomic_write_parquet(df, path)
        path = self.out_dir / "progress.csv"
        with run_folder.guard_write(path):
            atomic_write_bytes(path, df.to_csv(index=False).encode())
        with run_folder.guard_write(self.out_dir / TENSORBOARD_DIR):
            self._tensorboard(rows[-1], tensorboard_keys)

    def _tensorboard(self, row: dict[str, Any], keys: set[str] | None) -> None:
        if self._tb is None:
            from tensorboardX import SummaryWriter

            self._tb = SummaryWriter(str(self.out_dir / TENSORBOARD_DIR))
        step = int(row.get("env_steps") or 0)
        for key, value in row.items():
            if key in ("iteration", "env_steps") or (
                keys is not None and key not in keys
            ):
                continue
            if not isinstance(value, (int, float)) or isinstance(value, bool):
                continue
            if not math.isfinite(value):
                continue
            group = (
                "eval"
                if key.startswith("eval_")
                else ("rsp" if key.startswith("rsp_") else "train")
            )
            self._tb.add_scalar(f"{group}/{key}", value, step)
        self._tb.flush()

    def close(self) -> None:
        if self._tb is not None:
            self._tb.close()


def _rows_before(progress: Path, iteration: int) -> list[dict[str, Any]]:
    """The progress rows of iterations before ``iteration`` (none if no file)."""
    if not progress.exists():
        return []
    df = pd.read_parquet(progress)
    df = df[df["iteration"] < iteration]
    # Files of runs before base / ideal_* existed lack those columns.
    df = df.drop(columns=[c for c in _RUN_COLUMNS if c in df])
    # Missing values back to None, as the rows of a run in progress hold them.
    return df.astype(object).where(df.notna(), None).to_dict("records")


def _frame(rows, algo, variant, env, seed, beta) -> pd.DataFrame:
    """The run's rows with what a report needs to know about the run (algorithm,
    base, variant, task and its ideal values), so reading them needs no registry."""
    from rsp_rllib.envs.registry import ideal_values

    ideal = ideal_values(env)
    run = {
        "algo": algo,
        "base": variant.base,
        "variant": variant.variant,
        "env": env,
        "seed": seed,
        "beta": beta,
        "ideal_return": ideal.get("return"),
        "ideal_rsa": ideal.get("rsa"),
    }
    df = pd.DataFrame(rows)
    for i, col in enumerate(_RUN_COLUMNS):
        df.insert(i, col, run[col])
    return df


if __name__ == "__main__":  # pragma: no cover
    sys.exit("use the `rsp-rllib train` command")
