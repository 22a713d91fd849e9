"""Training env steps/s against env runners and worker nodes, in one interleaved run.

``python -m rsp_rllib.experiments.node_scaling --out results/cluster/scaling`` starts
a :class:`~rsp_rllib.experiments.local_cluster.LocalCluster` (a head with 0 CPUs and
two worker nodes on loopback), joins it from this process (the algorithms' local
learners run here) and builds, for each algorithm, one run per placement:

* ``0 runners``: sampling in this process, beside the learner;
* ``1 runner``: one remote env runner (on worker_b);
* ``2 runners, 1 node``: two remote env runners, both on worker_a;
* ``2 runners, 2 nodes``: two remote env runners, one on each worker node.

Placements are asked for with custom resources (``custom_resources_per_env_runner``)
and checked afterwards: each runner reports the node it runs on. All runs are
built at once, warmed up, then trained in interleaved rounds (one iteration each
per round), so every row saw the same machine. Per row: env steps/s, the median
seconds per iteration in the learner group's update (``learn_s``) and in the rest
of the iteration (``sample_s``: sampling, moving the episodes, the weights'
broadcast, metrics), and where the runners ran.

The extrapolation to more nodes (``scaling.md``) is a model, stated with its
assumptions: an iteration of synchronous PPO is the learner's update plus the
sampling of one train batch split among the runners, plus what moving the episodes
between nodes costs (the 2-node row against the 1-node row of the same run).
Independent sweep trials scale with nodes apart from that (one trial per core).

On one machine the "nodes" share its cores: the 1-node vs 2-node rows measure what
crossing raylets and object stores costs a run, not what a second machine adds.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from rsp_rllib.experiments.files import atomic_write_bytes, atomic_write_parquet

#: Per measured algorithm, the units of each placement key on each worker node
#: (every runner asks for 1 CPU and one unit of its key, named per algorithm so
#: that the runs of one algorithm cannot take another's units): "pack" twice on
#: worker_a (both runners there), "spread" once on each node (one runner each),
#: "lone" on worker_b.
KEY_UNITS = {
    "worker_a": {"pack": 2.0, "spread": 1.0},
    "worker_b": {"spread": 1.0, "lone": 1.0},
}


def cluster_layout(
    n_algos: int,
) -> tuple[tuple[tuple[str, int], ...], dict[str, dict[str, float]]]:
    """The worker nodes (name, CPUs) and their custom resources that hold every
    placement of ``n_algos`` algorithms at once (all runs are built before the
    rounds; a runner that found no room would wait forever)."""
    workers = tuple(
        (node, int(sum(units.values())) * n_algos) for node, units in KEY_UNITS.items()
    )
    resources = {
        node: {f"{key}_{i}": u for i in range(n_algos) for key, u in units.items()}
        for node, units in KEY_UNITS.items()
    }
    return workers, resources


@dataclass(frozen=True)
class Placement:
    """Remote env runners of a run and the custom resource each one asks for."""

    name: str
    runners: int
    resource: str | None
    #: Worker nodes the runners must end up on (checked after the build).
    nodes: int


PLACEMENTS = (
    Placement("0 runners", 0, None, 0),
    Placement("1 runner", 1, "lone", 1),
    Placement("2 runners, 1 node", 2, "pack", 1),
    Placement("2 runners, 2 nodes", 2, "spread", 2),
)
DEFAULT_ALGOS = ("mappo@rmappo", "mappo-rsp@rmappo")


@dataclass
class _Run:
    algo_name: str
    placement: Placement
    algo: Any
    nodes: list[str] = field(default_factory=list)
    steps: float = 0.0
    seconds: float = 0.0
    sample_s: list[float] = field(default_factory=list)
    learn_s: list[float] = field(default_factory=list)


def runner_nodes(algo: Any, names: dict[str, str]) -> list[str]:
    """The worker-node name of each remote env runner of ``algo``."""
    import ray

    ids = algo.env_runner_group.foreach_env_runner(
        lambda _runner: ray.get_runtime_context().get_node_id(),
        local_env_runner=False,
    )
    return sorted(names.get(i, i) for i in ids)


def _time_learner_updates(algo: Any) -> Callable[[], float]:
    """Times the learner group's updates from now on; the returned call gives
    their seconds so far. (RLlib's own timers are smoothed over iterations, the
    warm-up's included.)"""
    group = algo.learner_group
    update = type(group).update
    spent = [0.0]

    def timed(*args: Any, **kwargs: Any) -> Any:
        t0 = time.perf_counter()
        try:
            return update(group, *args, **kwargs)
        finally:
            spent[0] += time.perf_counter() - t0

    group.update = timed  # This instance only, for this measurement.
    return lambda: spent[0]


def _build(
    algo_name: str, index: int, placement: Placement, task: str, seed: int
) -> Any:
    """Algorithm number ``index`` of the run, its runners placed as asked."""
    from rsp_rllib.experiments.bench import build_bench_config

    cfg = build_bench_config(algo_name, task, seed)
    if placement.runners and hasattr(cfg, "num_epochs"):
        # PPO: the train batch split evenly among the runners (RLlib's "auto").
        cfg.env_runners(rollout_fragment_length="auto")
    cfg.env_runners(
        num_env_runners=placement.runners,
        custom_resources_per_env_runner=(
            {f"{placement.resource}_{index}": 1.0} if placement.resource else {}
        ),
    )
    return cfg.build_algo()


def measure(
    algos: list[str],
    task: str,
    rounds: int,
    seed: int,
    node_names: dict[str, str],
    progress: Callable[[str], None] = print,
) -> pd.DataFrame:
    """Builds every (algorithm, placement) run, checks where its runners are,
    warms each up and trains them in ``rounds`` interleaved rounds."""
    from rsp_rllib.experiments.bench import _warm_up
    from rsp_rllib.experiments.iteration import stop_algorithm

    runs: list[_Run] = []
    try:
        for index, name in enumerate(algos):
            for placement in PLACEMENTS:
                algo = _build(name, index, placement, task, seed)
                run = _Run(name, placement, algo)
                runs.append(run)
                run.nodes = runner_nodes(run.algo, node_names)
                if len(set(run.nodes)) != placement.nodes:
                    raise RuntimeError(
                        f"{name} / {placement.name}: runners on {run.nodes}, expected "
                        f"{placement.nodes} worker node(s)"
                    )
                _warm_up(run.algo, name)
                progress(f"built {name} / {placement.name}: runners on {run.nodes}")
        for r in range(rounds):
            for run in runs:
                learn = _time_learner_updates(run.algo)
                t0 = time.perf_counter()
                result = run.algo.train()
                dt = time.perf_counter() - t0
                run.seconds += dt
                run.steps += result["env_runners"]["num_env_steps_sampled"]
                run.learn_s.append(learn())
                run.sample_s.append(dt - run.learn_s[-1])
            progress(f"round {r + 1}/{rounds} done")
    finally:
        for run in runs:
            stop_algorithm(run.algo)
    return pd.DataFrame(
        {
            "env": task,
            "algo": run.algo_name,
            "placement": run.placement.name,
            "num_env_runners": run.placement.runners,
            "worker_nodes": run.placement.nodes,
            "runner_nodes": ",".join(run.nodes),
            "env_steps": run.steps,
            "seconds": run.seconds,
            "env_steps_per_s": run.steps / run.seconds,
            "sample_s": statistics.median(run.sample_s),
            "learn_s": statistics.median(run.learn_s),
            "batch_env_steps": run.steps / rounds,
        }
        for run in runs
    )


def extrapolate(df: pd.DataFrame, runners: tuple[int, ...]) -> pd.DataFrame:
    """Env steps/s of one run with N remote env runners on N nodes (a model).

    Per algorithm, from its measured rows: ``t_learn`` (median learner-update
    seconds per iteration at 1 runner), ``t_sample`` (the rest of that
    iteration: one remote runner samples the batch), ``t_cross`` (the 2-node
    row's iteration seconds minus the 1-node row's, at least 0: what crossing
    nodes adds). Then
    an iteration with N runners takes ``t_learn + t_sample / N + t_cross`` (PPO
    samples, then updates; the runners split the batch evenly and run in
    parallel; the learner stays one process).
    """
    rows = []
    for algo, g in df.groupby("algo", sort=False):
        by = g.set_index("placement")
        one = by.loc["1 runner"]
        batch = float(one["batch_env_steps"])
        t_learn = float(one["learn_s"])
        t_sample = float(one["sample_s"])
        per_iter = {p: batch / float(by.loc[p, "env_steps_per_s"]) for p in by.index}
        t_cross = max(
            0.0, per_iter["2 runners, 2 nodes"] - per_iter["2 runners, 1 node"]
        )
        for n in runners:
            seconds = t_learn + t_sample / n + (t_cross if n > 1 else 0.0)
            rows.append(
                {
                    "algo": algo,
                    "remote_env_runners_on_as_many_nodes": n,
                    "t_learn_s": t_learn,
                    "t_sample_s": t_sample,
                    "t_cross_s": t_cross,
                    "model_env_steps_per_s": batch / seconds,
                    "bound_env_steps_per_s": batch / t_learn,
                }
            )
    return pd.DataFrame(rows)


def _markdown(df: pd.DataFrame, model: pd.DataFrame, command: str, note: str) -> str:
    shown = df.drop(columns=["env_steps", "seconds"]).round(3)
    return "\n".join(
        [
            "# Training env steps/s against env runners and worker nodes",
            "",
            f"{time.strftime('%Y-%m-%d')}, `{command}` ({platform.machine()}, "
            f"{os.cpu_count()} cores; a head with 0 CPUs and two worker nodes on "
            "loopback, the learners in the driver; one interleaved run).",
            "",
            *([note, ""] if note else []),
            shown.to_markdown(index=False),
            "",
            "## Extrapolation to more nodes (a model, not a measurement)",
            "",
            "An iteration = `t_learn + t_sample / N + t_cross` (N remote env runners on"
            " N nodes; the learner stays one process: `bound` is its limit).",
            "Assumptions: synchronous PPO (sample, then update), runners split the "
            "batch evenly, no contention between nodes, `t_cross` measured once "
            "(2 nodes vs 1). On this machine the nodes share two cores, so `t_sample` "
            "and `t_cross` include that sharing. Independent sweep trials scale "
            "with nodes apart from this (one trial per core; "
            "results/reproduction/README.md has the node-hours of the grid).",
            "",
            model.round(3).to_markdown(index=False),
            "",
        ]
    )


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m rsp_rllib.experiments.node_scaling",
        description=__doc__.split("\n\n")[0],
    )
    p.add_argument("--algos", nargs="+", default=list(DEFAULT_ALGOS))
    p.add_argument("--task", default="smax/smacv2_5_units")
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="results/cluster/scaling")
    p.add_argument("--extrapolate", type=int, nargs="+", default=[1, 2, 4, 8, 16])
    p.add_argument("--note", default="", help="a line on the conditions (load)")
    # Internal: the driver process that main() starts on the cluster.
    p.add_argument("--join", default=None, help=argparse.SUPPRESS)
    p.add_argument("--node-names", default="{}", help=argparse.SUPPRESS)
    return p


def main(argv: list[str] | None = None) -> int:
    """Starts the cluster and runs the measurement in a driver process of its own
    (joined with the cluster's token, which Ray reads when it is imported)."""
    import json
    import subprocess
    import tempfile

    argv = list(sys.argv[1:] if argv is None else argv)
    args = _parser().parse_args(argv)
    if args.rounds < 1:
        _parser().error(f"--rounds must be >= 1, got {args.rounds}")
    from rsp_rllib.envs import get_task
    from rsp_rllib.experiments.bench import parse_bench_name

    try:  # Unknown names: a clear error before any work.
        get_task(args.task)
        for name in args.algos:
            parse_bench_name(name)
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if args.join:
        return _driver(args, argv)
    from rsp_rllib.experiments.local_cluster import LocalCluster

    workers, resources = cluster_layout(len(args.algos))
    cluster = LocalCluster(
        Path(tempfile.mkdtemp(prefix="rsp-scaling-")),
        head_cpus=0,
        workers=workers,
        resources=resources,
    ).start()
    try:
        names = {n.node_id: n.name for n in cluster.nodes if n.node_id}
        cmd = [sys.executable, "-m", __spec__.name, *argv]
        cmd += ["--join", cluster.gcs_address, "--node-names", json.dumps(names)]
        return subprocess.run(cmd, env=cluster.env(), check=False).returncode
    finally:
        cluster.stop()


def _driver(args: argparse.Namespace, argv: list[str]) -> int:
    """The measurement, from a process that has the cluster's token."""
    import json

    import ray

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    ray.init(address=args.join, log_to_driver=False)
    try:
        names = json.loads(args.node_names)
        df = measure(args.algos, args.task, args.rounds, args.seed, names)
    finally:
        ray.shutdown()
    model = extrapolate(df, tuple(args.extrapolate))
    shown = argv[: argv.index("--join")] if "--join" in argv else argv
    command = "python -m rsp_rllib.experiments.node_scaling " + " ".join(shown)
    atomic_write_parquet(df, out / "scaling.parquet")
    atomic_write_bytes(out / "scaling.csv", df.to_csv(index=False).encode())
    text = _markdown(df, model, command, args.note)
    atomic_write_bytes(out / "scaling.md", text.encode())
    print(f"wrote {out / 'scaling.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
