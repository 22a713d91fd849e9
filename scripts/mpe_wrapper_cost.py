"""What PettingZoo's checking wrappers cost on MPE simple_spread (one process).

Usage: python scripts/mpe_wrapper_cost.py [OUT.md] [--rounds R] [--steps N] [--note T]

Steps ``mpe2.simple_spread_v3.parallel_env`` (order-enforcing and action-bounds
wrappers around the raw env) and this project's ``mpe/simple_spread`` factory
(``aec_to_parallel`` of the raw env) with the same seed and uniform random actions,
``env.state()`` read every step as the project's wrapper does, in interleaved
rounds; writes env steps/s of each and their ratio per round (default OUT:
results/bench/mpe_wrapper_cost.md).
"""

from __future__ import annotations

import argparse
import datetime
import time

import numpy as np

from rsp_rllib.envs.mpe import SIMPLE_SPREAD_DEFAULTS, simple_spread
from rsp_rllib.experiments.files import atomic_write_bytes


def _rate(env, steps: int, seed: int) -> float:
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    t0 = time.perf_counter()
    for _ in range(steps):
        env.step({a: int(rng.integers(5)) for a in env.agents})
        env.state()
        if not env.agents:
            env.reset()
    return steps / (time.perf_counter() - t0)


def main() -> None:
    p = argparse.ArgumentParser(usage=__doc__)
    p.add_argument("out", nargs="?", default="results/bench/mpe_wrapper_cost.md")
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--steps", type=int, default=5000)
    p.add_argument("--note", default="", help="a line on the conditions (load)")
    args = p.parse_args()
    from mpe2 import simple_spread_v3

    rows = []
    for r in range(args.rounds):
        wrapped = simple_spread_v3.parallel_env(
            **SIMPLE_SPREAD_DEFAULTS, continuous_actions=False
        )
        a = _rate(wrapped, args.steps, r)
        b = _rate(simple_spread({}), args.steps, r)
        rows.append((r, a, b, b / a))
        print(f"round {r}: parallel_env {a:.0f}/s, ours {b:.0f}/s, {b / a:.2f}x")
    lines = [
        "# MPE simple_spread: cost of PettingZoo's checking wrappers (env steps/s)",
        "",
        f"{datetime.date.today().isoformat()}, `python scripts/mpe_wrapper_cost.py` "
        f"({args.steps} steps per measurement, random actions, `state()` every step).",
        "",
        *([args.note, ""] if args.note else []),
        "| round | mpe2 parallel_env | rsp_rllib mpe/simple_spread | ratio |",
        "|---|---|---|---|",
        *(f"| {r} | {a:.0f} | {b:.0f} | {q:.2f}x |" for r, a, b, q in rows),
        "",
    ]
    atomic_write_bytes(args.out, "\n".join(lines).encode())


if __name__ == "__main__":
    main()
