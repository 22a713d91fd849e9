"""Training curves (return and RSA over env steps) and final-result tables."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import pandas as pd


def load_runs(run_dirs: Iterable[str | Path]) -> pd.DataFrame:
    """Concatenates the ``progress.parquet`` of several runs (one tidy frame)."""
    frames = [pd.read_parquet(Path(d) / "progress.parquet") for d in run_dirs]
    if not frames:
        raise ValueError("load_runs: no run directories given")
    return pd.concat(frames, ignore_index=True)


def plot_curves(
    df: pd.DataFrame,
    out_png: str | Path,
    *,
    metrics: tuple[tuple[str, str], ...] = (
        ("episode_return_mean", "team return (train)"),
        ("rsa_mean", "RSA (train)"),
    ),
    title: str | None = None,
) -> Path:
    """One row of panels per task, one panel per metric, one line per algorithm.

    Lines are the mean over seeds; the shaded band is min..max over seeds.

    Args:
        df: Progress rows with columns ``env``, ``algo``, ``seed``, ``env_steps``
            and the metrics.
        out_png: Where to write the figure.
        metrics: (column, axis label) pairs.
        title: Figure title.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import EngFormatter

    tasks = sorted(df["env"].unique())
    fig, axes = plt.subplots(
        len(tasks),
        len(metrics),
        figsize=(5 * len(metrics), 3.4 * len(tasks)),
        squeeze=False,
    )
    for r, task in enumerate(tasks):
        sub = df[df["env"] == task]
        for c, (col, label) in enumerate(metrics):
            ax = axes[r][c]
            for algo, g in sub.groupby("algo", sort=True):
                g = g.dropna(subset=[col])
                if g.empty:
                    continue
                # Align seeds on the iteration index (same batch size per iteration).
                stats = g.groupby("iteration").agg(
                    steps=("env_steps", "mean"),
                    mean=(col, "mean"),
                    lo=(col, "min"),
                    hi=(col, "max"),
                )
                (line,) = ax.plot(stats["steps"], stats["mean"], label=algo)
                ax.fill_between(
                    stats["steps"],
                    stats["lo"],
                    stats["hi"],
                    color=line.get_color(),
                    alpha=0.2,
                )
            ax.set_title(f"{task}: {label}", fontsize=10)
            ax.set_xlabel("env steps")
            ax.xaxis.set_major_formatter(EngFormatter(sep=""))
            ax.grid(alpha=0.3)
            if r == 0 and c == 0:
                ax.legend(fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def summary_table(summaries: pd.DataFrame, value_cols: list[str]) -> pd.DataFrame:
    """``mean +- std (n)`` per (env, algo) over seeds, for each of ``value_cols``."""
    rows = []
    for (env, algo), g in summaries.groupby(["env", "algo"], sort=True):
        row = {"env": env, "algo": algo, "seeds": len(g)}
        for col in value_cols:
            v = g[col].dropna()
            row[col] = "-" if v.empty else f"{v.mean():.3f} +- {v.std(ddof=0):.3f}"
        rows.append(row)
    return pd.DataFrame(rows)
