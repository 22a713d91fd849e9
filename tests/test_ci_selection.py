"""CI's second suite run (with the extras) runs only what the first one skipped."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _pytest(cwd: Path, **env: str) -> str:
    proc = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "."],
        cwd=cwd,
        # Not the outer run's own selection settings (CI sets them for the suite).
        env={
            **{k: v for k, v in os.environ.items() if not k.startswith("RSP_TESTS_")},
            "PYTHONPATH": str(ROOT),
            **env,
        },
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return proc.stdout.strip().splitlines()[-1]


def test_record_skipped_then_run_only_those(tmp_path):
    (tmp_path / "conftest.py").write_text(
        "from tests.conftest import (  # noqa: F401\n"
        "    pytest_collection_modifyitems,\n"
        "    pytest_collectreport,\n"
        "    pytest_runtest_logreport,\n"
        ")\n"
    )
    (tmp_path / "test_a.py").write_text(
        "import pytest\n\n"
        "def test_runs():\n    pass\n\n"
        "def test_skips():\n    pytest.skip('needs an extra')\n"
    )
    (tmp_path / "test_b.py").write_text(
        "import pytest\n\npytest.importorskip('no_such_extra_module')\n\n"
        "def test_in_skipped_module():\n    pass\n"
    )
    skipped = tmp_path / "skipped.txt"
    first = _pytest(tmp_path, RSP_TESTS_RECORD_SKIPPED=str(skipped))
    assert "1 passed, 2 skipped" in first
    assert sorted(skipped.read_text().split()) == ["test_a.py::test_skips", "test_b.py"]
    second = _pytest(tmp_path, RSP_TESTS_ONLY=str(skipped))
    assert "2 skipped, 1 deselected" in second  # test_runs is not run again.
