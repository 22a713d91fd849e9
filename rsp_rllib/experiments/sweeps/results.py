"""Tune ResultGrids -> one tidy Parquet dataset, partitioned by sweep.

One row per (trial, training iteration). Rows come from each trial's
``Result.metrics_dataframe`` (Tune's own record of every reported result), put
back into the shape of ``algo.train()``'s result and read by
:func:`rsp_rllib.experiments.train.flatten_result`, so a sweep's columns are those of
``rsp-rllib train``'s ``progress.parquet``. Greedy evaluation metrics (``eval_*``)
are filled in the rows where the policy was evaluated.

Layout: ``<results>/sweep=<name>/data.parquet`` (Hive partitioning), every file
with the same fixed :data:`SCHEMA`, so that ``pandas.read_parquet(<results>)``
reads every sweep at once, with a ``sweep`` column from the partition.
"""

from __future__ import annotations

import math
import re
import sys
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import pandas as pd
import pyarrow as pa

from rsp_rllib import constants as C
from rsp_rllib.algorithms.registry import get_algorithm
from rsp_rllib.experiments.sweeps.grids import SweepPlan
from rsp_rllib.experiments.sweeps.storage import join, write_parquet
from rsp_rllib.experiments.sweeps.tuner import EVAL_FRESH_KEY, STEPS_KEY, SWEEP_KEY
from rsp_rllib.experiments.train import flatten_result

#: Partition column (the sweep's name, e.g. "ablation-smoke").
PARTITION = "sweep"
#: The one file per partition.
DATA_FILE = "data.parquet"

_ID_FIELDS = [
    ("sweep_kind", pa.string()),  # paper_grid | beta_sweep | ablation
    ("experiment", pa.string()),  # Tune experiment (one per Algorithm class)
    ("trial_id", pa.string()),
    ("run", pa.string()),  # algo, or algo@beta=B
    ("run_index", pa.int64()),  # the run's position in the sweep (plot order)
    ("algo", pa.string()),
    ("base", pa.string()),  # mappo | qmix
    ("variant", pa.string()),  # shared+id, shared, no-sharing, rsp, ...
    ("task", pa.string()),
    ("beta", pa.float64()),  # the beta in force; null without a preference loss
    ("seed", pa.int64()),
    ("budget", pa.int64()),
    ("trial_status", pa.string()),  # ok | error
    ("trial_complete", pa.bool_()),  # reached the budget
    ("iteration", pa.int64()),  # Tune's training_iteration (1-based)
    ("env_steps", pa.float64()),
    ("time_total_s", pa.float64()),
]
#: Every key ``flatten_result`` gives (besides per-agent gate means).
_METRIC_FIELDS = [
    "episode_return_mean",
    "rllib_episode_return_mean",
    "episode_len_mean",
    "rsa_mean",
    "rsa_step_mean",
    "obs_similarity_mean",
    "win_rate",
    "num_episodes",
    "eval_episode_return_mean",
    "eval_rsa_mean",
    "eval_win_rate",
    "eval_num_episodes",
    "policy_loss",
    "vf_loss",
    "entropy",
    "vf_explained_var",
    "loss",
    "td_error_abs",
    "q_taken_mean",
    "target_mean",
    "epsilon",
    "rsp_pref_loss",
    "rsp_gate_mean",
    "rsp_gate_p10",
    "rsp_gate_p90",
    "rsp_pref_target_mean",
    "rsp_pref_target_p10",
    "rsp_pref_target_p90",
    "rsp_gate_target_corr",
    "rsp_rel_spread_mean",
    "rsp_tau",
]
#: Per-agent mean gate g_a, agent order of the env's ``possible_agents``.
GATE_AGENTS = "rsp_gate_mean_agents"
_GATE_AGENT_RE = re.compile(r"^rsp_gate_mean_agent_(\d+)$")

#: The dataset's schema (every partition's file has exactly these columns).
SCHEMA = pa.schema(
    [pa.field(n, t) for n, t in _ID_FIELDS]
    + [pa.field(n, pa.float64()) for n in _METRIC_FIELDS]
    + [pa.field(GATE_AGENTS, pa.list_(pa.float64()))]
)
COLUMNS = SCHEMA.names

#: Result groups that ``flatten_result`` reads, as flattened key prefixes.
_GROUPS = ("evaluation/env_runners", "env_runners", f"learners/{C.SHARED_MODULE_ID}")


def _regroup(flat: dict[str, Any]) -> dict[str, Any]:
    """A "/"-flattened Tune row -> the nested groups of ``algo.train()``'s result.

    Metric keys themselves contain "/" (``rsa/episode_mean``), so only the known
    group prefixes are split off, longest first.
    """
    nested: dict[str, Any] = {STEPS_KEY: flat.get(STEPS_KEY)}
    for group in _GROUPS:
        prefix = group + "/"
        sub = {k[len(prefix) :]: v for k, v in flat.items() if k.startswith(prefix)}
        node = nested
        *parents, leaf = group.split("/")
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = sub
    return nested


def _num(v: Any) -> float | None:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def trial_rows(result: Any) -> list[dict[str, Any]]:
    """The tidy rows of one trial (a ``ray.tune.Result``).

    Rows repeated by a resume (iterations after the last checkpoint, reported
    again after the restore) are kept once, the later report winning; rows after
    the first one that reaches the budget (an iteration re-run on restoring a
    finished trial) are dropped.
    """
    df = result.metrics_dataframe
    if df is None or df.empty or not result.config:
        return []  # A trial that never reported (pending when interrupted).
    config = result.config
    sweep = config[SWEEP_KEY]
    df = df.drop_duplicates("training_iteration", keep="last")
    df = df.sort_values("training_iteration")
    variant = get_algorithm(sweep["algo"])
    budget = int(sweep["budget"])
    rows = []
    for rec in df.to_dict("records"):
        # Rows of sweeps before EVAL_FRESH_KEY existed lack it (None / NaN): kept.
        stale = _num(rec.get(EVAL_FRESH_KEY)) == 0.0
        metrics = flatten_result(_regroup(rec), eval_fresh=not stale)
        gates: dict[int, float | None] = {}
        for key in list(metrics):
            m = _GATE_AGENT_RE.match(key)
            if m:
                gates[int(m.group(1))] = metrics.pop(key)
        unknown = set(metrics) - set(_METRIC_FIELDS) - {"env_steps"}
        if unknown:
            raise ValueError(
                f"metrics {sorted(unknown)} are not in the sweep results schema; "
                "add them to rsp_rllib.experiments.sweeps.results._METRIC_FIELDS"
            )
        row = {
            "sweep_kind": sweep["sweep"],
            "experiment": sweep["experiment"],
            "trial_id": str(rec["trial_id"]),
            "run": sweep["run"],
            "run_index": int(sweep["run_index"]),
            "algo": sweep["algo"],
            "base": variant.base,
            "variant": variant.variant,
            "task": sweep["task"],
            "beta": sweep["beta"],
            "seed": int(config["seed"]),
            "budget": budget,
            "iteration": int(rec["training_iteration"]),
            "time_total_s": _num(rec.get("time_total_s")),
            **metrics,
            GATE_AGENTS: [gates[i] for i in sorted(gates)] if gates else None,
        }
        rows.append(row)
        if (row["env_steps"] or 0) >= budget:
            break
    complete = bool(rows) and (rows[-1]["env_steps"] or 0) >= budget
    status = "error" if result.error is not None else "ok"
    for row in rows:
        row["trial_complete"] = complete
        row["trial_status"] = status
    return rows


def collect(grids: Iterable[Any]) -> pd.DataFrame:
    """Every trial's rows of the given ResultGrids, in :data:`SCHEMA`'s columns."""
    rows = [row for grid in grids for result in grid for row in trial_rows(result)]
    df = pd.DataFrame(rows, columns=COLUMNS)
    return df.sort_values(["run_index", "task", "seed", "iteration"])


def partition_path(results: str, name: str) -> str:
    """The file of sweep ``name`` in the dataset at ``results``."""
    return join(results, f"{PARTITION}={name}", DATA_FILE)


def write_results(df: pd.DataFrame, results: str, name: str) -> str:
    """Writes (replaces) sweep ``name``'s partition atomically; returns its path."""
    missing = set(COLUMNS) - set(df.columns)
    if missing:
        raise ValueError(f"results frame lacks columns {sorted(missing)}")
    path = partition_path(results, name)
    write_parquet(df[COLUMNS].reset_index(drop=True), path, schema=SCHEMA)
    return path


def write_sweep_results(plan: SweepPlan, grids: list[Any], results: str) -> str:
    """Collects ``grids`` and writes them as ``plan.name``'s partition."""
    return write_results(collect(grids), results, plan.name)


def _local_parts(path: Path) -> list[tuple[str, Path]] | None:
    """``(sweep name, parquet file)`` of a local dataset or partition folder (None
    when ``path`` is neither). A Tune storage folder given instead of its dataset
    resolves to its ``rsp_results`` dataset."""
    if path.is_dir() and (path / "rsp_results").is_dir():
        path = path / "rsp_results"
    if path.is_dir() and path.name.startswith(f"{PARTITION}="):
        dirs = [path]
    elif path.is_dir():
        dirs = sorted(p for p in path.iterdir() if p.name.startswith(f"{PARTITION}="))
        if not dirs:
            return None
    else:
        return None
    return [
        (d.name.split("=", 1)[1], f) for d in dirs for f in sorted(d.rglob("*.parquet"))
    ]


def read_results(path: str, *, strict: bool = False) -> pd.DataFrame:
    """The dataset at ``path`` (all sweeps), one partition (``.../sweep=X``), or a
    Tune storage folder holding the dataset (``STORAGE/rsp_results``).

    Locally every partition file is read on its own: a damaged or foreign Parquet
    file (unreadable, or without the dataset's columns) is named on stderr and left
    out, or raises ValueError with ``strict``. A URI is read with one
    ``pandas.read_parquet`` call. ``sweep`` comes back as a plain string column.

    Raises:
        ValueError: If ``path`` is none of these, or no file could be read.
    """
    from rsp_rllib.experiments.sweeps.storage import is_uri

    parts = None if is_uri(str(path)) else _local_parts(Path(path))
    if parts is None:
        if not is_uri(str(path)):
            raise ValueError(
                f"{path} is neither a sweep results dataset (a folder of "
                f"'{PARTITION}=NAME' partitions, written by `rsp-rllib sweep "
                "--results`), one of its partitions, a Tune storage folder "
                "holding one (STORAGE/rsp_results), nor (for `rsp-rllib report`) "
                "a run folder of `rsp-rllib train --out` (progress.parquet)"
            )
        df = pd.read_parquet(path)
        df[PARTITION] = df[PARTITION].astype(str)
        return df
    frames, skipped = [], []
    for name, file in parts:
        try:
            df = pd.read_parquet(file)
            missing = {"run", "task", "seed", "iteration", "env_steps"} - set(
                df.columns
            )
            if missing:
                raise ValueError(f"not a sweep results file (no {sorted(missing)})")
        except Exception as err:  # noqa: BLE001 - pyarrow raises several kinds.
            msg = f"{file}: {type(err).__name__}: {err}"
            if strict:
                raise ValueError(f"unreadable results file {msg}") from err
            skipped.append(msg)
            continue
        df[PARTITION] = name
        frames.append(df)
    for msg in skipped:
        print(f"rsp-rllib: skipped damaged results file {msg}", file=sys.stderr)
    if not frames:
        raise ValueError(f"no readable results file under {path}")
    df = pd.concat(frames, ignore_index=True)
    df[PARTITION] = df[PARTITION].astype(str)
    return df
