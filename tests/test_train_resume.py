"""`rsp-rllib train --checkpoint-every / --resume`: training state survives a stop."""

from __future__ import annotations

import pandas as pd
import pytest

from rsp_rllib.checkpoints import IncompatibleCheckpointError
from rsp_rllib.experiments.cli import main
from rsp_rllib.experiments.run_folder import RunFolderError, resume_checkpoint
from rsp_rllib.experiments.train import CHECKPOINT_DIR, run_training

TASK = "builtin/same_action"


def _train(out, algo="qmix-rsp", steps=2000, **kw):
    return run_training(
        algo=algo,
        env=TASK,
        steps=steps,
        seed=0,
        out=out,
        eval_every_steps=None,
        verbose=False,
        **kw,
    )


def test_resume_continues_state_steps_and_progress(ray_start, tmp_path):
    first = _train(tmp_path, checkpoint_every=1)
    assert (tmp_path / CHECKPOINT_DIR).is_dir()
    assert not (tmp_path / (CHECKPOINT_DIR + ".tmp")).exists()
    progress = tmp_path / "progress.parquet"
    # As if one more iteration had finished but was killed before its checkpoint:
    # its row must be dropped and the iteration trained again.
    df = pd.read_parquet(progress)
    ghost = df.iloc[[-1]].assign(iteration=first["iterations"], env_steps=-1.0)
    pd.concat([df, ghost]).to_parquet(progress)

    second = _train(tmp_path, steps=4000, checkpoint_every=1, resume=True)
    df = pd.read_parquet(progress)
    assert df["iteration"].tolist() == list(range(second["iterations"]))
    assert (df["env_steps"] > 0).all() and df["env_steps"].is_monotonic_increasing
    # The env-step count (RLlib's lifetime metric) and the replay came back: the
    # resumed run goes on from 2000 steps instead of starting over.
    assert df["env_steps"].iloc[first["iterations"]] > first["env_steps"]
    assert second["env_steps"] >= 4000
    assert second["iterations"] > first["iterations"]
    assert df["time_s"].is_monotonic_increasing


def test_resume_refuses_an_incompatible_checkpoint(ray_start, tmp_path):
    _train(tmp_path, algo="mappo-rsp", steps=1000, checkpoint_every=1)
    with pytest.raises(IncompatibleCheckpointError, match="module_class"):
        _train(tmp_path, algo="mappo", steps=3000, resume=True)


def test_resume_and_checkpoints_need_an_out_dir(tmp_path):
    with pytest.raises(ValueError, match="need out"):
        _train(None, checkpoint_every=1)
    with pytest.raises(RunFolderError, match="resume: no checkpoint in"):
        _train(tmp_path, resume=True)
    with pytest.raises(ValueError, match="checkpoint_every must be None or an int"):
        _train(tmp_path, checkpoint_every=0)


def test_cli_checks_checkpoint_arguments_before_starting_ray(tmp_path, capsys):
    base = ["train", "--algo", "mappo", "--env", TASK]
    assert main([*base, "--resume"]) == 2
    assert "--resume need --out" in capsys.readouterr().err
    assert main([*base, "--out", str(tmp_path), "--resume"]) == 2
    assert "no checkpoint in" in capsys.readouterr().err


def test_an_interrupted_swap_is_finished_on_resume(tmp_path):
    old = tmp_path / (CHECKPOINT_DIR + ".old")
    old.mkdir()
    (old / "marker").write_text("x")
    (old / "rllib_checkpoint.json").write_text("{}")
    assert resume_checkpoint(tmp_path) == (tmp_path / CHECKPOINT_DIR, None)
    assert (tmp_path / CHECKPOINT_DIR / "marker").read_text() == "x"
