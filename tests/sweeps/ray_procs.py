"""Helpers for the tests that start Ray in their own processes.

Other people's Ray clusters may run on the same machine: these tests give their
Ray a private temp dir (``RAY_TMPDIR`` / ``--temp-dir``) and only ever find, and
kill, processes that carry it, by pid.
"""

from __future__ import annotations

import os
import signal
import socket
import tempfile
import time

import psutil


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


def kill_tree(pid: int) -> None:
    """SIGKILLs ``pid`` and every descendant of it, by pid."""
    try:
        root = psutil.Process(pid)
        procs = [root, *root.children(recursive=True)]
    except psutil.NoSuchProcess:
        return
    for p in procs:
        try:
            p.send_signal(signal.SIGKILL)
        except psutil.NoSuchProcess:
            pass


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
    """Polls ``predicate()`` until true; AssertionError after ``timeout`` s."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return
        time.sleep(every)
    raise AssertionError(f"timed out after {timeout:.0f}s waiting for {what}")
