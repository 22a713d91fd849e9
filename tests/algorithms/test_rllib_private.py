"""Pins every private RLlib name ``rsp_rllib.algorithms.rllib_private`` reads
against the pinned Ray version: an upgrade that renames one fails here."""

from __future__ import annotations

import ray
from ray.rllib.algorithms.ppo import PPOConfig
from ray.rllib.connectors.connector_pipeline_v2 import ConnectorPipelineV2

from rsp_rllib import MAPPOConfig
from rsp_rllib.algorithms.rllib_private import (
    learner_connector,
    registered_env_creator,
    user_connector_factories,
)
from rsp_rllib.connectors import AgentIndexConnector


def test_pinned_ray_version():
    # The names below are RLlib 2.60's; setup.cfg pins the exact version.
    assert ray.__version__ == "2.60.0"


def test_user_connector_factories_are_where_the_public_setters_put_them():
    def e2m(env=None, spaces=None, device=None):
        return []

    def m2e(env=None, spaces=None, device=None):
        return []

    def lc(obs=None, act=None):
        return []

    config = PPOConfig().env_runners(
        env_to_module_connector=e2m, module_to_env_connector=m2e
    )
    config.learners(learner_connector=lc)
    assert user_connector_factories(config) == {
        "env_to_module": e2m,
        "module_to_env": m2e,
        "learner": lc,
    }
    assert set(user_connector_factories(PPOConfig()).values()) == {None}


def test_registered_env_creator():
    def creator(ctx):
        raise AssertionError("not called")

    ray.tune.register_env("rsp-private-pin", creator)
    got = registered_env_creator("rsp-private-pin")  # The registry stores a copy.
    assert callable(got) and got.__name__ == "creator"
    assert registered_env_creator("rsp-private-none") is None


def test_built_pipelines_put_ours_first_then_the_users_then_rllibs(ray_start):
    """MAPPOConfig builds RLlib's own pipelines and prepends its pieces (public
    ConnectorPipelineV2.prepend), leaving the user's factory on the config; the
    learner reaches its pipeline through ``learner_connector``."""

    class Mine(AgentIndexConnector):
        pass

    def users(*args, **kwargs):
        return [Mine(agent_ids=["agent_0"])]

    config = (
        MAPPOConfig()
        .task("builtin/same_action")
        .env_runners(num_env_runners=0, env_to_module_connector=users)
        .learners(learner_connector=users)
        .rsp(beta=0.1)
    )
    config.array_env = False  # RLlib's sampling loop: it runs the user's pieces.
    algo = config.build_algo()
    try:
        e2m = config.build_env_to_module_connector(env=algo.env_runner.env)
        names = [type(c).__name__ for c in e2m.connectors]
        assert names[:2] == ["AgentIndexConnector", "Mine"]
        assert "BatchIndividualItems" in names[2:]
        pipeline = learner_connector(algo.learner_group._learner)
        assert isinstance(pipeline, ConnectorPipelineV2)
        kinds = [type(c).__name__ for c in pipeline.connectors]
        # PPOLearner.build() puts RLlib's one-timestep piece in front of them all.
        assert kinds[:4] == [
            "AddOneTsToEpisodesAndTruncate",
            "AgentIndexConnector",
            "PreferenceTargetConnector",
            "Mine",
        ]
    finally:
        algo.stop()
    assert user_connector_factories(config)["env_to_module"] is users
    assert user_connector_factories(config)["learner"] is users


def test_the_time_dim_piece_has_what_its_fast_subclass_reads():
    from ray.rllib.connectors.common.add_time_dim_to_batch_and_zero_pad import (
        AddTimeDimToBatchAndZeroPad,
    )

    assert AddTimeDimToBatchAndZeroPad(as_learner_connector=True)._as_learner_connector
    assert not AddTimeDimToBatchAndZeroPad()._as_learner_connector
    assert callable(AddTimeDimToBatchAndZeroPad._get_max_seq_len)


def test_the_rewards_space_is_the_one_episodes_give_their_rewards():
    from ray.rllib.env.single_agent_episode import SingleAgentEpisode

    from rsp_rllib.algorithms.rllib_private import rewards_box_space

    episode = SingleAgentEpisode(observations=[0, 1], actions=[0], rewards=[1.0])
    assert episode.rewards.space is rewards_box_space()
