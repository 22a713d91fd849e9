"""Every tuned example builds a valid config with a stop criterion."""

import importlib.util
from pathlib import Path

import pytest

EXAMPLES = sorted(
    (Path(__file__).resolve().parents[1] / "tuned_examples").rglob("*.py")
)


@pytest.mark.parametrize("path", EXAMPLES, ids=[p.stem for p in EXAMPLES])
def test_tuned_example_config_validates(path):
    if path.stem.startswith("grf_"):  # validate() builds the env: needs gfootball.
        pytest.importorskip("gfootball")
    if path.stem.startswith("smax_"):  # validate() builds the env: needs jaxmarl.
        pytest.importorskip("jaxmarl")
    spec = importlib.util.spec_from_file_location(path.stem, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)  # Nothing runs: training is under __main__.
    assert "How to run" in mod.__doc__ and "Results to expect" in mod.__doc__
    assert mod.stop["num_env_steps_sampled_lifetime"] > 0
    mod.config.validate()


def test_there_are_examples():
    assert len(EXAMPLES) >= 6
