"""Ordinary accidents lose nothing: a damaged checkpoint, two runs into one folder,
a full disk (a real, small tmpfs)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pandas as pd
import pytest

from rsp_rllib.experiments import run_folder
from rsp_rllib.experiments.run_folder import RunFolderError
from tests.test_cli import REPO, run_cli

TASK = "builtin/same_action"


def train_args(out, *extra, steps=3000, seed=0, checkpoint_every=1) -> list[str]:
    args = [
        "train",
        "--algo",
        "mappo",
        "--env",
        TASK,
        "--steps",
        str(steps),
        "--seed",
        str(seed),
        "--eval-every",
        "0",
        "--quiet",
        "--out",
        str(out),
    ]
    if checkpoint_every:
        args += ["--checkpoint-every", str(checkpoint_every)]
    return [*args, *extra]


def train(out, *extra, **kw) -> subprocess.CompletedProcess:
    return run_cli(*train_args(out, *extra, **kw))


def truncate(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def test_damaged_checkpoint_resumes_from_the_previous_one(tmp_path):
    out = tmp_path / "run"
    first = train(out)
    assert first.returncode == 0, first.stderr[-2000:]
    assert (out / "checkpoint").is_dir() and (out / "checkpoint.prev").is_dir()
    # A crash during a copy: one state file of the newest checkpoint cut in half.
    bad = out / "checkpoint" / "learner_group" / "learner" / "state.pkl"
    truncate(bad)
    again = train(out, "--resume", steps=4000)
    assert again.returncode == 0, again.stderr[-2000:]
    assert f"{bad} is unreadable" in again.stdout
    assert "resuming from checkpoint.prev instead" in again.stdout
    assert "checkpoint.prev at iteration 1" in again.stdout  # One back.
    df = pd.read_parquet(out / "progress.parquet")
    assert df["iteration"].tolist() == list(range(len(df)))  # No gap, no repeat.
    assert json.loads((out / "summary.json").read_text())["env_steps"] >= 4000


def test_no_intact_checkpoint_is_a_clear_error_with_exit_2(tmp_path):
    out = tmp_path / "run"
    assert train(out, steps=1000).returncode == 0
    for ckpt in ("checkpoint", "checkpoint.prev"):
        if (out / ckpt).is_dir():
            truncate(out / ckpt / "algorithm_state.pkl")
    proc = train(out, "--resume", steps=2000)
    assert proc.returncode == 2
    assert (
        "no intact checkpoint" in proc.stderr and "algorithm_state.pkl" in proc.stderr
    )
    assert "Traceback" not in proc.stderr


def test_two_runs_into_one_folder(tmp_path):
    out = tmp_path / "run"
    first = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "rsp_rllib.experiments.cli",
            *train_args(out, steps=6000, checkpoint_every=None),
        ],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 120
        while not (out / run_folder.LOCK_FILE).exists():
            assert first.poll() is None, first.communicate()[1][-2000:]
            assert time.monotonic() < deadline
            time.sleep(0.2)
        second = train(out, seed=1)
        assert second.returncode == 2
        assert "in use by another run (pid" in second.stderr
        assert f"pid {first.pid}" in second.stderr
    finally:
        _, err = first.communicate(timeout=300)
    assert first.returncode == 0, err[-2000:]
    assert json.loads((out / "summary.json").read_text())["seed"] == 0
    # The folder now holds seed 0's results: a new run needs --resume / --overwrite.
    third = train(out, seed=1, steps=1000)
    assert third.returncode == 2 and "--overwrite" in third.stderr
    assert json.loads((out / "summary.json").read_text())["seed"] == 0
    fourth = train(out, "--overwrite", seed=1, steps=1000)
    assert fourth.returncode == 0, fourth.stderr[-2000:]
    assert json.loads((out / "summary.json").read_text())["seed"] == 1
    assert not (out / run_folder.LOCK_FILE).exists()


def test_a_stale_lock_is_taken_over(tmp_path):
    dead = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"],
        capture_output=True,
        text=True,
        check=True,
    )
    (tmp_path / run_folder.LOCK_FILE).write_text(
        json.dumps(
            {"pid": int(dead.stdout), "host": os.uname().nodename, "started": "x"}
        )
    )
    with run_folder.run_lock(tmp_path):
        owner = json.loads((tmp_path / run_folder.LOCK_FILE).read_text())
        assert owner["pid"] == os.getpid()
        with pytest.raises(RunFolderError, match=f"pid {os.getpid()}"):
            with run_folder.run_lock(tmp_path):
                pass
    assert not (tmp_path / run_folder.LOCK_FILE).exists()


@pytest.fixture
def small_disk(tmp_path):
    """A real 6 MB tmpfs (needs root and mount; skipped with the reason otherwise)."""
    mnt = tmp_path / f"disk-{uuid.uuid4().hex[:6]}"
    mnt.mkdir()
    proc = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=6m", "tmpfs", str(mnt)],
        capture_output=True,
        text=True,
        check=False,
    )
    if proc.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {proc.stderr.strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)


def test_full_disk_keeps_the_last_good_files_and_resumes(tmp_path, small_disk):
    # Size one checkpoint of this run on the normal disk first.
    probe = tmp_path / "probe"
    assert train(probe, steps=1000).returncode == 0
    size = sum(
        f.stat().st_size for f in (probe / "checkpoint").rglob("*") if f.is_file()
    )
    out = small_disk / "run"
    free = shutil.disk_usage(small_disk).free
    # Leave room for two checkpoints plus the small files, not for a third.
    filler = small_disk / "filler"
    filler.write_bytes(b"\0" * max(0, free - int(2.6 * size) - 200_000))
    proc = train(out, steps=6000)
    assert proc.returncode == 2, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert "could not write" in proc.stderr and str(small_disk) in proc.stderr
    assert "No space left on device" in proc.stderr and "Traceback" not in proc.stderr
    assert run_folder.damaged_file(out / "checkpoint") is None  # Last good: intact.
    df = pd.read_parquet(out / "progress.parquet")  # Still readable.
    assert not (out / "checkpoint.tmp").exists()
    filler.unlink()
    again = train(out, "--resume", steps=6000)
    assert again.returncode == 0, again.stderr[-2000:]
    resumed = pd.read_parquet(out / "progress.parquet")
    assert len(resumed) > len(df) - 1
    assert resumed["iteration"].tolist() == list(range(len(resumed)))


def test_a_second_sweep_into_one_storage_and_name_is_refused(tmp_path, capsys):
    from rsp_rllib.experiments.cli import main

    storage = tmp_path / "storage"
    with run_folder.run_lock(storage, ".ablation-smoke.sweep.lock"):
        code = main(["sweep", "ablation", "--smoke", "--storage", str(storage)])
    assert code == 2
    err = capsys.readouterr().err
    assert "in use by another run" in err and ".ablation-smoke.sweep.lock" in err


def test_resume_and_overwrite_together_are_refused_before_ray(tmp_path, capsys):
    from rsp_rllib.experiments.cli import main

    code = main([*train_args(tmp_path / "run"), "--resume", "--overwrite"])
    assert code == 2
    assert "pass one of them" in capsys.readouterr().err
    with pytest.raises(RunFolderError, match="pass one of them"):
        run_folder.check_start(tmp_path, resume=True, overwrite=True)
