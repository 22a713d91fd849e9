"""Two sweeps of the same runs under two settings, side by side at every greedy
evaluation: does a change (a sampling path, an update cadence) leave learning per
env step as it was?

Usage:
    python scripts/compare_sweeps.py --a RESULTS_A --b RESULTS_B \\
        --label-a "array path" --label-b "RLlib's loop" --out DIR [--title TEXT]

``RESULTS_A`` / ``RESULTS_B`` are sweep results (``rsp-rllib sweep --results``: a
dataset or one ``sweep=NAME`` partition), each holding the same (task, run) pairs.
Only trials that reached their budget count. Written atomically into ``DIR``:

- ``comparison.md``: per task, run and evaluation (the k-th greedy evaluation of
  every seed; its mean env steps), the greedy win rate and return as mean +- std
  over seeds under each setting, and whether the two spreads (mean +- std) overlap;
- ``comparison_curves.png`` / ``.pdf``: the same over env steps, the mean and its
  bootstrap 95% CI over seeds (``rsp_rllib.experiments.report.stats``).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import pandas as pd

#: The greedy evaluation's metrics compared, with their table / axis names.
METRICS = {
    "eval_win_rate": "greedy win rate",
    "eval_episode_return_mean": "greedy return",
}
KEYS = ["task", "run"]


def eval_points(df: pd.DataFrame) -> pd.DataFrame:
    """The evaluation rows of the complete trials, numbered per trial (``k``: 0 for
    its first evaluation), with ``task, run, seed, env_steps`` and ``METRICS``."""
    done = df[df["trial_complete"].astype(bool)]
    rows = done.dropna(subset=["eval_episode_return_mean"]).sort_values(
        ["trial_id", "env_steps"]
    )
    cols = [*KEYS, "seed", "trial_id", "env_steps", *METRICS]
    rows = rows.reindex(columns=cols)
    rows["k"] = rows.groupby("trial_id").cumcount()
    return rows.drop(columns="trial_id").reset_index(drop=True)


def _pm(values: pd.Series) -> tuple[float, float]:
    x = values.dropna()
    return (float(x.mean()), float(x.std(ddof=0))) if len(x) else (math.nan, math.nan)


def comparison(
    a: pd.DataFrame, b: pd.DataFrame, labels: tuple[str, str]
) -> pd.DataFrame:
    """One row per (task, run, k) that both settings evaluated: mean env steps,
    seeds, and per metric each setting's mean and std and ``overlap`` (True when
    ``|mean_a - mean_b| <= std_a + std_b``).

    Raises:
        ValueError: A (task, run) held by one setting's complete trials and not
            the other's (named), or no complete trial at all.
    """
    pa, pb = eval_points(a), eval_points(b)
    if pa.empty or pb.empty:
        empty = labels[0] if pa.empty else labels[1]
        raise ValueError(f"{empty!r}: no complete trial with a greedy evaluation")
    ka = set(map(tuple, pa[KEYS].drop_duplicates().to_numpy()))
    kb = set(map(tuple, pb[KEYS].drop_duplicates().to_numpy()))
    if ka != kb:
        raise ValueError(
            f"the two settings hold other runs: only {labels[0]!r}: "
            f"{sorted(ka - kb)}, only {labels[1]!r}: {sorted(kb - ka)}"
        )
    out = []
    for (task, run, k), ga in pa.groupby([*KEYS, "k"], sort=True):
        gb = pb[(pb["task"] == task) & (pb["run"] == run) & (pb["k"] == k)]
        if gb.empty:
            continue
        row = {
            "task": task,
            "run": run,
            "k": int(k),
            "env_steps": float(pd.concat([ga["env_steps"], gb["env_steps"]]).mean()),
            "seeds_a": int(ga["seed"].nunique()),
            "seeds_b": int(gb["seed"].nunique()),
        }
        for col in METRICS:
            (ma, sa), (mb, sb) = _pm(ga[col]), _pm(gb[col])
            row |= {f"{col}_a": ma, f"{col}_a_std": sa, f"{col}_b": mb}
            # A task without the metric (no win flag): no verdict.
            overlap = (
                None if math.isnan(ma) or math.isnan(mb) else abs(ma - mb) <= sa + sb
            )
            row |= {f"{col}_b_std": sb, f"{col}_overlap": overlap}
        out.append(row)
    return pd.DataFrame(out)


def _cell(mean: float, std: float) -> str:
    return "-" if math.isnan(mean) else f"{mean:.2f} +- {std:.2f}"


def markdown(table: pd.DataFrame, labels: tuple[str, str], title: str) -> str:
    """``comparison.md``'s text: one table per (task, run)."""
    la, lb = labels
    lines = [
        f"# {title}",
        "",
        f"Greedy evaluations of two sweeps of the same runs: A = {la}, B = {lb}. "
        "Each cell is the mean +- std over the seeds whose trial reached its budget; "
        "'overlap' is whether the two spreads (mean +- std) overlap. Written by "
        "`python scripts/compare_sweeps.py` (see its docstring).",
        "",
    ]
    for (task, run), g in table.groupby(KEYS, sort=True):
        lines += [f"## {run} on {task}", ""]
        head = ["env steps", "seeds A / B"]
        for name in METRICS.values():
            head += [f"{name}, A", f"{name}, B", "overlap"]
        lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for r in g.itertuples():
            cells = [f"{r.env_steps:,.0f}", f"{r.seeds_a} / {r.seeds_b}"]
            d = r._asdict()
            for col in METRICS:
                overlap = d[col + "_overlap"]
                cells += [
                    _cell(d[col + "_a"], d[col + "_a_std"]),
                    _cell(d[col + "_b"], d[col + "_b_std"]),
                    "-" if overlap is None else "yes" if overlap else "**no**",
                ]
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def plot(
    points: tuple[pd.DataFrame, pd.DataFrame],
    labels: tuple[str, str],
    title: str,
    png: Path,
) -> list[str]:
    """Per (task, run) one row, per metric one column: both settings' means and
    bootstrap CIs over seeds at each evaluation."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from rsp_rllib.experiments.report.stats import band_label, seed_ci
    from rsp_rllib.experiments.report.style import paper_rc, save_figure

    pairs = sorted(set(map(tuple, points[0][KEYS].drop_duplicates().to_numpy())))
    # A metric no run logged (no win flag on any task) gets no column.
    metrics = {c: n for c, n in METRICS.items() if points[0][c].notna().any()}
    with plt.rc_context(paper_rc()):
        fig, axes = plt.subplots(
            len(pairs),
            len(metrics),
            figsize=(3.3 * len(metrics), 2.4 * len(pairs)),
            squeeze=False,
        )
        for i, (task, run) in enumerate(pairs):
            for j, (col, name) in enumerate(metrics.items()):
                ax = axes[i][j]
                for pts, label in zip(points, labels, strict=True):
                    g = pts[(pts["task"] == task) & (pts["run"] == run)]
                    st = [
                        (h["env_steps"].mean(), *seed_ci(h[col]))
                        for _, h in g.groupby("k")
                    ]
                    st = pd.DataFrame(st, columns=["steps", "mean", "low", "high"])
                    (line,) = ax.plot(st["steps"], st["mean"], marker="o", label=label)
                    ax.fill_between(
                        st["steps"],
                        st["low"],
                        st["high"],
                        alpha=0.2,
                        lw=0,
                        color=line.get_color(),
                    )
                n = points[0][(points[0]["run"] == run)]["seed"].nunique()
                ax.set_title(f"{run}, {task}", fontsize=8)
                ax.set_xlabel("env steps")
                ax.set_ylabel(name)
                if i == 0 and j == 0:
                    ax.legend(fontsize=7, title=band_label(n), title_fontsize=6)
        fig.suptitle(title, fontsize=9)
        fig.tight_layout()
        files = save_figure(fig, png)
        plt.close(fig)
    return files


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--a", required=True, help="sweep results of setting A")
    p.add_argument("--b", required=True, help="sweep results of setting B")
    p.add_argument("--label-a", required=True)
    p.add_argument("--label-b", required=True)
    p.add_argument("--out", required=True, help="folder for the files")
    p.add_argument("--title", default="Learning per env step under two settings")
    return p


def main(argv: list[str] | None = None) -> int:
    from rsp_rllib.experiments.files import atomic_write_bytes
    from rsp_rllib.experiments.sweeps.dataset import read_results

    args = _parser().parse_args(argv)
    labels = (args.label_a, args.label_b)
    try:
        a, b = read_results(args.a), read_results(args.b)
        table = comparison(a, b, labels)
    except (ValueError, FileNotFoundError) as e:
        print(f"compare_sweeps: error: {e}", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(
        out / "comparison.md", markdown(table, labels, args.title).encode()
    )
    for f in plot(
        (eval_points(a), eval_points(b)),
        labels,
        args.title,
        out / "comparison_curves.png",
    ):
        print(f)
    print(out / "comparison.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
