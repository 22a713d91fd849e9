"""The sweep results dataset on disk: its schema, one Parquet file per sweep, and
reading it back.

Layout: ``<results>/sweep=<name>/data.parquet`` (Hive partitioning), every file
with the same fixed :data:`SCHEMA`, so that ``pandas.read_parquet(<results>)``
reads every sweep at once, with a ``sweep`` column from the partition. One row
per (trial, training iteration), written by
:mod:`rsp_rllib.experiments.sweeps.results`. Reading needs pandas and pyarrow only
(no torch, no Ray): every row carries its trial's algorithm, base, variant, task
and the task's ideal values.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

import pandas as pd
import pyarrow as pa

from rsp_rllib.experiments.iteration import LEARNER_STATS
from rsp_rllib.experiments.sweeps.storage import join, write_parquet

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
    # The trial's options beyond its code's defaults (env_config, --set overrides,
    # trunk) as sorted JSON: "{}" = the defaults; null = written before the column.
    ("settings", pa.string()),
    # The code the trial was created with: the package version, + "+g<commit>" from
    # a git checkout (experiments.code_version); null = written before the column.
    ("code_version", pa.string()),
    ("seed", pa.int64()),
    ("budget", pa.int64()),
    ("trial_status", pa.string()),  # ok | error
    ("trial_complete", pa.bool_()),  # reached the budget
    ("iteration", pa.int64()),  # Tune's training_iteration (1-based)
    ("env_steps", pa.float64()),
    ("time_total_s", pa.float64()),
    # The task's ideal per-agent return and RSA (null where the task declares none;
    # written at run time so a report needs no task registry).
    ("ideal_return", pa.float64()),
    ("ideal_rsa", pa.float64()),
]
#: Every key ``flatten_result`` gives (besides per-agent gate means).
METRIC_FIELDS = [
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
    "eval_time_s",
    *LEARNER_STATS,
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
GATE_AGENT_RE = re.compile(r"^rsp_gate_mean_agent_(\d+)$")

#: The dataset's schema (every partition's file has exactly these columns).
SCHEMA = pa.schema(
    [pa.field(n, t) for n, t in _ID_FIELDS]
    + [pa.field(n, pa.float64()) for n in METRIC_FIELDS]
    + [pa.field(GATE_AGENTS, pa.list_(pa.float64()))]
)
COLUMNS = SCHEMA.names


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
        return _with_every_metric(df)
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
    return _with_every_metric(df)


#: Identity columns added to the schema after partitions were written with it.
_LATER_ID_FIELDS = ("settings", "code_version")


def _with_every_metric(df: pd.DataFrame) -> pd.DataFrame:
    """Metrics (and ``_LATER_ID_FIELDS``) added to the schema after a partition was
    written read as missing (NaN / None), so old and new partitions read alike."""
    absent = [m for m in METRIC_FIELDS if m not in df.columns]
    if absent:
        df = df.assign(**dict.fromkeys(absent, float("nan")))
    later = [f for f in _LATER_ID_FIELDS if f not in df.columns]
    if later:
        df = df.assign(**dict.fromkeys(later, None))
    return df
