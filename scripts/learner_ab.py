"""A learner change against the code before it: the same batch, the same numbers,
the seconds of an update, interleaved. With ``--train STEPS``: whole training runs
instead, for changes outside the learner (env runners, connectors).

Usage:
    python scripts/learner_ab.py --base REV [--algos qmix qmix-rsp]
        [--task smax/smacv2_5_units] [--updates 5] [--rounds 3] [--seed 0]
        [--train STEPS [--base-set K=V ...] [--new-set K=V ...]]
        [--out results/testbeds/learner_ab/NAME.md] [--note TEXT]

``REV`` is a git revision of this repository (e.g. the commit before a change);
it is checked out into a temporary worktree (removed afterwards) and compared with
this checkout. For each algorithm, each round runs one process per checkout (base
first, then this one): it builds the CLI's config of the algorithm on ``--task``
(CPU, 0 env runners, one torch thread, ``--seed``), fills QMIX's replay / samples
MAPPO's train batch as ``rsp_rllib.experiments.learner_check`` does, makes 3
updates on that batch (their losses and a checksum of the weights after them are
the "numbers"), then times ``--updates`` more. The table gives the seconds per
update of each checkout per round, their ratio, the medians, and whether the
numbers are identical (they must be, for a change that only makes an update
faster). Written atomically; the processes print one JSON line each.

With ``--train STEPS`` each process instead runs ``rsp-rllib train --algo ALGO
--env TASK --steps STEPS --seed SEED`` (the CLI's defaults otherwise, greedy
evaluation only at the end): the table gives its training env steps/s
(``summary.json``'s ``env_steps_per_s``) and the numbers are the run's training
return, RSA and final greedy return, which the same seed makes identical for a
change that only makes training faster. ``--base-set`` / ``--new-set K=V`` (with
``--train``) add ``--set K=V`` to one side's runs: with ``--base HEAD`` that
compares two settings of one checkout (e.g. ``--new-set learner_threads=2``).
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def worker(algo: str, task: str, updates: int, seed: int) -> dict:
    """One checkout's numbers and seconds (run with that checkout importable)."""
    import time

    import ray
    import torch

    from rsp_rllib.algorithms.registry import get_algorithm
    from rsp_rllib.experiments import learner_check as lc

    torch.set_num_threads(1)
    base = get_algorithm(algo).base
    ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False)
    try:
        with lc.one_batch(algo, task, seed) as (update, group, env_steps):
            losses = [lc._losses(update(group, False), base) for _ in range(3)]
            weights = lc._weights(group)
            checksum = sum(float(abs(v).sum()) for v in weights.values())
            t0 = time.perf_counter()
            for _ in range(updates):
                update(group, False)
            seconds = (time.perf_counter() - t0) / updates
    finally:
        ray.shutdown()
    return {
        "env_steps": env_steps,
        "losses": losses,
        "weights_checksum": repr(checksum),
        "s_per_update": seconds,
    }


def train_worker(
    algo: str, task: str, steps: int, seed: int, overrides: Sequence[str] = ()
) -> dict:
    """One checkout's training run (run with that checkout importable), with
    ``--set`` for each of ``overrides``."""
    from rsp_rllib.experiments.cli import main as cli

    with tempfile.TemporaryDirectory(prefix="train-ab-") as out:
        argv = ["train", "--algo", algo, "--env", task, "--steps", str(steps)]
        argv += ["--seed", str(seed), "--eval-every", str(10 * steps)]
        argv += ["--out", out, "--quiet"]
        for override in overrides:
            argv += ["--set", override]
        with contextlib.redirect_stdout(sys.stderr):
            code = cli(argv)
        if code:
            raise SystemExit(f"rsp-rllib {' '.join(argv)} exited {code}")
        summary = json.loads((Path(out) / "summary.json").read_text())
    keys = ("episode_return_mean", "rsa_mean", "eval_return_mean")
    return {
        "env_steps": summary["env_steps"],
        "numbers": [repr(summary[k]) for k in keys],
        "env_steps_per_s": summary["env_steps_per_s"],
    }


def _run(
    checkout: Path, args: argparse.Namespace, algo: str, overrides: Sequence[str] = ()
) -> dict:
    """``worker`` in a fresh process that imports rsp_rllib from ``checkout``
    (``overrides``: its ``--set`` values, with ``--train``)."""
    env = {**os.environ, "PYTHONPATH": str(checkout)}
    cmd = [
        sys.executable,
        str(Path(__file__).resolve()),
        "--worker",
        algo,
        "--task",
        args.task,
        "--updates",
        str(args.updates),
        "--seed",
        str(args.seed),
    ]
    if args.train:
        cmd += ["--train", str(args.train)]
        for override in overrides:
            cmd += ["--set", override]
    done = subprocess.run(cmd, cwd=checkout, env=env, capture_output=True, text=True)
    lines = [line for line in done.stdout.splitlines() if line.startswith("{")]
    if done.returncode != 0 or not lines:
        raise SystemExit(
            f"{algo} in {checkout} failed (exit {done.returncode}):\n"
            + done.stderr[-3000:]
        )
    return json.loads(lines[-1])


def table(
    args: argparse.Namespace, base_rev: str, new_version: str, results: dict
) -> str:
    """The Markdown report of ``results[algo] = [(base, new), ...]`` (per round)."""
    lines = [
        f"# {', '.join(results)} learner update: {base_rev} against {new_version}",
        "",
        f"Written by `python scripts/learner_ab.py --base {base_rev} --algos "
        f"{' '.join(results)} --task {args.task} --updates {args.updates} "
        f"--rounds {args.rounds} --seed {args.seed}` on "
        f"{datetime.date.today().isoformat()}"
        + (f" ({args.note})" if args.note else "")
        + ". Seconds per learner update on one batch (one torch thread), each "
        "checkout in its own process per round, base first; numbers = the losses "
        "of 3 updates and a checksum of the weights after them.",
        "",
        "| algo | batch env steps | round | base s/update | new s/update | "
        "base / new | numbers identical |",
        "|---|---:|---:|---:|---:|---:|---|",
    ]
    return _with_rows(
        lines,
        results,
        "s_per_update",
        ".3f",
        lambda base, new: base / new,
        lambda a, b: (
            a["losses"] == b["losses"]
            and a["weights_checksum"] == b["weights_checksum"]
        ),
    )


def _with_rows(lines, results, key, fmt, speedup, same) -> str:
    """``lines`` and, per algorithm, a row per round and a median row of
    ``key`` for base and new, ``speedup(base, new)`` and whether ``same(a, b)``."""
    for algo, rounds in results.items():
        for i, (a, b) in enumerate(rounds):
            lines.append(
                f"| {algo} | {a['env_steps']} | {i} | {a[key]:{fmt}} | "
                f"{b[key]:{fmt}} | {speedup(a[key], b[key]):.2f} | "
                f"{'yes' if same(a, b) else 'NO'} |"
            )
        ma = statistics.median(a[key] for a, _ in rounds)
        mb = statistics.median(b[key] for _, b in rounds)
        lines.append(
            f"| {algo} | | median | {ma:{fmt}} | {mb:{fmt}} | {speedup(ma, mb):.2f} | |"
        )
    return "\n".join(lines) + "\n"


def train_table(
    args: argparse.Namespace, base_rev: str, new_version: str, results: dict
) -> str:
    """The Markdown report of ``--train`` runs (``results`` as in ``table``)."""
    lines = [
        f"# {', '.join(results)} training: {base_rev} against {new_version}",
        "",
        f"Written by `python scripts/learner_ab.py --base {base_rev} --algos "
        f"{' '.join(results)} --task {args.task} --train {args.train} "
        f"--rounds {args.rounds} --seed {args.seed}{_sets(args)}` on "
        f"{datetime.date.today().isoformat()}"
        + (f" ({args.note})" if args.note else "")
        + ". Training env steps/s of `rsp-rllib train` (the CLI's defaults), each "
        "checkout in its own process per round, base first; numbers = the run's "
        "training return, RSA and final greedy return.",
        "",
        "| algo | env steps | round | base env steps/s | new env steps/s | "
        "new / base | numbers identical |",
        "|---|---:|---:|---:|---:|---:|---|",
    ]
    return _with_rows(
        lines,
        results,
        "env_steps_per_s",
        ".0f",
        lambda base, new: new / base,
        lambda a, b: a["numbers"] == b["numbers"],
    )


def _sets(args: argparse.Namespace) -> str:
    """The ``--base-set`` / ``--new-set`` arguments as given (for the table)."""
    return "".join(
        f" --{side}-set {v}"
        for side in ("base", "new")
        for v in getattr(args, f"{side}_set")
    )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(usage=__doc__)
    p.add_argument("--base", help="git revision to compare this checkout with")
    p.add_argument("--algos", nargs="+", default=["qmix", "qmix-rsp"])
    p.add_argument("--task", default="smax/smacv2_5_units")
    p.add_argument("--updates", type=int, default=5)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--train", type=int, default=None, metavar="STEPS")
    p.add_argument("--out", default=None, help="Markdown file (default: print)")
    p.add_argument("--note", default="", help="a line on the conditions (load)")
    p.add_argument("--base-set", action="append", default=[], metavar="K=V")
    p.add_argument("--new-set", action="append", default=[], metavar="K=V")
    p.add_argument("--set", action="append", default=[], help=argparse.SUPPRESS)
    p.add_argument("--worker", metavar="ALGO", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.worker:
        if args.train:
            out = train_worker(args.worker, args.task, args.train, args.seed, args.set)
        else:
            out = worker(args.worker, args.task, args.updates, args.seed)
        print(json.dumps(out))
        return 0
    if not args.base:
        p.error("--base REV is required")
    for name in ("updates", "rounds"):
        if getattr(args, name) < 1:
            p.error(f"--{name} must be >= 1, got {getattr(args, name)}")
    if args.train is not None and args.train < 1:
        p.error(f"--train must be >= 1 env steps, got {args.train}")
    for side in ("base", "new"):
        for value in getattr(args, f"{side}_set"):
            if args.train is None:
                p.error(f"--{side}-set applies to --train runs only, got {value!r}")
            if "=" not in value:
                p.error(f"--{side}-set takes KEY=VALUE, got {value!r}")
    rev = subprocess.run(
        ["git", "rev-parse", "--short", f"{args.base}^{{commit}}"],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    if rev.returncode != 0:
        p.error(f"--base {args.base!r} is not a commit of this repository")
    base_rev = rev.stdout.strip()
    tmp = Path(tempfile.mkdtemp(prefix="learner-ab-"))
    worktree = tmp / "base"
    subprocess.run(
        ["git", "worktree", "add", "--detach", str(worktree), base_rev],
        cwd=ROOT,
        check=True,
        capture_output=True,
    )
    try:
        results: dict[str, list] = {a: [] for a in args.algos}
        for r in range(args.rounds):
            for algo in args.algos:
                a = _run(worktree, args, algo, args.base_set)
                b = _run(ROOT, args, algo, args.new_set)
                results[algo].append((a, b))
                key, unit = (
                    ("env_steps_per_s", "env steps/s")
                    if args.train
                    else ("s_per_update", "s")
                )
                print(
                    f"round {r} {algo}: base {a[key]:.3f} {unit}, new "
                    f"{b[key]:.3f} {unit}",
                    flush=True,
                )
    finally:
        subprocess.run(
            ["git", "worktree", "remove", "--force", str(worktree)],
            cwd=ROOT,
            capture_output=True,
        )
        shutil.rmtree(tmp, ignore_errors=True)
    from rsp_rllib.experiments.code_version import code_version

    text = (train_table if args.train else table)(
        args, base_rev, code_version(), results
    )
    if args.out:
        from rsp_rllib.experiments.files import atomic_write_bytes

        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(Path(args.out), text.encode())
    print(text, end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
