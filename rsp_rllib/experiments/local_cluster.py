"""A multi-node Ray cluster on this machine, on loopback, of our own processes.

What ``make cluster-smoke`` (:mod:`rsp_rllib.experiments.cluster_smoke`) and the
cluster tests start: a head (``ray start --head --block``) and worker nodes
(``ray start --address ... --block``), each one process of ours with its own temp dir,
CPU count and custom resource, token authentication on and the dashboard on loopback
only. It is stopped by SIGTERM to those processes and then SIGKILL, by pid, of whatever
still carries one of its temp dirs: never ``ray stop``, which stops every Ray on the
machine (other people's clusters included).
"""

from __future__ import annotations

import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import psutil

#: The ports one node needs of its own on a shared machine (Ray's defaults for the
#: dashboard agent, metrics and runtime-env agent would collide between nodes).
NODE_PORT_FLAGS = (
    "--node-manager-port",
    "--object-manager-port",
    "--dashboard-agent-listen-port",
    "--dashboard-agent-grpc-port",
    "--metrics-export-port",
    "--runtime-env-agent-port",
)


def private_ray_tmpdir() -> str:
    """A new, short temp dir (Ray's unix socket paths must stay short)."""
    return tempfile.mkdtemp(prefix="rsp")


def free_ports(n: int) -> list[int]:
    """``n`` distinct TCP ports free on loopback right now."""
    socks, ports = [], []
    try:
        for _ in range(n):
            s = socket.socket()
            s.bind(("127.0.0.1", 0))
            socks.append(s)
            ports.append(s.getsockname()[1])
    finally:
        for s in socks:
            s.close()
    return ports


def ray_processes(tmpdir: str) -> list[psutil.Process]:
    """Processes started with ``tmpdir`` as their Ray temp dir (env or argv)."""
    found = []
    for p in psutil.process_iter(["pid", "cmdline"]):
        if p.pid == os.getpid():
            continue
        try:
            ours = p.environ().get("RAY_TMPDIR") == tmpdir or any(
                tmpdir in arg for arg in p.info["cmdline"] or []
            )
        except psutil.Error:
            continue
        if ours:
            found.append(p)
    return found


def kill_ray(tmpdir: str, grace: float = 0.0, timeout: float = 30.0) -> list[str]:
    """SIGKILLs what is left of the Ray that used ``tmpdir``.

    Args:
        tmpdir: The private Ray temp dir.
        grace: Seconds to let the processes exit by themselves first.
        timeout: Seconds to wait for the killed processes to go.

    Returns:
        ``"pid cmdline"`` of each process that had to be killed.
    """
    end = time.monotonic() + grace
    procs = ray_processes(tmpdir)
    while procs and time.monotonic() < end:
        time.sleep(1.0)
        procs = ray_processes(tmpdir)
    killed = []
    for p in procs:
        try:
            killed.append(f"{p.pid} {' '.join(p.cmdline())[:200]}")
            p.send_signal(signal.SIGKILL)
        except psutil.NoSuchProcess:
            pass
    psutil.wait_procs(procs, timeout=timeout)
    return killed


def wait_until(predicate, timeout: float, every: float = 2.0, what: str = "") -> None:
    """Polls ``predicate()`` until true; TimeoutError after ``timeout`` s."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return
        time.sleep(every)
    raise TimeoutError(f"timed out after {timeout:.0f}s waiting for {what}")


@dataclass
class Node:
    """One node of a :class:`LocalCluster`: its ``ray start --block`` process."""

    name: str
    num_cpus: int
    #: Custom resources of the node; every worker node has ``{name: 1.0}`` too, so
    #: a node can be told apart (and asked for) by name.
    resources: dict[str, float]
    tmpdir: str
    log: Path
    proc: subprocess.Popen | None = None
    #: Ray's node id, once the node has joined (:meth:`LocalCluster.wait_for_nodes`).
    node_id: str | None = None


@dataclass
class LocalCluster:
    """A head and worker nodes on loopback (see the module docstring).

    Args:
        workdir: Where the nodes' logs go.
        head_cpus: CPUs of the head (0: trials and env runners go to workers only).
        workers: ``(name, num_cpus)`` of each worker node.
        resources: Custom resources of worker nodes beyond their name's, by node
            name (e.g. one that several nodes share, so that env runners asking
            for it spread one per node).
    """

    workdir: Path
    head_cpus: int = 0
    workers: tuple[tuple[str, int], ...] = (("worker_a", 1), ("worker_b", 1))
    resources: dict[str, dict[str, float]] = field(default_factory=dict)
    token: str = field(default_factory=lambda: secrets.token_hex(16))
    nodes: list[Node] = field(default_factory=list)
    gcs_port: int = 0
    dashboard_port: int = 0

    @property
    def address(self) -> str:
        """The dashboard / job-server address (``ray job submit --address``)."""
        return f"http://127.0.0.1:{self.dashboard_port}"

    @property
    def gcs_address(self) -> str:
        """The GCS address (``ray.init(address=...)``, ``rsp-rllib --address``)."""
        return f"127.0.0.1:{self.gcs_port}"

    def env(self, node: Node | None = None) -> dict[str, str]:
        """The environment of a process that talks to this cluster: its token (not
        the ``~/.ray/auth_token`` file other clusters may use), this interpreter's
        scripts first on PATH (``rsp-rllib`` for a job), one torch thread."""
        env = {
            **os.environ,
            "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}",
            "RAY_AUTH_MODE": "token",
            "RAY_AUTH_TOKEN": self.token,
            "OMP_NUM_THREADS": "1",
        }
        env.pop("RAY_ADDRESS", None)
        if node is not None:
            env["RAY_TMPDIR"] = node.tmpdir
        return env

    def _ray_start(self, node: Node, extra: list[str]) -> None:
        ports = free_ports(len(NODE_PORT_FLAGS))
        args = [
            str(Path(sys.executable).parent / "ray"),
            "start",
            "--block",
            f"--num-cpus={node.num_cpus}",
            f"--temp-dir={node.tmpdir}",
            "--disable-usage-stats",
            *(f"{f}={port}" for f, port in zip(NODE_PORT_FLAGS, ports, strict=True)),
            *extra,
        ]
        if node.resources:
            import json

            args.append(f"--resources={json.dumps(node.resources)}")
        node.log.parent.mkdir(parents=True, exist_ok=True)
        with node.log.open("w") as log:
            node.proc = subprocess.Popen(
                args, env=self.env(node), stdout=log, stderr=subprocess.STDOUT
            )

    def start(self, timeout: float = 180.0) -> LocalCluster:
        """Starts the head, waits for its job server, starts the workers and waits
        until every node has joined. On any failure what was started is stopped."""
        try:
            self._start(timeout)
        except BaseException:
            self.stop()
            raise
        return self

    def _start(self, timeout: float) -> None:
        self.gcs_port, self.dashboard_port, client = free_ports(3)
        head = Node(
            "head", self.head_cpus, {}, private_ray_tmpdir(), self.workdir / "head.log"
        )
        self.nodes.append(head)
        self._ray_start(
            head,
            [
                "--head",
                f"--port={self.gcs_port}",
                "--dashboard-host=127.0.0.1",
                f"--dashboard-port={self.dashboard_port}",
                f"--ray-client-server-port={client}",
            ],
        )
        wait_until(
            lambda: self._job_server_answers() or self._died(head),
            timeout,
            every=2.0,
            what="the head's job server",
        )
        self._check_alive(head)
        for name, cpus in self.workers:
            node = Node(
                name,
                cpus,
                {name: 1.0, **self.resources.get(name, {})},
                private_ray_tmpdir(),
                self.workdir / f"{name}.log",
            )
            self.nodes.append(node)
            self._ray_start(node, [f"--address={self.gcs_address}"])
        self.wait_for_nodes(timeout)

    def _died(self, node: Node) -> bool:
        return node.proc is not None and node.proc.poll() is not None

    def _check_alive(self, node: Node) -> None:
        if self._died(node):
            tail = node.log.read_text(errors="replace")[-3000:]
            raise RuntimeError(f"ray start of node {node.name!r} exited:\n{tail}")

    def _job_server_answers(self) -> bool:
        import urllib.request

        req = urllib.request.Request(
            f"{self.address}/api/version",
            headers={"Authorization": f"Bearer {self.token}"},
        )
        try:
            with urllib.request.urlopen(req, timeout=3) as resp:
                return resp.status == 200
        except OSError:
            return False

    def _state(self, what: str) -> list[dict]:
        """``ray list <what> --detail`` of this cluster (state API), as dicts. Run
        as a subprocess with this cluster's token: Ray reads its auth settings
        once per process, so this process's own Ray (if any) is not touched."""
        import json

        out = subprocess.run(
            [str(Path(sys.executable).parent / "ray"), "list", what, "--detail",
             "--format", "json", "--limit", "10000", "--address", self.address],
            env=self.env(), capture_output=True, text=True, timeout=120, check=False,
        )  # fmt: skip
        start = out.stdout.find("[")
        if out.returncode == 0 and "No resource in the cluster" in out.stdout:
            return []  # Nothing of that kind (yet).
        if out.returncode != 0 or start < 0:
            raise RuntimeError(
                f"ray list {what} failed ({out.returncode}): "
                f"{(out.stdout + out.stderr)[-2000:]}"
            )
        return json.loads(out.stdout[start:])

    def list_nodes(self) -> list[dict]:
        """Ray's node table: ``node_id``, ``state``, ``resources_total``, ..."""
        return self._state("nodes")

    def list_actors(self) -> list[dict]:
        """Every actor the cluster knows (alive and dead): ``class_name``,
        ``node_id``, ``state``, ``pid``, ..."""
        return self._state("actors")

    def node_name(self, node_id: str) -> str:
        """The name of the node with Ray id ``node_id`` ("?" if not ours)."""
        for node in self.nodes:
            if node.node_id == node_id:
                return node.name
        return "?"

    def wait_for_nodes(self, timeout: float = 180.0) -> None:
        """Waits until every worker node is ALIVE and records the node ids (a
        worker is recognized by its custom resource)."""

        def joined() -> bool:
            for node in self.nodes:
                self._check_alive(node)
            alive = [n for n in self.list_nodes() if n.get("state") == "ALIVE"]
            for node in self.nodes:
                for n in alive:
                    total = n.get("resources_total") or {}
                    if node.name == "head" and n.get("is_head_node"):
                        node.node_id = n["node_id"]
                    elif node.name in total:
                        node.node_id = n["node_id"]
            return len(alive) == len(self.nodes) and all(n.node_id for n in self.nodes)

        wait_until(joined, timeout, every=2.0, what="every node to join")

    def node(self, name: str) -> Node:
        for node in self.nodes:
            if node.name == name:
                return node
        raise KeyError(f"no node {name!r}: {[n.name for n in self.nodes]}")

    def kill_node(self, name: str) -> list[str]:
        """SIGKILLs worker node ``name``: its raylet and every process of its temp
        dir (workers, agents), as a machine that fails would lose them, then its
        ``ray start --block`` process. Returns ``"pid cmdline"`` of each process
        killed."""
        node = self.node(name)
        if node.name == "head":
            raise ValueError("kill_node kills worker nodes; the head ends the cluster")
        killed = kill_ray(node.tmpdir)
        if node.proc is not None and node.proc.poll() is None:
            node.proc.kill()
            node.proc.wait(timeout=30)
            killed.append(f"{node.proc.pid} ray start --block ({name})")
        return killed

    def stop(self) -> list[str]:
        """Stops every node (workers first) and kills what is left of each, by
        pid. Returns ``"pid cmdline"`` of the processes that had to be killed."""
        leftovers: list[str] = []
        for node in reversed(self.nodes):
            if node.proc is not None and node.proc.poll() is None:
                node.proc.send_signal(signal.SIGTERM)
                try:
                    node.proc.wait(timeout=60)
                except subprocess.TimeoutExpired:
                    node.proc.kill()
            leftovers += kill_ray(node.tmpdir, grace=10)
            shutil.rmtree(node.tmpdir, ignore_errors=True)
        return leftovers
