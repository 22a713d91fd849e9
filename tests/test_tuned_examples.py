"""Every tuned example builds a valid config with a stop criterion."""

import importlib.util
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = sorted((ROOT / "tuned_examples").rglob("*.py"))


@pytest.mark.parametrize("path", EXAMPLES, ids=[p.stem for p in EXAMPLES])
def test_tuned_example_config_validates(path):
    if path.stem.startswith("grf_"):  # validate() builds the env: needs gfootball.
        pytest.importorskip("gfootball")
    if path.stem.startswith("smax_"):  # validate() builds the env: needs jaxmarl.
        pytest.importorskip("jaxmarl")
    spec = importlib.util.spec_from_file_location(path.stem, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)  # Nothing runs: training is under __main__.
    assert "How to run" in mod.__doc__ and "Results: " in mod.__doc__
    # Figures live in results files (they go stale in docstrings): named ones exist.
    named = re.findall(r"results/\S+\.md", mod.__doc__)
    assert named, mod.__doc__
    for name in named:
        assert (ROOT / name).is_file(), name
    assert mod.stop["num_env_steps_sampled_lifetime"] > 0
    mod.config.validate()
    if hasattr(mod.config, "is_recurrent"):
        # rMAPPO on SMAX / GRF, feed-forward MAPPO elsewhere, as the CLI runs them.
        from rsp_rllib.experiments.train import default_mappo_trunk

        gru = default_mappo_trunk(mod.config.task_name) == "gru"
        assert mod.config.is_recurrent == gru, path.stem


def test_there_are_examples():
    assert len(EXAMPLES) >= 6
