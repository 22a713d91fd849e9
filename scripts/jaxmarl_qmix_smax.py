"""JaxMARL's own QMIX on a SMAX map, beside this project's QMIX runs at equal env steps.

Usage:
    python scripts/jaxmarl_qmix_smax.py --jaxmarl CHECKOUT --out results/qmix/jaxmarl \\
        [--map smacv2_5_units] [--steps 1000000] [--seeds 0 1] [--hidden 64] \\
        [--test-envs 128] [--set KEY=VALUE ...] [--table-only] \\
        [--ours DATASET ...]

``CHECKOUT`` is a checkout of github.com/FLAIROx/JaxMARL (its
``baselines/QLearning/qmix_rnn.py`` and ``config/alg/ql_rnn_smax.yaml`` are run as
they are; the project does not depend on them). The baseline imports ``flashbax``,
``hydra`` and ``omegaconf`` (install them beside jaxmarl, outside the project's
requirements) and ``wandb``, which is replaced in-process by a recorder of what the
baseline logs, since its metrics reach the host only through ``wandb.log``.

Each run is JaxMARL's config (``TOTAL_TIMESTEPS`` = ``--steps``; epsilon decays over
its first 10%, as in the config) with ``--hidden`` as ``HIDDEN_SIZE`` (the config's
512 is sized for an accelerator) and ``--test-envs`` greedy test episodes every 5% of
training (``TEST_INTERVAL``), plus any ``--set`` overrides. One jitted call per run,
compiled first (the compile time is reported apart). Each run writes
``OUT/records/h<hidden>-s<seed>.json`` atomically and is skipped when it exists, so the
script resumes. ``OUT/jaxmarl_qmix.md`` puts the greedy win rate and return per test
next to this project's QMIX runs on the same map (``--ours``: sweep datasets such
as the reproduction's; each (sweep, seed) a row with its settings and how it
treated the time limit), read at the
same env steps, with this project's Q_tot of the taken actions at the end (the
scaled team return it estimates is at most 20 on SMAX: a value far above says the
Q-values diverged).
"""

from __future__ import annotations

import argparse
import copy
import datetime
import json
import sys
import time
import types
from pathlib import Path

from rsp_rllib.experiments.files import atomic_write_bytes

#: What the baseline logs that the table uses (JaxMARL's metric names).
WON = "test_returned_won_episode"
RETURN = "test_returned_episode_returns"


class _Recorder(types.ModuleType):
    """Stands in for ``wandb``: keeps every ``log`` call (and prints progress)."""

    def __init__(self) -> None:
        super().__init__("wandb")
        self.LOGGED: list[dict[str, float]] = []

    def init(self, *args, **kwargs) -> None:
        pass

    def finish(self, *args, **kwargs) -> None:
        pass

    def log(self, metrics, *args, **kwargs) -> None:
        import numpy as np

        row = {k: float(np.asarray(v)) for k, v in metrics.items()}
        self.LOGGED.append(row)
        if len(self.LOGGED) % 25 == 0:
            print(
                f"{time.strftime('%H:%M:%S')} env steps {row['env_step']:.0f}: "
                f"greedy win rate {row.get(WON, float('nan')):.3f}, "
                f"return {row.get(RETURN, float('nan')):.3f}",
                flush=True,
            )


#: Installed before the baseline is imported (it binds ``wandb`` at import).
RECORDER = _Recorder()


def _config(checkout: Path, args: argparse.Namespace, seed: int) -> dict:
    from omegaconf import OmegaConf

    root = checkout / "baselines" / "QLearning" / "config"
    config = {
        **OmegaConf.to_container(OmegaConf.load(root / "config.yaml")),
        **OmegaConf.to_container(OmegaConf.load(root / "alg" / "ql_rnn_smax.yaml")),
    }
    config.update(
        MAP_NAME=args.map,
        TOTAL_TIMESTEPS=int(args.steps),
        HIDDEN_SIZE=int(args.hidden),
        TEST_NUM_ENVS=int(args.test_envs),
        SEED=int(seed),
        WANDB_MODE="record",  # anything but "disabled": metrics go to wandb.log
    )
    return apply_sets(config, args.set)


def apply_sets(config: dict, items: list[str]) -> dict:
    """``config`` with each ``KEY=VALUE`` of ``--set`` (JSON, cast to its type)."""
    for item in items:
        key, _, value = item.partition("=")
        if key not in config:
            raise SystemExit(
                f"--set {item!r}: {key!r} is not a key of JaxMARL's config"
            )
        config[key] = type(config[key])(json.loads(value))
    return config


def run_one(checkout: Path, args: argparse.Namespace, seed: int, path: Path) -> None:
    """One JaxMARL QMIX run; its logged metrics and timing to ``path``."""
    import jax

    sys.modules["wandb"] = RECORDER
    RECORDER.LOGGED.clear()
    if str(checkout / "baselines" / "QLearning") not in sys.path:
        sys.path.insert(0, str(checkout / "baselines" / "QLearning"))
    try:
        import qmix_rnn
    except ImportError as err:
        raise SystemExit(
            f"cannot import JaxMARL's qmix_rnn from {checkout} ({err}); it needs "
            "jaxmarl, flashbax, hydra-core and omegaconf installed"
        ) from err
    config = _config(checkout, args, seed)
    env, _ = qmix_rnn.env_from_config(copy.deepcopy(config))
    train = jax.jit(qmix_rnn.make_train(config, env))
    key = jax.random.PRNGKey(config["SEED"])
    t0 = time.perf_counter()
    compiled = train.lower(key).compile()
    compile_s = time.perf_counter() - t0
    print(f"seed {seed}: compiled in {compile_s:.0f} s", flush=True)
    t0 = time.perf_counter()
    jax.block_until_ready(compiled(key))
    run_s = time.perf_counter() - t0
    rows = list(RECORDER.LOGGED)
    record = {
        "seed": seed,
        "config": config,
        "compile_s": compile_s,
        "run_s": run_s,
        "env_steps": rows[-1]["env_step"],
        "env_steps_per_s": rows[-1]["env_step"] / run_s,
        "jax": jax.__version__,
        "date": datetime.date.today().isoformat(),
        "metrics": rows,
    }
    atomic_write_bytes(path, json.dumps(record).encode())


def _tests(record: dict) -> list[tuple[float, float, float]]:
    """(env steps, greedy win rate, greedy return) of each test JaxMARL ran: before
    training and at every update whose count is a multiple of NUM_UPDATES x
    TEST_INTERVAL (its rule; between tests it logs the last test's values again)."""
    config, rows = record["config"], record["metrics"]
    # At least 1: a run of fewer than 1 / TEST_INTERVAL updates tests at each one.
    every = max(1, int(config["NUM_UPDATES"] * config["TEST_INTERVAL"]))
    out = [(0.0, rows[0][WON], rows[0][RETURN])]
    out += [
        (row["env_step"], row[WON], row[RETURN])
        for row in rows
        if int(row["update_steps"]) % every == 0
    ]
    return out


#: A mark further than this past a run's last env step is left blank ("-"): a run
#: stopped early has no value there (the slack covers a budget's rounding).
PAST_END = 1.05


def _at(points: list[tuple[float, float, float]], steps: float, end: float) -> str:
    """The win rate of the last test at or before ``steps`` env steps of a run that
    ran ``end`` env steps ("-" past its end or before its first test)."""
    before = [w for s, w, _ in points if s <= steps]
    if steps > end * PAST_END or not before:
        return "-"
    return f"{before[-1]:.2f}"


#: The run records' folder under ``--out`` (committed with the results: the
#: project's ignore rules keep ``runs/`` folders, train's checkpoints, out of git).
RECORDS = "records"

#: The commit that made ``time_limit_terminal=True`` QMIX's default on SMAX
#: (``QMIX_TIME_LIMIT_TERMINAL_FAMILIES``): runs at the default from code before
#: it (or with no code version recorded) bootstrapped at the time limit.
TIME_LIMIT_DEFAULT_COMMIT = "a7608d9"


def _time_limit(overrides: dict, code_version) -> str:
    """ "terminal" or "bootstrap": how a run treated SMAX's time limit, from its
    ``--set`` or else from the code it ran (its ``code_version`` commit against
    ``TIME_LIMIT_DEFAULT_COMMIT`` in this checkout's history)."""
    import subprocess

    if "time_limit_terminal" in overrides:
        return "terminal" if overrides["time_limit_terminal"] else "bootstrap"
    if not isinstance(code_version, str) or "+g" not in code_version:
        return "bootstrap"
    commit = code_version.split("+g", 1)[1].split(".", 1)[0]
    done = subprocess.run(
        ["git", "merge-base", "--is-ancestor", TIME_LIMIT_DEFAULT_COMMIT, commit],
        cwd=Path(__file__).resolve().parent,
        capture_output=True,
        text=True,
    )
    if done.returncode not in (0, 1):
        raise SystemExit(
            f"cannot place code version {code_version!r} in this checkout's history "
            f"(git: {done.stderr.strip()})"
        )
    return "terminal" if done.returncode == 0 else "bootstrap"


def _ours(dataset: Path, task: str):
    from rsp_rllib.experiments.sweeps.dataset import read_results

    df = read_results(str(dataset))
    df = df[(df["algo"] == "qmix") & (df["task"] == task)]
    evals = df.dropna(subset=["eval_win_rate"])
    # The last iteration's Q_tot beside the evaluations (evaluated rows may lack it).
    last_q = df.sort_values("env_steps").groupby(["sweep", "seed"])["q_taken_mean"]
    return evals.drop(columns="q_taken_mean").merge(
        last_q.last().rename("q_taken_mean"), on=["sweep", "seed"]
    )


def table(out: Path, args: argparse.Namespace) -> str:
    records = [
        json.loads(p.read_text()) for p in sorted((out / RECORDS).glob("*.json"))
    ]
    if not records:
        raise SystemExit(f"no runs in {out / RECORDS}")
    marks = [args.steps * f for f in (0.2, 0.4, 0.6, 0.8, 1.0)]
    lines = [
        "# JaxMARL's QMIX on SMAX beside this project's",
        "",
        "Written by `python scripts/jaxmarl_qmix_smax.py --jaxmarl CHECKOUT "
        f"--out {out} --map {args.map} --steps {args.steps} --hidden {args.hidden}` "
        "(JaxMARL `baselines/QLearning/qmix_rnn.py` with `ql_rnn_smax.yaml`: lr "
        "5e-5, 8 gradient "
        "steps of 32 trajectories per 2,048 env steps, reward x10, epsilon 1 -> 0.05 "
        "over the first 10% of the steps; here `HIDDEN_SIZE` as given).",
        "",
        "| run | time limit | seed | hidden | env steps | env steps/s | "
        + " | ".join(f"win {m / 1e3:.0f}k" for m in marks)
        + " | best win | last return | last Q_tot |",
        "|---|---|---:|---:|---:|---:|" + "---:|" * len(marks) + "---:|---:|---:|",
    ]
    for r in records:
        tests = _tests(r)
        lines.append(
            f"| JaxMARL QMIX | terminal | {r['seed']} | {r['config']['HIDDEN_SIZE']} | "
            f"{r['env_steps']:.0f} | {r['env_steps_per_s']:.0f} | "
            + " | ".join(_at(tests, m, r["env_steps"]) for m in marks)
            + f" | {max(w for _, w, _ in tests):.2f} | {tests[-1][2]:.2f} | - |"
        )
    if args.ours:
        from rsp_rllib.algorithms.qmix import QMIXConfig

        default_hidden = QMIXConfig().rnn_hidden_dim
    for dataset in args.ours or []:
        ours = _ours(Path(dataset), f"smax/{args.map}")
        for (sweep, seed), g in ours.groupby(["sweep", "seed"]):
            g = g.sort_values("env_steps")
            tests = list(
                zip(
                    g["env_steps"],
                    g["eval_win_rate"],
                    g["eval_episode_return_mean"],
                    strict=True,
                )
            )
            end = g["env_steps"].iloc[-1]
            steps_per_s = end / g["time_total_s"].iloc[-1]
            settings = g["settings"].iloc[0]
            recorded = isinstance(settings, str)
            overrides = json.loads(settings).get("overrides", {}) if recorded else {}
            hidden = overrides.get("rnn_hidden_dim", default_hidden)
            q_last = g["q_taken_mean"].iloc[-1]
            lines.append(
                f"| this project's QMIX (`{sweep}`, settings "
                f"`{settings if recorded else '(not recorded)'}`) | "
                f"{_time_limit(overrides, g['code_version'].iloc[0])} | {seed} | "
                f"{hidden} | {end:.0f} | {steps_per_s:.0f} | "
                + " | ".join(_at(tests, m, end) for m in marks)
                + f" | {g['eval_win_rate'].max():.2f} | {tests[-1][2]:.2f} | "
                f"{q_last:.1f} |"
            )
    lines += [
        "",
        "`win Nk`: the greedy win rate of the last test at or before N thousand env "
        'steps ("-": the run stopped before). JaxMARL tests every 5% of training '
        "on `--test-envs` parallel envs for "
        "128 steps (win rate and return over the episodes that end in them); this "
        "project tests 32 greedy episodes every 50k env steps. Returns are SMAX's "
        "unscaled team return (at most 2). Env steps/s: JaxMARL's one jitted call "
        "(compile apart), this project's training time with its evaluations; each "
        "as it ran here, beside other work (not a speed comparison). `time limit`: "
        "\"terminal\" ends the TD targets at an episode's time limit (JaxMARL's rule, "
        "and this project's default for QMIX on SMAX from commit "
        f"{TIME_LIMIT_DEFAULT_COMMIT}), "
        '"bootstrap" bootstraps there (its setting or the code it ran).',
    ]
    text = "\n".join(lines) + "\n"
    atomic_write_bytes(out / "jaxmarl_qmix.md", text.encode())
    return text


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--jaxmarl", type=Path, help="a checkout of FLAIROx/JaxMARL")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--map", default="smacv2_5_units")
    p.add_argument("--steps", type=int, default=1_000_000)
    p.add_argument("--seeds", type=int, nargs="+", default=[0])
    p.add_argument("--hidden", type=int, default=64)
    p.add_argument("--test-envs", type=int, default=128)
    p.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE")
    p.add_argument(
        "--ours", nargs="*", help="this project's sweep datasets to put beside"
    )
    p.add_argument("--table-only", action="store_true")
    args = p.parse_args(argv)
    (args.out / RECORDS).mkdir(parents=True, exist_ok=True)
    if not args.table_only:
        if (
            args.jaxmarl is None
            or not (args.jaxmarl / "baselines" / "QLearning").is_dir()
        ):
            p.error(
                f"--jaxmarl {args.jaxmarl}: expected a JaxMARL checkout "
                "(with baselines/QLearning)"
            )
        for seed in args.seeds:
            path = args.out / RECORDS / f"h{args.hidden}-s{seed}.json"
            if path.exists():
                print(f"seed {seed}: {path} exists, kept", flush=True)
                continue
            run_one(args.jaxmarl, args, seed, path)
    print(table(args.out, args))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
