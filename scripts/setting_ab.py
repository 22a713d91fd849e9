"""Learner updates under two or more values of one module-level setting, alternating
in one process: what a change of that setting costs or saves, measured on the same
batch and the same learner, so that the machine's drift and load (a SMAX run on the
other core) hit every value alike.

Usage:
    python scripts/setting_ab.py --algo qmix-rsp --task smax/smacv2_10_units \\
        --setting rsp_rllib.rl_modules.q_networks:LENGTH_BUCKETS --values 4 8 \\
        [--rounds 5] [--seed 0] [--out FILE.md] [--note TEXT]

It builds the CLI's config of ``--algo`` on ``--task`` (CPU, 0 env runners, one torch
thread) and its training batch as ``rsp_rllib.experiments.learner_check`` does, makes
one update, then ``--rounds`` times one update per value, the values in the order
given, setting the module attribute before each. The table gives each value's
median seconds per update and its ratio to the first value's. Values are Python
literals (``ast.literal_eval``). Written atomically with ``--out``, else printed.
"""

from __future__ import annotations

import argparse
import ast
import datetime
import importlib
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def parse_setting(text: str) -> tuple[str, str]:
    """``"package.module:ATTR"`` -> ``(module, attr)``; ValueError names the text."""
    module, sep, attr = text.partition(":")
    if not sep or not module or not attr.isidentifier():
        raise ValueError(
            f"--setting {text!r}: expected MODULE:ATTR, e.g. "
            "rsp_rllib.rl_modules.q_networks:LENGTH_BUCKETS"
        )
    return module, attr


def table(args: argparse.Namespace, env_steps: int, seconds: dict) -> str:
    """Markdown: median s/update per value and the ratio to the first value."""
    values = list(seconds)
    first = statistics.median(seconds[values[0]])
    note = f" ({args.note})" if args.note else ""
    lines = [
        f"# {args.algo} learner update on {args.task}: {args.setting}",
        "",
        f"Written by `python scripts/setting_ab.py --algo {args.algo} --task "
        f"{args.task} --setting {args.setting} --values "
        f"{' '.join(args.values)} --rounds {args.rounds} --seed {args.seed}` on "
        f"{datetime.date.today().isoformat()}{note}. One process, one batch of "
        f"{env_steps} env steps, one torch thread; each round one update per value, "
        "in this order.",
        "",
        "| value | median s/update | first value / this | rounds |",
        "|---|---:|---:|---:|",
    ]
    for value in values:
        med = statistics.median(seconds[value])
        lines.append(
            f"| {value} | {med:.3f} | {first / med:.2f} | {len(seconds[value])} |"
        )
    return "\n".join(lines) + "\n"


def measure(
    args: argparse.Namespace, module_name: str, attr: str, values: list
) -> tuple[int, dict]:
    """Seconds per update of each value (``args.values``' texts as keys) and the
    batch's env steps."""
    import ray
    import torch

    from rsp_rllib.experiments import learner_check as lc

    module = importlib.import_module(module_name)
    if not hasattr(module, attr):
        raise SystemExit(f"--setting {args.setting!r}: {module_name} has no {attr}")
    before = getattr(module, attr)
    torch.set_num_threads(1)
    ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False)
    try:
        with lc.one_batch(args.algo, args.task, args.seed) as (update, group, steps):
            update(group, False)
            seconds = {text: [] for text in args.values}
            for _ in range(args.rounds):
                for text, value in zip(args.values, values, strict=True):
                    setattr(module, attr, value)
                    t0 = time.perf_counter()
                    update(group, False)
                    seconds[text].append(time.perf_counter() - t0)
    finally:
        setattr(module, attr, before)
        ray.shutdown()
    return steps, seconds


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--algo", required=True)
    p.add_argument("--task", required=True)
    p.add_argument("--setting", required=True, metavar="MODULE:ATTR")
    p.add_argument("--values", nargs="+", required=True)
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=None, help="Markdown file (default: print)")
    p.add_argument("--note", default="", help="a line on the conditions (load)")
    args = p.parse_args(argv)
    try:
        module_name, attr = parse_setting(args.setting)
    except ValueError as err:
        p.error(str(err))
    try:
        values = [ast.literal_eval(v) for v in args.values]
    except (ValueError, SyntaxError) as err:
        p.error(f"--values {args.values}: not Python literals ({err})")
    if len(args.values) < 2:
        p.error("--values: give at least two values to compare")
    if args.rounds < 1:
        p.error(f"--rounds must be >= 1, got {args.rounds}")
    sys.path.insert(0, str(ROOT))
    steps, seconds = measure(args, module_name, attr, values)
    text = table(args, steps, seconds)
    if args.out:
        from rsp_rllib.experiments.files import atomic_write_bytes

        atomic_write_bytes(Path(args.out), text.encode())
    print(text, end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
