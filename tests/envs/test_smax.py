"""SMAX (jaxmarl) tasks: registry, API conformance, shapes, masks, seeding, win flag,
dead agents in the metrics, and short MAPPO-RSP / QMIX-RSP runs.

Everything but the missing-extra test needs the ``smax`` extra (CI installs it).
"""

from __future__ import annotations

import sys

import numpy as np
import pytest
from ray.rllib.env.multi_agent_episode import MultiAgentEpisode

from rsp_rllib import constants as C
from rsp_rllib.envs import RSPMultiAgentEnv, get_task, list_tasks, make_parallel_env
from rsp_rllib.envs import smax as smax_mod

TASK = "smax/smacv2_5_units"
#: Index of jaxmarl's "move right" action (allies start on the left in 3m).
MOVE_RIGHT = 1


def _jaxmarl():
    return pytest.importorskip("jaxmarl")


def random_actions(obs: dict, rng: np.random.Generator) -> dict[str, int]:
    """One uniformly random available action per agent."""
    return {
        a: int(rng.choice(np.flatnonzero(o[C.PZ_ACTION_MASK_KEY])))
        for a, o in obs.items()
    }


def attack_or_advance(obs: dict) -> dict[str, int]:
    """Scripted 3m policy: shoot the first enemy in range, else move right."""
    out = {}
    for a, o in obs.items():
        mask = o[C.PZ_ACTION_MASK_KEY]
        attacks = np.flatnonzero(mask[smax_mod.NOOP_ACTION + 1 :])
        if attacks.size:
            out[a] = int(smax_mod.NOOP_ACTION + 1 + attacks[0])
        elif mask[MOVE_RIGHT]:
            out[a] = MOVE_RIGHT
        else:
            out[a] = smax_mod.NOOP_ACTION
    return out


def rollout(env, seed: int, policy_seed: int = 0, max_steps: int = 200) -> list:
    """(obs, rewards, terms, truncs, infos) of every step of one random episode."""
    rng = np.random.default_rng(policy_seed)
    obs, infos = env.reset(seed=seed)
    steps = [(obs, None, None, None, infos)]
    for _ in range(max_steps):
        obs, rew, term, trunc, infos = env.step(random_actions(obs, rng))
        steps.append((obs, rew, term, trunc, infos))
        if not env.agents:
            break
    return steps


# -- without the extra -------------------------------------------------------------
def test_registered_with_agent_counts_and_extra():
    names = {t.name: t for t in list_tasks()}
    for scenario, n in smax_mod.SMAX_SCENARIOS.items():
        spec = names[f"smax/{scenario}"]
        assert spec.n_agents == n
        assert spec.extra == "smax"
        assert spec.has_win and spec.has_action_mask and spec.has_state
    assert get_task(TASK).n_agents == 5


def test_missing_jaxmarl_names_the_extra(monkeypatch):
    # A None entry in sys.modules makes `import jaxmarl` raise ImportError, as on a
    # machine without the extra; simulators compiled by earlier tests of this process
    # are cached, so start without them too.
    smax_mod._simulator.cache_clear()
    monkeypatch.setitem(sys.modules, "jaxmarl", None)
    with pytest.raises(smax_mod.SMAXMissingError, match=r"rsp_rllib\[smax\]"):
        make_parallel_env(TASK)
    with pytest.raises(smax_mod.SMAXMissingError, match="`make smax`"):
        make_parallel_env(TASK)
    with pytest.raises(ImportError, match=r"'smax' extra"):
        RSPMultiAgentEnv({"env": "smax/3m"})


@pytest.mark.parametrize(
    ("env_config", "match"),
    [
        ({"max_step": 5}, r"Unknown env_config key\(s\) \['max_step'\]"),
        ({"max_steps": 0}, r"max_steps=0 is not valid"),
        ({"max_steps": 2.5}, r"max_steps=2.5 is not valid"),
        ({"attack_mode": "nearest"}, r"attack_mode='nearest' is not valid"),
        ({"enemy_shoots": "yes"}, r"enemy_shoots='yes' is not valid"),
        ({"strict_actions": 1}, r"strict_actions=1 is not valid"),
        ({"won_battle_bonus": float("nan")}, r"won_battle_bonus=nan is not valid"),
        ({"normalize_state": "yes"}, r"normalize_state='yes' is not valid"),
    ],
)
def test_bad_env_config(env_config, match):
    with pytest.raises(ValueError, match=match):
        make_parallel_env(TASK, env_config)


def test_normalize_state_scales_positions_and_type_ids_as_smac_does():
    _jaxmarl()
    raw = smax_mod.SMAXParallelEnv("smacv2_5_units")
    scaled = smax_mod.SMAXParallelEnv("smacv2_5_units", normalize_state=True)
    raw.reset(seed=3)
    scaled.reset(seed=3)  # The same battle: only the state's scale differs.
    s_raw, s_scaled = raw.state(), scaled.state()
    inner = raw._sim.env._env
    n, f = inner.num_agents, len(inner.own_features)
    assert s_raw.max() > 1.0 and 0.0 <= s_scaled.min() and s_scaled.max() <= 1.0
    units_raw = s_raw[: n * f].reshape(n, f)
    units_scaled = s_scaled[: n * f].reshape(n, f)
    np.testing.assert_allclose(units_scaled[:, 1], units_raw[:, 1] / inner.map_width)
    np.testing.assert_allclose(units_scaled[:, 2], units_raw[:, 2] / inner.map_height)
    np.testing.assert_array_equal(units_scaled[:, [0, 3]], units_raw[:, [0, 3]])
    np.testing.assert_array_equal(units_scaled[:, 4:], units_raw[:, 4:])
    np.testing.assert_array_equal(s_scaled[n * f : n * f + n], s_raw[n * f : n * f + n])
    n_types = len(inner.unit_type_health)
    np.testing.assert_allclose(s_scaled[-n:], s_raw[-n:] / (n_types - 1))
    # The observations are the same (already scaled by jaxmarl).
    obs_raw = raw.step(dict.fromkeys(raw.agents, 0))[0]
    obs_scaled = scaled.step(dict.fromkeys(scaled.agents, 0))[0]
    for a in obs_raw:
        np.testing.assert_array_equal(
            obs_raw[a][C.PZ_OBSERVATION_KEY], obs_scaled[a][C.PZ_OBSERVATION_KEY]
        )


def test_unknown_scenario():
    with pytest.raises(ValueError, match=r"Unknown SMAX scenario '4m'"):
        smax_mod.SMAXParallelEnv("4m")


# -- with jaxmarl ------------------------------------------------------------------
def test_agent_counts_match_jaxmarl():
    _jaxmarl()
    from jaxmarl.environments.smax import map_name_to_scenario

    for scenario, n in smax_mod.SMAX_SCENARIOS.items():
        assert map_name_to_scenario(scenario).num_allies == n


def test_pettingzoo_parallel_api():
    _jaxmarl()
    from pettingzoo.test import parallel_api_test

    parallel_api_test(make_parallel_env(TASK), num_cycles=250)


def test_shapes_masks_state_and_dead_agents():
    _jaxmarl()
    env = make_parallel_env(TASK)
    assert env.possible_agents == [f"ally_{i}" for i in range(5)]
    assert (env.obs_dim, env.state_dim, env.n_actions) == (127, 120, 10)
    saw_dead = False
    for seed in range(4):
        for obs, rew, term, trunc, infos in rollout(env, seed):
            state = env.state()
            assert state.shape == (120,) and state.dtype == np.float32
            for a in env.possible_agents:
                o = obs[a]
                assert o[C.PZ_OBSERVATION_KEY].shape == (127,)
                assert o[C.PZ_OBSERVATION_KEY].dtype == np.float32
                assert env.observation_space(a).contains(o)
                mask = o[C.PZ_ACTION_MASK_KEY]
                assert mask[smax_mod.NOOP_ACTION] == 1  # stop is always available
                alive = infos[a][C.INFO_ALIVE_KEY]
                if not alive:
                    saw_dead = True
                    assert mask.tolist() == [0, 0, 0, 0, 1, 0, 0, 0, 0, 0]
                    assert not o[C.PZ_OBSERVATION_KEY].any()
                else:
                    assert mask[:4].all()  # a live unit can always move
            if rew is not None:
                assert len(set(rew.values())) == 1  # one team reward
                assert len(set(term.values())) == 1 and len(set(trunc.values())) == 1
        # Random play loses: every ally dead at the end, a termination, no win.
        assert term[env.possible_agents[0]] and not trunc[env.possible_agents[0]]
    assert saw_dead


def test_truncation_at_max_steps():
    _jaxmarl()
    # Nobody shoots: the battle lasts until the step limit.
    env = make_parallel_env("smax/3m", {"enemy_shoots": False})
    obs, _ = env.reset(seed=0)
    for _ in range(smax_mod.SMAX_DEFAULTS["max_steps"]):
        assert env.agents
        obs, rew, term, trunc, infos = env.step(
            dict.fromkeys(env.possible_agents, smax_mod.NOOP_ACTION)
        )
    assert all(trunc.values()) and not any(term.values())
    assert env.agents == []
    with pytest.raises(RuntimeError, match="call reset"):
        env.step(dict.fromkeys(env.possible_agents, smax_mod.NOOP_ACTION))


def test_same_seed_same_episode_and_other_seed_differs():
    _jaxmarl()
    a, b = make_parallel_env(TASK), make_parallel_env(TASK)
    ra, rb = rollout(a, seed=7), rollout(b, seed=7)
    assert len(ra) == len(rb)
    for (oa, rwa, *_), (ob, rwb, *_) in zip(ra, rb, strict=True):
        for agent in oa:
            np.testing.assert_array_equal(
                oa[agent][C.PZ_OBSERVATION_KEY], ob[agent][C.PZ_OBSERVATION_KEY]
            )
        assert rwa == rwb
    # Unseeded resets continue the stream reproducibly; another seed differs.
    rollout(a, seed=7)
    o2a, _ = a.reset()
    rollout(b, seed=7)
    o2b, _ = b.reset()
    np.testing.assert_array_equal(
        o2a["ally_0"][C.PZ_OBSERVATION_KEY], o2b["ally_0"][C.PZ_OBSERVATION_KEY]
    )
    o8, _ = a.reset(seed=8)
    o7, _ = b.reset(seed=7)
    assert not np.array_equal(
        o8["ally_0"][C.PZ_OBSERVATION_KEY], o7["ally_0"][C.PZ_OBSERVATION_KEY]
    )


def test_win_flag_and_bonus():
    _jaxmarl()
    env = make_parallel_env("smax/3m", {"enemy_shoots": False})
    obs, infos = env.reset(seed=0)
    assert not any(i[C.INFO_WON_KEY] for i in infos.values())
    total = 0.0
    while env.agents:
        obs, rew, term, trunc, infos = env.step(attack_or_advance(obs))
        total += rew["ally_0"]
        if env.agents:
            assert not infos["ally_0"][C.INFO_WON_KEY]
    assert all(term.values()) and not any(trunc.values())
    assert all(i[C.INFO_WON_KEY] for i in infos.values())
    # Every enemy's full health (1.0 in total) plus the win bonus (1.0).
    assert total == pytest.approx(2.0, abs=1e-4)


def test_unavailable_and_missing_actions_raise():
    _jaxmarl()
    env = make_parallel_env("smax/3m", {"strict_actions": True})
    obs, _ = env.reset(seed=0)
    acts = dict.fromkeys(env.possible_agents, smax_mod.NOOP_ACTION)
    # Attacks are out of range at the start of 3m.
    assert obs["ally_1"][C.PZ_ACTION_MASK_KEY][5] == 0
    with pytest.raises(ValueError, match=r"Action 5 of agent 'ally_1' is not avail"):
        env.step({**acts, "ally_1": 5})
    with pytest.raises(ValueError, match=r"integers in \[0, 8\)"):
        env.step({**acts, "ally_0": 8})
    with pytest.raises(ValueError, match=r"missing: \['ally_2'\]"):
        env.step({k: v for k, v in acts.items() if k != "ally_2"})
    # Without strict_actions, jaxmarl executes it: the attack has no effect.
    lenient = make_parallel_env("smax/3m")
    lenient.reset(seed=0)
    lenient.step({**acts, "ally_1": 5})
    with pytest.raises(ValueError, match=r"integers in \[0, 8\)"):
        lenient.step({**acts, "ally_0": -1})


def test_rllib_wrapper_observations():
    _jaxmarl()
    env = RSPMultiAgentEnv({"env": TASK})
    obs, infos = env.reset(seed=0)
    assert set(obs) == set(env.possible_agents)
    o = obs["ally_0"]
    assert o[C.ACTION_MASK_KEY].dtype == np.float32 and o[C.ACTION_MASK_KEY].shape == (
        10,
    )
    assert o[C.OBS_KEY].shape == (127,) and o[C.STATE_KEY].shape == (120,)
    assert env.observation_space["ally_0"].contains(o)
    assert infos["ally_0"][C.INFO_ALIVE_KEY] is True


@pytest.mark.slow  # Compiles its own jitted loop (~20 s).
def test_simulator_steps_per_second():
    _jaxmarl()
    assert smax_mod.simulator_steps_per_second("3m", 0.2) > 0
    with pytest.raises(ValueError, match="seconds must be positive"):
        smax_mod.simulator_steps_per_second("3m", 0)


# -- RSA / os leave dead agents out (SMAC style) ------------------------------------
def _episode_from(steps: list, actions: list) -> MultiAgentEpisode:
    """An RLlib MultiAgentEpisode from a wrapper rollout (as the env runner builds)."""
    env = RSPMultiAgentEnv({"env": "smax/3m", "with_state": False})
    ep = MultiAgentEpisode(
        observation_space=env.observation_space, action_space=env.action_space
    )
    obs, infos = steps[0]
    ep.add_env_reset(observations=obs, infos=infos)
    for (obs, rew, term, trunc, infos), act in zip(steps[1:], actions, strict=True):
        ep.add_env_step(
            observations=obs,
            actions=act,
            rewards=rew,
            infos=infos,
            terminateds=term,
            truncateds=trunc,
        )
    return ep


def test_rsa_and_os_leave_dead_agents_out():
    _jaxmarl()
    from rsp_rllib.callbacks import episode_metrics
    from rsp_rllib.metrics import observation_similarity, rsa

    env = RSPMultiAgentEnv({"env": "smax/3m", "with_state": False})
    rng = np.random.default_rng(0)
    obs, infos = env.reset(seed=3)
    steps, actions = [(obs, infos)], []
    done = False
    while not done:
        act = {
            a: int(rng.choice(np.flatnonzero(o[C.ACTION_MASK_KEY])))
            for a, o in obs.items()
        }
        obs, rew, term, trunc, infos = env.step(act)
        steps.append((obs, rew, term, trunc, infos))
        actions.append(act)
        done = term["__all__"] or trunc["__all__"]
    agents = sorted(env.possible_agents)
    alive = np.array([[s[-1][a][C.INFO_ALIVE_KEY] for a in agents] for s in steps[:-1]])
    assert not alive.all(), "pick a seed in which an ally dies before the end"
    acts = np.array([[act[a] for a in agents] for act in actions])
    raw = np.array([[s[0][a][C.OBS_KEY] for a in agents] for s in steps[:-1]])
    m = episode_metrics([_episode_from(steps, actions)])
    live = alive.any(1)
    assert m["rsa_mean"] == pytest.approx(rsa(acts[live], alive[live]).mean())
    assert m["os_mean"] == pytest.approx(
        observation_similarity(raw[live], alive[live]).mean(), rel=1e-6
    )
    # Counting the dead agents' forced no-ops would give another value.
    assert m["rsa_mean"] != pytest.approx(rsa(acts).mean())


# -- short training runs ----------------------------------------------------------
def test_short_mappo_rsp_run(ray_start):
    _jaxmarl()
    from rsp_rllib import MAPPOConfig

    config = (
        MAPPOConfig()
        .task(TASK)
        .rsp(beta=0.01)
        .env_runners(num_envs_per_env_runner=4)
        .training(train_batch_size_per_learner=400, minibatch_size=200, num_epochs=1)
        .debugging(seed=0)
    )
    algo = config.build_algo()
    try:
        for _ in range(2):
            result = algo.train()
    finally:
        algo.stop()
    er = result["env_runners"]
    assert result["num_env_steps_sampled_lifetime"] >= 800
    assert 0.0 <= er[C.WIN_RATE] <= 1.0
    assert 0.2 <= er[C.RSA_EPISODE_MEAN] <= 1.0
    assert np.isfinite(er[C.OBS_SIM_MEAN])
    learner = result["learners"][C.SHARED_MODULE_ID]
    assert 0.0 <= learner[C.GATE_MEAN] <= 1.0 and np.isfinite(learner[C.PREF_LOSS])


def test_short_qmix_rsp_run(ray_start):
    _jaxmarl()
    from rsp_rllib.algorithms.qmix import QMIXConfig

    config = (
        QMIXConfig()
        .task(TASK)
        .rsp(beta=0.01)
        .training(train_batch_episodes=8, replay_capacity=100)
        .env_runners(num_envs_per_env_runner=4)
        .reporting(min_sample_timesteps_per_iteration=300)
        .debugging(seed=0)
    )
    algo = config.build_algo()
    try:
        for _ in range(2):
            result = algo.train()
    finally:
        algo.stop()
    er = result["env_runners"]
    assert result["num_env_steps_sampled_lifetime"] >= 600
    assert 0.0 <= er[C.WIN_RATE] <= 1.0
    assert 0.2 <= er[C.RSA_EPISODE_MEAN] <= 1.0
    learner = result["learners"][C.SHARED_MODULE_ID]
    assert np.isfinite(learner[C.QMIX_LOSS]) and np.isfinite(learner[C.PREF_LOSS])
