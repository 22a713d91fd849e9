"""Runs EPyMARL's ``src/main.py`` and records what the side-by-side bench reads.

Run with EPyMARL's own interpreter (this file imports nothing of rsp_rllib)::

    EPYMARL_PYTHON scripts/epymarl_launch.py --epymarl CHECKOUT --stats OUT.json \\
        -- --config=qmix --env-config=gymma with env_args.key=... t_max=...

It changes nothing in the checkout or its environment; in memory only it
1. maps ``pettingzoo.mpe.simple_spread_v3`` to ``mpe2.simple_spread_v3`` (PettingZoo
   >= 1.25 moved MPE to ``mpe2``; EPyMARL imports it under the old name) and
   registers EPyMARL's ``pz-mpe-simple-spread-v3`` key for it, which EPyMARL would
   find by globbing pettingzoo's folder;
2. gives EPyMARL's unconditional ``import smaclite`` an empty module (only its
   smaclite envs need the package);
3. turns sacred's stdout capture off (as when EPyMARL is run interactively);
4. times every ``runner.run`` call, training and test separately, and records every
   ``Logger.log_stat`` value (``test_return_mean``, ...).

OUT.json: ``train_s`` (wall seconds from the first training episode to the end,
without the test episodes), ``test_s``, ``t_env`` (env steps of the training
episodes), ``test_episodes`` (per test round) and ``stats`` (key -> ``[[t, value],
...]``).
"""

from __future__ import annotations

import argparse
import atexit
import json
import os
import runpy
import sys
import time
import types


def _shims() -> None:
    import gymnasium as gym
    import mpe2.simple_spread_v3 as spread

    sys.modules.setdefault("pettingzoo.mpe.simple_spread_v3", spread)
    sys.modules.setdefault("smaclite", types.ModuleType("smaclite"))
    gym.register(
        "pz-mpe-simple-spread-v3",
        entry_point="envs.pz_wrapper:PettingZooWrapper",
        kwargs={"lib_name": "mpe", "env_name": "simple_spread_v3"},
    )


def _instrument(record: dict) -> None:
    import sacred
    from runners import REGISTRY
    from utils.logging import Logger

    run_commandline = sacred.Experiment.run_commandline

    def run_without_capture(self, *args, **kwargs):
        sacred.SETTINGS["CAPTURE_MODE"] = "no"
        return run_commandline(self, *args, **kwargs)

    sacred.Experiment.run_commandline = run_without_capture

    for cls in set(REGISTRY.values()):
        run = cls.run

        def timed(self, test_mode=False, _run=run, **kwargs):
            t0 = time.perf_counter()
            if record["start"] is None and not test_mode:
                record["start"] = t0
            try:
                return _run(self, test_mode=test_mode, **kwargs)
            finally:
                spent = time.perf_counter() - t0
                record["end"] = time.perf_counter()
                if test_mode:
                    record["test_s"] += spent
                    record["test_calls"] += 1
                    record["test_episodes_per_call"] = self.batch_size
                else:
                    record["t_env"] = int(self.t_env)

        cls.run = timed

    log_stat = Logger.log_stat

    def recorded(self, key, value, t, to_sacred=True):
        record["stats"].setdefault(key, []).append([int(t), float(value)])
        return log_stat(self, key, value, t, to_sacred=to_sacred)

    Logger.log_stat = recorded


def _write(record: dict, path: str) -> None:
    start, end = record.pop("start"), record.pop("end")
    record["train_s"] = None if start is None else end - start - record["test_s"]
    tmp = f"{path}.tmp"
    with open(tmp, "w") as f:
        json.dump(record, f)
    os.replace(tmp, path)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--epymarl", required=True, help="EPyMARL checkout")
    parser.add_argument("--stats", required=True, help="JSON file to write")
    parser.add_argument("args", nargs=argparse.REMAINDER, help="-- then main.py's")
    ns = parser.parse_args()
    args = ns.args[1:] if ns.args[:1] == ["--"] else ns.args
    src = os.path.join(os.path.abspath(ns.epymarl), "src")
    main_py = os.path.join(src, "main.py")
    if not os.path.isfile(main_py):
        parser.error(f"--epymarl {ns.epymarl!r}: no src/main.py there")
    sys.path.insert(0, src)
    record = {"start": None, "end": None, "test_s": 0.0, "test_calls": 0,
              "test_episodes_per_call": None, "t_env": 0, "stats": {}}  # fmt: skip
    _shims()
    _instrument(record)
    atexit.register(_write, record, os.path.abspath(ns.stats))
    sys.argv = [main_py, *args]
    runpy.run_path(main_py, run_name="__main__")


if __name__ == "__main__":
    main()
