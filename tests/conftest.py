"""Shared fixtures: a small local Ray cluster per test module."""

from __future__ import annotations

import os

import pytest
import torch

os.environ.setdefault("RAY_DEDUP_LOGS", "0")
torch.set_num_threads(1)


def local_ray():
    """Starts Ray with 2 CPUs, yields once, and always shuts it down (the body of
    the ``ray_start`` fixtures; a package may widen the fixture's scope)."""
    import ray

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        yield
    finally:
        ray.shutdown()


@pytest.fixture(scope="session", autouse=True)
def no_empty_folders_left_in_ray_results():
    """Removes the empty folders this session's tests left in ``~/ray_results``
    (Tune's ``Trainable`` makes one for every algorithm built outside Tune; tests
    stop theirs with ``algo.stop()``). Only new, empty folders are touched."""
    from pathlib import Path

    root = Path("~/ray_results").expanduser()
    before = set(os.listdir(root)) if root.is_dir() else set()
    yield
    if not root.is_dir():
        return
    for name in set(os.listdir(root)) - before:
        path = root / name
        if path.is_dir() and not any(path.iterdir()):
            path.rmdir()


@pytest.fixture(scope="module")
def ray_start():
    """Starts Ray with 2 CPUs for one test module and always shuts it down."""
    yield from local_ray()


# -- CI: run the extras' tests only, after the full suite ran without them -------
#: File to which a run appends the node ids of the tests (and modules) it skipped.
RECORD_SKIPPED_ENV = "RSP_TESTS_RECORD_SKIPPED"
#: File of node ids: a run collects only those tests (and those modules' tests).
ONLY_ENV = "RSP_TESTS_ONLY"


def pytest_collectreport(report):
    path = os.environ.get(RECORD_SKIPPED_ENV)
    if path and report.skipped:  # A module-level importorskip.
        with open(path, "a") as f:
            f.write(report.nodeid + "\n")


def pytest_runtest_logreport(report):
    path = os.environ.get(RECORD_SKIPPED_ENV)
    if path and report.skipped and report.when in ("setup", "call"):
        with open(path, "a") as f:
            f.write(report.nodeid + "\n")


def pytest_collection_modifyitems(config, items):
    path = os.environ.get(ONLY_ENV)
    if not path:
        return
    with open(path) as f:
        wanted = {line.strip() for line in f if line.strip()}
    keep, drop = [], []
    for item in items:
        module = item.nodeid.split("::", 1)[0]
        (keep if item.nodeid in wanted or module in wanted else drop).append(item)
    if drop:
        config.hook.pytest_deselected(items=drop)
        items[:] = keep
