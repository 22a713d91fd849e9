"""Tune ResultGrids -> one tidy Parquet dataset, partitioned by sweep.

One row per (trial, training iteration). Rows come from each trial's
``Result.metrics_dataframe`` (Tune's own record of every reported result), put
back into the shape of ``algo.train()``'s result and read by
:func:`rsp_rllib.experiments.train.flatten_result`, so a sweep's columns are those of
``rsp-rllib train``'s ``progress.parquet``. Greedy evaluation metrics (``eval_*``)
are filled in the rows where the policy was evaluated.

The dataset's layout, schema and reader: :mod:`rsp_rllib.experiments.sweeps.dataset`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

import pandas as pd

from rsp_rllib import constants as C
from rsp_rllib.experiments.iteration import flatten_result
from rsp_rllib.experiments.sweeps.dataset import (
    COLUMNS,
    GATE_AGENT_RE,
    GATE_AGENTS,
    METRIC_FIELDS,
    write_results,
)
from rsp_rllib.experiments.sweeps.grids import SweepPlan
from rsp_rllib.experiments.sweeps.tuner import EVAL_FRESH_KEY, STEPS_KEY, SWEEP_KEY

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


def trial_metadata(sweep: dict[str, Any]) -> dict[str, Any]:
    """A trial's base, variant and task ideal values, as its sweep wrote them into
    its config when it ran; trials of sweeps started before that get them from the
    registries (imported only then)."""
    keys = ("base", "variant", "ideal_return", "ideal_rsa")
    if all(k in sweep for k in keys):
        return {k: sweep[k] for k in keys}
    from rsp_rllib.experiments.sweeps.tuner import run_metadata

    return run_metadata(sweep["algo"], sweep["task"])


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
    meta = trial_metadata(sweep)
    budget = int(sweep["budget"])
    rows = []
    for rec in df.to_dict("records"):
        # Rows of sweeps before EVAL_FRESH_KEY existed lack it (None / NaN): kept.
        stale = _num(rec.get(EVAL_FRESH_KEY)) == 0.0
        metrics = flatten_result(_regroup(rec), eval_fresh=not stale)
        gates: dict[int, float | None] = {}
        for key in list(metrics):
            m = GATE_AGENT_RE.match(key)
            if m:
                gates[int(m.group(1))] = metrics.pop(key)
        unknown = set(metrics) - set(METRIC_FIELDS) - {"env_steps"}
        if unknown:
            raise ValueError(
                f"metrics {sorted(unknown)} are not in the sweep results schema; "
                "add them to rsp_rllib.experiments.sweeps.dataset.METRIC_FIELDS"
            )
        row = {
            "sweep_kind": sweep["sweep"],
            "experiment": sweep["experiment"],
            "trial_id": str(rec["trial_id"]),
            "run": sweep["run"],
            "run_index": int(sweep["run_index"]),
            "algo": sweep["algo"],
            **meta,
            "task": sweep["task"],
            "beta": sweep["beta"],
            "settings": sweep.get("settings"),  # None: a trial from before the column
            "code_version": sweep.get("code_version"),  # likewise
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


def write_sweep_results(plan: SweepPlan, grids: list[Any], results: str) -> str:
    """Collects ``grids`` and writes them as ``plan.name``'s partition."""
    return write_results(collect(grids), results, plan.name)
