"""Checkpoint round trips: configs, exact state digests, a deterministic update.

Also a small command line, so that the reference run and the restored run each
have a process of their own (the slow test runs both with the same
``PYTHONHASHSEED``: RLlib orders the rows of PPO's train batch by iterating a set
of agent ids, so the minibatches, and with them the exact weights, depend on the
process's hash seed):

    python -m tests.reliability.ckpt_tools reference NAME SEED HALF CKPT OUT
    python -m tests.reliability.ckpt_tools restore CKPT DATA OUT

What a checkpoint cannot make equal, and is therefore not compared: the sampling
random streams (torch's global generator used for action sampling, each env's own
RNG and, for PPO, the episodes in progress inside the vector env) are not part of
an RLlib checkpoint; a restored run re-seeds its env runner from the config seed.
So the episodes sampled after a restore differ from an uninterrupted run's, and so
does every metric computed from them. Everything else is compared exactly.
"""

from __future__ import annotations

import os
import pickle
import random
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import torch
from ray.rllib.utils.metrics import (
    NUM_ENV_STEPS_SAMPLED_LIFETIME,
    NUM_EPISODES_LIFETIME,
)

from rsp_rllib import constants as C
from rsp_rllib.algorithms.registry import get_algorithm

#: Seed of the random streams of :func:`fixed_update` (minibatch shuffling).
UPDATE_SEED = 1234
#: Learner-state parts compared exactly (metrics loggers hold timers: left out).
LEARNER_PARTS = ("rl_module", "optimizer", "rsp_learner_connector", "qmix_learner")


def small_config(name: str, seed: int = 0, task: str = "builtin/distinct_roles"):
    """A small, fast config of a registered algorithm on a built-in task (CPU)."""
    config = get_algorithm(name).build(None).task(task).debugging(seed=seed)
    if get_algorithm(name).base == "qmix":
        return (
            config.training(train_batch_episodes=16, replay_capacity=200)
            .env_runners(num_envs_per_env_runner=4)
            .reporting(min_sample_timesteps_per_iteration=500)
        )
    return config.training(
        train_batch_size_per_learner=500, minibatch_size=250, num_epochs=2
    ).env_runners(num_envs_per_env_runner=4)


def flatten(tree: Any, prefix: str = "") -> dict[str, Any]:
    """Nested dicts / lists of tensors, arrays and scalars -> ``{path: value}``.

    Tensors become numpy arrays; tuples and lists are indexed.
    """
    out: dict[str, Any] = {}
    if isinstance(tree, dict):
        for k in sorted(tree, key=str):
            out.update(flatten(tree[k], f"{prefix}/{k}"))
    elif isinstance(tree, (list, tuple)):
        for i, v in enumerate(tree):
            out.update(flatten(v, f"{prefix}[{i}]"))
    elif torch.is_tensor(tree):
        out[prefix] = tree.detach().cpu().numpy().copy()
    elif isinstance(tree, np.ndarray):
        out[prefix] = tree.copy()
    else:
        out[prefix] = tree
    return out


def _is_qmix(algo: Any) -> bool:
    return hasattr(algo, "replay")


def state_digest(algo: Any) -> dict[str, Any]:
    """Everything a restore must bring back, flattened (see the module docstring).

    Learner: module weights (QMIX: with target networks and mixer), optimizer
    state, learner-connector state (RSP's tau history), QMIX learner state; the
    env runner's lifetime env steps (QMIX's epsilon is a function of it) and
    connector states; the algorithm's iteration and QMIX's own state (replay
    contents, write position, sampling RNG, update credit).
    """
    state = algo.get_state()
    learner = state["learner_group"]["learner"]
    digest = flatten({k: learner[k] for k in LEARNER_PARTS if k in learner}, "learner")
    runner = state["env_runner"]
    digest.update(
        flatten(
            {
                k: runner[k]
                for k in (
                    NUM_ENV_STEPS_SAMPLED_LIFETIME,
                    "env_to_module_connector",
                    "module_to_env_connector",
                )
                if k in runner
            },
            "env_runner",
        )
    )
    digest["training_iteration"] = state["training_iteration"]
    if "qmix" in state:
        digest.update(flatten(state["qmix"], "qmix"))
    if _is_qmix(algo):
        module = algo.get_module(C.SHARED_MODULE_ID)
        digest["epsilon"] = module.epsilon_at(runner[NUM_ENV_STEPS_SAMPLED_LIFETIME])
    return digest


def assert_digests_equal(a: dict[str, Any], b: dict[str, Any]) -> None:
    """Exact equality of two :func:`state_digest` results, naming the first diff."""
    assert sorted(a) == sorted(b), sorted(set(a) ^ set(b))
    for key in a:
        va, vb = a[key], b[key]
        if isinstance(va, np.ndarray):
            np.testing.assert_array_equal(va, vb, err_msg=key)
        else:
            assert va == vb, (key, va, vb)


def module_weights(algo: Any) -> dict[str, np.ndarray]:
    """The learner's weights of every module (QMIX: agent network and mixer)."""
    learner = algo.learner_group._learner
    return {
        f"{mid}/{k}": v.detach().cpu().numpy().copy()
        for mid in learner.module.keys()
        for k, v in learner.module[mid].state_dict().items()
    }


def sample_fixed_data(algo: Any) -> Any:
    """Data for :func:`fixed_update`: MAPPO: freshly sampled episodes; QMIX: None.

    (QMIX's update data come from the restored replay buffer, whose contents and
    RNG are part of the checkpoint.)
    """
    if _is_qmix(algo):
        return None
    return algo.env_runner.sample(explore=True)


def fixed_update(algo: Any, data: Any) -> dict[str, Any]:
    """One learner update on the same data, with all random streams seeded.

    MAPPO: PPO's update (``num_epochs`` epochs of shuffled minibatches) on the
    episodes ``data``; QMIX: one update on a batch sampled from the replay buffer.

    Returns:
        ``{"weights": module_weights(algo), "batch": QMIX's sampled batch or
        None}``.
    """
    random.seed(UPDATE_SEED)
    np.random.seed(UPDATE_SEED)
    torch.manual_seed(UPDATE_SEED)
    config = algo.config
    steps = algo.metrics.peek(("env_runners", NUM_ENV_STEPS_SAMPLED_LIFETIME))
    batch_arrays = None
    if _is_qmix(algo):
        from rsp_rllib.algorithms.qmix import build_train_batch

        sample = algo.replay.sample(config.train_batch_episodes)
        batch_arrays = flatten(sample, "batch")
        algo.learner_group.update(
            batch=build_train_batch(sample),
            timesteps={
                NUM_ENV_STEPS_SAMPLED_LIFETIME: steps,
                NUM_EPISODES_LIFETIME: algo.replay.num_added,
            },
        )
    else:
        algo.learner_group.update(
            episodes=data,
            timesteps={NUM_ENV_STEPS_SAMPLED_LIFETIME: steps},
            num_epochs=config.num_epochs,
            minibatch_size=config.minibatch_size,
            shuffle_batch_per_epoch=config.shuffle_batch_per_epoch,
        )
    return {"weights": module_weights(algo), "batch": batch_arrays}


def after_train(result: dict[str, Any]) -> dict[str, Any]:
    """The counters of a ``train()`` result that must continue across a restore."""
    return {
        "training_iteration": result["training_iteration"],
        NUM_ENV_STEPS_SAMPLED_LIFETIME: result[NUM_ENV_STEPS_SAMPLED_LIFETIME],
    }


def _atomic_pickle(obj: Any, path: Path) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    with os.fdopen(fd, "wb") as f:
        pickle.dump(obj, f)
    os.replace(tmp, path)


def reference_run(name: str, seed: int, half: int, ckpt: Path) -> dict[str, Any]:
    """Trains ``half`` iterations, saves to ``ckpt``, then continues in place.

    Returns:
        ``{"digest", "data", "update", "train", "first_iteration"}``: the digest
        right after saving, the fixed-update data and result, and the counters
        of one more ``train()``.
    """
    algo = small_config(name, seed=seed).build_algo()
    try:
        first = [algo.train() for _ in range(half)]
        algo.save_to_path(ckpt)
        digest = state_digest(algo)
        data = sample_fixed_data(algo)
        data_bytes = pickle.dumps(data)
        update = fixed_update(algo, data)
        more = after_train(algo.train())
    finally:
        algo.stop()
    return {
        "digest": digest,
        "data": data_bytes,
        "update": update,
        "train": more,
        "first_iteration": first[-1]["training_iteration"],
    }


def restored_run(ckpt: Path, data_bytes: bytes) -> dict[str, Any]:
    """A NEW Algorithm from ``ckpt``: digest, the fixed update, one ``train()``.

    Checkpoints are pickles (loading one runs code): only the tests' own are
    loaded here.
    """
    from ray.rllib.algorithms.algorithm import Algorithm

    algo = Algorithm.from_checkpoint(ckpt)
    try:
        digest = state_digest(algo)
        update = fixed_update(algo, pickle.loads(data_bytes))
        more = after_train(algo.train())
    finally:
        algo.stop()
    return {"digest": digest, "update": update, "train": more}


def main(argv: list[str]) -> int:
    """``reference NAME SEED HALF CKPT OUT`` or ``restore CKPT DATA OUT``.

    Runs in its own process with its own small Ray instance; writes the result
    dict as a pickle to OUT (atomically).
    """
    import ray

    torch.set_num_threads(1)
    ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False)
    try:
        if argv[0] == "reference":
            name, seed, half, ckpt, out = argv[1:]
            result = reference_run(name, int(seed), int(half), Path(ckpt))
        elif argv[0] == "restore":
            ckpt, data_path, out = argv[1:]
            result = restored_run(Path(ckpt), Path(data_path).read_bytes())
        else:
            raise SystemExit(f"unknown command {argv[0]!r}: reference | restore")
    finally:
        ray.shutdown()
    _atomic_pickle(result, Path(out))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
