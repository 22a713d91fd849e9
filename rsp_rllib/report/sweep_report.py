"""``rsp-rllib report RESULTS``: figures and tables from a sweep results dataset.

For every sweep in the dataset (see ``rsp_rllib.sweeps.results``):

- ``<sweep>_curves.png``: per task (one row), RSA during training and the greedy
  test win rate (or test return, for tasks without a win) over env steps; one line
  per run, the mean over seeds with a shaded mean +- std band (the paper's
  Fig. 3 / 4 for ``paper_grid``, base vs RSP; its Fig. 5 for ``ablation``);
- ``<sweep>_beta.png`` (beta sweeps): the final test metric against beta;
- ``<sweep>_final.md``: the final test metric per run and task, mean +- std over
  seeds (n), the best mean per task in bold;

and ``report.md`` with every table and figure.
"""

from __future__ import annotations

import io
import math
import sys
from pathlib import Path

import pandas as pd

from rsp_rllib.sweeps.storage import write_bytes

#: Colour per variant (registry names), so a variant looks the same everywhere.
VARIANT_COLORS = {
    "rsp": "#d62728",
    "rsp-no-pref": "#ff7f0e",
    "rsp-no-gate": "#9467bd",
    "shared+id": "#1f77b4",
    "shared": "#2ca02c",
    "no-sharing": "#8c564b",
    "vdn": "#7f7f7f",
}
#: Line style per base method (QMIX dashed, MAPPO solid, as two families).
BASE_STYLES = {"mappo": "-", "qmix": "--"}
#: Where a test metric's column lives and how it is called.
TEST_WIN, TEST_RETURN, TRAIN_RSA = (
    "eval_win_rate",
    "eval_episode_return_mean",
    "rsa_mean",
)
LABELS = {
    TEST_WIN: "test win rate",
    TEST_RETURN: "test return",
    TRAIN_RSA: "RSA (training)",
    "win_rate": "win rate (training)",
    "episode_return_mean": "return (training)",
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


def _seed_stats(g: pd.DataFrame, col: str) -> pd.DataFrame:
    """Mean / std over seeds per iteration (seeds share the iteration grid)."""
    g = g.dropna(subset=[col])
    return (
        g.groupby("iteration")
        .agg(steps=("env_steps", "mean"), mean=(col, "mean"), std=(col, "std"))
        .fillna({"std": 0.0})
    )


def _save(fig, path: Path) -> Path:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120, bbox_inches="tight")
    write_bytes(str(path), buf.getvalue())
    return path


def plot_sweep_curves(df: pd.DataFrame, out_png: Path, title: str) -> Path:
    """One row per task: [RSA during training, test metric] over env steps.

    Args:
        df: One sweep's rows (``rsp_rllib.sweeps.results.SCHEMA``).
        out_png: Where to write the figure.
        title: Figure title.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import EngFormatter

    tasks = list(dict.fromkeys(df["task"]))
    runs = _run_order(df)
    fig, axes = plt.subplots(
        len(tasks), 2, figsize=(10, 3.3 * len(tasks)), squeeze=False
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
                st = _seed_stats(g, col)
                style = _style(df, run, runs)
                (line,) = ax.plot(
                    st["steps"],
                    st["mean"],
                    color=style["color"],
                    ls=style["ls"],
                    lw=1.8,
                    marker="o" if len(st) <= 3 else None,
                    ms=3,
                )
                ax.fill_between(
                    st["steps"],
                    st["mean"] - st["std"],
                    st["mean"] + st["std"],
                    color=line.get_color(),
                    alpha=0.18,
                    lw=0,
                )
                handles.setdefault(run, line)
            ax.set_title(f"{task}", fontsize=10)
            ax.set_ylabel(LABELS.get(col, col))
            ax.set_xlabel("env steps")
            ax.xaxis.set_major_formatter(EngFormatter(sep=""))
            ax.grid(alpha=0.3)
            for side in ("top", "right"):
                ax.spines[side].set_visible(False)
    n_seeds = df.groupby("run")["seed"].nunique().max()
    seeds = f"{n_seeds} seed" + ("s" if n_seeds != 1 else "")
    fig.suptitle(f"{title}  (mean +- std over {seeds})", fontsize=11)
    fig.legend(
        [handles[r] for r in runs if r in handles],
        [r for r in runs if r in handles],
        loc="lower center",
        ncol=min(6, len(handles)),
        frameon=False,
        fontsize=9,
        bbox_to_anchor=(0.5, -0.02),
    )
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    path = _save(fig, Path(out_png))
    plt.close(fig)
    return path


def final_rows(df: pd.DataFrame) -> pd.DataFrame:
    """The last row of every trial (where the final greedy evaluation is)."""
    last = df.sort_values("iteration").groupby("trial_id", sort=False).tail(1)
    return last.sort_values(["task", "run", "seed"])


def final_table(df: pd.DataFrame) -> tuple[pd.DataFrame, dict[str, str]]:
    """Final test metric per run (rows) and task (columns): ``mean +- std (n)``.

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
        stats = sub.groupby("run")[metric].agg(["mean", "std", "count"])
        stats["std"] = stats["std"].fillna(0.0)
        best = stats["mean"].max()
        cells = {}
        for run, s in stats.iterrows():
            if s["count"] == 0 or math.isnan(s["mean"]):
                cells[run] = "-"
                continue
            text = f"{s['mean']:.3f} +- {s['std']:.3f} ({int(s['count'])})"
            cells[run] = f"**{text}**" if abs(s["mean"] - best) <= 1e-9 else text
        table[f"{task} ({LABELS.get(metric, metric)})"] = pd.Series(cells)
    return table.fillna("-"), metrics


def plot_beta(df: pd.DataFrame, out_png: Path, title: str) -> Path:
    """Final test metric against beta (mean +- std over seeds), one line per task."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    last = final_rows(df[df["trial_complete"]])
    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    for task in dict.fromkeys(last["task"]):
        sub = last[last["task"] == task]
        metric = judged_metric(df[df["task"] == task])
        st = sub.groupby("beta")[metric].agg(["mean", "std"]).fillna(0.0)
        ax.errorbar(
            st.index, st["mean"], yerr=st["std"], marker="o", capsize=3, label=task
        )
        ax.set_ylabel(f"final {LABELS.get(metric, metric)}")
    positive = sorted(b for b in last["beta"].dropna().unique() if b > 0)
    if positive:
        ax.set_xscale("symlog", linthresh=positive[0])
    ax.set_xlabel("beta (preference-loss weight)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, frameon=False)
    for side in ("top", "right"):
        ax.spines[side].set_visible(False)
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    path = _save(fig, Path(out_png))
    plt.close(fig)
    return path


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
            "Final greedy test metric (32 episodes) per run and task, mean +- std "
            "over seeds (n); best per task in bold:",
            "",
            table_md,
            "",
        ]
        curves = plot_sweep_curves(sdf, out / f"{sweep}_curves.png", title)
        files.append(curves)
        md += [f"![{sweep} curves]({curves.name})", ""]
        if kind == "beta_sweep" or _has_beta_grid(sdf):
            beta = plot_beta(sdf, out / f"{sweep}_beta.png", title)
            files.append(beta)
            md += [f"![{sweep} beta]({beta.name})", ""]
    write_bytes(str(out / "report.md"), "\n".join(md).encode())
    files.append(out / "report.md")
    return files


def default_out(results: str) -> str:
    """``report`` next to the results folder (a partition: next to the dataset)."""
    p = Path(str(results).rstrip("/"))
    if p.name.startswith("sweep="):
        p = p.parent
    return str(p.parent / "report")


def main_report(results: str, out: str | None = None) -> int:
    """``rsp-rllib report``: returns the exit status."""
    from rsp_rllib.sweeps.results import read_results
    from rsp_rllib.sweeps.storage import is_uri

    if out is None and is_uri(results):
        print(
            "rsp-rllib report: error: give --out for results at a URI", file=sys.stderr
        )
        return 2
    if not is_uri(results) and not Path(results).exists():
        print(f"rsp-rllib report: error: no results at {results}", file=sys.stderr)
        return 2
    try:
        df = read_results(results)
        files = write_report(df, out or default_out(results))
    except ValueError as e:
        print(f"rsp-rllib report: error: {e}", file=sys.stderr)
        return 2
    for f in files:
        print(f)
    return 0
