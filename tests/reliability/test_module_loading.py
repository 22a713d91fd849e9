"""The RSP policy module alone, from a checkpoint, acting greedily on a task."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from ray.rllib.core.columns import Columns

from rsp_rllib import RSPPolicyModule
from rsp_rllib import constants as C
from rsp_rllib.checkpoints import load_module, module_path
from rsp_rllib.envs import RSPMultiAgentEnv
from tests.reliability.ckpt_tools import small_config


def _greedy(module, obs: dict, agents: list[str]) -> np.ndarray:
    batch = {
        Columns.OBS: {
            key: torch.as_tensor(np.stack([obs[a][key] for a in agents]))
            for key in (C.OBS_KEY, C.ACTION_MASK_KEY, C.STATE_KEY)
        },
        C.AGENT_INDEX: torch.arange(len(agents)),
    }
    with torch.no_grad():
        out = module.forward_inference(batch)
    return out[Columns.ACTION_DIST_INPUTS].argmax(-1).numpy()


def test_rsp_module_from_checkpoint_acts_greedily(ray_start, tmp_path):
    algo = small_config("mappo-rsp", seed=0).build_algo()
    try:
        for _ in range(2):
            algo.train()
        algo.save_to_path(tmp_path / "ckpt")
        trained = algo.get_module(C.SHARED_MODULE_ID)
        # The module alone, as another project would load it (no Ray involved).
        module = load_module(tmp_path / "ckpt")
        assert isinstance(module, RSPPolicyModule)
        env = RSPMultiAgentEnv({"env": "builtin/distinct_roles"})
        agents = list(env.possible_agents)
        obs, _ = env.reset(seed=11)
        team_return, steps, done = 0.0, 0, False
        while not done:
            actions = _greedy(module, obs, agents)
            np.testing.assert_array_equal(actions, _greedy(trained, obs, agents))
            obs, rewards, terms, truncs, _ = env.step(
                dict(zip(agents, actions.tolist(), strict=True))
            )
            team_return += float(np.mean(list(rewards.values())))
            steps += 1
            done = terms["__all__"] or truncs["__all__"]
    finally:
        algo.stop()
    assert steps == 25 and np.isfinite(team_return)


def test_module_path_names_the_modules_there(ray_start, tmp_path):
    algo = small_config("mappo-rsp", seed=0).build_algo()
    try:
        algo.save_to_path(tmp_path / "ckpt")
    finally:
        algo.stop()
    assert module_path(tmp_path / "ckpt").name == C.SHARED_MODULE_ID
    with pytest.raises(FileNotFoundError, match=r"no module 'policy'.*\['shared'\]"):
        module_path(tmp_path / "ckpt", "policy")
    with pytest.raises(FileNotFoundError, match="is not an RLlib checkpoint folder"):
        load_module(tmp_path)
