"""What RSP's preference target does on each task: ``results/rsp/target_by_task.md``.

Two parts, one table row each (task x phase):

- ``random``: uniformly random valid actions for ``--random-steps`` joint steps
  through ``RSPMultiAgentEnv`` (what the learners see); the relative spread x and
  the target T of every timestep by RSP's shared core
  (``rsp_rllib.algorithms.rsp_core.PreferenceTarget``, default tau / gamma, its
  running statistics fed the same steps), and how much T moves within an episode.
- ``mappo-rsp`` / ``qmix-rsp``: ``--seeds`` training runs per task
  (``run_training``, resumable: a run with a ``summary.json`` is read, not rerun);
  the last iteration's learner metrics: x, T and g (mean, p10, p90) and the
  correlation of g with T over the train batch, mean over seeds.

Usage::

    python -m rsp_rllib.experiments.target_by_task \\
        --train-tasks builtin/distinct_roles=20000 builtin/same_action=20000 \\
        --seeds 0 1 2
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from rsp_rllib import constants as C
from rsp_rllib.experiments.files import atomic_write_bytes

TRAIN_ALGOS = ("mappo-rsp", "qmix-rsp")
#: Progress-row columns the trained part reads (``rsp/...`` learner metrics).
_TRAINED = {
    "x_mean": "rsp_rel_spread_mean",
    "T_mean": "rsp_pref_target_mean",
    "T_p10": "rsp_pref_target_p10",
    "T_p90": "rsp_pref_target_p90",
    "g_mean": "rsp_gate_mean",
    "g_p10": "rsp_gate_p10",
    "g_p90": "rsp_gate_p90",
    "corr_g_T": "rsp_gate_target_corr",
}


def random_play(task: str, steps: int, seed: int = 0) -> dict[str, float]:
    """x and T under uniformly random valid actions (see the module docstring).

    Raises:
        ValueError: If ``steps`` < 1.
    """
    from rsp_rllib.algorithms.rsp_core import PreferenceTarget
    from rsp_rllib.algorithms.rsp_options import RSPOptions
    from rsp_rllib.envs import RSPMultiAgentEnv

    if steps < 1:
        raise ValueError(f"random-play steps must be >= 1, got {steps!r}")
    env = RSPMultiAgentEnv({"env": task})
    agents = list(env.possible_agents)
    rng = np.random.default_rng(seed)
    episodes: list[tuple[np.ndarray, np.ndarray]] = []
    try:
        obs, infos = env.reset(seed=seed)
        ep_obs, ep_alive = [], []
        for _ in range(steps):
            ep_obs.append(np.stack([obs[a][C.OBS_KEY] for a in agents]))
            ep_alive.append(
                [bool(infos.get(a, {}).get(C.INFO_ALIVE_KEY, True)) for a in agents]
            )
            mask = np.stack([obs[a][C.ACTION_MASK_KEY] for a in agents])
            act = (rng.random(mask.shape) * mask).argmax(1)
            obs, _, term, trunc, infos = env.step(
                dict(zip(agents, act.tolist(), strict=True))
            )
            if term["__all__"] or trunc["__all__"]:
                episodes.append((np.stack(ep_obs), np.array(ep_alive)))
                ep_obs, ep_alive = [], []
                obs, infos = env.reset()
        if ep_obs:
            episodes.append((np.stack(ep_obs), np.array(ep_alive)))
    finally:
        env.close()
    options = RSPOptions()
    core = PreferenceTarget(options.tau, options.gamma)
    # One pass to fill the running statistics, as after a long run; then the values.
    core.compute(
        np.concatenate([o for o, _ in episodes]),
        np.concatenate([a for _, a in episodes]),
    )
    per_ep = [core.compute(o, a, update=False) for o, a in episodes]
    x = np.concatenate([p.spread.numpy() for p in per_ep])
    t = np.concatenate([p.target.numpy() for p in per_ep])
    within = [float(p.target.std()) for p in per_ep if p.target.numel() > 1]
    alive = np.concatenate([a for _, a in episodes])
    sigma = core.sigma().numpy()
    return {
        "x_mean": float(x.mean()),
        "x_p10": float(np.quantile(x, 0.1)),
        "x_p90": float(np.quantile(x, 0.9)),
        "T_mean": float(t.mean()),
        "T_p10": float(np.quantile(t, 0.1)),
        "T_p90": float(np.quantile(t, 0.9)),
        "T_std_within_episode": float(np.mean(within)) if within else 0.0,
        # Timesteps with fewer than 2 agents alive have no spread: x = 0, T = 1.
        "frac_steps_lt2_alive": float((alive.sum(1) < 2).mean()),
        "informative_features": f"{int((sigma > 1e-6).sum())}/{sigma.size}",
        "steps": steps,
        "episodes": len(episodes),
    }


def trained(task: str, algo: str, steps: int, seeds: list[int], runs: Path) -> dict:
    """Mean over seeds of the last iteration's RSP learner metrics (trains the
    runs that have no ``summary.json`` yet)."""
    from rsp_rllib.algorithms.rsp_options import RSPOptions
    from rsp_rllib.experiments.train import run_training

    beta = RSPOptions().beta  # The default in force: part of the run's name.
    rows = []
    for seed in seeds:
        name = f"{task.replace('/', '__')}__{algo}__s{seed}_{steps}_beta{beta:g}"
        out = runs / name
        if not (out / "summary.json").exists():
            print(f"=== {algo} on {task}, seed {seed}, {steps} env steps", flush=True)
            # A run without summary.json did not finish: start it again.
            run_training(
                algo=algo, env=task, steps=steps, seed=seed, out=out, overwrite=True
            )
        last = pd.read_parquet(out / "progress.parquet").iloc[-1]
        rows.append({k: float(last[col]) for k, col in _TRAINED.items()})
    df = pd.DataFrame(rows)
    out = {k: float(df[k].mean()) for k in _TRAINED}
    out["g_mean_std_over_seeds"] = float(df["g_mean"].std(ddof=0))
    out["steps"] = steps
    out["seeds"] = len(seeds)
    out["beta"] = beta
    return out


def _task_steps(items: list[str]) -> list[tuple[str, int]]:
    out = []
    for item in items:
        task, sep, steps = item.partition("=")
        if not sep or not steps.isdigit() or int(steps) < 1:
            raise SystemExit(
                f"--train-tasks entry {item!r} is not valid: expected TASK=STEPS, "
                "e.g. builtin/distinct_roles=20000"
            )
        out.append((task, int(steps)))
    return out


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--tasks",
        nargs="*",
        default=None,
        help="random-play tasks (default: every registered task whose "
        "extra is installed)",
    )
    p.add_argument("--random-steps", type=int, default=3000)
    p.add_argument("--train-tasks", nargs="*", default=[], metavar="TASK=STEPS")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument(
        "--runs",
        type=Path,
        default=Path("results/rsp/runs"),
        help="run folders (gitignored)",
    )
    p.add_argument("--out", type=Path, default=Path("results/rsp"))
    return p


def _measure(tasks, random_steps: int, train, seeds, runs: Path) -> list[dict]:
    """Random-play rows for ``tasks`` (a missing extra is named and skipped),
    then trained rows for each (task, steps) of ``train`` and each of
    ``TRAIN_ALGOS``."""
    rows = []
    for task in tasks:
        try:
            rows.append(
                {"task": task, "phase": "random", **random_play(task, random_steps)}
            )
        except ImportError as err:  # A missing extra: named, not silently dropped.
            print(f"skip {task}: {err}", file=sys.stderr)
            continue
        print(rows[-1], flush=True)
    if not train:
        return rows
    import ray

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        for task, steps in train:
            for algo in TRAIN_ALGOS:
                rows.append(
                    {
                        "task": task,
                        "phase": algo,
                        **trained(task, algo, steps, seeds, runs),
                    }
                )
                print(rows[-1], flush=True)
    finally:
        ray.shutdown()
    return rows


def _merged(rows: list[dict], old: pd.DataFrame) -> pd.DataFrame:
    """The new rows, plus the old rows of tasks / phases this call did not
    measure, sorted."""
    new = pd.DataFrame(rows) if rows else old
    if rows and not old.empty:
        key = set(zip(new["task"], new["phase"], strict=True))
        keep = [
            (t, ph) not in key for t, ph in zip(old["task"], old["phase"], strict=True)
        ]
        new = pd.concat([old[keep], new], ignore_index=True)
    new = new.sort_values(["task", "phase"]).reset_index(drop=True)
    for col in ("steps", "episodes", "seeds"):
        if col in new:
            new[col] = new[col].astype("Int64")
    return new


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    from rsp_rllib.envs import get_task, list_tasks

    train = _task_steps(args.train_tasks)
    for task, _ in train:
        get_task(task)  # Unknown names fail before anything runs.
    tasks = args.tasks if args.tasks is not None else [t.name for t in list_tasks()]
    csv = args.out / "target_by_task.csv"
    old = pd.read_csv(csv) if csv.exists() else pd.DataFrame()
    rows = _measure(tasks, args.random_steps, train, args.seeds, args.runs)
    new = _merged(rows, old)
    shown = new.astype(object).where(new.notna(), "")
    args.out.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(csv, new.to_csv(index=False).encode())
    md = [
        "# RSP's preference target by task",
        "",
        "Written by `python -m rsp_rllib.experiments.target_by_task` (arguments in "
        "`results/README.md`). x = relative observation spread, T = "
        "smooth_step(tau - x) with the default tau / gamma, g = the learned gate; "
        "`random` = uniformly random valid actions, other phases = the last "
        "training iteration of MAPPO-RSP / QMIX-RSP (mean over seeds).",
        "",
        shown.to_markdown(index=False, floatfmt=".3f"),
        "",
    ]
    atomic_write_bytes(args.out / "target_by_task.md", "\n".join(md).encode())
    meta = {"args": {k: str(v) for k, v in vars(args).items()}}
    atomic_write_bytes(
        args.out / "target_by_task.args.json", json.dumps(meta, indent=2).encode()
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
