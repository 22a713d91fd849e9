"""Checkpoint and restore: a NEW Algorithm continues exactly where the old one was.

For MAPPO-RSP and QMIX-RSP (the RSP variants hold every piece of state the plain
ones do, plus the gate and the tau history): train N/2 iterations, save, restore
with ``Algorithm.from_checkpoint`` into a new Algorithm, then compare with the
uninterrupted algorithm:

* the restored state equals the saved one exactly: module weights (QMIX: target
  networks and mixer too), optimizer state, the PreferenceTargetConnector's /
  QMIX learner's tau history, QMIX's replay contents + RNG + update credit, the
  lifetime env-step count and so QMIX's epsilon, the iteration counter;
* one learner update on identical data with seeded shuffling gives bit-identical
  weights (so the optimizer moments and ValueNorm statistics came back, not just
  the weights); for QMIX the batch sampled from the restored replay is identical;
* one more ``train()`` continues the counters (iteration N/2 + 1, env steps).

The default test restores in the same process; the slow one runs the reference
and the restore in two fresh processes. Not compared (see ``ckpt_tools``): metrics
of episodes sampled after the restore, since RLlib checkpoints do not hold the
sampling random streams.
"""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.reliability import ckpt_tools as T

ROOT = Path(__file__).resolve().parents[2]
HALF = 2  # N / 2 iterations before the checkpoint.
NAMES = ["mappo-rsp", "qmix-rsp"]


def _check(name: str, ref: dict, restored: dict) -> None:
    saved = ref["digest"]
    T.assert_digests_equal(saved, restored["digest"])
    if name.startswith("qmix"):
        assert any(k.startswith("qmix/replay/items") for k in saved)
        assert any("_target_net" in k for k in saved)
        assert any("_target_mixer" in k for k in saved)
        assert saved["epsilon"] < 1.0  # The schedule had moved on.
        T.assert_digests_equal(ref["update"]["batch"], restored["update"]["batch"])
    else:
        history = [k for k in saved if "PreferenceTargetConnector" in k]
        assert history, "the tau history must be in the learner's state"
        assert any(np.size(saved[k]) > 1 and np.any(saved[k]) for k in history)
        assert any("/optimizer/" in k for k in saved)
    T.assert_digests_equal(ref["update"]["weights"], restored["update"]["weights"])
    assert ref["first_iteration"] == HALF
    assert restored["train"] == ref["train"]
    assert ref["train"]["training_iteration"] == HALF + 1


@pytest.mark.parametrize("name", NAMES)
def test_restore_into_a_new_algorithm_continues_exactly(ray_start, tmp_path, name):
    ref = T.reference_run(name, seed=3, half=HALF, ckpt=tmp_path / "ckpt")
    restored = T.restored_run(tmp_path / "ckpt", ref["data"])
    _check(name, ref, restored)


def _run(args: list[str]) -> dict:
    out = Path(args[-1])
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONHASHSEED": "0"}
    proc = subprocess.run(
        [sys.executable, "-m", "tests.reliability.ckpt_tools", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
        env=env,
    )
    assert proc.returncode == 0, proc.stderr[-5000:]
    return pickle.loads(out.read_bytes())


@pytest.mark.slow
@pytest.mark.parametrize("name", NAMES)
def test_restore_in_a_new_process_continues_exactly(tmp_path, name):
    ckpt = tmp_path / "ckpt"
    ref = _run(["reference", name, "3", str(HALF), str(ckpt), str(tmp_path / "a")])
    (tmp_path / "data.pkl").write_bytes(ref["data"])
    restored = _run(
        ["restore", str(ckpt), str(tmp_path / "data.pkl"), str(tmp_path / "b")]
    )
    _check(name, ref, restored)
