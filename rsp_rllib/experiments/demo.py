"""`make demo`: plain sharing vs sharing + ID vs RSP on the two built-in tasks.

Trains each algorithm for a few tens of thousands of env steps (a couple of
minutes in all on 2 cores), with a progress line per iteration, then prints a
comparison table (train return, greedy-eval return, RSA) and writes a plot.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pandas as pd

TASKS = ("builtin/distinct_roles", "builtin/same_action")
ALGOS = ("mappo-noid", "mappo", "mappo-rsp")


#: The demo table's columns (from each run's summary.json).
COLUMNS = [
    "env",
    "algo",
    "episode_return_mean",
    "eval_return_mean",
    "ideal_return",
    "rsa_mean",
    "eval_rsa_mean",
    "ideal_rsa",
    "rsp_gate_mean",
    "rsp_pref_target_mean",
    "env_steps_per_s",
]


def _train_all(out: Path, steps: int, seed: int) -> tuple[list[dict], list[Path]]:
    """Every (task, algorithm) run of the demo; their summaries and folders."""
    import ray

    from rsp_rllib.experiments.train import run_training

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    summaries, dirs = [], []
    try:
        for task in TASKS:
            for algo in ALGOS:
                run_dir = out / task.replace("/", "__") / algo
                print(f"\n=== {algo} on {task} ({steps} env steps) ===", flush=True)
                summaries.append(
                    run_training(
                        algo=algo,
                        env=task,
                        steps=steps,
                        seed=seed,
                        out=run_dir,
                        eval_every_steps=steps,
                        overwrite=True,  # `make demo` again replaces the last demo.
                    )
                )
                dirs.append(run_dir)
    finally:
        ray.shutdown()
    return summaries, dirs


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--out", default="demo_out")
    p.add_argument("--steps", type=int, default=30_000)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)

    import torch

    from rsp_rllib.envs import get_task
    from rsp_rllib.experiments.files import atomic_write_bytes
    from rsp_rllib.experiments.report import load_runs, plot_curves

    torch.set_num_threads(1)
    out = Path(args.out)
    summaries, dirs = _train_all(out, args.steps, args.seed)
    df = pd.DataFrame(summaries)
    df["ideal_return"] = [get_task(t).ideal_return for t in df["env"]]
    df["ideal_rsa"] = [get_task(t).ideal_rsa for t in df["env"]]
    table = df[COLUMNS]
    print("\n" + table.to_string(index=False, float_format=lambda v: f"{v:.3f}"))
    md = table.to_markdown(index=False, floatfmt=".3f")
    atomic_write_bytes(out / "summary.md", md.encode())
    atomic_write_bytes(out / "summary.json", json.dumps(summaries, indent=2).encode())
    png = plot_curves(
        load_runs(dirs),
        out / "curves.png",
        title="MAPPO: plain sharing vs sharing+ID vs RSP",
    )
    print(f"\nwrote {out / 'summary.md'} and {png}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
