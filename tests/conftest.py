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


@pytest.fixture(scope="module")
def ray_start():
    """Starts Ray with 2 CPUs for one test module and always shuts it down."""
    yield from local_ray()
