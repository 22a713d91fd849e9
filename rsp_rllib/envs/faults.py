"""A deliberately faulty PettingZoo env: raises or hangs at random (fault injection).

:class:`FaultyParallelEnv` wraps any ``ParallelEnv`` (a registered task by default)
and, at each ``step``, raises :class:`InjectedEnvFault` with probability
``raise_prob`` or sleeps ``hang_s`` seconds with probability ``hang_prob`` before
stepping normally. Every agent's info carries ``FAULT_TAG_KEY`` =
``"<instance>:<episode>"``, and every injected fault is appended as one JSON line
to ``<log_dir>/faults-<pid>.jsonl`` (when ``log_dir`` is given), so a test can
check which episodes broke and that none of their samples reached the learner.

Use it through the task registry's import-path form::

    config.task(
        "rsp_rllib.envs.faults:make_faulty_env",
        {"task": "builtin/same_action", "raise_prob": 0.01, "log_dir": "faults"},
    )

Each instance draws its faults from its own stream, seeded by ``(seed, process id,
instance number)``: a re-created env does not replay the faults of the one it
replaces. ``max_faults`` caps the faults over all instances sharing ``log_dir``
(counted from its files), so a run with faults is sure to finish.
"""

from __future__ import annotations

import itertools
import json
import os
import time
from pathlib import Path
from typing import Any

import numpy as np
from pettingzoo import ParallelEnv

from rsp_rllib.constants import FAULT_TAG_KEY
from rsp_rllib.envs.registry import make_parallel_env

__all__ = ["FaultyParallelEnv", "InjectedEnvFault", "make_faulty_env", "read_faults"]

#: Accepted keys of :func:`make_faulty_env`'s config.
CONFIG_KEYS = (
    "task",
    "task_config",
    "raise_prob",
    "hang_prob",
    "hang_s",
    "seed",
    "log_dir",
    "max_faults",
)

_INSTANCES = itertools.count()


class InjectedEnvFault(RuntimeError):
    """The error :class:`FaultyParallelEnv` raises on purpose."""


def read_faults(log_dir: str | os.PathLike) -> list[dict[str, Any]]:
    """All faults recorded under ``log_dir`` (every process), in no set order.

    Returns:
        One dict per fault: ``{"kind": "raise" | "hang", "tag", "step", "pid"}``.
    """
    out: list[dict[str, Any]] = []
    for path in sorted(Path(log_dir).glob("faults-*.jsonl")):
        for line in path.read_text().splitlines():
            if line.strip():
                out.append(json.loads(line))
    return out


def _probability(name: str, value: Any) -> float:
    if not (
        isinstance(value, (int, float))
        and not isinstance(value, bool)
        and 0.0 <= value <= 1.0
    ):
        raise ValueError(f"{name} must be a probability in [0, 1], got {value!r}")
    return float(value)


class FaultyParallelEnv(ParallelEnv):
    """Wraps ``env``; injects exceptions and hangs in ``step`` at random.

    Args:
        env: The PettingZoo ``ParallelEnv`` to wrap.
        raise_prob: Per-step probability of raising ``InjectedEnvFault``.
        hang_prob: Per-step probability of sleeping ``hang_s`` seconds (then the
            step proceeds normally).
        hang_s: Length of a hang in seconds.
        seed: Seed of the fault stream (combined with the process id and the
            instance number).
        log_dir: Folder for the fault records (``faults-<pid>.jsonl``), or None.
        max_faults: Stop injecting once this many faults are recorded under
            ``log_dir`` (needs ``log_dir``); None: no cap.

    Raises:
        ValueError: On a probability outside [0, 1], a negative ``hang_s`` or
            ``max_faults``, or ``max_faults`` without ``log_dir``.
    """

    def __init__(
        self,
        env: ParallelEnv,
        *,
        raise_prob: float = 0.0,
        hang_prob: float = 0.0,
        hang_s: float = 0.0,
        seed: int | None = None,
        log_dir: str | os.PathLike | None = None,
        max_faults: int | None = None,
    ) -> None:
        self.env = env
        self.raise_prob = _probability("raise_prob", raise_prob)
        self.hang_prob = _probability("hang_prob", hang_prob)
        if not (isinstance(hang_s, (int, float)) and hang_s >= 0):
            raise ValueError(f"hang_s must be a number >= 0, got {hang_s!r}")
        self.hang_s = float(hang_s)
        if max_faults is not None:
            if not (isinstance(max_faults, int) and max_faults >= 0):
                raise ValueError(f"max_faults must be an int >= 0, got {max_faults!r}")
            if log_dir is None:
                raise ValueError("max_faults needs log_dir (faults are counted there)")
        self.max_faults = max_faults
        self.log_dir = None if log_dir is None else Path(log_dir)
        if self.log_dir is not None:
            self.log_dir.mkdir(parents=True, exist_ok=True)
        self.instance_pid = os.getpid()
        self.instance = f"{self.instance_pid}-{next(_INSTANCES)}"
        entropy = [os.getpid(), int(self.instance.split("-")[1])]
        if seed is not None:
            entropy.insert(0, int(seed))
        self._rng = np.random.default_rng(entropy)
        self.episode = -1
        self.step_in_episode = 0
        self.metadata = getattr(env, "metadata", {})
        self.possible_agents = list(env.possible_agents)

    # -- the wrapped env's API -----------------------------------------------------
    @property
    def agents(self) -> list[str]:
        return self.env.agents

    @property
    def state_space(self) -> Any:
        return getattr(self.env, "state_space", None)

    def observation_space(self, agent: str) -> Any:
        return self.env.observation_space(agent)

    def action_space(self, agent: str) -> Any:
        return self.env.action_space(agent)

    def state(self) -> np.ndarray:
        return self.env.state()

    def close(self) -> None:
        self.env.close()

    @property
    def tag(self) -> str:
        """``"<instance>:<episode>"`` of the current episode."""
        return f"{self.instance}:{self.episode}"

    def _tagged(self, infos: dict[str, Any], agents: Any) -> dict[str, Any]:
        out = {a: dict(infos.get(a) or {}) for a in agents}
        for d in out.values():
            d[FAULT_TAG_KEY] = self.tag
        return out

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Any], dict[str, Any]]:
        obs, infos = self.env.reset(seed=seed, options=options)
        self.episode += 1
        self.step_in_episode = 0
        return obs, self._tagged(infos, obs)

    def step(self, actions: dict[str, Any]) -> tuple[Any, Any, Any, Any, Any]:
        """Steps the env, unless a fault is drawn.

        Raises:
            InjectedEnvFault: With probability ``raise_prob`` (recorded first).
        """
        u = self._rng.random()
        if u < self.raise_prob and self._may_inject():
            self._record("raise")
            raise InjectedEnvFault(
                f"injected env fault in episode {self.tag} at step "
                f"{self.step_in_episode}"
            )
        if u >= 1.0 - self.hang_prob and self._may_inject():
            self._record("hang")
            time.sleep(self.hang_s)
        obs, rew, term, trunc, infos = self.env.step(actions)
        self.step_in_episode += 1
        return obs, rew, term, trunc, self._tagged(infos, obs)

    # -- fault records --------------------------------------------------------------
    def _may_inject(self) -> bool:
        if self.max_faults is None:
            return True
        return len(read_faults(self.log_dir)) < self.max_faults

    def _record(self, kind: str) -> None:
        if self.log_dir is None:
            return
        line = json.dumps(
            {
                "kind": kind,
                "tag": self.tag,
                "step": self.step_in_episode,
                "pid": os.getpid(),
            }
        )
        # One short O_APPEND write per fault: whole lines, even with several
        # writers.
        fd = os.open(
            self.log_dir / f"faults-{os.getpid()}.jsonl",
            os.O_WRONLY | os.O_CREAT | os.O_APPEND,
            0o644,
        )
        try:
            os.write(fd, (line + "\n").encode())
            os.fsync(fd)
        finally:
            os.close(fd)


def make_faulty_env(env_config: dict[str, Any]) -> FaultyParallelEnv:
    """Factory (import path ``rsp_rllib.envs.faults:make_faulty_env``).

    Args:
        env_config: ``{"task": registered task or import path (default
            "builtin/same_action"), "task_config": its env_config, and
            FaultyParallelEnv's keyword arguments}``.

    Raises:
        ValueError: On an unknown key or a bad value (named).
    """
    config = dict(env_config)
    unknown = sorted(set(config) - set(CONFIG_KEYS))
    if unknown:
        raise ValueError(
            f"unknown faulty-env config key(s) {unknown}; accepted: {list(CONFIG_KEYS)}"
        )
    inner = make_parallel_env(
        config.pop("task", "builtin/same_action"), config.pop("task_config", None)
    )
    return FaultyParallelEnv(inner, **config)
