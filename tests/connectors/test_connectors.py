"""The agent-index and preference-target pieces inside RLlib's real pipelines."""

import gymnasium as gym
import numpy as np
import pytest
from ray.rllib.env.multi_agent_episode import MultiAgentEpisode

from rsp_rllib import MAPPOConfig
from rsp_rllib import constants as C
from rsp_rllib.connectors import AgentIndexConnector, PreferenceTargetConnector
from rsp_rllib.metrics import observation_similarity
from rsp_rllib.nn import smooth_step

AGENTS = ["agent_0", "agent_1", "agent_2"]
L, K = 4, 3


def obs_space():
    return gym.spaces.Dict(
        {
            C.OBS_KEY: gym.spaces.Box(-np.inf, np.inf, (L,), np.float32),
            C.ACTION_MASK_KEY: gym.spaces.Box(0.0, 1.0, (K,), np.float32),
            C.STATE_KEY: gym.spaces.Box(-np.inf, np.inf, (3 * L,), np.float32),
        }
    )


def make_episode(rng, t_len, dead_from=None):
    """Episode whose obs[0] is the agent's index, so rows can be traced back.

    ``dead_from``: agent_2's info says ``alive=False`` from that timestep on.
    """

    def info(t):
        dead = dead_from is not None and t >= dead_from
        return {
            a: ({C.INFO_ALIVE_KEY: False} if dead and a == "agent_2" else {})
            for a in AGENTS
        }

    def obs(t):
        out = {}
        for i, aid in enumerate(AGENTS):
            o = rng.normal(size=L).astype(np.float32)
            o[0] = i
            out[aid] = {
                C.OBS_KEY: o,
                C.ACTION_MASK_KEY: np.ones(K, np.float32),
                C.STATE_KEY: np.zeros(3 * L, np.float32),
            }
        return out

    ep = MultiAgentEpisode(
        observation_space=gym.spaces.Dict({a: obs_space() for a in AGENTS}),
        action_space=gym.spaces.Dict({a: gym.spaces.Discrete(K) for a in AGENTS}),
        agent_to_module_mapping_fn=lambda aid, episode: C.SHARED_MODULE_ID,
    )
    ep.add_env_reset(observations=obs(0), infos=info(0))
    for t in range(t_len):
        ep.add_env_step(
            observations=obs(t + 1),
            infos=info(t + 1),
            actions={a: int(rng.integers(K)) for a in AGENTS},
            rewards={a: 1.0 for a in AGENTS},
            extra_model_outputs={a: {} for a in AGENTS},
            truncateds={
                "__all__": t == t_len - 1,
                **{a: t == t_len - 1 for a in AGENTS},
            },
        )
    return ep


@pytest.fixture
def config():
    cfg = MAPPOConfig().task("builtin/distinct_roles").rsp(tau=0.5, gamma=2.0)
    cfg.sharing(agent_ids=AGENTS)
    return cfg


def run_learner_pipeline(config, episodes):
    pipeline = config.build_learner_connector(
        gym.spaces.Dict({a: obs_space() for a in AGENTS}),
        gym.spaces.Dict({a: gym.spaces.Discrete(K) for a in AGENTS}),
    )
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModule

    module = config.get_multi_rl_module_spec(
        spaces={C.SHARED_MODULE_ID: (obs_space(), gym.spaces.Discrete(K))}
    ).build()
    assert isinstance(module, MultiRLModule)
    for ep in episodes:
        ep.to_numpy()
    return pipeline(
        rl_module=module, batch={}, episodes=episodes, explore=False, shared_data={}
    )


def test_learner_columns_line_up_with_observation_rows(config):
    rng = np.random.default_rng(0)
    episodes = [make_episode(rng, t) for t in (5, 7, 3)]
    batch = run_learner_pipeline(config, episodes)[C.SHARED_MODULE_ID]
    obs = np.asarray(batch["obs"][C.OBS_KEY])
    idx = np.asarray(batch[C.AGENT_INDEX])
    assert idx.shape == (3 * (5 + 7 + 3),)
    np.testing.assert_array_equal(idx, obs[:, 0].astype(int))


def episode_obs(episode, t_len):
    """The raw observations ``[T, n, L]`` of one test episode."""
    return np.stack(
        [
            np.stack(
                [
                    episode.agent_episodes[a].get_observations(t)[C.OBS_KEY]
                    for a in AGENTS
                ]
            )
            for t in range(t_len)
        ]
    )


def reference_spread(obs, alive):
    """x^t by the spec's words, in plain numpy (float64)."""
    w = alive.astype(np.float64)
    flat, fw = obs.reshape(-1, obs.shape[-1]), w.reshape(-1)
    mean = (flat * fw[:, None]).sum(0) / fw.sum()
    sigma = np.sqrt((((flat - mean) ** 2) * fw[:, None]).sum(0) / fw.sum())
    keep = sigma > 1e-6
    n = w.sum(1, keepdims=True)
    m = (obs * w[..., None]).sum(1) / n
    spread = np.sqrt((((obs - m[:, None]) ** 2) * w[..., None]).sum(1) / n)
    return (spread[:, keep] / sigma[keep]).mean(-1)


def test_preference_target_is_smooth_step_of_tau_minus_relative_spread(config):
    rng = np.random.default_rng(1)
    episodes = [make_episode(rng, 6)]
    obs = episode_obs(episodes[0], 6)
    expected_os = observation_similarity(obs)
    expected_x = reference_spread(obs, np.ones((6, 3), bool))
    batch = run_learner_pipeline(config, episodes)[C.SHARED_MODULE_ID]
    os_col = np.asarray(batch[C.OBS_SIMILARITY]).reshape(3, 6)  # one block per agent
    x_col = np.asarray(batch[C.REL_SPREAD]).reshape(3, 6)
    for row, x_row in zip(os_col, x_col, strict=True):
        np.testing.assert_allclose(row, expected_os, rtol=1e-5)
        np.testing.assert_allclose(x_row, expected_x, rtol=1e-5)
    target = np.asarray(batch[C.PREF_TARGET]).reshape(3, 6)
    np.testing.assert_allclose(
        target[0], smooth_step(0.5 - expected_x, 2.0), rtol=1e-5, atol=1e-6
    )
    assert np.all(np.asarray(batch[C.PREF_TAU]) == 0.5)


def test_dead_agents_are_left_out_of_the_preference_target(config):
    rng = np.random.default_rng(2)
    episodes = [make_episode(rng, 6, dead_from=3)]
    obs = episode_obs(episodes[0], 6)
    alive = np.ones((6, 3), bool)
    alive[3:, 2] = False
    expected = observation_similarity(obs, alive)
    assert not np.allclose(expected[3:], observation_similarity(obs)[3:])
    batch = run_learner_pipeline(config, episodes)[C.SHARED_MODULE_ID]
    os_col = np.asarray(batch[C.OBS_SIMILARITY]).reshape(3, 6)
    x_col = np.asarray(batch[C.REL_SPREAD]).reshape(3, 6)
    for row, x_row in zip(os_col, x_col, strict=True):
        np.testing.assert_allclose(row, expected, rtol=1e-5)
        np.testing.assert_allclose(x_row, reference_spread(obs, alive), rtol=1e-5)


def test_connector_defaults_and_state_round_trip(config):
    piece = PreferenceTargetConnector()
    assert piece.core.tau == 0.25 and piece.core.gamma == 0.5
    rng = np.random.default_rng(3)
    pipeline_batch = run_learner_pipeline(config, [make_episode(rng, 5)])
    assert C.PREF_TARGET in pipeline_batch[C.SHARED_MODULE_ID]
    piece.core.compute(rng.normal(size=(5, 3, L)))
    clone = PreferenceTargetConnector()
    clone.set_state(piece.get_state())
    probe = rng.normal(size=(4, 3, L))
    np.testing.assert_array_equal(
        clone.core.compute(probe, update=False).target,
        piece.core.compute(probe, update=False).target,
    )


def test_unknown_agent_is_a_clear_error():
    piece = AgentIndexConnector(agent_ids=["a", "b"])
    with pytest.raises(
        ValueError, match=r"agent 'c' is not in the configured agent_ids"
    ):
        piece.index_of("c")
    with pytest.raises(ValueError, match="unique"):
        AgentIndexConnector(agent_ids=["a", "a"])


def test_mismatched_agent_ids_reach_the_pipeline_as_error(config):
    config.sharing(agent_ids=["agent_0", "agent_1"])
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="agent 'agent_2' is not in the configured"):
        run_learner_pipeline(config, [make_episode(rng, 3)])
