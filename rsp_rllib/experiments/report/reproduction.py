"""The paper's three claims against a sweep dataset: ``runs.csv``, curves, verdicts.

``python -m rsp_rllib.experiments.report.reproduction RESULTS --out
results/reproduction``
reads a results dataset (``rsp-rllib sweep ... --results RESULTS``) and writes

* ``runs.csv``: one row per finished run (``RUN_COLUMNS``);
* ``<task>_curves.png`` / ``.pdf``: RSA during training and the greedy win rate
  (or return) per algorithm, mean and bootstrap 95% CI over seeds (the bases and
  their RSP variants); ``<task>_ablation_curves.png`` / ``.pdf`` the same for
  each RSP variant and its ablations (claim 3), where those runs exist;
* ``claims.md``: each claim of the paper (``../shared`` spec RSP.md, "The paper's
  claims") next to what the data says, with a verdict computed from the data:
  "holds", "does not hold" or "cannot tell" (too few seeds, runs missing, or the
  intervals overlap), and the numbers behind it;
* ``progress.md``: the grid of issue 16 (``GRID``) cell by cell: seeds finished at
  the cell's budget, the seeds left with the slice command of each, and the wall
  time left at the median wall time of the cell's finished runs (where it has any).

Nothing in the outputs is typed by hand: a rerun on a grown dataset rewrites them.
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from rsp_rllib.experiments.report.stats import MIN_SEEDS_FOR_CI, format_ci, seed_ci
from rsp_rllib.experiments.sweeps.storage import write_bytes

#: Columns of ``runs.csv`` (one row per finished run).
RUN_COLUMNS = [
    "env",
    "algo",
    "beta",
    "settings",
    "code_version",
    "seed",
    "env_steps",
    "eval_win_rate",
    "eval_return_mean",
    "eval_rsa_mean",
    "eval_win_rate_auc",
    "eval_return_auc",
    "rsa_mean_last",
    "rsa_std_over_iters",
    "wall_s",
    "sweep",
    "trial_id",
]
#: The paper's claims (RSP.md), as the table names them.
CLAIMS = {
    1: "1: sharing keeps RSA high and stable; RSP matches or beats the base",
    2: "2: the bases' RSA drifts; RSP's is lower and stable, and it wins more",
    3: "3: no weight network hurts; no preference loss slows convergence",
}
#: The base methods and their RSP variants, as claim 1 / 2 compare them.
PAIRS = (("mappo", "mappo-rsp"), ("qmix", "qmix-rsp"))
#: Claim 3's ablations of each RSP variant.
ABLATIONS = {
    "mappo-rsp": ("mappo-rsp-nogate", "mappo-rsp-nopref"),
    "qmix-rsp": ("qmix-rsp-nogate", "qmix-rsp-nopref"),
}


@dataclass(frozen=True)
class GridPart:
    """One of the grid's three sweeps (results/reproduction/README.md), as slices:
    one sweep per (task, algorithm, seed), named ``<prefix>-<short>-<algo>-s<seed>``.
    """

    claim: int
    #: (task, the short name slices use for it)
    tasks: tuple[tuple[str, str], ...]
    algos: tuple[str, ...]
    seeds: int
    #: env steps per run
    budget: int
    prefix: str
    #: env steps per run of the full-budget grid (the paper's; the cluster plan)
    full_budget: int
    #: further ``rsp-rllib sweep`` flags of every slice of this part
    flags: str = ""

    def slice_command(self, task: str, algo: str, seed: int) -> str:
        """The ``rsp-rllib sweep`` command of one run of this part."""
        short = dict(self.tasks)[task]
        flags = f" {self.flags}" if self.flags else ""
        return (
            f"rsp-rllib sweep paper_grid --name {self.prefix}-{short}-{algo}-s{seed} "
            f"--algos {algo} --tasks {task}{flags} --seeds 1 --first-seed {seed} "
            f"--budget {self.budget} --eval-every 50000 --checkpoint-every 10 "
            "--results results/reproduction/dataset --max-concurrent 1 --num-cpus 1"
        )


#: Seeds per cell of the full-budget grid.
FULL_SEEDS = 5
#: Cores per node the cluster plan is given for (one trial per core).
NODE_CORES = 16
_BASES = ("mappo", "mappo-rsp", "qmix", "qmix-rsp")
#: Issue 16's grid: claim 1 on SMAX, claim 2 on GRF, claim 3's ablations.
GRID = (
    GridPart(
        1,
        (("smax/smacv2_5_units", "5u"), ("smax/smacv2_10_units", "10u")),
        _BASES,
        5,
        1_000_000,
        "repro-smax",
        10_000_000,
    ),
    GridPart(
        2,
        (
            ("grf/academy_3_vs_1_with_keeper", "3v1"),
            ("grf/academy_pass_and_shoot_with_keeper", "pas"),
        ),
        _BASES,
        3,
        500_000,
        "repro-grf",
        25_000_000,
        "--env-config checkpoint_reward=True",
    ),
    GridPart(
        3,
        (("smax/smacv2_5_units", "5u"),),
        tuple(a for names in ABLATIONS.values() for a in names),
        3,
        1_000_000,
        "repro-ablation",
        10_000_000,
    ),
)


#: The tasks of claim 3's ablations (the grid's claim-3 part: smacv2_5_units).
ABLATION_TASKS = tuple(t for part in GRID if part.claim == 3 for t, _ in part.tasks)


def progress_table(runs: pd.DataFrame, grid=GRID) -> pd.DataFrame:
    """The grid cell by cell against the finished runs: ``done`` seeds (runs that
    reached the cell's budget), ``left`` (the seeds still to run, from seed 0 up),
    ``median_wall_h`` of the done runs and ``left_h`` = len(left) x that median
    (NaN where the cell has no finished run yet); ``full_core_h``: the cell at the
    full budget over ``FULL_SEEDS`` seeds at the same median rate (wall time taken
    as linear in env steps)."""
    rows = []
    for part in grid:
        for task, _ in part.tasks:
            for algo in part.algos:
                sel = runs[
                    (runs["env"] == task)
                    & (runs["algo"] == algo)
                    & (runs["env_steps"] >= part.budget)
                ]
                done = sorted({int(s) for s in sel["seed"]})
                left = [s for s in range(part.seeds) if s not in done]
                left = left[: max(part.seeds - len(done), 0)]
                wall = float(sel["wall_s"].median()) / 3600 if len(sel) else math.nan
                rows.append(
                    {
                        "claim": part.claim,
                        "task": task,
                        "algo": algo,
                        "budget": part.budget,
                        "target": part.seeds,
                        "done": len(done),
                        "left": left,
                        "median_wall_h": wall,
                        "left_h": len(left) * wall if left else 0.0,
                        "full_core_h": wall
                        * part.full_budget
                        / part.budget
                        * FULL_SEEDS,
                    }
                )
    return pd.DataFrame(rows)


def _progress_md(table: pd.DataFrame, results: str, out_dir, grid=GRID) -> str:
    """progress.md: the table, the totals and one command per run left."""
    shown = table.assign(
        left=[", ".join(map(str, s)) or "-" for s in table["left"]],
        median_wall_h=[_hours(v) for v in table["median_wall_h"]],
        left_h=[_hours(v) for v in table["left_h"]],
        full_core_h=[_hours(v, ".0f") for v in table["full_core_h"]],
    )
    n_left = int(table["left"].map(len).sum())
    unmeasured = table[(table["left"].map(len) > 0) & table["median_wall_h"].isna()]
    known = table["left_h"].dropna().sum()
    parts = {p.claim: p for p in grid}
    timed = table.dropna(subset=["full_core_h"])
    full = ", ".join(
        f"claim {p.claim}: {p.full_budget:,} env steps per run" for p in grid
    )
    md = [
        "# The reproduction grid: done and left",
        "",
        "Written by `python -m rsp_rllib.experiments.report.reproduction "
        f"{results} --out {out_dir}` (with runs.csv and claims.md). One row per cell "
        "of the grid (results/reproduction/README.md): `done` = seeds whose run "
        "reached the budget; `left` = seeds still to run; `median_wall_h` = the "
        "median wall time of the cell's finished runs as they ran here (one run per "
        "core, often two side by side, sometimes beside other work: a planning "
        "figure, not a speed measurement); `left_h` = runs left x that median; "
        f"`full_core_h` = the cell at the full budget ({full}) over {FULL_SEEDS} "
        "seeds at the same rate (wall time taken as linear in env steps).",
        "",
        shown.to_markdown(index=False),
        "",
        f"The full-budget grid, where measured ({len(timed)} of {len(table)} "
        f"cells): {timed['full_core_h'].sum():.0f} core-hours, i.e. "
        f"{timed['full_core_h'].sum() / NODE_CORES:.0f} node-hours on "
        f"{NODE_CORES}-core nodes (one trial per core).",
        "",
        f"Runs done: {int(table['done'].sum())} of {int(table['target'].sum())}; "
        f"left: {n_left}. In the cells with a finished run the runs left take about "
        f"{known:.1f} core-hours; {len(unmeasured)} cells with runs left have no "
        "finished run to time yet (README.md's cost table estimates them).",
        "",
    ]
    if n_left:
        md += [
            "The command of each run left (in grid order; one per core, collect "
            "each into the dataset, then rerun the report):",
            "",
            "```bash",
        ]
        for row in table.itertuples():
            for seed in row.left:
                md.append(parts[row.claim].slice_command(row.task, row.algo, seed))
        md += ["```", ""]
    return "\n".join(md)


def _hours(v: float, fmt: str = ".2f") -> str:
    return "-" if pd.isna(v) else format(v, fmt)


def runs_table(df: pd.DataFrame) -> pd.DataFrame:
    """One row per finished trial of a results dataset (``RUN_COLUMNS``).

    ``eval_*``: the trial's last greedy evaluation; ``eval_*_auc``: the mean over
    all its greedy evaluations (the area under its learning curve per evaluation:
    higher = learned sooner, what "converges faster" is judged by);
    ``rsa_mean_last``: training RSA
    of its last iteration; ``rsa_std_over_iters``: the std of training RSA over its
    second half of iterations (how much it moves once training is under way);
    ``wall_s``: Tune's ``time_total_s`` at the end.
    """
    done = df[df["trial_complete"]]
    rows = []
    for trial_id, g in done.groupby("trial_id", sort=False):
        g = g.sort_values("iteration")
        evals = g.dropna(subset=["eval_num_episodes"])
        last_eval = evals.iloc[-1] if len(evals) else None
        rsa = g["rsa_mean"].dropna()
        second_half = rsa.iloc[len(rsa) // 2 :]
        rows.append(
            {
                "env": g["task"].iloc[0],
                "algo": g["algo"].iloc[0],
                "beta": g["beta"].iloc[0],
                "settings": g["settings"].iloc[0] if "settings" in g else None,
                "code_version": (
                    g["code_version"].iloc[0] if "code_version" in g else None
                ),
                "seed": int(g["seed"].iloc[0]),
                "env_steps": int(g["env_steps"].max()),
                "eval_win_rate": _get(last_eval, "eval_win_rate"),
                "eval_return_mean": _get(last_eval, "eval_episode_return_mean"),
                "eval_rsa_mean": _get(last_eval, "eval_rsa_mean"),
                "eval_win_rate_auc": _mean(evals, "eval_win_rate"),
                "eval_return_auc": _mean(evals, "eval_episode_return_mean"),
                "rsa_mean_last": float(rsa.iloc[-1]) if len(rsa) else math.nan,
                "rsa_std_over_iters": (
                    float(second_half.std(ddof=0)) if len(second_half) else math.nan
                ),
                "wall_s": float(g["time_total_s"].max()),
                "sweep": g["sweep"].iloc[0] if "sweep" in g else "",
                "trial_id": trial_id,
            }
        )
    out = pd.DataFrame(rows, columns=RUN_COLUMNS)
    return out.sort_values(["env", "algo", "seed"]).reset_index(drop=True)


def check_one_setting(runs: pd.DataFrame) -> None:
    """ValueError unless every (env, algo) ran with one beta and one ``settings``
    (env_config, overrides, trunk; runs from before the column, with none, are not
    compared): the claims compare algorithms, and pooling the seeds of several
    settings would hide that."""
    for column, what in (("beta", "betas"), ("settings", "settings")):
        by_cell = runs.groupby(["env", "algo"])[column]
        counts = by_cell.nunique(dropna=True)
        mixed = counts[counts > 1]
        if len(mixed):
            cells = {
                f"{e}/{a}": sorted(set(map(str, by_cell.get_group((e, a)).dropna())))
                for e, a in mixed.index
            }
            raise ValueError(
                f"the dataset holds several {what} for {cells}: give a dataset (or "
                f"one sweep partition) with one {column} per algorithm and task"
            )


def _get(row, col: str) -> float:
    if row is None or col not in row or pd.isna(row[col]):
        return math.nan
    return float(row[col])


def _mean(rows: pd.DataFrame, col: str) -> float:
    values = rows[col].dropna() if col in rows else []
    return float(values.mean()) if len(values) else math.nan


def _metric(runs: pd.DataFrame) -> str:
    """Greedy win rate where the task reports wins, else greedy return."""
    return (
        "eval_win_rate" if runs["eval_win_rate"].notna().any() else "eval_return_mean"
    )


def _values(runs: pd.DataFrame, env: str, algo: str, col: str) -> list[float]:
    sel = runs[(runs["env"] == env) & (runs["algo"] == algo)][col].dropna()
    return sel.tolist()


def compare(a: list[float], b: list[float]) -> str:
    """ "higher" / "lower" (b against a: the two CIs apart), "same" (overlap), or
    "cannot tell" (fewer than ``MIN_SEEDS_FOR_CI`` seeds on a side)."""
    if len(a) < MIN_SEEDS_FOR_CI or len(b) < MIN_SEEDS_FOR_CI:
        return "cannot tell"
    _, alo, ahi = seed_ci(a)
    _, blo, bhi = seed_ci(b)
    if blo > ahi:
        return "higher"
    if bhi < alo:
        return "lower"
    return "same"


def _claim1_rows(runs: pd.DataFrame, smax_tasks) -> list[dict]:
    """Claim 1 (SMACv2-like): the bases keep RSA high; RSP matches or beats."""
    rows = []
    for env in smax_tasks:
        for base, rsp in PAIRS:
            col = (
                _metric(runs[runs["env"] == env])
                if (runs["env"] == env).any()
                else "eval_win_rate"
            )
            b_win, r_win = _values(runs, env, base, col), _values(runs, env, rsp, col)
            b_rsa = _values(runs, env, base, "rsa_mean_last")
            b_std = _values(runs, env, base, "rsa_std_over_iters")
            win = compare(b_win, r_win)
            stable = (
                "cannot tell"
                if len(b_rsa) < MIN_SEEDS_FOR_CI
                else ("yes" if np.mean(b_std) < 0.05 else "no")
            )
            verdict = (
                "cannot tell"
                if "cannot tell" in (win, stable)
                else (
                    "holds"
                    if win in ("higher", "same") and stable == "yes"
                    else "does not hold"
                )
            )
            rows.append(
                {
                    "claim": CLAIMS[1],
                    "task": env,
                    "base": base,
                    "measured": (
                        f"{base} RSA {format_ci(b_rsa)} (std over iters "
                        f"{np.mean(b_std) if b_std else math.nan:.3f}); {col}: "
                        f"{base} {format_ci(b_win)}, {rsp} {format_ci(r_win)} "
                        f"(RSP {win})"
                    ),
                    "verdict": verdict,
                }
            )
    return rows


def _claim2_rows(runs: pd.DataFrame, grf_tasks) -> list[dict]:
    """Claim 2 (GRF): RSP wins more, with a lower, steadier RSA."""
    rows = []
    for env in grf_tasks:
        for base, rsp in PAIRS:
            col = "eval_win_rate"
            b_win, r_win = _values(runs, env, base, col), _values(runs, env, rsp, col)
            b_std = _values(runs, env, base, "rsa_std_over_iters")
            r_std = _values(runs, env, rsp, "rsa_std_over_iters")
            b_rsa = _values(runs, env, base, "rsa_mean_last")
            r_rsa = _values(runs, env, rsp, "rsa_mean_last")
            parts = [
                compare(b_win, r_win),
                compare(b_rsa, r_rsa),
                compare(b_std, r_std),
            ]
            if "cannot tell" in parts:
                verdict = "cannot tell"
            elif parts[0] == "higher" and parts[1] == "lower" and parts[2] != "higher":
                verdict = "holds"
            elif parts[0] == "same":
                verdict = "cannot tell"
            else:
                verdict = "does not hold"
            rows.append(
                {
                    "claim": CLAIMS[2],
                    "task": env,
                    "base": base,
                    "measured": (
                        f"win: {base} {format_ci(b_win)}, {rsp} {format_ci(r_win)} "
                        f"(RSP {parts[0]}); RSA: {format_ci(b_rsa)} vs "
                        f"{format_ci(r_rsa)} (RSP {parts[1]}); RSA std over "
                        f"iters: {format_ci(b_std, 3)} vs {format_ci(r_std, 3)} "
                        f"(RSP {parts[2]})"
                    ),
                    "verdict": verdict,
                }
            )
    return rows


def _claim3_verdict(gate: str, pref: str) -> str:
    """Claim 3 from its two halves: ``gate`` = the no-gate runs' final greedy
    metric against the full RSP's, ``pref`` = the no-pref runs' learning-curve
    mean against the full RSP's (``compare``'s words, ablation against full)."""
    if "cannot tell" in (gate, pref):
        return "cannot tell"
    if "higher" in (gate, pref):
        return "does not hold"
    if gate == pref == "lower":
        return "holds"
    if gate == "lower":
        return "holds in part (weight network; preference loss: no difference)"
    if pref == "lower":
        return "holds in part (preference loss; weight network: no difference)"
    return "cannot tell"  # No difference in either half at this budget.


def _claim3_rows(runs: pd.DataFrame, ablation_tasks) -> list[dict]:
    """Claim 3 (ablations, on each of ``ablation_tasks``): without the weight network
    the final greedy metric is lower; without the preference loss the learning
    curve is lower (``eval_*_auc``: learned later)."""
    rows = []
    col = _metric(runs)
    auc = col.replace("_mean", "") + "_auc"
    for env in ablation_tasks:
        for rsp, (nogate, nopref) in ABLATIONS.items():
            full, ng = _values(runs, env, rsp, col), _values(runs, env, nogate, col)
            full_auc = _values(runs, env, rsp, auc)
            npf_auc = _values(runs, env, nopref, auc)
            gate, pref = compare(full, ng), compare(full_auc, npf_auc)
            rows.append(
                {
                    "claim": CLAIMS[3],
                    "task": env,
                    "base": rsp,
                    "measured": (
                        f"{col}: {rsp} {format_ci(full)}, {nogate} {format_ci(ng)} "
                        f"({gate}); {auc}: {rsp} {format_ci(full_auc)}, {nopref} "
                        f"{format_ci(npf_auc)} ({pref})"
                    ),
                    "verdict": _claim3_verdict(gate, pref),
                }
            )
    return rows


def claims(
    runs: pd.DataFrame, smax_tasks, grf_tasks, ablation_tasks=ABLATION_TASKS
) -> pd.DataFrame:
    """One row per (claim, task, base): the paper's statement, the numbers and the
    verdict, from ``runs`` (``runs_table``). Claim 3 is judged on
    ``ablation_tasks`` (default: the grid's, :data:`ABLATION_TASKS`), whatever
    other SMAX tasks hold runs."""
    rows = [
        *_claim1_rows(runs, smax_tasks),
        *_claim2_rows(runs, grf_tasks),
        *_claim3_rows(runs, ablation_tasks),
    ]
    return pd.DataFrame(rows, columns=["claim", "task", "base", "measured", "verdict"])


def _figures(rows: pd.DataFrame, out: Path, task: str):
    """The figures of one task: ``<task>_curves`` (the bases and their RSP
    variants) and, where ablation runs exist, ``<task>_ablation_curves`` (each RSP
    variant with its ablations); algorithms of neither kind go with the main
    curves. Yields (png path, rows, title)."""
    name = task.replace("/", "_")
    ablated = {a for names in ABLATIONS.values() for a in names}
    main = rows[~rows["algo"].isin(ablated)]
    if not main.empty:
        yield out / f"{name}_curves.png", main, task
    if rows["algo"].isin(ablated).any():
        abl = rows[rows["algo"].isin(ablated | set(ABLATIONS))]
        yield out / f"{name}_ablation_curves.png", abl, f"{task}: ablations"


def write_reproduction(
    results: str, out_dir: str | Path, *, smax_tasks=None, grf_tasks=None
) -> list[Path]:
    """Writes runs.csv, the curves and claims.md for the dataset at ``results``."""
    from rsp_rllib.experiments.report.sweep_report import plot_sweep_curves
    from rsp_rllib.experiments.sweeps.dataset import read_results

    df = read_results(results)
    out = Path(out_dir)
    runs = runs_table(df)
    check_one_setting(runs)
    tasks = sorted(df["task"].unique())
    smax_tasks = smax_tasks or [t for t in tasks if t.startswith("smax/")]
    grf_tasks = grf_tasks or [t for t in tasks if t.startswith("grf/")]
    files = [out / "runs.csv"]
    write_bytes(str(files[0]), runs.to_csv(index=False).encode())
    for task in tasks:
        for png, rows, title in _figures(df[df["task"] == task], out, task):
            plot_sweep_curves(rows, png, title)
            files += [png, png.with_suffix(".pdf")]
    table = claims(runs, smax_tasks, grf_tasks)
    done = runs.groupby(["env", "algo"]).agg(
        seeds=("seed", "nunique"), env_steps=("env_steps", "min")
    )
    md = [
        "# The paper's claims against the data",
        "",
        "Written by `python -m rsp_rllib.experiments.report.reproduction "
        f"{results} --out "
        f"{out_dir}` from {len(runs)} finished runs. Verdicts: the RSP variant's "
        "bootstrap 95% CI over seeds against the base's (apart = higher / lower, "
        "overlapping = same); fewer than 3 seeds or missing runs = cannot tell.",
        "",
        table.to_markdown(index=False),
        "",
        "Finished runs per task and algorithm (seeds, smallest budget reached):",
        "",
        done.to_markdown(),
        "",
        "Published figures of the base methods, for scale (at budgets several times "
        "these): `reference_smacv2.md` (SMACv2's MAPPO / QMIX at 10M and at 1M env "
        "steps) and `reference_cds_grf.md` (CDS on GRF at 4.05M and at 500k), "
        "written by `scripts/reference_figures.py` from the authors' released "
        "curves; results/reproduction/README.md says how they compare.",
        "",
    ]
    write_bytes(str(out / "claims.md"), "\n".join(md).encode())
    files.append(out / "claims.md")
    progress = _progress_md(progress_table(runs), results, out_dir)
    write_bytes(str(out / "progress.md"), progress.encode())
    files.append(out / "progress.md")
    return files


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m rsp_rllib.experiments.report.reproduction",
        description=__doc__.split("\n")[0],
    )
    p.add_argument("results", help="results dataset (rsp-rllib sweep --results)")
    p.add_argument("--out", required=True, help="output folder")
    args = p.parse_args(argv)
    try:
        files = write_reproduction(args.results, args.out)
    except ValueError as e:
        print(f"reproduction: error: {e}", file=sys.stderr)
        return 2
    for f in files:
        print(f)
    return 0


if __name__ == "__main__":
    sys.exit(main())
