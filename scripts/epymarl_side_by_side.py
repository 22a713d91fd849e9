"""EPyMARL and this project side by side on MPE simple_spread, in one interleaved run.

Usage:
    python scripts/epymarl_side_by_side.py --epymarl CHECKOUT --epymarl-python PY \\
        [--algos qmix mappo] [--seeds 3] [--first-seed 1] [--seed-stride 1] \\
        [--steps qmix=200000 mappo=500000] [--eval-every 25000] \\
        [--tag NAME --set KEY=VALUE ...] [--sides epymarl ours]
        [--out results/bench/epymarl] [--table-only]

``CHECKOUT`` is a checkout of github.com/uoe-agents/epymarl and ``PY`` the Python of
the environment it is installed in (built outside this repo; the project does not
depend on it; results/README.md says how). Per seed and algorithm, EPyMARL
(``src/main.py --config=ALGO --env-config=gymma``, its default configs, through
``scripts/epymarl_launch.py``) and ``rsp-rllib train --algo ALGO --env
mpe/simple_spread`` run one after the other, the order alternating from seed to
seed, both with one torch thread, both evaluating greedily every ``--eval-every`` env
steps (EPyMARL's test mode with ``test_nepisode=32``; its MAPPO tests in rounds of its
10 parallel envs, so 30 episodes).

Counted the same way on both sides: env steps are joint env steps of the training
episodes; training env steps/s is those steps over the wall time from the first
training episode to the end without the test episodes (EPyMARL: timed around its
runners' calls; this project: the run's ``train_time_s`` less ``eval_time_s``);
greedy return is per agent (EPyMARL's summed team return / 3), read at every
multiple of ``--eval-every`` by linear interpolation of each run's evaluations.

Each run writes ``OUT/run_records/<side>-<algo>[-TAG]-s<seed>.json`` (atomically) and is
skipped when that file exists, so the bench resumes after an interruption.
``--tag NAME --set KEY=VALUE ...`` runs this project with config overrides under
its own name (EPyMARL's runs are shared); ``--tag NAME --task
mpe/simple_spread_jax`` runs it on the same task stepped by JaxMARL. Writes
``OUT/side_by_side.md`` / ``.csv`` (mean +- std over seeds) and ``OUT/curves.png``.

Seeds are ``--first-seed + k * --seed-stride`` for ``k < --seeds``. This project
seeds env ``i`` of a runner with ``seed + i`` (RLlib's rule, which its vectorized
envs follow), so runs whose seeds differ by less than the envs per runner (16 for
MAPPO, 8 for QMIX) share most of their envs' random streams: on simple_spread, whose
episodes all last 25 steps, seeds 1 and 2 start 15 of their 16 envs' episodes from
the same positions, in training and in evaluation. ``--seed-stride 16`` gives runs
that share none.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pandas as pd

from rsp_rllib.experiments.files import atomic_write_bytes
from rsp_rllib.experiments.report.stats import format_pm

TASK = "mpe/simple_spread"
JAX_TASK = "mpe/simple_spread_jax"
EPYMARL_KEY = "pz-mpe-simple-spread-v3"
N_AGENTS = 3
EPISODE_STEPS = 25
TEST_EPISODES = 32
DEFAULT_STEPS = {"qmix": 200_000, "mappo": 500_000}
LAUNCHER = Path(__file__).with_name("epymarl_launch.py")
#: OUT's folder of one JSON per run (not "runs/": the repo ignores run folders).
RECORDS = "run_records"


def _env() -> dict[str, str]:
    return {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def _run_epymarl(args, algo: str, seed: int, steps: int, stats: Path) -> list[str]:
    cmd = [
        args.epymarl_python, str(LAUNCHER), "--epymarl", args.epymarl,
        "--stats", str(stats), "--",
        f"--config={algo}", "--env-config=gymma", "with",
        f"env_args.key={EPYMARL_KEY}", f"env_args.time_limit={EPISODE_STEPS}",
        f"t_max={steps}", f"seed={seed}", f"test_interval={args.eval_every}",
        f"test_nepisode={TEST_EPISODES}", f"log_interval={args.eval_every}",
        f"runner_log_interval={args.eval_every}",
        f"learner_log_interval={args.eval_every}", "use_cuda=False", "save_model=False",
    ]  # fmt: skip
    subprocess.run(cmd, check=True, env=_env(), stdout=subprocess.DEVNULL)
    return cmd


def _epymarl_record(stats: Path) -> dict:
    raw = json.loads(stats.read_text())
    tests = raw["stats"].get("test_return_mean", [])
    if not tests or raw["train_s"] is None:
        raise SystemExit(f"EPyMARL wrote no test returns or no training time: {stats}")
    rounds = len(tests)
    return {
        "env_steps": raw["t_env"],
        "train_s": raw["train_s"],
        "test_s": raw["test_s"],
        "test_episodes": raw["test_calls"] * raw["test_episodes_per_call"] // rounds,
        "evals": [[t, v / N_AGENTS] for t, v in tests],
    }


def _run_ours(args, algo: str, seed: int, steps: int, out: Path) -> list[str]:
    exe = Path(sys.executable).with_name("rsp-rllib")
    cmd = [
        str(exe), "train", "--algo", algo, "--env", args.task, "--steps", str(steps),
        "--seed", str(seed), "--eval-every", str(args.eval_every), "--out", str(out),
        "--quiet",
    ]  # fmt: skip
    if args.set:
        cmd += ["--set", *args.set]
    subprocess.run(cmd, check=True, env=_env(), stdout=subprocess.DEVNULL)
    return cmd


def _our_record(out: Path) -> dict:
    summary = json.loads((out / "summary.json").read_text())
    rows = pd.read_parquet(out / "progress.parquet")
    evals = rows.dropna(subset=["eval_num_episodes"])
    return {
        "env_steps": summary["env_steps"],
        "train_s": summary["train_time_s"] - summary["eval_time_s"],
        "test_s": summary["eval_time_s"],
        "test_episodes": int(evals["eval_num_episodes"].iloc[-1]),
        "evals": evals[["env_steps", "eval_episode_return_mean"]].values.tolist(),
    }


def _one(args, side: str, algo: str, seed: int, steps: int, path: Path) -> None:
    started = time.time()
    with tempfile.TemporaryDirectory(prefix=f"sbs-{side}-") as tmp:
        if side == "epymarl":
            stats = Path(tmp) / "stats.json"
            cmd = _run_epymarl(args, algo, seed, steps, stats)
            record = _epymarl_record(stats)
            cmd = ["EPYMARL_PYTHON", "scripts/epymarl_launch.py", *cmd[2:]]
            cmd[cmd.index("--epymarl") + 1] = "CHECKOUT"
            cmd[cmd.index("--stats") + 1] = "STATS.json"
        else:
            cmd = _run_ours(args, algo, seed, steps, Path(tmp) / "run")
            record = _our_record(Path(tmp) / "run")
            cmd = ["rsp-rllib", *cmd[1:]]
            cmd[cmd.index("--out") + 1] = "OUT"
    record.update(
        side=side, algo=algo, seed=seed, budget=steps, tag=args.tag if side == "ours"
        else None, overrides=args.set if side == "ours" else [], command=cmd,
        task=args.task if side == "ours" else TASK,
        wall_s=time.time() - started,
        date=datetime.date.today().isoformat(),
    )  # fmt: skip
    record["env_steps_per_s"] = record["env_steps"] / record["train_s"]
    atomic_write_bytes(path, json.dumps(record, indent=1).encode())
    print(
        f"{path.name}: {record['env_steps_per_s']:.0f} env steps/s, final greedy "
        f"return {record['evals'][-1][1]:.2f} per agent ({record['wall_s']:.0f} s)",
        flush=True,
    )


def _run_name(side: str, algo: str, seed: int, tag: str | None) -> str:
    suffix = f"-{tag}" if side == "ours" and tag else ""
    return f"{side}-{algo}{suffix}-s{seed}.json"


def run_all(args) -> None:
    runs = Path(args.out) / RECORDS
    runs.mkdir(parents=True, exist_ok=True)
    seeds = [args.first_seed + k * args.seed_stride for k in range(args.seeds)]
    for k, seed in enumerate(seeds):
        for algo in args.algos:
            sides = ("epymarl", "ours") if k % 2 == 0 else ("ours", "epymarl")
            for side in (s for s in sides if s in args.sides):
                path = runs / _run_name(side, algo, seed, args.tag)
                if path.exists():
                    print(f"{path.name}: done already", flush=True)
                    continue
                _one(args, side, algo, seed, args.steps[algo], path)


def _at(evals: list[list[float]], t: float) -> float | None:
    """The greedy return at env step ``t`` by linear interpolation (None outside)."""
    points = sorted(evals)
    for (t0, v0), (t1, v1) in zip(points, points[1:], strict=False):
        if t0 <= t <= t1:
            return v0 if t1 == t0 else v0 + (v1 - v0) * (t - t0) / (t1 - t0)
    return None


def _label(r: dict) -> str:
    if r["side"] == "epymarl":
        return "EPyMARL"
    return "rsp_rllib" + (f" ({r['tag']})" if r.get("tag") else "")


def _side_order(side: str) -> tuple[int, str]:
    """EPyMARL, then this project's defaults, then its tagged runs by name."""
    return (0 if side == "EPyMARL" else 1 if side == "rsp_rllib" else 2, side)


def table(out: Path, eval_every: int) -> pd.DataFrame:
    files = sorted((out / RECORDS).glob("*.json"))
    records = [json.loads(p.read_text()) for p in files]
    if not records:
        raise SystemExit(f"no runs in {out / RECORDS}")
    rows = []
    for r in records:
        row = {
            "algo": r["algo"],
            "side": _label(r),
            "seed": r["seed"],
            "env_steps_per_s": r["env_steps_per_s"],
            "test_episodes": r["test_episodes"],
        }
        for t in range(eval_every, r["budget"] + 1, eval_every):
            row[t] = _at(r["evals"], t)
        rows.append(row)
    df = pd.DataFrame(rows)
    atomic_write_bytes(out / "side_by_side.csv", df.to_csv(index=False).encode())
    return df


def markdown(df: pd.DataFrame, eval_every: int) -> str:
    steps = sorted(c for c in df.columns if isinstance(c, int))
    lines = [
        "# EPyMARL and rsp_rllib side by side on MPE simple_spread",
        "",
        "Written by `python scripts/epymarl_side_by_side.py` (results/README.md). Mean "
        "+- std over seeds (number of seeds); greedy return per agent, linearly "
        f"interpolated at every {eval_every} env steps; training env steps/s without "
        "the test episodes.",
        "",
    ]
    for algo, part in df.groupby("algo", sort=False):
        lines += [f"## {algo.upper()}", ""]
        sides = sorted(dict.fromkeys(part["side"]), key=_side_order)
        base = part[part["side"] == "EPyMARL"]["env_steps_per_s"].mean()
        header = ["measure", *sides]
        lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        cells = ["training env steps/s"]
        for side in sides:
            s = part[part["side"] == side]["env_steps_per_s"]
            ratio = f" ({s.mean() / base:.2f}x)" if base and side != "EPyMARL" else ""
            cells.append(format_pm(s, 0, count=True) + ratio)
        lines.append("| " + " | ".join(cells) + " |")
        cells = ["greedy episodes per evaluation"]
        for side in sides:
            cells.append(str(int(part[part["side"] == side]["test_episodes"].iloc[0])))
        lines.append("| " + " | ".join(cells) + " |")
        for t in steps:
            if part[t].isna().all():
                continue
            cells = [f"greedy return at {t // 1000}k"]
            for side in sides:
                cells.append(format_pm(part[part["side"] == side][t], 2, count=True))
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def plot(df: pd.DataFrame, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    algos = list(dict.fromkeys(df["algo"]))
    fig, axes = plt.subplots(
        1, len(algos), figsize=(5.5 * len(algos), 4), squeeze=False
    )
    steps = sorted(c for c in df.columns if isinstance(c, int))
    for ax, algo in zip(axes[0], algos, strict=True):
        part = df[df["algo"] == algo]
        for side in sorted(dict.fromkeys(part["side"]), key=_side_order):
            runs = part[part["side"] == side]
            curve = runs[steps].astype(float)
            mean, std = curve.mean(), curve.std(ddof=0).fillna(0.0)
            ax.plot(steps, mean, label=f"{side} ({len(runs)} seeds)")
            ax.fill_between(steps, mean - std, mean + std, alpha=0.2)
        ax.set_title(f"{algo.upper()} on {TASK}")
        ax.set_xlabel("env steps")
        ax.set_ylabel("greedy return per agent")
        ax.legend()
    fig.tight_layout()
    with tempfile.NamedTemporaryFile(suffix=".png", dir=path.parent, delete=False) as f:
        tmp = f.name
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    os.replace(tmp, path)


def _steps(items: list[str]) -> dict[str, int]:
    steps = dict(DEFAULT_STEPS)
    for item in items:
        algo, sep, n = item.partition("=")
        if not sep or algo not in DEFAULT_STEPS or not n.isdigit() or int(n) < 1:
            raise argparse.ArgumentTypeError(
                f"--steps {item!r}: expected ALGO=N with ALGO in "
                f"{sorted(DEFAULT_STEPS)} and N a positive integer"
            )
        steps[algo] = int(n)
    return steps


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(usage=__doc__)
    p.add_argument("--epymarl", help="EPyMARL checkout")
    p.add_argument("--epymarl-python", help="the Python EPyMARL is installed for")
    p.add_argument("--algos", nargs="+", default=list(DEFAULT_STEPS),
                   choices=list(DEFAULT_STEPS))  # fmt: skip
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--first-seed", type=int, default=1)
    p.add_argument(
        "--seed-stride",
        type=int,
        default=1,
        help="seeds first-seed + k * stride (16: runs share no env random stream)",
    )
    p.add_argument("--steps", nargs="*", default=[], metavar="ALGO=N")
    p.add_argument("--eval-every", type=int, default=25_000)
    p.add_argument("--tag", help="name of this project's runs with --set")
    p.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE")
    p.add_argument(
        "--task",
        default=TASK,
        choices=[TASK, JAX_TASK],
        help="this project's task: mpe2's simple_spread or the same task stepped "
        "by JaxMARL (the smax extra)",
    )
    p.add_argument(
        "--sides",
        nargs="+",
        default=["epymarl", "ours"],
        choices=["epymarl", "ours"],
        help="run only these sides' missing runs (the other's later, e.g. "
        "EPyMARL's 10 env processes when nothing else runs)",
    )
    p.add_argument("--out", default="results/bench/epymarl")
    p.add_argument("--table-only", action="store_true", help="only rewrite the table")
    args = p.parse_args(argv)
    try:
        args.steps = _steps(args.steps)
    except argparse.ArgumentTypeError as err:
        p.error(str(err))
    if (args.set or args.task != TASK) and not args.tag and not args.table_only:
        p.error(
            "--set and --task need --tag NAME (their runs are kept apart from the "
            "defaults')"
        )
    if args.seed_stride < 1 or args.seeds < 1:
        p.error(
            f"--seeds {args.seeds} and --seed-stride {args.seed_stride}: both must "
            "be >= 1"
        )
    out = Path(args.out)
    if not args.table_only:
        if not args.epymarl or not args.epymarl_python:
            p.error("--epymarl and --epymarl-python are needed (or --table-only)")
        if shutil.which(args.epymarl_python) is None:
            p.error(f"--epymarl-python {args.epymarl_python!r}: no such executable")
        run_all(args)
    df = table(out, args.eval_every)
    atomic_write_bytes(out / "side_by_side.md", markdown(df, args.eval_every).encode())
    plot(df, out / "curves.png")
    print(f"wrote {out / 'side_by_side.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
