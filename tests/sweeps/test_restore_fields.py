"""Resuming an experiment whose trial configs had other fields: a clear error that
names the fields and the code version that started it (real Tune)."""

import pytest
from ray import tune

from rsp_rllib.experiments.code_version import code_version
from rsp_rllib.experiments.sweeps.storage import list_dir
from rsp_rllib.experiments.sweeps.tuner import (
    SWEEP_KEY,
    ResumeFieldsError,
    restore_tuner,
)

STARTED = "0.1.0+gabc123def456"


def _trainable(config):
    tune.report({"x": config["a"]})


def _space(**more):
    return {"a": 1, SWEEP_KEY: {"code_version": STARTED}, **more}


@pytest.fixture(scope="module")
def experiment(ray_start, tmp_path_factory):
    storage = tmp_path_factory.mktemp("storage")
    tune.Tuner(
        _trainable,
        param_space=_space(gone=0),
        run_config=tune.RunConfig(name="exp", storage_path=str(storage), verbose=0),
    ).fit()
    return str(storage / "exp")


def test_other_fields_are_named_with_the_version_that_started_it(experiment):
    with pytest.raises(ResumeFieldsError) as info:
        restore_tuner(experiment, _trainable, _space(new_field=2, other=3))
    message = str(info.value)
    assert f"it was started by rsp_rllib {STARTED}" in message
    assert f"this checkout ({code_version()})" in message
    assert "(added: new_field, other; removed: gone)" in message
    assert "`git checkout abc123def456`" in message
    assert experiment in message
    assert "Expected:" not in message  # Not Tune's two lists of every key.


def test_the_same_fields_restore(experiment):
    tuner = restore_tuner(experiment, _trainable, _space(gone=5), resume_errored=True)
    assert [r.metrics["x"] for r in tuner.get_results()] == [1]


def test_tunes_other_errors_pass_through(experiment, tmp_path):
    with pytest.raises(Exception) as info:
        restore_tuner(str(tmp_path / "nothing-here"), _trainable, _space())
    assert "cannot resume the experiment" not in str(info.value)


def test_list_dir(tmp_path):
    (tmp_path / "b").mkdir()
    (tmp_path / "a.txt").write_text("x")
    assert list_dir(str(tmp_path)) == [str(tmp_path / "a.txt"), str(tmp_path / "b")]
    assert list_dir(str(tmp_path / "missing")) == []
