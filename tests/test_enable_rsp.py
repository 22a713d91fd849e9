"""enable_rsp on a user's own PettingZoo env and PPOConfig (nothing from our envs)."""

import functools

import gymnasium as gym
import numpy as np
import pytest
from pettingzoo import ParallelEnv
from ray.rllib.algorithms.ppo import PPOConfig
from ray.rllib.callbacks.callbacks import RLlibCallback
from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv
from ray.tune.registry import register_env

import rsp_rllib
from rsp_rllib import constants as C


class OddOneOut(ParallelEnv):
    """A user's env: 2 agents see the same noisy bit; agent i is paid for action i."""

    metadata = {"name": "odd_one_out_v0"}

    def __init__(self, episode_len: int = 10):
        self.possible_agents = ["left", "right"]
        self.episode_len = episode_len
        self._rng = np.random.default_rng()

    @functools.cache  # noqa: B019 - spaces are constant per env
    def observation_space(self, agent):
        return gym.spaces.Box(-2.0, 2.0, (3,), np.float32)

    @functools.cache  # noqa: B019
    def action_space(self, agent):
        return gym.spaces.Discrete(2)

    def _obs(self):
        base = self._rng.normal(size=3).astype(np.float32) * 0.1
        return {a: base.copy() for a in self.agents}

    def reset(self, seed=None, options=None):
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self.agents = list(self.possible_agents)
        self._t = 0
        return self._obs(), {a: {} for a in self.agents}

    def step(self, actions):
        self._t += 1
        r = float(actions["left"] == 0) + float(actions["right"] == 1)
        done = self._t >= self.episode_len
        out = (
            self._obs(),
            {a: r / 2 for a in self.agents},
            {a: False for a in self.agents},
            {a: done for a in self.agents},
            {a: {} for a in self.agents},
        )
        if done:
            self.agents = []
        return out


def make_odd_one_out(cfg):
    return ParallelPettingZooEnv(OddOneOut(**cfg))


def user_config() -> PPOConfig:
    # Registered here, as a user script would before building its config (Ray
    # clears Tune's registry when an earlier test module shuts Ray down).
    register_env("odd_one_out", make_odd_one_out)
    return (
        PPOConfig()
        .environment("odd_one_out", env_config={"episode_len": 10})
        .multi_agent(policies={"p"}, policy_mapping_fn=lambda aid, ep, **kw: "p")
        .training(train_batch_size_per_learner=400, minibatch_size=200, num_epochs=2)
        .rl_module(model_config={"fcnet_hiddens": [32, 32]})
        .env_runners(num_env_runners=0, num_envs_per_env_runner=2)
        .debugging(seed=0)
    )


def test_enable_rsp_revises_a_foreign_config_and_trains(ray_start):
    base = user_config()
    config = rsp_rllib.enable_rsp(base, beta=0.05, tau=0.1, gamma=0.2)
    assert base.learner_config_dict == {}  # The user's config is untouched.
    algo = config.build_algo()
    try:
        module = algo.get_module("p")
        assert isinstance(module, rsp_rllib.RSPPolicyModule)
        assert module.cfg["hidden"] == [32, 32]  # Same widths as the user asked for.
        result = algo.train()
    finally:
        algo.stop()
    learner = result["learners"]["p"]
    assert C.PREF_LOSS in learner and C.GATE_MEAN_AGENT.format(1) in learner
    assert learner[C.PREF_TAU_MEAN] == pytest.approx(0.1)


def test_enable_rsp_bad_inputs():
    with pytest.raises(ValueError, match="RSP beta must be >= 0, got -1"):
        rsp_rllib.enable_rsp(user_config(), beta=-1)
    with pytest.raises(TypeError, match="unknown RSP option"):
        rsp_rllib.enable_rsp(user_config(), btea=0.1)
    two = user_config().multi_agent(
        policies={"a", "b"}, policy_mapping_fn=lambda aid, ep, **kw: "a"
    )
    with pytest.raises(ValueError, match="single policy"):
        rsp_rllib.enable_rsp(two)
    with pytest.raises(ValueError, match="multi-agent config"):
        rsp_rllib.enable_rsp(PPOConfig().environment("CartPole-v1"))
    with pytest.raises(ValueError, match=r"n_agents=3\) do not match"):
        rsp_rllib.enable_rsp(user_config(), agent_ids=["left", "right", "middle"])
    with pytest.raises(TypeError, match="needs a PPOConfig"):
        rsp_rllib.enable_rsp(object())


class UserCallback(RLlibCallback):
    """A user's own callback, which enable_rsp must keep."""

    def on_episode_end(self, *, metrics_logger=None, **kwargs):
        metrics_logger.log_value("user/episodes", 1, reduce="sum")


def test_enable_rsp_changes_only_rsp_and_adds_rsa(ray_start):
    base = user_config().callbacks(UserCallback)
    config = rsp_rllib.enable_rsp(base)
    algo = config.build_algo()
    try:
        module = algo.get_module("p")
        # The shared network sees what the user's default module saw: no agent ID.
        assert module.cfg["agent_id_onehot"] is False
        learner = algo.learner_group._learner
        assert len(learner.get_optimizers_for_module("p")) == 1  # PPO's one Adam.
        result = algo.train()
    finally:
        algo.stop()
    runners = result["env_runners"]
    assert C.RSA_EPISODE_MEAN in runners and C.OBS_SIM_MEAN in runners
    assert runners["user/episodes"] > 0  # The user's callback still runs.
    assert C.GATE_TARGET_CORR in result["learners"]["p"]
    opted = rsp_rllib.enable_rsp(base, shared_agent_id=True, separate_optimizers=True)
    algo = opted.build_algo()
    try:
        assert algo.get_module("p").cfg["agent_id_onehot"] is True
        learner = algo.learner_group._learner
        assert len(learner.get_optimizers_for_module("p")) == 2
    finally:
        algo.stop()


def test_tune_grid_over_beta_on_a_users_config(ray_start, tmp_path):
    from ray import tune
    from ray.rllib.algorithms.ppo import PPO

    config = rsp_rllib.enable_rsp(user_config(), beta=tune.grid_search([0.0, 0.5]))
    results = tune.Tuner(
        PPO,
        param_space=config,
        run_config=tune.RunConfig(
            storage_path=str(tmp_path), stop={"training_iteration": 1}, verbose=0
        ),
    ).fit()
    assert not results.errors
    betas = sorted(
        r.config["learner_config_dict"][C.RSP_LEARNER_CONFIG_KEY]["beta"]
        for r in results
    )
    assert betas == [0.0, 0.5]
    for r in results:
        assert f"learners/p/{C.PREF_LOSS}" in r.metrics_dataframe.columns


def test_search_space_values_are_checked_before_tune_runs():
    from ray import tune

    with pytest.raises(ValueError, match="RSP beta must be >= 0, got -1"):
        rsp_rllib.enable_rsp(user_config(), beta=tune.grid_search([0.1, -1]))
    with pytest.raises(ValueError, match=r"gamma .*> 0, got 0"):
        rsp_rllib.enable_rsp(user_config(), gamma=tune.uniform(0, 1))
    with pytest.raises(ValueError, match=r"\['gate'\] cannot be Tune search spaces"):
        rsp_rllib.enable_rsp(user_config(), gate=tune.choice(["learned", "none"]))
