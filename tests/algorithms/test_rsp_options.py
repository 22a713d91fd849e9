import pytest

from rsp_rllib.algorithms.rsp_options import RSPOptions
from rsp_rllib.rl_modules.actor_critic import RSPPolicyModule


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"individual_hidden": 0}, "individual_hidden must be an int >= 1.*got 0"),
        ({"individual_hidden": 2.5}, "individual_hidden must be an int"),
        ({"individual_hidden": True}, "individual_hidden must be an int"),
        ({"individual_hidden": "64"}, "individual_hidden must be an int"),
        ({"individual_hidden": []}, r"widths must be ints >= 1, got \[\]"),
        ({"individual_hidden": [64, 0]}, "widths must be ints >= 1"),
        ({"individual_hidden": (64, True)}, "widths must be ints >= 1"),
        (
            {"individual_hidden": 16, "share_trunk": True},
            "individual_hidden=16 has no trunk",
        ),
        ({"individual_trunk": "lstm"}, "individual_trunk must be one of"),
        ({"individual_trunk": True}, "individual_trunk must be one of"),
        (
            {"individual_trunk": "mlp", "share_trunk": True},
            "individual_trunk='mlp' has no trunk to choose",
        ),
    ],
)
def test_bad_individual_hidden(changes, match):
    with pytest.raises(ValueError, match=match):
        RSPOptions().replace(**changes)


def test_individual_hidden_reaches_the_module_config():
    assert RSPOptions(individual_hidden=16).model_config()["individual_hidden"] == 16
    assert RSPOptions().model_config()["individual_hidden"] is None
    # Widths: stored as a tuple (the options are frozen), passed on as a list, and
    # the dict form round-trips.
    options = RSPOptions(individual_hidden=[64])
    assert options.individual_hidden == (64,)
    assert options.model_config()["individual_hidden"] == [64]
    assert RSPOptions.from_dict(options.to_dict()) == options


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


def test_individual_trunk_reaches_the_module_config():
    assert (
        RSPOptions(individual_trunk="mlp").model_config()["individual_trunk"] == "mlp"
    )
    assert RSPOptions().model_config()["individual_trunk"] is None


def _mappo_module(**model_config):
    import gymnasium as gym
    import numpy as np

    return RSPPolicyModule(
        observation_space=gym.spaces.Box(-1, 1, (5,), np.float32),
        action_space=gym.spaces.Discrete(3),
        model_config={"n_agents": 2, "hidden": [16, 16], **model_config},
    )


def test_mappo_mlp_individual_trunk_beside_a_gru_trunk():
    import torch

    from rsp_rllib.rl_modules.actor_critic import H_INDIVIDUAL, H_SHARED

    module = _mappo_module(trunk="gru", individual_trunk="mlp")
    assert set(module.get_initial_state()) == {H_SHARED}
    assert not any(
        isinstance(m, torch.nn.GRU) for m in module.individual_rest.modules()
    )
    obs = torch.randn(4, 3, 5)
    idx = torch.tensor([0, 1, 0, 1]).unsqueeze(1).expand(4, 3)
    state = {H_SHARED: torch.zeros(4, 16)}
    shared, individual, g, state_out = module.mixture_parts(obs, idx, state)
    assert individual.shape == (4, 3, 3) and set(state_out) == {H_SHARED}
    # Default: the individual trunk is of the shared trunk's kind.
    assert set(_mappo_module(trunk="gru").get_initial_state()) == {
        H_SHARED,
        H_INDIVIDUAL,
    }


def test_mappo_gru_individual_trunk_needs_a_recurrent_module():
    with pytest.raises(ValueError, match="individual_trunk='gru' needs a recurrent"):
        _mappo_module(individual_trunk="gru")
    with pytest.raises(ValueError, match="individual_trunk must be one of"):
        _mappo_module(individual_trunk="lstm")
