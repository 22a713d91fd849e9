"""``rsp-rllib report RESULTS``: figures and tables from a sweep results dataset.

For every sweep in the dataset (see ``rsp_rllib.experiments.sweeps.results``):

- ``<sweep>_curves.png``: per task (one row), RSA during training and the greedy
  test win rate (or test return, for tasks without a win) over env steps; one line
  per run, the mean over seeds with its bootstrap 95% CI as the band (the paper's
  Fig. 3 / 4 for ``paper_grid``, base vs RSP; its Fig. 5 for ``ablation``);
- ``<sweep>_beta.png`` (beta sweeps): the final test metric against beta;
- ``<sweep>_final.md``: the final test metric per run and task, mean [95% CI]
  over seeds (n), the best mean per task in bold;

every figure also as PDF, in ``rsp_rllib.experiments.report.style``'s look (the
same colour per variant everywhere, paper widths, ideal values as reference lines)

and ``report.md`` with every table and figure.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import pandas as pd

from rsp_rllib.experiments.report.stats import (
    CONFIDENCE,
    MIN_SEEDS_FOR_CI,
    band_label,
    format_ci,
    per_iteration_ci,
    seed_ci,
)
from rsp_rllib.experiments.report.style import (
    BASE_STYLES,
    FULL_WIDTH,
    VARIANT_COLORS,
    ideal_values,
    paper_rc,
    plot_mean_band,
    reference_line,
    save_figure,
)
from rsp_rllib.experiments.sweeps.storage import write_bytes

#: Where a test metric's column lives and how it is called.
TEST_WIN, TEST_RETURN, TRAIN_RSA = (
    "eval_win_rate",
    "eval_episode_return_mean",
    "rsa_mean",
)
LABELS = {
    TEST_WIN: "greedy win rate (fraction of episodes)",
    TEST_RETURN: "greedy team return (per episode)",
    TRAIN_RSA: "RSA, training (fraction of agents)",
    "win_rate": "win rate, training (fraction)",
    "episode_return_mean": "team return, training (per episode)",
}


def judged_metric(task_rows: pd.DataFrame) -> str:
    """The column a task is judged by: test win rate where the task reports wins,
    else test return, else (no evaluation at all) the training return."""
    for col in (TEST_WIN, TEST_RETURN, "win_rate", "episode_return_mean"):
        if col in task_rows and task_rows[col].notna().any():
            return col
    raise ValueError(
        f"task {task_rows['task'].iloc[0]!r} has no win rate or return values"
    )


def _run_order(df: pd.DataFrame) -> list[str]:
    """Runs in the sweep's order."""
    return list(dict.fromkeys(df.sort_values(["run_index", "iteration"])["run"]))


def _has_beta_grid(df: pd.DataFrame) -> bool:
    """Whether some algorithm ran with several betas."""
    return bool((df.groupby("algo")["beta"].nunique() > 1).any())


def _style(df: pd.DataFrame, run: str, runs: list[str]) -> dict:
    rows = df[df["run"] == run].iloc[0]
    if _has_beta_grid(df):
        # Several betas of one algorithm: colour by run order (beta order).
        import matplotlib

        cmap = matplotlib.colormaps["viridis"]
        return {
            "color": cmap(0.85 * runs.index(run) / max(1, len(runs) - 1)),
            "ls": BASE_STYLES.get(rows["base"], "-"),
        }
    return {
        "color": VARIANT_COLORS.get(rows["variant"], None),
        "ls": BASE_STYLES.get(rows["base"], "-"),
    }


def _reference_lines(ax, task_rows: pd.DataFrame, col: str) -> None:
    ideal = ideal_values(task_rows)
    if col == TRAIN_RSA and "rsa" in ideal:
        reference_line(ax, ideal["rsa"], "ideal RSA")
    elif col in (TEST_RETURN, "episode_return_mean") and "return" in ideal:
        reference_line(ax, ideal["return"], "ideal return")
    elif col in (TEST_WIN, "win_rate"):
        ax.set_ylim(-0.02, 1.02)


def plot_sweep_curves(df: pd.DataFrame, out_png: Path, title: str) -> Path:
    """One row per task: [RSA during training, test metric] over env steps.

    Lines: the mean over seeds; band: its bootstrap 95% CI (no band below 3
    seeds; the title says which). Written as PNG and PDF.

    Args:
        df: One sweep's rows (``rsp_rllib.experiments.sweeps.dataset.SCHEMA``).
        out_png: Where to write the figure (the PDF goes beside it).
        title: Figure title.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import EngFormatter

    tasks = list(dict.fromkeys(df["task"]))
    runs = _run_order(df)
    with plt.rc_context(paper_rc()):
        fig, axes = plt.subplots(
            len(tasks), 2, figsize=(FULL_WIDTH, 2.1 * len(tasks) + 0.5), squeeze=False
        )
        handles: dict[str, object] = {}
        for r, task in enumerate(tasks):
            sub = df[df["task"] == task]
            metric = judged_metric(sub)
            for c, col in enumerate((TRAIN_RSA, metric)):
                ax = axes[r][c]
                for run in runs:
                    g = sub[sub["run"] == run]
                    if g.empty or g[col].isna().all():
                        continue
                    st = per_iteration_ci(g, col)
                    style = _style(df, run, runs)
                    line = plot_mean_band(
                        ax,
                        st,
                        color=style["color"],
                        ls=style["ls"],
                        marker="o" if len(st) <= 3 else None,
                        ms=3,
                    )
                    handles.setdefault(run, line)
                _reference_lines(ax, sub, col)
                ax.set_title(task)
                ax.set_ylabel(LABELS.get(col, col))
                ax.set_xlabel("env steps")
                ax.xaxis.set_major_formatter(EngFormatter(sep=""))
        seeds = df.groupby("run")["seed"].nunique()
        uneven = seeds.nunique() > 1
        if uneven:  # Say which lines have a band.
            note = (
                f"mean over seeds; bootstrap {CONFIDENCE:.0%} CI where n >= "
                f"{MIN_SEEDS_FOR_CI}"
            )
        else:
            note = band_label(int(seeds.max()))
        fig.suptitle(f"{title}  ({note})")
        fig.legend(
            [handles[r] for r in runs if r in handles],
            [f"{r} (n={seeds[r]})" if uneven else r for r in runs if r in handles],
            loc="lower center",
            ncol=min(5, len(handles)),
            frameon=False,
            bbox_to_anchor=(0.5, -0.01),
        )
        fig.tight_layout(rect=(0, 0.07, 1, 1))
        save_figure(fig, Path(out_png))
        plt.close(fig)
    return Path(out_png)


def final_rows(df: pd.DataFrame) -> pd.DataFrame:
    """The last row of every trial (where the final greedy evaluation is)."""
    last = df.sort_values("iteration").groupby("trial_id", sort=False).tail(1)
    return last.sort_values(["task", "run", "seed"])


def final_table(df: pd.DataFrame) -> tuple[pd.DataFrame, dict[str, str]]:
    """Final test metric per run (rows) and task (columns): ``mean [95% CI] (n=k)``
    (``rsp_rllib.experiments.report.stats.format_ci``; no interval below 3 seeds).

    The best mean per task is in bold (ties: all of them). Only trials that
    reached their budget count.

    Returns:
        The table and, per task, the column it was judged by.
    """
    last = final_rows(df[df["trial_complete"]])
    runs = _run_order(df)
    table = pd.DataFrame(index=pd.Index(runs, name="run"))
    metrics: dict[str, str] = {}
    for task in dict.fromkeys(df["task"]):
        sub = last[last["task"] == task]
        if sub.empty:
            continue
        metric = judged_metric(df[df["task"] == task])
        metrics[task] = metric
        values = {run: g[metric].dropna().tolist() for run, g in sub.groupby("run")}
        means = {run: sum(v) / len(v) for run, v in values.items() if v}
        best = max(means.values()) if means else math.nan
        cells = {}
        for run, v in values.items():
            if not v:
                cells[run] = "-"
                continue
            text = format_ci(v, digits=3)
            cells[run] = f"**{text}**" if abs(means[run] - best) <= 1e-9 else text
        table[f"{task} ({LABELS.get(metric, metric)})"] = pd.Series(cells)
    return table.fillna("-"), metrics


def plot_beta(df: pd.DataFrame, out_png: Path, title: str) -> Path:
    """Final test metric against beta (mean and bootstrap 95% CI over seeds), one
    line per task. Written as PNG and PDF."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    last = final_rows(df[df["trial_complete"]])
    with plt.rc_context(paper_rc()):
        fig, ax = plt.subplots(figsize=(FULL_WIDTH / 2, 2.6))
        n_seeds = 0
        for task in dict.fromkeys(last["task"]):
            sub = last[last["task"] == task]
            metric = judged_metric(df[df["task"] == task])
            rows = []
            for beta, g in sub.groupby("beta"):
                rows.append((beta, *seed_ci(g[metric])))
                n_seeds = max(n_seeds, g["seed"].nunique())
            st = pd.DataFrame(rows, columns=["beta", "mean", "low", "high"])
            yerr = [
                (st["mean"] - st["low"]).fillna(0.0),
                (st["high"] - st["mean"]).fillna(0.0),
            ]
            ax.errorbar(
                st["beta"], st["mean"], yerr=yerr, marker="o", capsize=3, label=task
            )
            ax.set_ylabel(f"final {LABELS.get(metric, metric)}")
        positive = sorted(b for b in last["beta"].dropna().unique() if b > 0)
        if positive:
            ax.set_xscale("symlog", linthresh=positive[0])
        ax.set_xlabel("beta (preference-loss weight)")
        ax.legend(frameon=False)
        ax.set_title(f"{title}\n({band_label(n_seeds)})")
        fig.tight_layout()
        save_figure(fig, Path(out_png))
        plt.close(fig)
    return Path(out_png)


_KIND_TITLES = {
    "paper_grid": "base vs RSP",
    "ablation": "ablation",
    "beta_sweep": "beta sweep",
}


def write_report(df: pd.DataFrame, out_dir: str | Path) -> list[Path]:
    """Every sweep's figures and table, and ``report.md``; returns the files."""
    out = Path(out_dir)
    if df.empty:
        raise ValueError("the results dataset has no rows")
    files: list[Path] = []
    md = ["# Sweep report", ""]
    for sweep, sdf in df.groupby("sweep", sort=True):
        kind = str(sdf["sweep_kind"].iloc[0])
        title = f"{sweep}: {_KIND_TITLES.get(kind, kind)}"
        n_trials = sdf["trial_id"].nunique()
        n_done = sdf.loc[sdf["trial_complete"], "trial_id"].nunique()
        md += [
            f"## {sweep} ({kind})",
            "",
            f"{n_trials} trials ({n_done} complete), "
            f"{int(sdf['budget'].max())} env steps each; seeds: "
            f"{sorted(sdf['seed'].unique().tolist())}.",
            "",
        ]
        table, metrics = final_table(sdf)
        table_md = table.to_markdown()
        write_bytes(str(out / f"{sweep}_final.md"), (table_md + "\n").encode())
        files.append(out / f"{sweep}_final.md")
        md += [
            "Final greedy test metric (32 episodes) per run and task: mean over "
            "seeds [bootstrap 95% CI] (n seeds; no interval below 3); best mean "
            "per task in bold:",
            "",
            table_md,
            "",
        ]
        curves = plot_sweep_curves(sdf, out / f"{sweep}_curves.png", title)
        files += [curves, curves.with_suffix(".pdf")]
        md += [f"![{sweep} curves]({curves.name})", ""]
        if kind == "beta_sweep" or _has_beta_grid(sdf):
            beta = plot_beta(sdf, out / f"{sweep}_beta.png", title)
            files += [beta, beta.with_suffix(".pdf")]
            md += [f"![{sweep} beta]({beta.name})", ""]
    write_bytes(str(out / "report.md"), "\n".join(md).encode())
    files.append(out / "report.md")
    return files


def pool_partitions(df: pd.DataFrame, name: str) -> pd.DataFrame:
    """Every sweep partition of ``df`` as one sweep named ``name``: the slices of
    one grid, run under names of their own (e.g. one seed each), reported with
    their seeds pooled.

    Raises:
        ValueError: ``name`` is empty, the partitions mix sweep kinds, or one
            (run, task, seed) is in more than one partition (pooling would count
            a seed twice); the message names them.
    """
    if not name or not str(name).strip():
        raise ValueError("--pool needs a name for the pooled sweep")
    kinds = sorted(df["sweep_kind"].dropna().unique())
    if len(kinds) > 1:
        raise ValueError(
            f"--pool: the partitions are of several sweep kinds {kinds}; pool one "
            "kind at a time (give one partition folder per kind)"
        )
    trials = df.drop_duplicates(["sweep", "trial_id"])
    seen = trials.groupby(["run", "task", "seed"])["sweep"].unique()
    twice = seen[seen.map(len) > 1]
    if len(twice):
        (run, task, seed), sweeps = next(iter(twice.items()))
        raise ValueError(
            f"--pool: seed {seed} of {run} on {task} is in several partitions "
            f"{sorted(sweeps)} ({len(twice)} such (run, task, seed)); pool "
            "partitions that ran different seeds"
        )
    # Trial ids are unique within a sweep only.
    return df.assign(trial_id=df["sweep"] + "/" + df["trial_id"], sweep=name)


def default_out(results: str) -> str:
    """``report`` next to the results folder (a partition: next to the dataset)."""
    p = Path(str(results).rstrip("/"))
    if p.name.startswith("sweep="):
        p = p.parent
    return str(p.parent / "report")


#: What a run's report plots: (progress column, axis label with units).
RUN_METRICS = (
    ("episode_return_mean", "team return, training (per episode)"),
    ("rsa_mean", "RSA, training (fraction of agents)"),
    ("eval_episode_return_mean", "greedy team return (per episode)"),
    ("rsp_gate_mean", "gate g, mean (0 shared .. 1 individual)"),
)


def is_run_folder(path: str | Path) -> bool:
    """Whether ``path`` is an ``rsp-rllib train --out`` folder (progress.parquet)."""
    return (Path(path) / "progress.parquet").is_file()


def write_run_report(run_dir: str | Path, out_dir: str | Path) -> list[Path]:
    """A single run's report: ``curves.png`` / ``.pdf`` (the ``RUN_METRICS`` it
    logged, over env steps) and ``report.md`` (its summary.json as a table)."""
    import json

    from rsp_rllib.experiments.report.curves import load_runs, plot_curves

    run_dir, out = Path(run_dir), Path(out_dir)
    df = load_runs([run_dir])
    if df.empty:
        raise ValueError(f"{run_dir}/progress.parquet has no rows")
    metrics = tuple(
        (col, label)
        for col, label in RUN_METRICS
        if col in df and df[col].notna().any()
    )
    algo, env = df["algo"].iloc[0], df["env"].iloc[0]
    png = plot_curves(df, out / "curves.png", metrics=metrics, title=f"{algo} on {env}")
    md = [f"# {algo} on {env} (seed {int(df['seed'].iloc[0])})", ""]
    summary = run_dir / "summary.json"
    if summary.is_file():
        data = json.loads(summary.read_text())
        flat = {k: v for k, v in data.items() if not isinstance(v, (dict, list))}
        md += [pd.Series(flat, name="value").to_frame().to_markdown(), ""]
    md += [f"![curves]({png.name})", ""]
    write_bytes(str(out / "report.md"), "\n".join(md).encode())
    return [png, png.with_suffix(".pdf"), out / "report.md"]


def main_report(results: str, out: str | None = None, pool: str | None = None) -> int:
    """``rsp-rllib report``: returns the exit status (``pool``: report every
    partition as one sweep of that name, :func:`pool_partitions`)."""
    from rsp_rllib.experiments.sweeps.dataset import read_results
    from rsp_rllib.experiments.sweeps.storage import is_uri

    if out is None and is_uri(results):
        print(
            "rsp-rllib report: error: give --out for results at a URI", file=sys.stderr
        )
        return 2
    if not is_uri(results) and not Path(results).exists():
        print(f"rsp-rllib report: error: no results at {results}", file=sys.stderr)
        return 2
    try:
        if not is_uri(results) and is_run_folder(results):
            # One run's --out folder: its own report, next to it by default.
            files = write_run_report(results, out or str(Path(results) / "report"))
            for f in files:
                print(f)
            return 0
        df = read_results(results)
        if pool is not None:
            df = pool_partitions(df, pool)
        files = write_report(df, out or default_out(results))
    except ValueError as e:
        print(f"rsp-rllib report: error: {e}", file=sys.stderr)
        return 2
    for f in files:
        print(f)
    return 0
