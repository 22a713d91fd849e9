"""Resuming an experiment whose trial configs had other fields, or that other code
started: a clear error that names the fields or versions and the code version that
started it (real Tune)."""

import pytest
from ray import tune

from rsp_rllib.experiments import code_version as code_version_module
from rsp_rllib.experiments.code_version import code_version
from rsp_rllib.experiments.sweeps.storage import list_dir
from rsp_rllib.experiments.sweeps.tuner import (
    SWEEP_KEY,
    ResumeFieldsError,
    ResumeVersionError,
    check_resume_version,
    restore_tuner,
    started_versions,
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


def _this_checkout(monkeypatch, version):
    monkeypatch.setattr(code_version_module, "code_version", lambda root=None: version)


def test_other_code_is_refused_naming_both_versions(experiment, monkeypatch):
    assert started_versions(experiment) == [STARTED]
    _this_checkout(monkeypatch, "0.1.0+g0123456789ab")
    with pytest.raises(ResumeVersionError) as info:
        check_resume_version(experiment)
    message = str(info.value)
    assert experiment in message
    assert "this checkout (0.1.0+g0123456789ab)" in message
    assert f"started by rsp_rllib {STARTED}" in message
    assert "`git checkout abc123def456`" in message
    assert "--allow-code-change" in message
    # Allowed: a warning that says the results keep the first version's name.
    warning = check_resume_version(experiment, allow_code_change=True)
    assert "--allow-code-change" in warning and STARTED in warning
    assert "still names the first" in warning


def test_the_same_code_resumes_and_a_dirty_checkout_is_warned_of(
    experiment, monkeypatch, tmp_path
):
    _this_checkout(monkeypatch, STARTED)
    assert check_resume_version(experiment) is None
    _this_checkout(monkeypatch, STARTED + ".dirty")
    # A dirty checkout differs from the clean commit that started the trials.
    with pytest.raises(ResumeVersionError):
        check_resume_version(experiment)
    # No experiment there (it starts fresh), or none recorded: nothing to compare.
    assert started_versions(str(tmp_path / "none")) == []
    assert check_resume_version(str(tmp_path / "none")) is None


def test_a_dirty_checkout_that_started_it_resumes_with_a_warning(
    ray_start, tmp_path, monkeypatch
):
    dirty = STARTED + ".dirty"
    tune.Tuner(
        _trainable,
        param_space={"a": 1, SWEEP_KEY: {"code_version": dirty}},
        run_config=tune.RunConfig(name="exp", storage_path=str(tmp_path), verbose=0),
    ).fit()
    _this_checkout(monkeypatch, dirty)
    warning = check_resume_version(str(tmp_path / "exp"))
    assert "uncommitted changes" in warning and dirty in warning
