"""QMIX variants (individual trunk, env runners, time limit): greedy return over seeds.

    python scripts/qmix_trunk_kinds.py --out results/qmix/rsp_trunk_kinds \
        --tasks builtin/distinct_roles,builtin/same_action --seeds 0,1,2 \
        --steps 15000 --eval-every 5000

One run per (task, variant, seed), 0 env runners unless the variant names some
(then QMIX samples ahead, its default); every ``--eval-every`` env steps a greedy
evaluation of 32 episodes: on the training env runner (``env_runner.sample(
num_episodes=32, explore=False)``; the trunk-kind variants) or, for the variants
named "evaluate", on RLlib's separate evaluation env runner (``algo.evaluate()``,
as ``rsp-rllib train`` does; a remote training runner leaves the local one
without an env). Rows go to ``OUT.jsonl`` as each run ends (a killed sweep keeps
its finished runs and resumes after them); ``OUT.md`` is the mean +- std table.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import pandas as pd

from rsp_rllib import constants as C
from rsp_rllib.algorithms.registry import get_algorithm
from rsp_rllib.experiments.files import atomic_write_bytes
from rsp_rllib.experiments.iteration import EVAL_EPISODES
from rsp_rllib.experiments.train import configure_evaluation

#: name -> (registered algorithm, RSP options, remote env runners[, QMIX
#: training() options]).
VARIANTS = {
    "qmix": ("qmix", {}, 0),
    "qmix-rsp-gru-trunk": ("qmix-rsp", {"individual_trunk": "gru"}, 0),
    "qmix-rsp-mlp-trunk": ("qmix-rsp", {"individual_trunk": "mlp"}, 0),
    "qmix-rsp-mlp32-trunk": (
        "qmix-rsp",
        {"individual_trunk": "mlp", "individual_hidden": 32},
        0,
    ),
    "qmix-rsp-mlp1-trunk": (
        "qmix-rsp",
        {"individual_trunk": "mlp", "individual_hidden": [64]},
        0,
    ),
    "qmix-0-runners-evaluate": ("qmix", {}, 0),
    "qmix-1-runner-evaluate": ("qmix", {}, 1),
    "qmix-rsp-0-runners-evaluate": ("qmix-rsp", {}, 0),
    "qmix-rsp-1-runner-evaluate": ("qmix-rsp", {}, 1),
    # The 25-step time limit as termination (no bootstrap through it).
    "qmix-1-runner-time-limit-terminal-evaluate": (
        "qmix",
        {},
        1,
        {"time_limit_terminal": True},
    ),
}


def _greedy_return(algo, evaluate: bool) -> float:
    if evaluate:
        er = algo.evaluate()["env_runners"]
        return float(er[C.TEAM_RETURN_MEAN])
    eps = algo.env_runner.sample(num_episodes=EVAL_EPISODES, explore=False)
    return float(np.mean([e.team_rewards("mean").sum() for e in eps]))


def run(task: str, variant: str, seed: int, steps: int, every: int) -> dict:
    algo_name, rsp, runners, *training = VARIANTS[variant]
    evaluate = variant.endswith("-evaluate")
    cfg = get_algorithm(algo_name).build(None).task(task).debugging(seed=seed)
    if rsp:
        cfg.rsp(**rsp)
    if training:
        cfg.training(**training[0])
    cfg.env_runners(num_env_runners=runners)
    if evaluate:
        # Evaluated by hand below; the (never reached) interval only makes RLlib
        # build the evaluation runner.
        configure_evaluation(cfg, eval_every_steps=10**12)
    algo = cfg.build_algo()
    t0 = time.perf_counter()
    evals, done, next_eval = [], 0, every
    try:
        while done < steps:
            done = algo.train()["env_runners"]["num_env_steps_sampled_lifetime"]
            if done >= next_eval:
                ret = _greedy_return(algo, evaluate)
                evals.append([next_eval, ret])
                print(f"{task} {variant} seed {seed} @ {done}: greedy {ret:.2f}")
                next_eval += every
    finally:
        algo.stop()
    return {
        "task": task,
        "variant": variant,
        "seed": seed,
        "evals": evals,
        "secs": time.perf_counter() - t0,
    }


def table(rows: list[dict]) -> str:
    recs = [
        {"task": r["task"], "variant": r["variant"], "step": s, "ret": v}
        for r in rows
        for s, v in r["evals"]
    ]
    df = pd.DataFrame(recs)
    agg = df.groupby(["task", "variant", "step"])["ret"].agg(["mean", "std", "count"])
    cell = agg.apply(
        lambda r: f"{r['mean']:.2f} +- {r['std']:.2f} (n={int(r['count'])})", axis=1
    )
    wide = cell.unstack("step")
    wide.columns = [f"{int(c) // 1000}k" for c in wide.columns]
    return wide.reset_index().to_markdown(index=False)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--tasks", default="builtin/distinct_roles,builtin/same_action")
    p.add_argument("--variants", default=",".join(VARIANTS))
    p.add_argument("--seeds", default="0,1,2")
    p.add_argument("--steps", type=int, default=15_000)
    p.add_argument("--eval-every", type=int, default=5_000)
    args = p.parse_args()
    variants = args.variants.split(",")
    unknown = [v for v in variants if v not in VARIANTS]
    if unknown:
        raise SystemExit(f"unknown variant(s) {unknown}; expected {list(VARIANTS)}")
    import ray

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    jsonl = args.out.with_suffix(".jsonl")
    rows = (
        [json.loads(x) for x in jsonl.read_text().splitlines()]
        if jsonl.exists()
        else []
    )
    have = {(r["task"], r["variant"], r["seed"]) for r in rows}
    try:
        for task in args.tasks.split(","):
            for seed in (int(s) for s in args.seeds.split(",")):
                for variant in variants:
                    if (task, variant, seed) in have:
                        continue
                    rows.append(run(task, variant, seed, args.steps, args.eval_every))
                    text = "".join(json.dumps(r) + "\n" for r in rows)
                    atomic_write_bytes(jsonl, text.encode())
    finally:
        ray.shutdown()
    atomic_write_bytes(args.out.with_suffix(".md"), (table(rows) + "\n").encode())


if __name__ == "__main__":
    main()
