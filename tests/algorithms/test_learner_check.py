"""The learner check (``rsp_rllib.experiments.learner_check``): the same batch
through two learner groups gives the same losses and update; the GPU learner
against the CPU one where an accelerator exists."""

from __future__ import annotations

import pytest
import torch

from rsp_rllib import constants as C
from rsp_rllib.experiments import learner_check
from rsp_rllib.experiments.train import build_config

NO_CUDA = "no CUDA device here: the GPU learner's check runs where one is lent"


def _check(algo: str, compare: str) -> learner_check.Check:
    """One quiet round of one update on a built-in task."""
    return learner_check.check(
        algo,
        "builtin/distinct_roles",
        compare,
        updates=1,
        rounds=1,
        progress=lambda line: None,
    )


@pytest.mark.parametrize("algo", ["mappo-rsp", "qmix-rsp"])
def test_two_cpu_learners_agree_exactly_on_one_batch(ray_start, algo):
    c = _check(algo, "cpu")
    base = algo.split("-")[0]
    keys = {f"shared/{k}" for k in learner_check.LOSS_KEYS[base]}
    keys.add(f"shared/{C.PREF_LOSS}")
    assert keys <= set(c.losses_a), c.losses_a
    assert c.losses_a == c.losses_b
    assert c.max_loss_rel_diff == 0.0
    assert c.max_weight_diff == 0.0 and c.max_weight > 0
    assert len(c.seconds_a) == len(c.seconds_b) == 1
    assert c.batch_env_steps > 0
    text = learner_check.report([c], updates=1, command="x", note="")
    assert f"shared/{C.PREF_LOSS}" in text and "| cpu |" in text


def test_an_unknown_comparison_is_named():
    config = build_config(algo="mappo", env="builtin/same_action", seed=0)
    with pytest.raises(ValueError, match="'tpu'"):
        learner_check.learner_config(config, "tpu")


def test_bad_settings_end_before_ray_starts(capsys, monkeypatch):
    import ray

    def no_ray(*args, **kwargs):
        raise AssertionError("Ray was started for settings that cannot run")

    monkeypatch.setattr(ray, "init", no_ray)
    rc = learner_check.main(
        ["--compare", "learners-2", "--algos", "qmix", "--tasks", "builtin/same_action"]
    )
    err = capsys.readouterr().err
    assert rc == 2 and "num_learners" in err, err
    rc = learner_check.main(["--compare", "cpu", "--tasks", "no/such"])
    assert rc == 2 and "no/such" in capsys.readouterr().err


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has CUDA")
def test_gpu_comparison_without_a_device_is_a_clear_error(capsys):
    assert learner_check.main(["--compare", "gpu", "--algos", "mappo"]) == 2
    assert "no CUDA device" in capsys.readouterr().err


@pytest.mark.skipif(not torch.cuda.is_available(), reason=NO_CUDA)
@pytest.mark.parametrize("algo", ["mappo-rsp", "qmix-rsp"])
def test_gpu_learner_matches_the_cpu_learner(ray_start, algo):
    c = _check(algo, "gpu")
    assert c.max_loss_rel_diff < 1e-4, (c.losses_a, c.losses_b)
    assert c.max_weight_diff < 1e-4 * max(1.0, c.max_weight)
