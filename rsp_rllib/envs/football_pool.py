"""GRF envs stepped in parallel worker processes, as one array-stepped vector env.

gfootball's engine is single-threaded C++ (a few hundred steps/s per core), so
:class:`FootballPoolEnv` spreads its ``N`` envs over ``W`` worker processes (env
``i`` lives in worker ``i % W``), sends each worker its envs' actions, lets them
step at the same time and gathers the arrays (one pickled message per worker and
step: at GRF's speed the copies cost far less than a step). Every worker holds a
:class:`~rsp_rllib.envs.sequential.SequentialArrayEnv` of its envs, so observations,
state, rewards, flags, infos and seeding are those of
:class:`~rsp_rllib.envs.RSPMultiAgentEnv` over the grf task (env ``i`` seeded with
``seed + i``, tested against the in-process env).

Workers are started with ``spawn`` (the parent may run JAX or torch threads, which
``fork`` would copy mid-state) and end when the env is closed or the parent goes
away. A worker that dies (killed, crashed engine) or does not answer within
``timeout_s`` makes the call raise :class:`FootballWorkerError` naming it, never
hang; the env runners then re-create the env and drop the episodes in progress
when ``restart_failed_sub_environments`` is on (RLlib's option), or stop with the
error.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import traceback
from multiprocessing.connection import Connection
from typing import Any

import numpy as np

from rsp_rllib.envs.sequential import SequentialArrayEnv
from rsp_rllib.envs.vector import ArrayObs, ArrayStep, ArrayVectorEnv, check_num_envs

__all__ = ["FootballPoolEnv", "FootballWorkerError", "check_workers"]

#: Seconds a worker may take to answer one call before it counts as hung.
DEFAULT_TIMEOUT_S = 120.0


class FootballWorkerError(RuntimeError):
    """A GRF worker process died, failed or did not answer."""


def check_workers(workers: Any, num_envs: int) -> int:
    """Validates a worker count: an int in ``[1, min(num_envs, CPUs)]``.

    Raises:
        ValueError: Naming the value and the bounds.
    """
    cpus = os.cpu_count() or 1
    if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)):
        raise ValueError(f"GRF workers must be an int >= 1, got {workers!r}")
    if workers < 1:
        raise ValueError(f"GRF workers must be an int >= 1, got {workers!r}")
    if workers > cpus:
        raise ValueError(
            f"GRF workers={workers} is more than this machine's {cpus} CPUs: each "
            "worker steps its engines on one core; use at most "
            f"{cpus} (or more env runners on a cluster)"
        )
    if workers > num_envs:
        raise ValueError(
            f"GRF workers={workers} is more than num_envs={num_envs}: every worker "
            "needs at least one env"
        )
    return int(workers)


def _worker_main(conn: Connection, wrapper_config: dict, num_envs: int) -> None:
    """A worker's loop: build the envs, then answer ``(command, args)`` messages."""
    try:
        env = SequentialArrayEnv(wrapper_config, num_envs)
        conn.send(("ready", None))
    except BaseException:  # noqa: BLE001 - reported to the parent
        conn.send(("error", traceback.format_exc()))
        return
    try:
        while True:
            try:
                cmd, args = conn.recv()
            except EOFError:
                return
            try:
                if cmd == "reset":
                    out = (env.reset_arrays(args), env.reset_infos())
                elif cmd == "step":
                    out = env.step_arrays(*args)
                elif cmd == "close":
                    return
                else:
                    raise ValueError(f"unknown command {cmd!r}")
            except BaseException:  # noqa: BLE001 - reported to the parent
                conn.send(("error", traceback.format_exc()))
                continue
            conn.send(("ok", out))
    finally:
        env.close()


class FootballPoolEnv(ArrayVectorEnv):
    """``N`` envs of a grf task in ``W`` worker processes (module docstring).

    Args:
        wrapper_config: :class:`~rsp_rllib.envs.RSPMultiAgentEnv`'s config of a
            ``grf/*`` task.
        num_envs: ``N >= 1``.
        workers: ``W`` in ``[1, min(N, CPUs)]``.
        timeout_s: Seconds a worker may take per call.

    Raises:
        ValueError: On a bad ``num_envs`` / ``workers``.
        FootballWorkerError: If a worker cannot build its envs (its traceback,
            e.g. gfootball missing, is in the message).
    """

    reports_won = False

    def __init__(
        self,
        wrapper_config: dict[str, Any],
        num_envs: int,
        workers: int,
        timeout_s: float = DEFAULT_TIMEOUT_S,
    ) -> None:
        super().__init__()
        check_num_envs(num_envs)
        self.num_envs = int(num_envs)
        self.workers = check_workers(workers, self.num_envs)
        self.timeout_s = float(timeout_s)
        self._wrapper_config = dict(wrapper_config)
        #: Env indices of each worker (env i in worker i % W).
        self._owned = [
            np.arange(w, self.num_envs, self.workers) for w in range(self.workers)
        ]
        self._procs: list[Any] = []
        self._conns: list[Connection] = []
        # The spaces come from one env built here (as RLlib builds one to read them).
        probe = SequentialArrayEnv(self._wrapper_config, 1)
        try:
            self.task_name = probe.task_name
            self.agent_ids = list(probe.agent_ids)
            self.obs_dim, self.n_actions = probe.obs_dim, probe.n_actions
            self.state_dim = probe.state_dim
        finally:
            probe.close()
        self._build_spaces()
        ctx = mp.get_context("spawn")
        try:
            for w in range(self.workers):
                parent, child = ctx.Pipe()
                proc = ctx.Process(
                    target=_worker_main,
                    args=(child, self._wrapper_config, len(self._owned[w])),
                    name=f"rsp-grf-worker-{w}",
                    daemon=True,
                )
                proc.start()
                child.close()
                self._procs.append(proc)
                self._conns.append(parent)
            for w in range(self.workers):
                self._receive(w, "start")
        except BaseException:
            self.close()
            raise
        self._reset_infos: list[dict] | None = None

    @property
    def worker_pids(self) -> list[int]:
        """Process ids of the workers (worker ``w`` at index ``w``)."""
        return [p.pid for p in self._procs]

    # -- messaging ------------------------------------------------------------------
    def _send(self, w: int, message: tuple) -> None:
        try:
            self._conns[w].send(message)
        except (BrokenPipeError, EOFError, OSError) as err:
            raise self._dead(w, f"could not be sent {message[0]!r} ({err!r})") from err

    def _dead(self, w: int, what: str) -> FootballWorkerError:
        proc = self._procs[w]
        code = proc.exitcode
        state = "alive" if proc.is_alive() else f"exited with code {code}"
        return FootballWorkerError(
            f"GRF worker {w} (pid {proc.pid}, envs {self._owned[w].tolist()} of "
            f"{self.task_name!r}) {what}; it is {state}. Its episodes in progress "
            "are lost; with restart_failed_sub_environments=True the env runner "
            "re-creates the workers and goes on."
        )

    def _receive(self, w: int, what: str) -> Any:
        conn, proc = self._conns[w], self._procs[w]
        waited, tick = 0.0, 0.5
        while not conn.poll(tick):
            waited += tick
            if not proc.is_alive():
                raise self._dead(w, f"died during {what!r}")
            if waited >= self.timeout_s:
                raise self._dead(
                    w, f"did not answer {what!r} within {self.timeout_s} s"
                )
        try:
            status, payload = conn.recv()
        except (EOFError, OSError) as err:
            raise self._dead(w, f"closed its pipe during {what!r}") from err
        if status == "error":
            raise FootballWorkerError(
                f"GRF worker {w} (pid {proc.pid}) failed during {what!r}:\n{payload}"
            )
        return payload

    # -- the array API -------------------------------------------------------------
    def reset_arrays(self, seed: int | None = None) -> ArrayObs:
        for w, owned in enumerate(self._owned):
            # Env i is seeded with seed + i wherever it lives.
            seeds = None if seed is None else [int(seed) + int(i) for i in owned]
            self._send(w, ("reset", seeds))
        parts = [self._receive(w, "reset") for w in range(self.workers)]
        n = len(self.agent_ids)
        out = ArrayObs(
            np.zeros((self.num_envs, n, self.obs_dim), np.float32),
            np.ones((self.num_envs, n, self.n_actions), np.float32),
            None
            if self.state_dim is None
            else np.zeros((self.num_envs, self.state_dim), np.float32),
            np.ones((self.num_envs, n), bool),
        )
        infos: list[dict] = [{}] * self.num_envs
        for owned, (o, inf) in zip(self._owned, parts, strict=True):
            out.put(owned, o)
            for k, i in enumerate(owned):
                infos[int(i)] = inf[k]
        self._reset_infos = infos
        return out

    def reset_infos(self) -> list[dict[Any, dict]] | None:
        return self._reset_infos

    def step_arrays(
        self, actions: np.ndarray, active: np.ndarray | None = None
    ) -> ArrayStep:
        acts = np.asarray(actions)
        for w, owned in enumerate(self._owned):
            self._send(
                w,
                ("step", (acts[owned], None if active is None else active[owned])),
            )
        parts = [self._receive(w, "step") for w in range(self.workers)]
        return self._gather(parts)

    def _gather(self, parts: list[ArrayStep]) -> ArrayStep:
        N, n = self.num_envs, len(self.agent_ids)
        obs = ArrayObs(
            np.zeros((N, n, self.obs_dim), np.float32),
            np.ones((N, n, self.n_actions), np.float32),
            None
            if self.state_dim is None
            else np.zeros((N, self.state_dim), np.float32),
            np.ones((N, n), bool),
        )
        reward = np.zeros((N, n), np.float64)
        term = np.zeros(N, bool)
        trunc = np.zeros(N, bool)
        infos: list[dict] = [{}] * N
        resets: dict[int, tuple[ArrayObs, int, dict]] = {}
        for owned, part in zip(self._owned, parts, strict=True):
            obs.put(owned, part.obs)
            reward[owned] = part.reward
            term[owned] = part.terminated
            trunc[owned] = part.truncated
            done_local = np.flatnonzero(part.done)
            for k, i in enumerate(owned):
                infos[int(i)] = part.infos[k]
            for row, k in enumerate(done_local):
                resets[int(owned[k])] = (part.reset, row, part.reset_infos[row])
        done = term | trunc
        reset = None
        reset_infos = None
        if done.any():
            idx = np.flatnonzero(done)
            reset = obs.take(idx)
            reset_infos = []
            for row, i in enumerate(idx):
                part_reset, r, info = resets[int(i)]
                reset.put(np.array([row]), part_reset.take(np.array([r])))
                reset_infos.append(info)
        return ArrayStep(obs, reward, term, trunc, None, reset, infos, reset_infos)

    def close_extras(self, **kwargs: Any) -> None:
        for conn in self._conns:
            try:
                conn.send(("close", None))
            except (BrokenPipeError, EOFError, OSError):
                pass
            conn.close()
        for proc in self._procs:
            proc.join(timeout=5)
            if proc.is_alive():
                proc.kill()
                proc.join(timeout=5)
        self._conns, self._procs = [], []
