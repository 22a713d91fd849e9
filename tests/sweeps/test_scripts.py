"""tune_sweeps/*.py: one runnable script per sweep, the same options as the CLI."""

import runpy
import sys
from pathlib import Path

import pytest

from rsp_rllib.experiments.sweeps import SWEEPS

SCRIPTS = Path(__file__).resolve().parents[2] / "tune_sweeps"


def test_one_script_per_sweep():
    assert sorted(p.stem for p in SCRIPTS.glob("*.py")) == sorted(SWEEPS)


@pytest.mark.parametrize("name", sorted(SWEEPS))
def test_script_runs_its_sweep(name, monkeypatch, capsys):
    path = SCRIPTS / f"{name}.py"
    assert "How to run" in path.read_text()
    monkeypatch.setattr(sys, "argv", [str(path), "--help"])
    with pytest.raises(SystemExit) as e:
        runpy.run_path(str(path), run_name="__main__")
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert f"tune_sweeps/{name}.py" in out and "--resume" in out
    # Bad input is refused before Ray starts, naming the value.
    monkeypatch.setattr(sys, "argv", [str(path), "--tasks", "builtin/nope"])
    with pytest.raises(SystemExit) as e:
        runpy.run_path(str(path), run_name="__main__")
    assert e.value.code == 2
    assert "builtin/nope" in capsys.readouterr().err
