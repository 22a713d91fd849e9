"""The README's snippets run as written (each in its own process, from a folder
where the command-line block writes what the later blocks read)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def block(section: str, lang: str) -> str:
    """The first ``lang`` code block under the README heading ``section``."""
    body = README.split(f"\n## {section}\n", 1)[1].split("\n## ", 1)[0]
    found = re.search(rf"```{lang}\n(.*?)```", body, re.S)
    assert found, f"no {lang} block under '## {section}'"
    return found.group(1)


def run(cmd: list[str], cwd: Path, timeout: int = 900) -> str:
    env = {
        **os.environ,
        # rsp-rllib from this environment, as `source .venv/bin/activate` gives.
        "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}",
        "OMP_NUM_THREADS": "1",
    }
    env.pop("RAY_ADDRESS", None)
    proc = subprocess.run(
        cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return proc.stdout


@pytest.fixture(scope="module")
def workdir(tmp_path_factory) -> Path:
    """Where the command-line block ran (its run folders are there)."""
    cwd = tmp_path_factory.mktemp("readme")
    out = run(["bash", "-e", "-c", block("Command line", "bash")], cwd)
    assert "mappo-rsp" in out and (cwd / "runs/rsp/checkpoint").is_dir()
    assert (cwd / "runs/spread/summary.json").is_file()
    return cwd


def test_the_setup_block_names_the_two_make_commands():
    setup = block("Set up (fresh machine)", "bash")
    assert [line.split()[:2] for line in setup.strip().splitlines()] == [
        ["make", "demo"],
        ["make", "test"],
    ]


def test_command_line_block(workdir):
    summary = (workdir / "runs/rsp/summary.json").read_text()
    assert '"algo": "mappo-rsp"' in summary


@pytest.mark.parametrize(
    "section",
    ["Python", "RSP in your own RLlib project", "Greedy actions from a checkpoint"],
)
def test_python_block(workdir, section):
    out = run([sys.executable, "-c", block(section, "python")], workdir)
    assert out.strip(), f"'{section}' printed nothing"
