"""mpe/simple_spread_jax: jaxmarl's simple_spread gives mpe2's episodes from the same
positions and actions; the vector env gives the single envs' episodes (seeds,
auto-reset); bad settings are named; the env runners step it.

Needs the ``smax`` extra (jaxmarl; CI installs it); skipped without it.
"""

from __future__ import annotations

import numpy as np
import pytest

from rsp_rllib import constants as C
from rsp_rllib.envs import RSPMultiAgentEnv, get_task, make_parallel_env
from rsp_rllib.envs.array_envs import make_array_env
from rsp_rllib.envs.mpe import simple_spread

pytest.importorskip("jaxmarl")

from rsp_rllib.envs.mpe_jax import (  # noqa: E402
    SIMPLE_SPREAD_JAX_TASK,
    SpreadJaxParallelEnv,
    SpreadJaxVectorEnv,
    _simulator,
)

TASK = SIMPLE_SPREAD_JAX_TASK


def test_registered_in_the_mpe_family_with_the_smax_extra():
    spec = get_task(TASK)
    assert spec.family == "mpe" and spec.extra == "smax" and spec.n_agents == 3


def _jax_state(world):
    import jax.numpy as jnp
    from jaxmarl.environments.mpe.simple import State

    ents = world.agents + world.landmarks
    return State(
        p_pos=jnp.array([e.state.p_pos for e in ents], dtype=jnp.float32),
        p_vel=jnp.array([e.state.p_vel for e in ents], dtype=jnp.float32),
        c=jnp.zeros((len(world.agents), 2)),
        done=jnp.array(False),
        step=jnp.array(0),
    )


@pytest.mark.parametrize("settings", [{}, {"N": 4, "local_ratio": 0.2}])
def test_same_episode_as_mpe2_from_the_same_positions(settings):
    """mpe2's start positions copied into jaxmarl: the same observations, rewards
    and truncation step for step over a whole episode of random actions."""
    import jax
    import jax.numpy as jnp

    pz = simple_spread(settings)
    obs, _ = pz.reset(seed=3)
    n = settings.get("N", 3)
    sim = _simulator(n, settings.get("local_ratio", 0.5), 25)
    state = _jax_state(pz.aec_env.unwrapped.world)
    key = jax.random.PRNGKey(0)
    rng = np.random.default_rng(0)
    agents = pz.possible_agents
    for t in range(25):
        acts = rng.integers(0, 5, n)
        obs, rew, term, trunc, _ = pz.step(
            dict(zip(agents, acts.tolist(), strict=True))
        )
        key, sub = jax.random.split(key)
        o, state, r, _, _ = sim.env.step_env(
            sub, state, {a: jnp.int32(acts[i]) for i, a in enumerate(sim.agents)}
        )
        for i, a in enumerate(agents):
            np.testing.assert_allclose(o[sim.agents[i]], obs[a], atol=1e-5)
            assert abs(float(r[sim.agents[i]]) - rew[a]) < 1e-5
        assert int(state.step) == t + 1
        assert all(trunc.values()) == (t == 24) and not any(term.values())


def test_vector_env_gives_the_single_envs_episodes():
    """Env i of reset_arrays(seed) is the single env seeded seed + i, across the
    truncation and the auto-reset (the next episode from the same key stream)."""
    n_envs, seed = 3, 7
    vec = SpreadJaxVectorEnv(n_envs, max_cycles=10)
    singles = [SpreadJaxParallelEnv(max_cycles=10) for _ in range(n_envs)]
    ids = vec.agent_ids
    first = vec.reset_arrays(seed)
    for i, env in enumerate(singles):
        obs, _ = env.reset(seed=seed + i)
        np.testing.assert_array_equal(first.obs[i], np.stack([obs[a] for a in ids]))
        np.testing.assert_array_equal(first.state[i], env.state())
    assert not np.array_equal(first.obs[0], first.obs[1])
    rng = np.random.default_rng(1)
    truncations = 0
    for t in range(25):
        actions = rng.integers(0, 5, (n_envs, 3))
        res = vec.step_arrays(actions)
        rows = np.cumsum(res.done) - 1
        for i, env in enumerate(singles):
            obs, rew, term, trunc, _ = env.step(
                dict(zip(ids, actions[i].tolist(), strict=True))
            )
            np.testing.assert_array_equal(
                res.obs.obs[i], np.stack([obs[a] for a in ids]), err_msg=f"t={t}"
            )
            np.testing.assert_array_equal(res.obs.state[i], env.state())
            np.testing.assert_allclose(res.reward[i], [rew[a] for a in ids])
            assert res.truncated[i] == trunc[ids[0]] == ((t + 1) % 10 == 0)
            if trunc[ids[0]]:
                truncations += 1
                obs0, _ = env.reset()
                np.testing.assert_array_equal(
                    res.reset.obs[rows[i]], np.stack([obs0[a] for a in ids])
                )
    assert truncations == 2 * n_envs
    assert res.won is None and res.obs.avail.all() and res.obs.alive.all()


def test_one_env_resets_after_its_episode_ends():
    env = SpreadJaxParallelEnv(max_cycles=2)
    env.reset(seed=0)
    for _ in range(2):
        env.step(dict.fromkeys(env.possible_agents, 0))
    assert not env.agents
    obs, _ = env.reset()
    assert set(obs) == set(env.possible_agents)
    with pytest.raises(ValueError, match="missing"):
        env.step({"agent_0": 0})


@pytest.mark.parametrize(
    ("env_config", "match"),
    [
        ({"N": 0}, "N must be an int >= 1, got 0"),
        ({"local_ratio": 1.5}, r"local_ratio must be in \[0, 1\], got 1.5"),
        ({"max_cycles": "25"}, "max_cycles must be an int"),
        ({"continuous_actions": True}, "continuous_actions"),
    ],
)
def test_bad_settings_are_named(env_config, match):
    with pytest.raises(ValueError, match=match):
        make_parallel_env(TASK, env_config)
    with pytest.raises(ValueError, match=match):
        SpreadJaxVectorEnv(2, **env_config)


def test_bad_num_envs_and_actions_are_named():
    with pytest.raises(ValueError, match="num_envs must be an int >= 1, got 0"):
        SpreadJaxVectorEnv(0)
    vec = SpreadJaxVectorEnv(2)
    vec.reset_arrays(0)
    with pytest.raises(ValueError, match=r"Action 5 of agent 'agent_1' in env 0"):
        vec.step_arrays(np.array([[0, 5, 0], [0, 0, 0]]))
    with pytest.raises(ValueError, match=r"shape \[num_envs, n_agents\]"):
        vec.step_arrays(np.zeros((2, 2), np.int64))


def test_runners_step_the_vector_env_with_the_wrappers_observations():
    wrapper_config = {"env": TASK, "env_config": {}}
    vec = make_array_env(wrapper_config, 4)
    assert isinstance(vec, SpreadJaxVectorEnv)
    single = RSPMultiAgentEnv(wrapper_config)
    obs_v, _ = vec.reset(seed=2)
    obs_s, _ = single.reset(seed=2)
    for aid in vec.agent_ids:
        for key in (C.OBS_KEY, C.STATE_KEY, C.ACTION_MASK_KEY):
            np.testing.assert_array_equal(obs_v[0][aid][key], obs_s[aid][key])
    assert vec.single_observation_spaces == dict(single.observation_spaces)


def _qmix_runner(array_env: bool):
    from rsp_rllib.algorithms.qmix import QMIXConfig
    from rsp_rllib.algorithms.qmix.env_runner import QMIXEnvRunner

    config = (
        QMIXConfig()
        .task(TASK, {"max_cycles": 10})
        .env_runners(num_envs_per_env_runner=3)
        .debugging(seed=4)
    )
    config.array_env = array_env
    return QMIXEnvRunner(config=config)


def test_qmix_steps_the_vector_env_and_samples_the_single_envs_episodes():
    import torch

    fast, slow = _qmix_runner(True), _qmix_runner(False)
    slow.module.set_state(fast.module.get_state())
    assert isinstance(fast.env, SpreadJaxVectorEnv)
    assert not isinstance(slow.env, SpreadJaxVectorEnv)
    try:
        for call in range(2):
            torch.manual_seed(call)
            a = fast.sample(num_episodes=4, explore=True)
            torch.manual_seed(call)
            b = slow.sample(num_episodes=4, explore=True)
            assert len(a) == len(b) == 4
            for x, y in zip(a, b, strict=True):
                for field in ("obs", "state", "actions", "rewards"):
                    np.testing.assert_array_equal(
                        getattr(x, field), getattr(y, field), err_msg=field
                    )
                assert (x.terminated, x.truncated) == (y.terminated, y.truncated)
    finally:
        fast.stop()
        slow.stop()
