"""Every bad input a user can type gets a clear error naming the value (one list)."""

import gymnasium as gym
import numpy as np
import pytest
from pettingzoo import ParallelEnv

from rsp_rllib import IndividualPolicyModule, MAPPOConfig, RSPOptions
from rsp_rllib.cli import main
from rsp_rllib.envs import UnknownTaskError


class NoStateEnv(ParallelEnv):
    """A PettingZoo env without a global state."""

    metadata = {"name": "no_state"}

    def __init__(self):
        self.possible_agents = ["a", "b"]

    def observation_space(self, agent):
        return gym.spaces.Box(-1, 1, (2,), np.float32)

    def action_space(self, agent):
        return gym.spaces.Discrete(2)

    def reset(self, seed=None, options=None):
        self.agents = list(self.possible_agents)
        return {a: np.zeros(2, np.float32) for a in self.agents}, {
            a: {} for a in self.agents
        }

    def step(self, actions):
        raise NotImplementedError


def no_state_env(env_config):
    return NoStateEnv()


CASES = [
    (
        "unknown task",
        lambda: MAPPOConfig().task("nope/task"),
        UnknownTaskError,
        r"'nope/task'.*builtin/distinct_roles",
    ),
    (
        "bad import path",
        lambda: MAPPOConfig().task("no_such_module_x:factory"),
        ValueError,
        "no_such_module_x",
    ),
    (
        "beta < 0",
        lambda: MAPPOConfig().rsp(beta=-0.5),
        ValueError,
        "beta must be >= 0, got -0.5",
    ),
    (
        "beta nan",
        lambda: RSPOptions(beta=float("nan")),
        ValueError,
        "beta must be a finite number",
    ),
    (
        "gamma <= 0",
        lambda: MAPPOConfig().rsp(gamma=0.0),
        ValueError,
        r"gamma \(smooth-step width\) must be > 0, got 0.0",
    ),
    (
        "tau inf",
        lambda: MAPPOConfig().rsp(tau=float("inf")),
        ValueError,
        "tau must be a finite number or None, got inf",
    ),
    (
        "unknown gate",
        lambda: MAPPOConfig().rsp(gate="soft"),
        ValueError,
        r"gate must be one of \('learned', 'none'\), got 'soft'",
    ),
    (
        "unknown sharing mode",
        lambda: MAPPOConfig().sharing("partial"),
        ValueError,
        "sharing mode must be one of .* got 'partial'",
    ),
    (
        "bad hidden",
        lambda: MAPPOConfig().network(hidden=[0]),
        ValueError,
        r"hidden must be positive widths, got \[0\]",
    ),
    (
        "agent count mismatch",
        lambda: (
            MAPPOConfig()
            .task("builtin/same_action")
            .sharing(agent_ids=["agent_0", "agent_1"])
            .validate()
        ),
        ValueError,
        r"n_agents=2\) do not match the env's possible_agents",
    ),
    (
        "env agent count vs env_config",
        lambda: MAPPOConfig().task("builtin/same_action", {"n_agents": 1}).validate(),
        ValueError,
        "n_agents",
    ),
    (
        "missing global state",
        lambda: MAPPOConfig().task(f"{__name__}:no_state_env").validate(),
        ValueError,
        "needs a global state",
    ),
    (
        "unknown trunk",
        lambda: MAPPOConfig().network(trunk="lstm"),
        ValueError,
        "trunk must be 'mlp' or 'gru', got 'lstm'",
    ),
    (
        "gru for no sharing",
        lambda: IndividualPolicyModule(
            observation_space=gym.spaces.Box(-1, 1, (2,), np.float32),
            action_space=gym.spaces.Discrete(2),
            model_config={"n_agents": 2, "trunk": "gru"},
        ),
        ValueError,
        "trunk='gru' is not available for IndividualPolicyModule",
    ),
    (
        "unknown env_config key",
        lambda: MAPPOConfig().task("builtin/same_action", {"n_agnets": 4}).validate(),
        (TypeError, ValueError),
        "n_agnets",
    ),
]


@pytest.mark.parametrize("what,fn,exc,match", CASES, ids=[c[0] for c in CASES])
def test_bad_input_is_a_clear_error(what, fn, exc, match):
    with pytest.raises(exc, match=match):
        fn()


def test_without_centralized_critic_a_stateless_env_is_fine():
    cfg = MAPPOConfig().sharing(centralized_critic=False)
    cfg.task(f"{__name__}:no_state_env")
    assert cfg.get_agent_ids() == ["a", "b"]


CLI_CASES = [
    (
        ["train", "--algo", "ppo-x", "--env", "builtin/same_action"],
        "unknown algorithm 'ppo-x'",
    ),
    (["train", "--algo", "mappo", "--env", "nope/x"], "Unknown task 'nope/x'"),
    (
        [
            "train",
            "--algo",
            "mappo",
            "--env",
            "builtin/same_action",
            "--env-config",
            "n_agents",
        ],
        "--env-config expects key=value, got 'n_agents'",
    ),
    (
        [
            "train",
            "--algo",
            "mappo",
            "--env",
            "builtin/same_action",
            "--eval-every",
            "-5",
        ],
        "--eval-every must be >= 0, got -5",
    ),
]


@pytest.mark.parametrize(
    "argv,message", CLI_CASES, ids=["algo", "task", "env-config", "eval-every"]
)
def test_cli_bad_names_exit_2_with_message(argv, message, capsys):
    assert main(argv) == 2
    assert message in capsys.readouterr().err


@pytest.mark.parametrize(
    "argv,message",
    [
        (["--beta", "-1"], "--beta must be >= 0, got -1"),
        (["--steps", "0"], "expected an integer >= 1, got 0"),
        (["--eval-every", "x"], "invalid int value"),
    ],
)
def test_cli_bad_numbers(argv, message, capsys):
    with pytest.raises(SystemExit) as e:
        main(["train", "--algo", "mappo-rsp", "--env", "builtin/same_action", *argv])
    assert e.value.code == 2
    assert message in capsys.readouterr().err


def test_beta_on_a_non_rsp_variant_is_refused():
    from rsp_rllib.train import run_training

    with pytest.raises(ValueError, match="--beta applies to RSP variants only"):
        run_training(
            algo="mappo",
            env="builtin/same_action",
            steps=10,
            seed=0,
            out=None,
            beta=0.1,
        )
