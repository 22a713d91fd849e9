import platform
import sys

import pytest

from rsp_rllib.algorithms import allocator


@pytest.fixture
def fresh(monkeypatch):
    monkeypatch.setattr(allocator, "_done", False)


@pytest.mark.skipif(
    not sys.platform.startswith("linux") or platform.libc_ver()[0] != "glibc",
    reason="mallopt is glibc's",
)
def test_tune_malloc_applies_once_on_glibc(fresh):
    assert allocator.tune_malloc() is True
    assert allocator.tune_malloc() is True  # Idempotent.


def test_tune_malloc_can_be_turned_off(fresh, monkeypatch):
    monkeypatch.setenv("RSP_RLLIB_MALLOC_TUNING", "0")
    assert allocator.tune_malloc() is False
    assert allocator._done is False


def test_tune_malloc_is_a_no_op_off_glibc(fresh, monkeypatch):
    monkeypatch.setattr(allocator.platform, "libc_ver", lambda: ("", ""))
    assert allocator.tune_malloc() is False
