"""glibc malloc settings for the learner's large, short-lived tensors.

A learner update allocates and frees dozens of tensors of a few MB (QMIX: rows of
128 episodes x agents x steps). glibc serves allocations above its mmap threshold
with fresh ``mmap`` pages and unmaps them on free, so every update page-faults on
all of that memory again. Raising the mmap and trim thresholds keeps the freed
memory in the heap for reuse, which makes QMIX's and QMIX-RSP's updates faster
(measured: ``results/performance.md``, "Figures the code's comments cite").

Set ``RSP_RLLIB_MALLOC_TUNING=0`` to leave the allocator alone.
"""

from __future__ import annotations

import ctypes
import os
import platform
import sys

#: glibc's mallopt parameters (malloc.h).
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
#: Allocations below this come from the heap: glibc's upper limit on 64-bit.
MMAP_THRESHOLD = 32 * 1024 * 1024
#: Freed heap memory kept before glibc returns it to the OS.
TRIM_THRESHOLD = 1024 * 1024 * 1024

_done = False


def tune_malloc() -> bool:
    """Applies the thresholds once per process; True if they are in effect.

    A no-op (False) off glibc / Linux or with ``RSP_RLLIB_MALLOC_TUNING=0``.
    """
    global _done
    if _done:
        return True
    if os.environ.get("RSP_RLLIB_MALLOC_TUNING", "1") == "0":
        return False
    if not sys.platform.startswith("linux") or platform.libc_ver()[0] != "glibc":
        return False
    try:
        libc = ctypes.CDLL("libc.so.6")
        ok = libc.mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD) == 1
        ok = libc.mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD) == 1 and ok
    except (OSError, AttributeError):
        return False
    _done = ok
    return ok


def tune_process(setting: bool | None) -> bool:
    """Applies this package's process settings if ``setting`` asks for them.

    The settings: one torch intra-op thread (small MARL networks; extra threads
    only add overhead) and :func:`tune_malloc`. ``setting=None`` (the configs'
    default, ``tune_process``) applies them only inside a Ray actor (a Tune trial,
    an env runner or learner process), never in a user's own driver process; True
    or False decides explicitly (``rsp-rllib`` commands pass True).

    Returns:
        Whether they were applied.
    """
    if setting is None:
        import ray

        setting = ray.is_initialized() and (
            ray.get_runtime_context().get_actor_id() is not None
        )
    if not setting:
        return False
    import torch

    torch.set_num_threads(1)
    tune_malloc()
    return True
