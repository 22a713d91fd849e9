"""The RSP policy module alone, from a checkpoint, acting greedily on a task."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from ray.rllib.core.columns import Columns

from rsp_rllib import RSPPolicyModule
from rsp_rllib import constants as C
from rsp_rllib.checkpoints import greedy_actions, load_module, module_path
from rsp_rllib.envs import RSPMultiAgentEnv
from tests.reliability.ckpt_tools import small_config


def _greedy(module, obs: dict, agents: list[str]) -> np.ndarray:
    """The batch a user would otherwise build by hand (the agent-index column)."""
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
            helper = greedy_actions(module, obs, agents)
            assert helper == dict(zip(agents, actions.tolist(), strict=True))
            # A subset of agents, in another order: indices follow agent_ids.
            sub = greedy_actions(module, {a: obs[a] for a in agents[::-1][:2]}, agents)
            assert sub == {a: helper[a] for a in agents[::-1][:2]}
            obs, rewards, terms, truncs, _ = env.step(
                dict(zip(agents, actions.tolist(), strict=True))
            )
            team_return += float(np.mean(list(rewards.values())))
            steps += 1
            done = terms["__all__"] or truncs["__all__"]
    finally:
        algo.stop()
    assert steps == 25 and np.isfinite(team_return)


def _saved(name: str, folder) -> None:
    """An untrained ``name`` algorithm saved to ``folder``."""
    algo = small_config(name, seed=0).build_algo()
    try:
        algo.save_to_path(folder)
    finally:
        algo.stop()


def test_module_path_names_the_modules_there(ray_start, tmp_path):
    _saved("mappo-rsp", tmp_path / "ckpt")
    assert module_path(tmp_path / "ckpt").name == C.SHARED_MODULE_ID
    with pytest.raises(FileNotFoundError, match=r"no module 'policy'.*\['shared'\]"):
        module_path(tmp_path / "ckpt", "policy")
    with pytest.raises(FileNotFoundError, match="is not an RLlib checkpoint folder"):
        load_module(tmp_path)


def test_greedy_actions_of_a_qmix_module_and_bad_agents(ray_start, tmp_path):
    _saved("qmix-rsp", tmp_path / "ckpt")
    module = load_module(tmp_path / "ckpt")
    env = RSPMultiAgentEnv({"env": "builtin/distinct_roles"})
    agents = list(env.possible_agents)
    obs, _ = env.reset(seed=3)
    with pytest.raises(ValueError, match="is recurrent: pass state"):
        greedy_actions(module, obs, agents)
    state: dict = {}
    for _ in range(3):  # The GRU state is carried in `state` across steps.
        actions = greedy_actions(module, obs, agents, state=state)
        assert set(actions) == set(agents) == set(state)
        assert all(0 <= a < env.n_actions for a in actions.values())
        obs, *_ = env.step(actions)
    with pytest.raises(ValueError, match=r"agents \['nobody'\] are not in agent_ids"):
        greedy_actions(module, {"nobody": obs[agents[0]]}, agents)
