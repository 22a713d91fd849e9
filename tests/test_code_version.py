"""The code version written beside a run's results (experiments.code_version)."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

import rsp_rllib
from rsp_rllib.experiments.code_version import code_version

ROOT = Path(rsp_rllib.__file__).resolve().parents[1]


def _git(*args: str, cwd: Path = ROOT) -> str:
    return subprocess.run(
        ["git", *args], cwd=cwd, capture_output=True, text=True, check=True
    ).stdout.strip()


@pytest.mark.skipif(
    shutil.which("git") is None or not (ROOT / ".git").exists(),
    reason="needs git and this project as a git checkout",
)
def test_a_checkout_gives_version_and_commit():
    version = code_version()
    commit = _git("rev-parse", "--short=12", "HEAD")
    dirty = bool(_git("status", "--porcelain", "--untracked-files=no"))
    assert version == f"{rsp_rllib.__version__}+g{commit}" + (".dirty" * dirty)


def test_outside_a_checkout_the_package_version_alone(tmp_path):
    # A folder that is no git checkout (a wheel install, a Ray job's upload).
    assert code_version.__wrapped__(tmp_path) == rsp_rllib.__version__


@pytest.mark.skipif(shutil.which("git") is None, reason="needs git")
def test_inside_another_repository_the_package_version_alone(tmp_path):
    # The package vendored inside some other project's repo: its commit would
    # say nothing about this code.
    _git("init", "-q", str(tmp_path), cwd=tmp_path)
    (tmp_path / "pkg").mkdir()
    assert code_version.__wrapped__(tmp_path / "pkg") == rsp_rllib.__version__
