"""Every tuned example builds a valid config with a stop criterion."""

import re
from pathlib import Path

import pytest

from tests.file_modules import load_file

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = sorted((ROOT / "tuned_examples").rglob("*.py"))


@pytest.mark.parametrize("path", EXAMPLES, ids=[p.stem for p in EXAMPLES])
def test_tuned_example_config_validates(path):
    if path.stem.startswith("grf_"):  # validate() builds the env: needs gfootball.
        pytest.importorskip("gfootball")
    if path.stem.startswith("smax_"):  # validate() builds the env: needs jaxmarl.
        pytest.importorskip("jaxmarl")
    mod = load_file(path)  # Nothing runs: training is under __main__.
    assert "How to run" in mod.__doc__ and "Results: " in mod.__doc__
    # Figures live in results files (they go stale in docstrings): named ones exist.
    named = re.findall(r"results/\S+\.md", mod.__doc__)
    assert named, mod.__doc__
    for name in named:
        assert (ROOT / name).is_file(), name
    assert mod.stop["num_env_steps_sampled_lifetime"] > 0
    mod.config.validate()
    # The settings the CLI applies per family (rMAPPO on SMAX / GRF; pymarl2's
    # SMAC update cadence, the reward scale and the terminal time limit for QMIX
    # on SMAX) are the examples' too.
    from rsp_rllib.algorithms.registry import get_algorithm
    from rsp_rllib.experiments.train import family_defaults

    cli = get_algorithm(_registry_name(mod.config)).build(None)
    family_defaults(cli, mod.config.task_name)
    for field in (
        "trunk",
        "critic_trunk",
        "value_loss",
        "death_masking",
        "advantage_estimator",
        "standardize_advantages",
    ):
        if hasattr(cli, field):
            assert getattr(mod.config, field) == getattr(cli, field), (path, field)
    for field in (
        "episodes_per_update",
        "reward_scale",
        "time_limit_terminal",
        "standardize_rewards",
    ):
        if hasattr(cli, field):
            assert getattr(mod.config, field) == getattr(cli, field), (path, field)
    if mod.config.rsp_options is not None:
        # The default beta (RSPOptions; chosen by results/rsp/beta_sweep.md).
        assert mod.config.rsp_options.beta == cli.rsp_options.beta, path


def _registry_name(config) -> str:
    """The registry name of a tuned example's config (QMIX or MAPPO, RSP or not)."""
    base = "qmix" if hasattr(config, "episodes_per_update") else "mappo"
    return f"{base}-rsp" if config.rsp_options is not None else base


def test_there_are_examples():
    assert len(EXAMPLES) >= 6
