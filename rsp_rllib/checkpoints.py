"""Loading checkpoints: the whole algorithm (resume) or the policy module alone.

Security: RLlib checkpoints are Python pickles (``class_and_ctor_args.pkl``,
``state.pkl``, ``module_state.pkl``, ...). Unpickling runs arbitrary code, so
**load only checkpoints you (or someone you trust) wrote**, from storage nobody
else can write to. Every loader here says so again.

* :func:`restore_algorithm` resumes training: ``Algorithm.from_checkpoint`` with
  the checkpoint's own config, or restores into an algorithm built from *your*
  config after checking that the two agree on what the saved state depends on
  (algorithm class, task, agents, module class and settings), with a clear error
  naming each difference instead of a torch size-mismatch deep in ``set_state``.
* :func:`load_module` loads one RLModule (e.g. the RSP policy, ``"shared"``) for
  inference in another project, without Ray or the env:
  ``RLModule.from_checkpoint`` on the module's folder.
"""

from __future__ import annotations

import os
import pickle
from pathlib import Path
from typing import Any

from rsp_rllib import constants as C

__all__ = [
    "IncompatibleCheckpointError",
    "checkpoint_config",
    "config_differences",
    "load_module",
    "module_path",
    "restore_algorithm",
]

#: Where RLlib keeps the learner's modules inside an algorithm checkpoint.
_MODULES_SUBDIR = ("learner_group", "learner", "rl_module")
_CTOR_FILE = "class_and_ctor_args.pkl"


class IncompatibleCheckpointError(ValueError):
    """The checkpoint was written by an algorithm with another structure."""


def _checkpoint_dir(path: str | os.PathLike) -> Path:
    path = Path(path)
    if not (path / _CTOR_FILE).is_file():
        raise FileNotFoundError(
            f"{str(path)!r} is not an RLlib checkpoint folder (no {_CTOR_FILE}); "
            "pass the folder given to Algorithm.save_to_path()"
        )
    # Absolute: RLlib reads checkpoints through pyarrow, which takes a relative
    # path for a URI without a scheme and fails.
    return path.resolve()


def module_path(
    checkpoint: str | os.PathLike, module_id: str = C.SHARED_MODULE_ID
) -> Path:
    """The folder of one module inside an algorithm checkpoint (or a module's own).

    Args:
        checkpoint: An algorithm checkpoint folder, or a module folder already.
        module_id: The module (this package's agent network: ``"shared"``).

    Raises:
        FileNotFoundError: If there is no such module, naming the ones there are.
    """
    root = _checkpoint_dir(checkpoint)
    modules = root.joinpath(*_MODULES_SUBDIR)
    if not modules.is_dir():
        return root  # Already a module (or a MultiRLModule) checkpoint.
    path = modules / module_id
    if not (path / _CTOR_FILE).is_file():
        there = sorted(p.name for p in modules.iterdir() if p.is_dir())
        raise FileNotFoundError(
            f"no module {module_id!r} in checkpoint {str(root)!r}; modules: {there}"
        )
    return path


def load_module(checkpoint: str | os.PathLike, module_id: str = C.SHARED_MODULE_ID):
    """Loads one RLModule for inference (``RLModule.from_checkpoint``), no Ray needed.

    Security: the checkpoint is unpickled, which can run arbitrary code: load only
    checkpoints you trust.

    Example (greedy actions of all agents at one step)::

        module = load_module("runs/rsp/checkpoint")
        out = module.forward_inference({
            "obs": {"obs": obs_nl, "action_mask": mask_nk},  # [n, L], [n, K]
            "rsp_agent_index": torch.arange(n),  # each row's agent position
        })
        actions = out["action_dist_inputs"].argmax(-1)  # [n]

    Args:
        checkpoint: An algorithm checkpoint folder, or the module's own folder.
        module_id: Which module of an algorithm checkpoint.

    Returns:
        The module, in eval mode.
    """
    from ray.rllib.core.rl_module.rl_module import RLModule

    module = RLModule.from_checkpoint(module_path(checkpoint, module_id))
    module.eval()
    return module


def greedy_actions(
    module: Any,
    obs: dict[Any, Any],
    agent_ids: Any,
    state: dict[Any, Any] | None = None,
) -> dict[Any, int]:
    """Greedy actions of all agents at one step, from one of this package's modules.

    Builds the batch the module expects (one row per agent, the agent-index column
    in ``agent_ids``' order) and takes the best available action: the argmax of the
    action logits (MAPPO modules) or of the Q-values over available actions (QMIX
    modules, whose ``forward_inference`` is greedy).

    Args:
        module: An RLModule of this package (e.g. from :func:`load_module`).
        obs: ``{agent: observation}`` for the agents acting now: a plain array, or
            the wrapper's dict (``{"obs": ..., "action_mask": ...[, "state": ...]}``).
            A plain array gets an all-ones action mask where the module expects one.
        agent_ids: The ordered agent ids the module was trained with (the env's
            ``possible_agents``).
        state: For a recurrent module (GRU trunks: QMIX's agent network, MAPPO
            with ``trunk="gru"``): a dict carried across the steps of an episode,
            ``{}`` at its start; updated in place with each agent's new state.

    Returns:
        ``{agent: action}``.

    Raises:
        ValueError: For an agent not in ``agent_ids``, or a recurrent module
            without ``state``.
    """
    import numpy as np
    import torch
    from ray.rllib.core.columns import Columns

    order = list(agent_ids)
    unknown = [a for a in obs if a not in order]
    if unknown:
        raise ValueError(f"agents {unknown} are not in agent_ids {order}")
    initial = module.get_initial_state()
    if initial and state is None:
        raise ValueError(
            f"{type(module).__name__} is recurrent: pass state={{}} at the start of "
            "an episode and the same dict at every step"
        )
    agents = list(obs)
    space = module.observation_space
    dict_space = hasattr(space, "spaces")
    rows = []
    for a in agents:
        o = obs[a]
        if dict_space and not isinstance(o, dict):
            o = {C.OBS_KEY: o}
        if dict_space and C.ACTION_MASK_KEY in space.spaces:
            o.setdefault(
                C.ACTION_MASK_KEY, np.ones(space[C.ACTION_MASK_KEY].shape, np.float32)
            )
        rows.append(o)
    if dict_space:
        batch_obs = {
            k: torch.as_tensor(np.stack([np.asarray(r[k], np.float32) for r in rows]))
            for k in rows[0]
        }
    else:
        batch_obs = torch.as_tensor(np.stack([np.asarray(r, np.float32) for r in rows]))
    batch = {
        Columns.OBS: batch_obs,
        C.AGENT_INDEX: torch.tensor([order.index(a) for a in agents]),
    }
    if initial:
        batch[Columns.STATE_IN] = {
            k: torch.stack([state.get(a, initial)[k] for a in agents]) for k in initial
        }
    if initial and getattr(module, "recurrent", False) and hasattr(module, "critic"):
        # MAPPO's GRU modules read [B, T, ...] sequences: one step each.
        batch[Columns.OBS] = (
            {k: v.unsqueeze(1) for k, v in batch_obs.items()}
            if dict_space
            else batch_obs.unsqueeze(1)
        )
        batch[C.AGENT_INDEX] = batch[C.AGENT_INDEX].unsqueeze(1)
    if getattr(module, "cfg", {}).get("obs_last_action"):  # QMIX: previous action.
        batch[C.LAST_ACTION] = torch.tensor(
            [state.get(a, {}).get("last_action", -1) for a in agents]
        )
    with torch.no_grad():
        out = module.forward_inference(batch)
    if Columns.ACTIONS in out:
        actions = out[Columns.ACTIONS]
    else:
        actions = out[Columns.ACTION_DIST_INPUTS].argmax(-1)
    actions = actions.reshape(-1)
    if initial:
        for i, a in enumerate(agents):
            state[a] = {k: v[i] for k, v in out[Columns.STATE_OUT].items()}
            state[a]["last_action"] = int(actions[i])
    return {a: int(x) for a, x in zip(agents, actions.tolist(), strict=True)}


def checkpoint_config(checkpoint: str | os.PathLike) -> tuple[type, Any]:
    """``(algorithm class, AlgorithmConfig)`` stored in an algorithm checkpoint.

    Security: unpickles the checkpoint's ``class_and_ctor_args.pkl``; load only
    checkpoints you trust.
    """
    root = _checkpoint_dir(checkpoint)
    with open(root / _CTOR_FILE, "rb") as f:
        info = pickle.load(f)
    args, _ = info["ctor_args_and_kwargs"]
    config = args[0] if isinstance(args, (list, tuple)) and args else None
    if isinstance(config, dict):  # Algorithm checkpoints store config.get_state().
        from ray.rllib.algorithms.algorithm_config import AlgorithmConfig

        config = AlgorithmConfig.from_state(config)
    return info["class"], config


def _structure(config: Any) -> dict[str, Any]:
    """What the saved state's shapes depend on (compared by restore_algorithm)."""
    out: dict[str, Any] = {"algorithm": getattr(config, "algo_class", None)}
    for name in ("task_name", "_task_env_config", "mixer", "mixer_config"):
        if hasattr(config, name):
            out[name.lstrip("_")] = getattr(config, name)
    if hasattr(config, "get_agent_ids") and getattr(config, "env", None) is not None:
        out["agent_ids"] = config.get_agent_ids()
    if hasattr(config, "module_class_and_config"):
        cls, model_config = config.module_class_and_config()
        out["module_class"] = cls
        out["model_config"] = model_config
    return out


def config_differences(saved: Any, config: Any) -> list[str]:
    """Human-readable differences ``"field: checkpoint X, config Y"`` (empty: ok)."""
    a, b = _structure(saved), _structure(config)
    diffs = []
    for key in sorted(set(a) | set(b)):
        va, vb = a.get(key, "<unset>"), b.get(key, "<unset>")
        if va != vb:
            diffs.append(f"{key}: checkpoint {va!r}, config {vb!r}")
    return diffs


def restore_algorithm(checkpoint: str | os.PathLike, config: Any | None = None):
    """Resumes an algorithm from a checkpoint written by ``save_to_path``.

    Security: checkpoints are pickles; loading one can run arbitrary code. Load
    only checkpoints you trust.

    Args:
        checkpoint: The checkpoint folder.
        config: None: rebuild with the checkpoint's own config
            (``Algorithm.from_checkpoint``). Else an ``AlgorithmConfig`` (e.g. with
            other resources or a new ``lr``): it must agree with the checkpoint's
            config on algorithm class, task and env_config, agent ids, module
            class and model_config (and QMIX's mixer).

    Returns:
        The restored Algorithm (call ``train()`` to continue).

    Raises:
        IncompatibleCheckpointError: If ``config`` disagrees with the checkpoint,
            listing every difference.
    """
    root = _checkpoint_dir(checkpoint)
    if config is None:
        from ray.rllib.algorithms.algorithm import Algorithm

        return Algorithm.from_checkpoint(root)
    _, saved = checkpoint_config(root)
    if saved is None:
        raise IncompatibleCheckpointError(
            f"checkpoint {str(root)!r} holds no AlgorithmConfig (not an Algorithm "
            "checkpoint?)"
        )
    diffs = config_differences(saved, config)
    if diffs:
        raise IncompatibleCheckpointError(
            f"checkpoint {str(root)!r} was written with an incompatible config: "
            + "; ".join(diffs)
            + ". Restore with the checkpoint's own config (config=None) or build "
            "the same structure."
        )
    algo = config.build_algo()
    algo.restore_from_path(root)
    return algo
