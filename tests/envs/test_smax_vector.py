"""SMAXVectorEnv: N SMAX battles in one JAX call give exactly the battles of N
SMAXParallelEnv (seeds, actions, auto-reset, dead agents, won flag), through the
array API and through RLlib's vector-env dict API; bad input is named.

Needs the ``smax`` extra (CI installs it); skipped without it.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from ray.rllib.env.vector.sync_vector_multi_agent_env import (
    SyncVectorMultiAgentEnv,
)

from rsp_rllib import constants as C
from rsp_rllib.envs import RSPMultiAgentEnv

pytest.importorskip("jaxmarl")

from rsp_rllib.envs.smax import SMAXParallelEnv, SMAXVectorEnv  # noqa: E402

SCENARIO = "smacv2_5_units"


def _pick(avail: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One random available action per env and agent: int [N, n]."""
    return np.array(
        [[rng.choice(np.flatnonzero(row)) for row in env] for env in avail], np.int64
    )


@pytest.mark.parametrize("max_steps", [100, 15])
def test_same_battles_as_single_envs(max_steps):
    """Array steps equal N single envs stepped with the same actions, across episode
    ends (terminations with won / lost battles, truncations) and auto-resets."""
    n_envs, seed = 3, 11
    vec = SMAXVectorEnv(SCENARIO, n_envs, max_steps=max_steps)
    singles = [SMAXParallelEnv(SCENARIO, max_steps=max_steps) for _ in range(n_envs)]
    ids = vec.agent_ids
    first = vec.reset_arrays(seed)
    for i, env in enumerate(singles):
        obs, _ = env.reset(seed=seed + i)
        np.testing.assert_array_equal(
            first.obs[i], np.stack([obs[a][C.PZ_OBSERVATION_KEY] for a in ids])
        )
        np.testing.assert_array_equal(first.state[i], env.state())
    rng = np.random.default_rng(0)
    cur_avail = first.avail
    ends = {"terminated": 0, "truncated": 0, "won": 0, "dead": 0}
    for t in range(130):
        actions = _pick(cur_avail, rng)
        res = vec.step_arrays(actions)
        rows = np.cumsum(res.done) - 1
        for i, env in enumerate(singles):
            obs, rew, term, trunc, infos = env.step(
                dict(zip(ids, actions[i].tolist(), strict=True))
            )
            want_obs = np.stack([obs[a][C.PZ_OBSERVATION_KEY] for a in ids])
            np.testing.assert_array_equal(res.obs.obs[i], want_obs, err_msg=f"t={t}")
            np.testing.assert_array_equal(
                res.obs.avail[i], np.stack([obs[a][C.PZ_ACTION_MASK_KEY] for a in ids])
            )
            np.testing.assert_array_equal(res.obs.state[i], env.state())
            np.testing.assert_allclose(res.reward[i], rew[ids[0]])
            assert res.terminated[i] == term[ids[0]]
            assert res.truncated[i] == trunc[ids[0]]
            assert res.won[i] == infos[ids[0]][C.INFO_WON_KEY]
            alive = [infos[a][C.INFO_ALIVE_KEY] for a in ids]
            assert res.obs.alive[i].tolist() == alive
            ends["dead"] += int(not all(alive))
            if term[ids[0]] or trunc[ids[0]]:
                ends["terminated" if term[ids[0]] else "truncated"] += 1
                ends["won"] += int(res.won[i])
                obs0, _ = env.reset()
                np.testing.assert_array_equal(
                    res.reset.obs[rows[i]],
                    np.stack([obs0[a][C.PZ_OBSERVATION_KEY] for a in ids]),
                )
        cur_avail = res.obs.avail.copy()
        if res.reset is not None:
            cur_avail[res.done] = res.reset.avail
    # Not a tautology: the episode-end paths were all exercised.
    assert ends["dead"] > 0
    if max_steps == 15:
        assert ends["truncated"] > 0
    else:
        assert ends["terminated"] > 0


def test_inactive_envs_do_not_move():
    vec = SMAXVectorEnv(SCENARIO, 2)
    first = vec.reset_arrays(0)
    other = SMAXVectorEnv(SCENARIO, 2)
    other.reset_arrays(0)
    stop = np.full((2, 5), 4)
    held = vec.step_arrays(stop, np.array([True, False]))
    np.testing.assert_array_equal(held.obs.obs[1], first.obs[1])
    assert held.reward[1].tolist() == [0.0] * 5
    # Env 1 then steps exactly as it would have from the start.
    a = vec.step_arrays(stop, np.array([False, True]))
    b = other.step_arrays(stop)
    np.testing.assert_array_equal(a.obs.obs[1], b.obs.obs[1])


def test_dict_api_matches_rllibs_sync_vector_env():
    """RLlib's dict API ("next_step" autoreset) gives what SyncVectorMultiAgentEnv
    over RSPMultiAgentEnv gives, step for step."""
    n_envs, seed, task = 2, 5, f"smax/{SCENARIO}"
    config = {"env": task, "env_config": {"max_steps": 12}, "with_state": True}
    ours = SMAXVectorEnv.from_wrapper_config(config, n_envs)
    theirs = SyncVectorMultiAgentEnv(
        [lambda: RSPMultiAgentEnv(dict(config)) for _ in range(n_envs)]
    )
    o1, i1 = ours.reset(seed=seed)
    o2, i2 = theirs.reset(seed=seed)
    rng = np.random.default_rng(1)
    resets = 0

    def same(a, b):
        assert a.keys() == b.keys()
        for aid in a:
            for key in a[aid]:
                np.testing.assert_array_equal(a[aid][key], b[aid][key])

    for env in range(n_envs):
        same(o1[env], o2[env])
        assert i1[env] == i2[env]
    for _ in range(30):
        actions = [
            {
                aid: int(rng.choice(np.flatnonzero(d[C.ACTION_MASK_KEY])))
                for aid, d in o1[env].items()
            }
            for env in range(n_envs)
        ]
        o1, r1, t1, u1, i1 = ours.step(actions)
        o2, r2, t2, u2, i2 = theirs.step(actions)
        for env in range(n_envs):
            same(o1[env], o2[env])
            assert r1[env] == pytest.approx(r2[env])
            assert t1[env] == t2[env] and u1[env] == u2[env]
            assert i1[env] == i2[env]
            resets += int(u1[env]["__all__"])
    assert resets >= 2 * n_envs


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"num_envs": 0}, "num_envs must be an int >= 1, got 0"),
        ({"num_envs": 2.5}, "num_envs must be an int >= 1, got 2.5"),
        ({"num_envs": 2, "max_step": 3}, r"Unknown env_config key\(s\) \['max_step'\]"),
        ({"num_envs": 2, "attack_mode": "far"}, "attack_mode='far' is not valid"),
        ({"num_envs": 2, "strict_actions": 1}, "strict_actions=1 is not valid"),
    ],
)
def test_bad_settings_are_named(kwargs, match):
    with pytest.raises(ValueError, match=match):
        SMAXVectorEnv(SCENARIO, **kwargs)


def test_bad_wrapper_config_is_named():
    config = {"env": f"smax/{SCENARIO}", "with_state": "yes"}
    with pytest.raises(ValueError, match="with_state must be True, False or 'auto'"):
        SMAXVectorEnv.from_wrapper_config(config, 2)


def test_bad_actions_are_named():
    vec = SMAXVectorEnv(SCENARIO, 2, strict_actions=True)
    with pytest.raises(RuntimeError, match="reset_arrays"):
        vec.step_arrays(np.zeros((2, 5), np.int64))
    first = vec.reset_arrays(0)
    with pytest.raises(ValueError, match=r"shape \[num_envs, n_agents\] = \[2, 5\]"):
        vec.step_arrays(np.zeros((2, 4), np.int64))
    bad = np.full((2, 5), 4)
    bad[1, 3] = 10
    with pytest.raises(ValueError, match="Action 10 of agent 'ally_3' in env 1"):
        vec.step_arrays(bad)
    # strict_actions: an unavailable (out-of-range attack) action is refused.
    unavailable = np.argwhere(first.avail == 0)
    i, j, k = (int(v) for v in unavailable[0])
    acts = np.full((2, 5), 4)
    acts[i, j] = k
    with pytest.raises(ValueError, match=f"Action {k} of agent 'ally_{j}' in env {i}"):
        vec.step_arrays(acts)


def _qmix_runner(array_env: bool):
    from rsp_rllib.algorithms.qmix import QMIXConfig
    from rsp_rllib.algorithms.qmix.env_runner import QMIXEnvRunner

    config = (
        QMIXConfig()
        .task(f"smax/{SCENARIO}", {"max_steps": 30})
        .rsp(beta=0.1)
        .env_runners(num_envs_per_env_runner=3)
        .debugging(seed=4)
    )
    config.array_env = array_env
    return QMIXEnvRunner(config=config)


@pytest.mark.parametrize("how", [{"num_episodes": 4}, {"num_timesteps": 100}])
def test_qmix_samples_the_same_episodes_on_both_paths(how):
    """QMIX's runner on the one-call vector env gives the episodes it gives on
    RLlib's vector env of single SMAX envs: same seed, same epsilon-greedy draws."""
    fast, slow = _qmix_runner(True), _qmix_runner(False)
    slow.module.set_state(fast.module.get_state())
    assert isinstance(fast.env, SMAXVectorEnv)
    assert not isinstance(slow.env, SMAXVectorEnv)
    try:
        for call in range(2):
            # Both runners draw from this process's torch generator: the same
            # state for each.
            torch.manual_seed(call)
            a = fast.sample(**how, explore=True)
            torch.manual_seed(call)
            b = slow.sample(**how, explore=True)
            assert len(a) == len(b) > 0
            for x, y in zip(a, b, strict=True):
                for field in ("obs", "avail_actions", "state", "actions", "rewards"):
                    np.testing.assert_array_equal(
                        getattr(x, field), getattr(y, field), err_msg=field
                    )
                assert (x.terminated, x.truncated) == (y.terminated, y.truncated)
                assert (x.alive is None) == (y.alive is None)
                if x.alive is not None:
                    np.testing.assert_array_equal(x.alive, y.alive)
                assert x.infos == y.infos
    finally:
        fast.stop()
        slow.stop()


def test_one_env_keeps_the_battle_its_auto_reset_began():
    """With one env the outputs' views are contiguous: reset_arrays() after an
    episode end writes into copies, not into read-only JAX memory."""
    vec = SMAXVectorEnv(SCENARIO, 1, max_steps=2)
    vec.reset_arrays(0)
    stop = np.full((1, 5), 4)
    vec.step_arrays(stop)
    res = vec.step_arrays(stop)
    assert res.truncated[0]
    again = vec.reset_arrays()
    np.testing.assert_array_equal(again.obs, res.reset.obs)
