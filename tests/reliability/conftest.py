"""One Ray instance for all reliability test modules (starting one costs seconds)."""

from __future__ import annotations

import pytest

from tests.conftest import local_ray


@pytest.fixture(scope="package")
def ray_start():
    """Starts Ray with 2 CPUs for this test package and always shuts it down."""
    yield from local_ray()
