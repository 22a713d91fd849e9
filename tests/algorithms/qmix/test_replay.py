"""Joint episodes and the whole-episode replay buffer."""

import numpy as np
import pytest
from ray.rllib.env.multi_agent_episode import MultiAgentEpisode

from rsp_rllib import constants as C
from rsp_rllib.algorithms.qmix import replay as R
from rsp_rllib.algorithms.qmix.replay import EpisodeReplayBuffer, JointEpisode


def episode(t: int, n: int = 2, *, value: float = 0.0, terminated: bool = False):
    return JointEpisode(
        obs=np.full((t + 1, n, 3), value, np.float32),
        avail_actions=np.ones((t + 1, n, 4), np.float32),
        state=np.full((t + 1, 5), value, np.float32),
        actions=np.ones((t, n), np.int64),
        rewards=np.arange(t * n, dtype=np.float32).reshape(t, n),
        terminated=terminated,
        truncated=not terminated,
    )


def test_padding_mask_final_obs_and_termination_flags():
    buf = EpisodeReplayBuffer(10, seed=0)
    buf.add([episode(3, value=1.0, terminated=True), episode(5, value=2.0)])
    batch = buf.sample(2)
    order = np.argsort(batch[R.LENGTHS])  # Row of the 3-step, then the 5-step one.
    short, long_ = order
    assert batch[R.OBS].shape == (2, 6, 2, 3)
    assert batch[R.ACTIONS].shape == (2, 5, 2)
    np.testing.assert_array_equal(batch[R.FILLED][short], [1, 1, 1, 0, 0])
    np.testing.assert_array_equal(batch[R.FILLED][long_], [1, 1, 1, 1, 1])
    # Each episode keeps its final observation at index len(episode).
    assert (batch[R.OBS][short, :4] == 1.0).all() and (
        batch[R.OBS][short, 4:] == 0
    ).all()
    assert (batch[R.STATE][short, :4] == 1.0).all()
    # Termination sits on the terminal step only; truncation is never flagged.
    np.testing.assert_array_equal(batch[R.TERMINATED][short], [0, 0, 1, 0, 0])
    np.testing.assert_array_equal(batch[R.TERMINATED][long_], [0, 0, 0, 0, 0])
    # Padded actions are harmless: available-action padding is all ones.
    assert (batch[R.AVAIL] == 1).all()
    # Team reward: mean over agents by default.
    np.testing.assert_allclose(batch[R.REWARD][short, :3], [0.5, 2.5, 4.5])
    assert (batch[R.REWARD][short, 3:] == 0).all()


@pytest.mark.parametrize("time_limit_terminal", [False, True])
def test_train_batch_time_limit_terminal(time_limit_terminal):
    from ray.rllib.core.columns import Columns

    from rsp_rllib.algorithms.qmix import build_train_batch

    buf = EpisodeReplayBuffer(10, seed=0)
    buf.add([episode(3, terminated=True), episode(5)])
    sample = buf.sample(2)
    before = sample[R.TERMINATED].copy()
    batch = build_train_batch(sample, time_limit_terminal=time_limit_terminal)
    term = batch.policy_batches[C.SHARED_MODULE_ID][Columns.TERMINATEDS]
    short, long_ = np.argsort(sample[R.LENGTHS])
    np.testing.assert_array_equal(term[short], [0, 0, 1, 0, 0])
    expected_long = [0, 0, 0, 0, 1] if time_limit_terminal else [0, 0, 0, 0, 0]
    np.testing.assert_array_equal(term[long_], expected_long)
    np.testing.assert_array_equal(sample[R.TERMINATED], before)  # Not modified.


def test_train_batch_reward_scale_scales_only_the_rewards():
    from ray.rllib.core.columns import Columns

    from rsp_rllib.algorithms.qmix import build_train_batch

    buf = EpisodeReplayBuffer(10, seed=0)
    buf.add([episode(3, terminated=True), episode(5)])
    sample = buf.sample(2)
    before = sample[R.REWARD].copy()
    plain = build_train_batch(sample).policy_batches[C.SHARED_MODULE_ID]
    scaled = build_train_batch(sample, reward_scale=10.0)
    scaled = scaled.policy_batches[C.SHARED_MODULE_ID]
    np.testing.assert_allclose(scaled[Columns.REWARDS], 10.0 * plain[Columns.REWARDS])
    assert scaled[Columns.REWARDS].dtype == np.float32
    np.testing.assert_array_equal(scaled[Columns.ACTIONS], plain[Columns.ACTIONS])
    np.testing.assert_array_equal(sample[R.REWARD], before)  # Not modified.


def test_team_reward_sum_and_no_alive_mask_when_all_alive():
    buf = EpisodeReplayBuffer(4, team_reward="sum")
    buf.add([episode(2)])
    batch = buf.sample(1)
    np.testing.assert_allclose(batch[R.REWARD][0], [1.0, 5.0])
    assert R.ALIVE not in batch  # All alive: the learner needs no mask.


def test_dead_agents_reach_the_batch_as_the_alive_mask():
    ep = episode(4, n=3)
    alive = np.ones((5, 3), bool)
    alive[2:, 1] = False
    ep.alive = alive
    ep.validate()
    short = episode(2, n=3)  # All alive, padded to T = 4.
    buf = EpisodeReplayBuffer(4, seed=0)
    buf.add([ep, short])
    batch = buf.sample(2)
    lengths = batch[R.LENGTHS]
    got = batch[R.ALIVE]
    np.testing.assert_array_equal(got[int(np.argmax(lengths))], alive)
    assert got[int(np.argmin(lengths))].all()
    restored = EpisodeReplayBuffer(4, seed=0)
    restored.set_state(buf.get_state())
    np.testing.assert_array_equal(restored.sample(2)[R.ALIVE].shape, got.shape)
    with pytest.raises(ValueError, match="alive must start with"):
        episode(4, n=3).__class__(**{**ep.__dict__, "alive": np.ones((3, 3), bool)})


def test_old_replay_state_is_a_clear_error():
    buf = EpisodeReplayBuffer(4)
    buf.add([episode(2)])
    state = buf.get_state()
    for item in state["items"]:
        item["os"] = np.zeros(3, np.float32)
        del item["alive"]
    with pytest.raises(ValueError, match="raw observation similarity"):
        EpisodeReplayBuffer(4).set_state(state)


def test_fifo_capacity():
    buf = EpisodeReplayBuffer(3, seed=0)
    buf.add([episode(2, value=float(v)) for v in range(5)])
    assert len(buf) == 3 and buf.num_added == 5
    values = sorted(buf.sample(3)[R.OBS][:, 0, 0, 0].tolist())
    assert values == [2.0, 3.0, 4.0]


def test_errors():
    buf = EpisodeReplayBuffer(3)
    buf.add([episode(2)])
    with pytest.raises(
        ValueError, match="cannot sample 2 episodes from a buffer holding 1"
    ):
        buf.sample(2)
    with pytest.raises(ValueError, match="differ from the buffer's"):
        buf.add([episode(2, n=3)])
    with pytest.raises(ValueError, match="capacity"):
        EpisodeReplayBuffer(0)
    with pytest.raises(ValueError, match="team_reward"):
        EpisodeReplayBuffer(3, team_reward="max")
    with pytest.raises(ValueError, match=r"actions must start with \(2, 2\)"):
        JointEpisode(
            obs=np.zeros((3, 2, 3)),
            avail_actions=np.ones((3, 2, 4)),
            state=None,
            actions=np.zeros((3, 2), np.int64),
            rewards=np.zeros((2, 2)),
            terminated=False,
            truncated=True,
        )
    with pytest.raises(ValueError, match="not finished"):
        ep = episode(2)
        ep.truncated = False
        ep.validate()


def _ma_episode(t: int, *, terminated: bool, drop_agent_at: int | None = None):
    ids = ["a", "b"]
    obs = [
        {
            aid: {
                C.ACTION_MASK_KEY: np.ones(4, np.float32),
                C.OBS_KEY: np.full(3, s + j, np.float32),
                C.STATE_KEY: np.full(5, s, np.float32),
            }
            for j, aid in enumerate(ids)
            if not (drop_agent_at is not None and aid == "b" and s >= drop_agent_at)
        }
        for s in range(t + 1)
    ]
    acts = [
        {aid: (s + j) % 4 for aid in obs[s + 1] for j in [ids.index(aid)]}
        for s in range(t)
    ]
    rews = [{aid: float(s) for aid in obs[s + 1]} for s in range(t)]
    flags = {**dict.fromkeys(ids, True), "__all__": True}
    return MultiAgentEpisode(
        observations=obs,
        actions=acts,
        rewards=rews,
        terminateds=flags if terminated else False,
        truncateds=False if terminated else flags,
        len_lookback_buffer=0,
    )


@pytest.mark.parametrize("terminated", [False, True])
def test_from_multi_agent_episode(terminated):
    joint = JointEpisode.from_multi_agent_episode(
        _ma_episode(4, terminated=terminated), ["a", "b"]
    )
    assert len(joint) == 4 and joint.n_agents == 2
    assert joint.terminated is terminated and joint.truncated is not terminated
    np.testing.assert_array_equal(joint.obs[:, 1, 0], [1, 2, 3, 4, 5])
    np.testing.assert_array_equal(joint.state[:, 0], [0, 1, 2, 3, 4])
    np.testing.assert_array_equal(joint.actions[:, 1], [1, 2, 3, 0])
    assert joint.env_steps() == 4 and joint.agent_steps() == 8
    buf = EpisodeReplayBuffer(2)
    buf.add([_ma_episode(4, terminated=terminated)], agent_ids=["a", "b"])
    assert len(buf) == 1


def test_from_multi_agent_episode_needs_every_agent_every_step():
    with pytest.raises(ValueError, match="every agent to act at every timestep"):
        JointEpisode.from_multi_agent_episode(
            _ma_episode(4, terminated=True, drop_agent_at=3), ["a", "b"]
        )
