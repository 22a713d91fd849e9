"""One Ray instance for all reliability test modules (starting one costs seconds)."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="package")
def ray_start():
    """Starts Ray with 2 CPUs for this test package and always shuts it down."""
    import ray

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        yield
    finally:
        ray.shutdown()
