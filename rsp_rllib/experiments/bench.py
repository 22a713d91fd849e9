"""`make bench`: throughput and learning-quality benchmarks, written to files.

Two parts, both measured in one process so that ratios compare like with like:

1. **Throughput**: every algorithm is built up front and warmed up until its
   learner updates in every iteration (QMIX first fills its replay with one batch
   of episodes); then the algorithms train in interleaved rounds (A, B, C, A, B, C,
   ...), so a change of machine load hits all of them alike. Reported: env steps/s
   per algorithm and the ratio of each RSP variant to its base, with 0 and 1
   remote env runners, on MPE simple_spread and a built-in task.
2. **Learning**: return and RSA after a fixed env-step budget for plain sharing,
   sharing + agent ID, no sharing and RSP on both built-in tasks, several seeds
   (train metrics of the last iteration and a 32-episode greedy evaluation).

Files (in ``--out``): ``throughput.csv``, ``learning.csv`` (one row per run),
``learning_progress.parquet`` (every iteration of every run), ``learning.md``,
``learning_curves.png``, the same four for ``mpe`` (MPE simple_spread), and
``bench.md`` (all tables; a part rerun alone with ``--skip-*`` replaces its own).
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import pandas as pd

from rsp_rllib import constants as C
from rsp_rllib.algorithms.registry import ALGORITHMS, get_algorithm
from rsp_rllib.experiments.files import atomic_write_bytes, atomic_write_parquet
from rsp_rllib.experiments.iteration import stop_algorithm

THROUGHPUT_TASKS = ("mpe/simple_spread", "builtin/distinct_roles")
LEARNING_TASKS = ("builtin/distinct_roles", "builtin/same_action")
MPE_LEARNING = ("mappo", "mappo-rsp", "qmix", "qmix-rsp")
MAPPO_THROUGHPUT = ("mappo", "mappo-rsp", "mappo-noid", "mappo-noshare")
MAPPO_LEARNING = ("mappo-noid", "mappo", "mappo-noshare", "mappo-rsp")
#: Which base each RSP variant's throughput is compared with.
BASE_OF = {
    "mappo-rsp": "mappo",
    "qmix-rsp": "qmix",
    "qmix-rsp-grutrunk": "qmix",
    "qmix-rsp-sharedtrunk": "qmix",
}
QMIX_THROUGHPUT = ("qmix", "qmix-rsp", "qmix-rsp-grutrunk", "qmix-rsp-sharedtrunk")


def _available(names: tuple[str, ...]) -> list[str]:
    return [n for n in names if n in ALGORITHMS]


def _learned(result: dict) -> bool:
    """Whether the learner made at least one update in this training iteration."""
    return C.SHARED_MODULE_ID in (result.get("learners") or {})


def _warm_up(algo, name: str, max_iterations: int = 50) -> None:
    """Train until the learner updates in every iteration, so that the measured
    rounds are the steady state: QMIX samples without updating until its replay
    holds one batch of episodes (128, about 3 iterations), and the first
    iteration of any algorithm pays one-off costs."""
    for _ in range(max_iterations):
        if _learned(algo.train()):
            algo.train()  # The first learning iteration started without updates.
            return
    raise RuntimeError(
        f"{name}: no learner update after {max_iterations} warm-up iterations"
    )


#: ``path`` column values: ``config.array_env`` True / False.
PATHS = {"array": True, "rllib": False}


#: Modifier of a MAPPO variant's bench name for its recurrent form (rMAPPO,
#: ``MAPPOConfig.recurrent()``), e.g. "mappo-rsp@rmappo".
RMAPPO_SUFFIX = "@rmappo"


def parse_bench_name(name: str) -> tuple[str, bool, dict]:
    """``NAME[@rmappo][@key=value ...]`` -> (registry name, rMAPPO, overrides).

    A ``key=value`` modifier sets an AlgorithmConfig field after the registry's
    build (values read as Python literals, as ``--set`` reads them), e.g.
    ``"qmix@episodes_per_update=8"``, so that two settings of one algorithm are
    measured in the same interleaved rounds.

    Raises:
        ValueError: An unknown algorithm, ``@rmappo`` on a non-MAPPO variant, or
            a modifier that is neither ``rmappo`` nor ``key=value``, named.
    """
    from rsp_rllib.experiments.options import parse_env_config

    base, *mods = name.split("@")
    get_algorithm(base)
    recurrent = RMAPPO_SUFFIX[1:] in mods
    pairs = [m for m in mods if m != RMAPPO_SUFFIX[1:]]
    bad = [m for m in pairs if "=" not in m]
    if bad:
        raise ValueError(
            f"bench name {name!r}: modifiers {bad} are neither 'rmappo' nor "
            "key=value (e.g. qmix@episodes_per_update=8)"
        )
    if recurrent and not base.startswith("mappo"):
        raise ValueError(f"{RMAPPO_SUFFIX} applies to MAPPO variants, not {base!r}")
    return base, recurrent, parse_env_config(pairs, flag=f"bench name {name!r}")


def build_bench_config(name: str, task: str, seed: int):
    """The registry config of ``name`` on ``task`` (:func:`parse_bench_name`:
    ``NAME@rmappo`` is its rMAPPO form, ``NAME@key=value`` sets a field; plain
    MAPPO names are the feed-forward MAPPO on every task)."""
    from rsp_rllib.experiments.train import apply_overrides

    base, recurrent, overrides = parse_bench_name(name)
    cfg = get_algorithm(base).build(None).task(task).debugging(seed=seed)
    if recurrent:
        cfg.recurrent()
    if overrides:
        apply_overrides(cfg, overrides)
    return cfg


def throughput(
    tasks,
    algos,
    runners_list,
    rounds: int,
    seed: int,
    paths: tuple[str, ...] = ("array",),
) -> pd.DataFrame:
    """Interleaved env-steps/s of ``algos`` (see the module docstring).

    ``paths``: keys of :data:`PATHS`; each (algo, path) pair is built and measured
    in the same interleaved rounds (``"rllib"``: RLlib's sampling loop and vector
    env, ``config.array_env = False``).
    """
    for path in paths:
        if path not in PATHS:
            raise ValueError(f"unknown path {path!r}; expected one of {list(PATHS)}")
    rows = []
    for task in tasks:
        for runners in runners_list:
            built = {}
            for name in algos:
                for path in paths:
                    cfg = build_bench_config(name, task, seed)
                    cfg.env_runners(num_env_runners=runners)
                    cfg.array_env = PATHS[path]
                    algo = cfg.build_algo()
                    _warm_up(algo, name)
                    built[(name, path)] = algo
            steps = dict.fromkeys(built, 0.0)
            secs = dict.fromkeys(built, 0.0)
            learned = dict.fromkeys(built, 0)
            for _ in range(rounds):
                for key, algo in built.items():
                    t0 = time.perf_counter()
                    result = algo.train()
                    secs[key] += time.perf_counter() - t0
                    steps[key] += result["env_runners"]["num_env_steps_sampled"]
                    learned[key] += _learned(result)
            for algo in built.values():
                stop_algorithm(algo)
            for name, path in built:
                key = (name, path)
                sps = steps[key] / secs[key]
                rows.append(
                    {
                        "env": task,
                        "algo": name,
                        "path": path,
                        "num_env_runners": runners,
                        "env_steps": steps[key],
                        "seconds": secs[key],
                        "env_steps_per_s": sps,
                        "rounds_with_updates": f"{learned[key]}/{rounds}",
                    }
                )
                print(
                    f"[throughput] {task:24s} runners={runners} {name:16s} "
                    f"{path:6s} {sps:8.0f} env steps/s",
                    flush=True,
                )
    df = pd.DataFrame(rows)
    base = {
        (r.env, r.num_env_runners, r.path, r.algo): r.env_steps_per_s
        for r in df.itertuples()
    }

    def base_of(r):
        # A bench name's modifiers carry over: "qmix-rsp@x=1" is compared with
        # "qmix@x=1".
        name, at, mods = r.algo.partition("@")
        of = BASE_OF.get(name)
        return (r.env, r.num_env_runners, r.path, of and of + at + mods)

    df["ratio_to_base"] = [
        r.env_steps_per_s / base[base_of(r)] if base_of(r) in base else None
        for r in df.itertuples()
    ]
    return df


def learning(
    tasks, algos, seeds, steps: int, out: Path
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """One run per (task, algo, seed); returns (summaries, all progress rows)."""
    from rsp_rllib.experiments.train import run_training

    summaries, progress = [], []
    for task in tasks:
        for algo in algos:
            for seed in seeds:
                run_dir = out / "runs" / task.replace("/", "__") / algo / f"seed{seed}"
                print(f"[learning] {task} {algo} seed={seed}", flush=True)
                s = run_training(
                    algo=algo,
                    env=task,
                    steps=steps,
                    seed=seed,
                    out=run_dir,
                    eval_every_steps=steps,
                    verbose=False,
                    overwrite=True,  # A benchmark run replaces the last one.
                )
                summaries.append(s)
                progress.append(pd.read_parquet(run_dir / "progress.parquet"))
                print(
                    f"           return {s['episode_return_mean']:.2f} eval "
                    f"{s['eval_return_mean']:.2f} RSA {s['rsa_mean']:.3f} eval RSA "
                    f"{s['eval_rsa_mean']:.3f}",
                    flush=True,
                )
    return pd.DataFrame(summaries), pd.concat(progress, ignore_index=True)


def learning_part(
    name, tasks, algos, seeds: int, steps: int, out: Path, *, title: str, note: str = ""
) -> None:
    """Runs ``learning`` and writes ``<name>.csv``, ``<name>_progress.parquet``,
    ``<name>.md`` (mean +- std over seeds) and ``<name>_curves.png``."""
    from rsp_rllib.experiments.report import plot_curves, summary_table

    summ, prog = learning(tasks, algos, list(range(seeds)), steps, out)
    csv = summ.drop(columns=["env_config"]).to_csv(index=False)
    atomic_write_bytes(out / f"{name}.csv", csv.encode())
    atomic_write_parquet(prog, out / f"{name}_progress.parquet")
    table = summary_table(
        summ,
        [
            "episode_return_mean",
            "eval_return_mean",
            "rsa_mean",
            "eval_rsa_mean",
            "env_steps_per_s",
        ],
    )
    note = f"{note}\n\n" if note else ""
    text = f"## {title} (mean +- std over seeds)\n\n{note}{_md(table)}\n"
    atomic_write_bytes(out / f"{name}.md", text.encode())
    plot_curves(
        prog, out / f"{name}_curves.png", title=f"{title} (band: min..max over seeds)"
    )


def _md(df: pd.DataFrame) -> str:
    return df.to_markdown(index=False, floatfmt=".3f")


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--out", default="results/bench")
    p.add_argument("--rounds", type=int, default=5, help="throughput rounds")
    p.add_argument("--steps", type=int, default=30_000, help="learning budget")
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument(
        "--mpe-steps",
        type=int,
        default=150_000,
        help="learning budget on mpe/simple_spread",
    )
    p.add_argument("--mpe-seeds", type=int, default=1)
    p.add_argument(
        "--mpe-algos",
        default=",".join(MPE_LEARNING),
        help="comma-separated algorithms for the MPE part",
    )
    p.add_argument("--skip-throughput", action="store_true")
    p.add_argument("--skip-learning", action="store_true")
    p.add_argument("--skip-mpe", action="store_true")
    p.add_argument(
        "--quick",
        action="store_true",
        help="tiny sizes, to check the bench itself runs",
    )
    return p


def _parts(args: argparse.Namespace, out: Path) -> None:
    """The parts not skipped, each writing its own files under ``out``."""
    import ray

    # Throughput keeps every algorithm built at once (interleaved rounds), each with
    # its own env runner actors, while only one trains at a time: declare enough
    # logical CPUs for the idle actors to exist. The machine has 2 real cores.
    n_algos = len(MAPPO_THROUGHPUT) + len(QMIX_THROUGHPUT)
    ray.init(num_cpus=2 + n_algos, include_dashboard=False, log_to_driver=False)
    try:
        if not args.skip_throughput:
            algos = _available(MAPPO_THROUGHPUT) + _available(QMIX_THROUGHPUT)
            tp = throughput(THROUGHPUT_TASKS, algos, (0, 1), args.rounds, seed=0)
            atomic_write_bytes(out / "throughput.csv", tp.to_csv(index=False).encode())
            part = "## Throughput (env steps/s, interleaved rounds, one process)\n\n"
            atomic_write_bytes(out / "throughput.md", (part + _md(tp) + "\n").encode())
        if not args.skip_learning:
            learning_part(
                "learning",
                LEARNING_TASKS,
                _available(MAPPO_LEARNING),
                args.seeds,
                args.steps,
                out,
                title=f"Learning after {args.steps} env steps, {args.seeds} seeds",
            )
        if not args.skip_mpe:
            learning_part(
                "mpe",
                ("mpe/simple_spread",),
                _available(tuple(args.mpe_algos.split(","))),
                args.mpe_seeds,
                args.mpe_steps,
                out,
                title=f"MPE simple_spread after {args.mpe_steps} env steps, "
                f"{args.mpe_seeds} seed(s)",
            )
    finally:
        ray.shutdown()


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.quick:
        args.rounds, args.steps, args.seeds = 1, 2000, 1
        args.mpe_steps, args.mpe_seeds = 2000, 1

    import ray
    import torch

    torch.set_num_threads(1)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    meta = {
        "started": time.strftime("%Y-%m-%d %H:%M:%S"),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "ray": ray.__version__,
        "cpus": 2,
        "args": vars(args),
    }
    md = [f"# rsp_rllib benchmarks\n\n```\n{json.dumps(meta, indent=1)}\n```\n"]
    _parts(args, out)
    # bench.md: the latest of each part (a part can be rerun alone with --skip-*).
    for name in ("throughput.md", "learning.md", "mpe.md"):
        if (out / name).exists():
            md.append((out / name).read_text())
    atomic_write_bytes(out / "bench.md", "\n".join(md).encode())
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
