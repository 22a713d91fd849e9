import pytest

from rsp_rllib.algorithms.rsp_options import RSPOptions
from rsp_rllib.rl_modules.actor_critic import RSPPolicyModule


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"individual_hidden": 0}, "individual_hidden must be >= 1, got 0"),
        ({"individual_hidden": 2.5}, "individual_hidden must be an int"),
        ({"individual_hidden": True}, "individual_hidden must be an int"),
        (
            {"individual_hidden": 16, "share_trunk": True},
            "individual_hidden=16 has no trunk",
        ),
    ],
)
def test_bad_individual_hidden(changes, match):
    with pytest.raises(ValueError, match=match):
        RSPOptions().replace(**changes)


def test_individual_hidden_reaches_the_module_config():
    assert RSPOptions(individual_hidden=16).model_config()["individual_hidden"] == 16
    assert RSPOptions().model_config()["individual_hidden"] is None


def test_mappo_individual_trunk_takes_one_width_for_every_layer():
    import gymnasium as gym
    import numpy as np

    module = RSPPolicyModule(
        observation_space=gym.spaces.Box(-1, 1, (5,), np.float32),
        action_space=gym.spaces.Discrete(3),
        model_config={"n_agents": 2, "hidden": [32, 32], "individual_hidden": 8},
    )
    # [32, 32] shared, [8, 8] individual: first layers fused (shared, individual,
    # gate), then the individual trunk's second layer 8 -> 8.
    assert module.shared.input_layer.out_dims == [32, 8, 32]
    rest = [m for m in module.individual_rest.modules() if hasattr(m, "out_features")]
    assert [(m.in_features, m.out_features) for m in rest] == [(8, 8)]
