"""Torch intra-op threads for the learner's updates.

Sampling runs small per-step batches, where extra intra-op threads only add
overhead; a learner update on a QMIX batch (128 episodes through a GRU) is large
enough to use them. The driver's threads are raised for the updates only.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator

import torch

#: [decision] default learner threads: the CPUs this process may use and nothing
#: else does meanwhile, at most 2 (on 2 cores, 2 threads speed QMIX's update up,
#: and slow it down while a runner samples alongside; more than 2 not measured;
#: figures: results/performance.md, "Figures the code's comments cite").
MAX_DEFAULT_LEARNER_THREADS = 2


def usable_cpus() -> int:
    """CPUs this process may use.

    Its affinity mask where the OS has one, and inside a Ray worker (a Tune
    trial, an env runner, a learner actor) at most the CPUs Ray granted it: the
    trials of a sweep share a node's cores, and each trial taking every core for
    its learner's threads oversubscribes them (two QMIX-RSP trials side by side on
    2 cores ran several times slower with 2 learner threads each than with 1;
    results/performance.md, "Figures the code's comments cite").
    """
    try:
        cpus = len(os.sched_getaffinity(0))
    except AttributeError:  # Not on Linux.
        cpus = os.cpu_count() or 1
    granted = ray_granted_cpus()
    if granted is not None:
        cpus = min(cpus, granted)
    return max(1, cpus)


def ray_granted_cpus() -> int | None:
    """Whole CPUs Ray granted this worker process; None in a driver or without Ray.

    An actor that asked for 0 CPUs (or a fraction) counts as 1.
    """
    import sys

    if "ray" not in sys.modules:  # Never import Ray just to ask.
        return None
    import ray

    if not ray.is_initialized():
        return None
    context = ray.get_runtime_context()
    if context.worker.mode != ray.WORKER_MODE:
        return None
    return max(1, int(context.get_assigned_resources().get("CPU", 0)))


def default_learner_threads(busy: int = 0) -> int:
    """``min(usable CPUs - busy, MAX_DEFAULT_LEARNER_THREADS)``, at least 1.

    Args:
        busy: CPUs that other work uses while the learner updates (env runners
            sampling at the same time).
    """
    return max(1, min(usable_cpus() - busy, MAX_DEFAULT_LEARNER_THREADS))


def check_learner_threads(value: object) -> None:
    """Raises ValueError unless ``value`` is None or an int >= 1."""
    if value is not None and not (
        isinstance(value, int) and not isinstance(value, bool) and value >= 1
    ):
        raise ValueError(f"learner_threads must be None or an int >= 1, got {value!r}")


@contextlib.contextmanager
def torch_threads(n: int) -> Iterator[None]:
    """Runs the body with ``torch.set_num_threads(n)``, then restores the count."""
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)
