"""The version of this code a run was made with, for its results.

A trial's ``settings`` say which options it was given beyond its code's defaults;
when a default changes, runs before and after both read "{}". The code version
beside them tells them apart: the package version, plus the git commit when the
package runs from a git checkout (``0.1.0+g<commit>``, ``.dirty`` when tracked
files differ from it). Elsewhere (an installed wheel, a Ray job's uploaded working
directory without ``.git``) it is the package version alone.
"""

from __future__ import annotations

import functools
import subprocess
from pathlib import Path

import rsp_rllib


def _git(root: Path, *args: str) -> str | None:
    try:
        out = subprocess.run(
            ["git", "-C", str(root), *args],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip()


@functools.cache
def code_version(root: Path | None = None) -> str:
    """``rsp_rllib.__version__``, with ``+g<commit>[.dirty]`` inside a git checkout
    whose top folder holds the package (``root``: the package's parent folder)."""
    root = Path(rsp_rllib.__file__).resolve().parents[1] if root is None else root
    version = rsp_rllib.__version__
    top = _git(root, "rev-parse", "--show-toplevel")
    if not top or Path(top).resolve() != root.resolve():
        return version  # Not a checkout of this project (e.g. inside another repo).
    commit = _git(root, "rev-parse", "--short=12", "HEAD")
    if not commit:
        return version
    dirty = _git(root, "status", "--porcelain", "--untracked-files=no")
    return f"{version}+g{commit}" + (".dirty" if dirty else "")
