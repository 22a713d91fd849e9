"""QMIX / VDN / QMIX-RSP on RLlib: config errors, sampling, learner, training."""

import time

import numpy as np
import pytest
import torch
from ray.rllib.core.columns import Columns
from ray.rllib.utils.metrics import (
    NUM_ENV_STEPS_SAMPLED_LIFETIME,
    NUM_EPISODES_LIFETIME,
)

from rsp_rllib import constants as C
from rsp_rllib.algorithms.qmix import (
    QMIX,
    QMIXConfig,
    QMixer,
    VDNMixer,
    build_train_batch,
)
from rsp_rllib.algorithms.qmix.replay import JointEpisode
from rsp_rllib.algorithms.registry import ALGORITHMS, get_algorithm
from rsp_rllib.nn.recurrent import GRUTrunk

MASKED = "tests.algorithms.qmix.toy_envs:masked_env"


def small(config: QMIXConfig, seed: int = 0) -> QMIXConfig:
    return (
        config.training(train_batch_episodes=16, replay_capacity=200)
        .env_runners(num_envs_per_env_runner=4)
        .reporting(min_sample_timesteps_per_iteration=500)
        .debugging(seed=seed)
    )


def build(config: QMIXConfig) -> QMIX:
    return config.build_algo()


# -- config errors (no Ray needed until build) ----------------------------------------
def test_mixer_must_be_a_mixer_class():
    with pytest.raises(ValueError, match="unknown mixer 'vdn'.*not a string"):
        QMIXConfig().training(mixer="vdn")
    with pytest.raises(ValueError, match="unknown mixer"):
        QMIXConfig().training(mixer=torch.nn.Linear)


@pytest.mark.parametrize(
    ("training", "match"),
    [
        (
            {"epsilon_start": 0.1, "epsilon_finish": 0.5},
            "epsilon schedule must not increase",
        ),
        ({"epsilon_finish": -0.1}, r"epsilon_finish must be a number in \[0.0, 1.0\]"),
        ({"epsilon_anneal_steps": -1}, "epsilon_anneal_steps must be an int >= 0"),
        (
            {"train_batch_episodes": 64, "replay_capacity": 32},
            "train_batch_episodes=64 is larger than .* replay_capacity=32",
        ),
        ({"td_lambda": 1.5}, r"td_lambda must be a number in \[0.0, 1.0\]"),
        (
            {"episodes_per_update": 0},
            "episodes_per_update must be a finite number > 0, got 0",
        ),
        (
            {"episodes_per_update": float("nan")},
            "episodes_per_update must be a finite number > 0, got nan",
        ),
        ({"reward_scale": True}, "reward_scale must be a finite number > 0, got True"),
        ({"team_reward": "max"}, "team_reward must be one of"),
        ({"reward_scale": 0}, "reward_scale must be a finite number > 0, got 0"),
        ({"reward_scale": float("inf")}, "reward_scale must be a finite number > 0"),
        ({"time_limit_terminal": "yes"}, "time_limit_terminal must be True or False"),
        ({"standardize_rewards": 1}, "standardize_rewards must be True or False"),
        (
            {"standardize_rewards": True, "reward_scale": 10.0},
            "standardize_rewards=True and reward_scale=10.0",
        ),
        (
            {"agent_trunk": "lstm"},
            r"agent_trunk must be one of \('gru', 'mlp'\), got 'lstm'",
        ),
    ],
)
def test_invalid_training_settings(training, match):
    config = QMIXConfig().task("builtin/same_action").training(**training)
    with pytest.raises(ValueError, match=match):
        config.validate()


def test_other_config_errors():
    config = QMIXConfig().task("builtin/same_action").learners(num_learners=2)
    with pytest.raises(ValueError, match="num_learners 0 or 1"):
        config.validate()
    with pytest.raises(ValueError, match="sharing mode must be one of"):
        QMIXConfig().sharing("none")


def test_env_without_state_mixes_on_concatenated_observations():
    # The QMIX mixer's state is then the agents' concatenated observations (it once
    # was an error); VDN reads no state at all.
    config = QMIXConfig().task(MASKED, {"with_state": False})
    config.validate()
    assert config.env_config["with_state"] == "auto"
    vdn = QMIXConfig().training(mixer=VDNMixer).task(MASKED, {"with_state": False})
    vdn.validate()
    assert vdn.env_config["with_state"] is False


def test_rsp_switch_and_module_classes():
    config = QMIXConfig().task("builtin/distinct_roles")
    assert config.rsp_options is None
    config.rsp(beta=0.1, gate="none")
    cls, mc = config.module_class_and_config()
    assert cls.__name__ == "RSPRecurrentQModule" and mc["gate"] == "none"
    assert config.rsp_options.beta == 0.1
    config.rsp(enabled=False)
    assert config.rsp_options is None and config.sharing_mode == "shared"


# -- sampling ------
def test_masked_actions_never_chosen_and_episode_ends_kept_apart(ray_start):
    config = small(
        QMIXConfig().task(MASKED, {"episode_len": 8, "terminate_prob": 0.15})
    ).training(epsilon_start=0.5, epsilon_finish=0.5)
    algo = build(config)
    try:
        runner = algo.env_runner
        for explore in (True, False):
            episodes = runner.sample(num_episodes=12, explore=explore)
            assert len(episodes) == 12
            for ep in episodes:
                assert isinstance(ep, JointEpisode)
                taken = np.take_along_axis(
                    ep.avail_actions[:-1], ep.actions[..., None], -1
                )
                assert (taken == 1).all()
            ends = {(ep.terminated, len(ep) == 8) for ep in episodes}
            # Terminated episodes end early; truncated ones at the time limit.
            assert all(term or full for term, full in ends)
        metrics = runner.get_metrics()
        assert metrics[C.TEAM_RETURN_MEAN] >= 0
    finally:
        algo.stop()


def test_forward_inference_is_greedy_over_available_actions(ray_start):
    algo = build(small(QMIXConfig().task(MASKED)))
    try:
        module = algo.env_runner.module[C.SHARED_MODULE_ID]
        g = torch.Generator().manual_seed(0)
        mask = (torch.rand(64, 4, generator=g) > 0.5).float()
        mask[:, 2] = 1.0
        batch = {
            Columns.OBS: {
                C.OBS_KEY: torch.randn(64, 3, generator=g),
                C.ACTION_MASK_KEY: mask,
            },
            C.AGENT_INDEX: torch.arange(2).repeat(32),
            # Previous actions, -1 at an episode's first step (pymarl2's input).
            C.LAST_ACTION: torch.randint(-1, 4, (64,), generator=g),
        }
        out = module.forward_inference(batch)
        state_in = {k: v.expand(64, -1) for k, v in module.get_initial_state().items()}
        last = batch[C.LAST_ACTION]
        last_hot = torch.nn.functional.one_hot(last.clamp(min=0), 4).float()
        last_hot[last < 0] = 0.0
        q, _, _ = module.net(
            torch.cat([batch[Columns.OBS][C.OBS_KEY], last_hot], -1).unsqueeze(1),
            batch[C.AGENT_INDEX].unsqueeze(1),
            state_in,
        )
        expected = q[:, 0].masked_fill(mask == 0, float("-inf")).argmax(-1)
        assert torch.equal(out[Columns.ACTIONS], expected)
        assert set(out[Columns.STATE_OUT]) == {"h"}
        # Exploration with epsilon 1 (t = 0) is random but never unavailable.
        rand = module.forward_exploration(batch, t=0)[Columns.ACTIONS]
        assert (mask.gather(1, rand.unsqueeze(1)) == 1).all()
    finally:
        algo.stop()


# -- learner ------
def _filled_algo(config: QMIXConfig, episodes: int = 16) -> QMIX:
    algo = build(config)
    algo.replay.add(algo.env_runner.sample(num_episodes=episodes, random_actions=True))
    return algo


def _tensor_batch(learner, algo, episodes: int = 16):
    batch = build_train_batch(algo.replay.sample(episodes))
    return learner._convert_batch_type(batch)[C.SHARED_MODULE_ID]


def test_masked_actions_never_used_in_the_target_max(ray_start):
    algo = _filled_algo(small(QMIXConfig().task(MASKED)))
    try:
        learner = algo.learner_group._learner
        module = learner.module[C.SHARED_MODULE_ID].unwrapped()
        batch = _tensor_batch(learner, algo)
        avail = batch[Columns.OBS][C.ACTION_MASK_KEY]
        assert (avail[..., 3] == 0).any()
        # Make action 3 look hugely valuable to the online and the target network.
        with torch.no_grad():
            for net in (module.net, module._target_net):
                net.head.weight.zero_()
                net.head.bias.copy_(torch.tensor([0.0, 0.0, 0.0, 1000.0]))
        q = module.forward_train(batch)[C.Q_VALUES]
        config = algo.config
        targets = learner.compute_targets(batch=batch, q_online=q, config=config)
        # Where action 3 is unavailable for both agents at t+1, the bootstrap uses Q=0.
        blocked = (avail[:, 1:, :, 3] == 0).all(-1) & (batch[Columns.LOSS_MASK] > 0)
        assert blocked.any()
        unmasked = dict(batch)
        unmasked[Columns.OBS] = {
            **batch[Columns.OBS],
            C.ACTION_MASK_KEY: torch.ones_like(avail),
        }
        targets_all = learner.compute_targets(batch=unmasked, q_online=q, config=config)
        assert (targets_all[blocked] - targets[blocked]).abs().min() > 10.0
    finally:
        algo.stop()


def _weights_equal(a: torch.nn.Module, b: torch.nn.Module) -> bool:
    return all(
        torch.equal(x, y)
        for x, y in zip(a.state_dict().values(), b.state_dict().values(), strict=True)
    )


def test_target_networks_update_every_interval_episodes(ray_start):
    algo = _filled_algo(
        small(QMIXConfig().task(MASKED)).training(target_update_interval=200)
    )
    try:
        learner = algo.learner_group._learner
        agent = learner.module[C.SHARED_MODULE_ID].unwrapped()
        mixer = learner.module[C.MIXER_MODULE_ID].unwrapped()
        batch = build_train_batch(algo.replay.sample(16))
        counts = []
        for episodes in (50, 150, 199, 200, 250, 399, 400):
            results = learner.update(
                batch=batch,
                timesteps={
                    NUM_ENV_STEPS_SAMPLED_LIFETIME: 0,
                    NUM_EPISODES_LIFETIME: episodes,
                },
            )
            counts.append(int(results[C.SHARED_MODULE_ID][C.NUM_TARGET_UPDATES].peek()))
            synced = _weights_equal(agent.net, agent._target_net)
            assert synced == (episodes in (200, 400)), episodes
            assert _weights_equal(mixer.mixer, mixer._target_mixer) == synced
        assert counts == [0, 0, 0, 1, 1, 1, 2]
    finally:
        algo.stop()


# -- training ------
@pytest.mark.parametrize("variant", ["qmix", "vdn", "rsp", "rsp-nogate"])
def test_short_training_run_reports_metrics(ray_start, variant):
    config = QMIXConfig().task("builtin/distinct_roles")
    if variant == "vdn":
        config.training(mixer=VDNMixer)
    elif variant == "rsp":
        config.rsp()
    elif variant == "rsp-nogate":
        config.rsp(gate="none")
    algo = build(small(config))
    try:
        for _ in range(3):
            result = algo.train()
    finally:
        algo.stop()
    assert result[NUM_ENV_STEPS_SAMPLED_LIFETIME] >= 1500
    er = result["env_runners"]
    for key in (
        C.RSA_EPISODE_MEAN,
        C.RSA_STEP_MEAN,
        C.OBS_SIM_MEAN,
        C.TEAM_RETURN_MEAN,
    ):
        assert key in er, key
    assert er[C.EPISODE_LEN_MEAN] == 25
    learner = result["learners"][C.SHARED_MODULE_ID]
    for key in (C.QMIX_LOSS, C.TD_ERROR_ABS, C.Q_TAKEN_MEAN, C.TARGET_MEAN, C.EPSILON):
        assert np.isfinite(learner[key]), key
    assert 0.05 <= learner[C.EPSILON] < 1.0
    has_gate = variant == "rsp"
    assert (C.PREF_LOSS in learner) == has_gate
    if has_gate:
        for i in range(3):
            assert 0.0 <= learner[C.GATE_MEAN_AGENT.format(i)] <= 1.0
        assert 0.0 <= learner[C.PREF_TARGET_MEAN] <= 1.0
        for key in (C.GATE_MEAN, C.PREF_TAU_MEAN, C.OBS_SIM_MEAN):
            assert np.isfinite(learner[key]), key
    assert result[C.REPLAY_RESULTS][C.REPLAY_NUM_EPISODES] > 16


def test_rllib_generic_env_runner_works_too(ray_start):
    """The module is a regular stateful RLModule: RLlib's own runner can sample
    (without the last-action input, whose column only QMIXEnvRunner adds)."""
    from ray.rllib.env.multi_agent_env_runner import MultiAgentEnvRunner

    config = small(QMIXConfig().task("builtin/same_action").rsp()).env_runners(
        env_runner_cls=MultiAgentEnvRunner
    )
    config.training(obs_last_action=False)
    algo = build(config.training(train_batch_episodes=8))
    try:
        result = algo.train()
    finally:
        algo.stop()
    assert np.isfinite(result["learners"][C.SHARED_MODULE_ID][C.QMIX_LOSS])
    assert result[C.REPLAY_RESULTS][C.REPLAY_NUM_EPISODES] >= 8


def test_remote_env_runners_get_the_learner_weights(ray_start):
    # Synchronous sampling: after train() the runner must hold the learner's weights.
    # (With sample_ahead each sample request carries the weights at its start, so a
    # runner is one iteration behind by design; test_sample_ahead covers that.)
    algo = build(
        small(QMIXConfig().task("builtin/same_action").rsp())
        .env_runners(num_env_runners=1)
        .training(sample_ahead=False)
    )
    try:
        for _ in range(2):
            algo.train()
        learner_state = algo.learner_group.get_weights()[C.SHARED_MODULE_ID]
        # The sync after the updates is fire-and-forget (RLlib's sync_weights);
        # under load it can land after a first look: poll, bounded.
        deadline = time.monotonic() + 60
        while True:
            remote = algo.env_runner_group.foreach_env_runner(
                lambda r: r.module[C.SHARED_MODULE_ID].get_state(),
                local_env_runner=False,
            )[0]
            same = all(
                np.array_equal(np.asarray(v), np.asarray(learner_state[k]))
                for k, v in remote.items()
            )
            if same or time.monotonic() > deadline:
                break
            time.sleep(0.5)
        assert set(remote) <= set(learner_state)
        assert not any(k.startswith("_target") for k in remote)
        for key, value in remote.items():
            np.testing.assert_array_equal(value, learner_state[key])
    finally:
        algo.stop()


def test_checkpoint_round_trip(ray_start, tmp_path):
    config = small(QMIXConfig().task("builtin/same_action").rsp())
    algo = build(config)
    try:
        for _ in range(2):
            algo.train()
        algo.save_to_path(str(tmp_path))
        before = algo.learner_group._learner.module
        state_before = {
            mid: {k: v.clone() for k, v in before[mid].state_dict().items()}
            for mid in (C.SHARED_MODULE_ID, C.MIXER_MODULE_ID)
        }
        updates_before = algo.learner_group._learner._num_target_updates
    finally:
        algo.stop()
    restored = build(config)
    try:
        restored.restore_from_path(str(tmp_path))
        after = restored.learner_group._learner.module
        for mid, sd in state_before.items():
            sd_after = after[mid].state_dict()
            assert set(sd) == set(sd_after)
            for k, v in sd.items():
                torch.testing.assert_close(sd_after[k], v, rtol=0, atol=0)
        assert any("_target" in k for k in state_before[C.SHARED_MODULE_ID])
        assert restored.learner_group._learner._num_target_updates == updates_before
        runner = restored.env_runner.module[C.SHARED_MODULE_ID].state_dict()
        for k, v in runner.items():
            torch.testing.assert_close(
                v, state_before[C.SHARED_MODULE_ID][k], rtol=0, atol=0
            )
        restored.train()  # Training continues from the checkpoint.
    finally:
        restored.stop()


def test_standardized_rewards_are_used_and_checkpointed(ray_start, tmp_path):
    """The train batch's rewards are the sample's standardized by running
    statistics that took in its valid steps; the statistics come back from a
    checkpoint."""
    from rsp_rllib.algorithms.qmix import replay as R

    config = small(QMIXConfig().task(MASKED).training(standardize_rewards=True))
    algo = build(config)
    try:
        algo.train()
        stats = algo._reward_stats
        assert stats.count > 1
        sample = algo.replay.sample(8)
        filled = sample[R.FILLED].astype(bool)
        before = (stats.mean, stats.var, stats.count)
        out = algo._standardized(sample)
        rewards = sample[R.REWARD][filled].astype(np.float64)
        count = before[2] + rewards.size
        mean = before[0] + (rewards.mean() - before[0]) * rewards.size / count
        assert stats.count == pytest.approx(count)
        assert stats.mean == pytest.approx(mean)
        np.testing.assert_allclose(
            out[R.REWARD][filled],
            (rewards - stats.mean) / np.sqrt(stats.var),
            rtol=1e-5,
            atol=1e-6,
        )
        assert np.all(out[R.REWARD][~filled] == 0)
        saved = stats.get_state()
        algo.save_to_path(str(tmp_path))
    finally:
        algo.stop()
    restored = build(config)
    try:
        assert restored._reward_stats.get_state() != saved
        restored.restore_from_path(str(tmp_path))
        assert restored._reward_stats.get_state() == saved
    finally:
        restored.stop()


@pytest.mark.parametrize("agent_trunk", ["gru", "mlp"])
def test_qmix_learns_the_homogeneous_task(ray_start, agent_trunk):
    """QMIX reaches most of the ideal return (25) on builtin/same_action, with the
    GRU agent network and with the feed-forward one (EPyMARL's QMIX: no last-action
    input)."""
    config = (
        QMIXConfig()
        .task("builtin/same_action")
        .training(
            agent_trunk=agent_trunk,
            obs_last_action=agent_trunk == "gru",
            epsilon_anneal_steps=8000,
            train_batch_episodes=32,
            replay_capacity=1000,
            episodes_per_update=4,
        )
        .debugging(seed=1)
        .evaluation(
            # A separate (greedy) eval runner exists only with an interval; a huge
            # one never triggers: evaluate() is called below.
            evaluation_interval=10**6,
            evaluation_duration=16,
            evaluation_duration_unit="episodes",
            evaluation_config={"explore": False},
        )
    )
    algo = build(config)
    try:
        net = algo.get_module(C.SHARED_MODULE_ID).net
        assert isinstance(net.trunk, GRUTrunk) == (agent_trunk == "gru")
        while algo.train()[NUM_ENV_STEPS_SAMPLED_LIFETIME] < 25_000:
            pass
        assert algo.eval_env_runner.config.explore is False
        greedy = algo.evaluate()["env_runners"][C.TEAM_RETURN_MEAN]
    finally:
        algo.stop()
    assert greedy >= 20.0, greedy


@pytest.mark.parametrize(
    "name", sorted(n for n, v in ALGORITHMS.items() if v.base == "qmix")
)
def test_registry_variants(ray_start, name):
    variant = get_algorithm(name)
    config = small(variant.build(0.05 if variant.uses_beta else None)).task(
        "builtin/distinct_roles"
    )
    algo = build(config.training(train_batch_episodes=8))
    try:
        result = algo.train()
    finally:
        algo.stop()
    learner = result["learners"][C.SHARED_MODULE_ID]
    with_gate = (
        "qmix-rsp",
        "qmix-rsp-grutrunk",
        "qmix-rsp-nopref",
        "qmix-rsp-sharedtrunk",
    )
    assert (C.PREF_LOSS in learner) == (name in with_gate)
    rsp = algo.config.rsp_options
    assert (rsp is not None and rsp.share_trunk) == (name == "qmix-rsp-sharedtrunk")
    net = algo.get_module(C.SHARED_MODULE_ID).net
    gru_trunk = isinstance(getattr(net, "individual_trunk", None), GRUTrunk)
    assert gru_trunk == (name == "qmix-rsp-grutrunk")
    mixer = algo.config.mixer
    assert mixer is (VDNMixer if name == "vdn" else QMixer)
    assert algo.config.agent_id_onehot == (name != "qmix-noid")


def _greedy_return(config: QMIXConfig, steps: int) -> float:
    config.evaluation(
        evaluation_interval=10**6,  # Creates the greedy eval runner; see above.
        evaluation_duration=32,
        evaluation_duration_unit="episodes",
        evaluation_config={"explore": False},
    )
    algo = build(config)
    try:
        while algo.train()[NUM_ENV_STEPS_SAMPLED_LIFETIME] < steps:
            pass
        return algo.evaluate()["env_runners"][C.TEAM_RETURN_MEAN]
    finally:
        algo.stop()


@pytest.mark.slow
def test_rsp_solves_distinct_roles_where_plain_sharing_cannot(ray_start):
    """Ideal return 25; a shared policy without identity is capped at 25/3."""

    def config(rsp: bool) -> QMIXConfig:
        c = QMIXConfig().task("builtin/distinct_roles").debugging(seed=0)
        c.training(epsilon_anneal_steps=10_000)
        return c.rsp() if rsp else c.sharing(agent_id_onehot=False)

    assert _greedy_return(config(False), 30_000) < 25 / 3 + 0.5
    assert _greedy_return(config(True), 30_000) > 20.0


@pytest.mark.parametrize("variant", ["qmix", "qmix-rsp"])
def test_last_action_input_matches_pymarl2_stepwise(ray_start, variant):
    """pymarl2's mac.forward(batch, t) builds [obs_t, onehot(u_{t-1}) (zeros at t=0),
    agent id] and steps the GRU once per t. The train layout (whole sequences, last
    actions from the batch) must give the same Q-values as stepping the inference
    layout with the rsp_last_action column, step by step."""
    algo = _filled_algo(small(get_algorithm(variant).build(None).task(MASKED)))
    try:
        learner = algo.learner_group._learner
        module = learner.module[C.SHARED_MODULE_ID].unwrapped()
        assert module.cfg["obs_last_action"]
        batch = _tensor_batch(learner, algo)
        with torch.no_grad():
            q_train = module.forward_train(batch)[C.Q_VALUES]  # [B, T+1, n, A]
        obs = batch[Columns.OBS][C.OBS_KEY]
        acts = batch[Columns.ACTIONS].long()
        b, t1, n, _ = obs.shape
        lengths = batch[Columns.LOSS_MASK].sum(1).long() + 1  # Observations.
        state = {k: v.expand(b * n, -1) for k, v in module.get_initial_state().items()}
        for t in range(t1):
            last = (
                torch.full((b * n,), -1, dtype=torch.long)
                if t == 0
                else acts[:, t - 1].reshape(b * n)
            )
            step = {
                Columns.OBS: {
                    C.OBS_KEY: obs[:, t].reshape(b * n, -1),
                    C.ACTION_MASK_KEY: torch.ones(b * n, q_train.shape[-1]),
                },
                C.AGENT_INDEX: torch.arange(n).repeat(b),
                C.LAST_ACTION: last,
                Columns.STATE_IN: state,
            }
            with torch.no_grad():
                q, _, state, _ = module._rows_forward(step)
            # Steps within each episode (the train pass leaves the padding at 0).
            valid = lengths > t
            torch.testing.assert_close(
                q.view(b, n, -1)[valid], q_train[:, t][valid], rtol=1e-5, atol=1e-5
            )
    finally:
        algo.stop()


def _mixed_length_algo(variant: str):
    """A small ``variant`` on MASKED with episodes of mixed lengths (so its batches
    have padding), its replay filled with 40 episodes."""
    config = (
        get_algorithm(variant)
        .build(None)
        .task(MASKED, {"episode_len": 12, "terminate_prob": 0.15})
    )
    return _filled_algo(small(config), episodes=40)


@pytest.mark.parametrize("variant", ["qmix", "qmix-rsp"])
def test_train_pass_skips_the_padding_but_not_a_valid_step(ray_start, variant):
    """Episodes of mixed lengths: the length-bucketed train pass gives the padded
    pass's Q-values (and gate) at every valid step."""
    algo = _mixed_length_algo(variant)
    try:
        learner = algo.learner_group._learner
        module = learner.module[C.SHARED_MODULE_ID].unwrapped()
        batch = _tensor_batch(learner, algo, episodes=40)
        mask = batch[Columns.LOSS_MASK]
        lengths = mask.sum(1).long() + 1
        assert lengths.min() < lengths.max()  # Mixed lengths, so padding exists.
        padded = {k: v for k, v in batch.items() if k != Columns.LOSS_MASK}
        with torch.no_grad():
            fast = module.forward_train(batch)
            slow = module.forward_train(padded)
            fast_target = module.forward_target(batch)[C.Q_VALUES]
            slow_target = module.forward_target(padded)[C.Q_VALUES]
        t1 = fast[C.Q_VALUES].shape[1]
        valid = torch.arange(t1)[None, :] < lengths[:, None]  # [B, T+1]
        for a, b_ in ((fast[C.Q_VALUES], slow[C.Q_VALUES]), (fast_target, slow_target)):
            torch.testing.assert_close(a[valid], b_[valid], rtol=1e-5, atol=1e-5)
        if C.GATE in fast:
            torch.testing.assert_close(
                fast[C.GATE][valid], slow[C.GATE][valid], rtol=1e-5, atol=1e-5
            )
    finally:
        algo.stop()


@pytest.mark.parametrize("variant", ["qmix", "qmix-rsp"])
def test_mixers_skip_the_padding_with_the_same_loss_and_gradients(
    ray_start, variant, monkeypatch
):
    """Episodes of mixed lengths: the mixers on the rows that count give the loss,
    the targets and the gradients of the mixers over every padded row."""
    from rsp_rllib.algorithms.qmix.torch import qmix_torch_learner as qtl

    algo = _mixed_length_algo(variant)
    try:
        learner = algo.learner_group._learner
        batch = _tensor_batch(learner, algo, episodes=40)
        mask = batch[Columns.LOSS_MASK]
        assert not bool(mask.all())  # Padding exists.
        params = [p for m in learner.module.values() for p in m.parameters()]

        def loss_targets_grads():
            for p in params:
                p.grad = None
            fwd = learner.module[C.SHARED_MODULE_ID].unwrapped().forward_train(batch)
            loss = learner.compute_loss_for_module(
                module_id=C.SHARED_MODULE_ID,
                config=algo.config,
                batch=batch,
                fwd_out=fwd,
            )
            targets = learner.compute_targets(
                batch=batch, q_online=fwd[C.Q_VALUES], config=algo.config
            )
            loss.backward()
            grads = [torch.zeros_like(p) if p.grad is None else p.grad for p in params]
            return loss.detach(), targets, [g.clone() for g in grads]

        monkeypatch.setattr(qtl, "MIXER_SKIPS_PADDING", False)
        loss_all, targets_all, grads_all = loss_targets_grads()
        monkeypatch.setattr(qtl, "MIXER_SKIPS_PADDING", True)
        loss_rows, targets_rows, grads_rows = loss_targets_grads()
        torch.testing.assert_close(loss_rows, loss_all, rtol=1e-5, atol=1e-6)
        valid = mask > 0
        torch.testing.assert_close(
            targets_rows[valid], targets_all[valid], rtol=1e-5, atol=1e-6
        )
        assert any(bool(g.abs().sum() > 0) for g in grads_all)
        for a, b_ in zip(grads_rows, grads_all, strict=True):
            torch.testing.assert_close(a, b_, rtol=1e-4, atol=1e-6)
    finally:
        algo.stop()


def test_mix_rows_mixes_the_given_rows_only():
    """mix_rows: the full pass's Q_tot on the rows given, 0 and no gradient
    elsewhere; every row (or no state) is one plain pass."""
    from rsp_rllib.algorithms.qmix.torch.qmix_torch_learner import mix_rows
    from rsp_rllib.nn.mixers import QMixer

    torch.manual_seed(0)
    mixer = QMixer(3, 5)
    calls = []

    def mix(batch):
        calls.append(batch[C.AGENT_QS].shape)
        return {C.Q_TOT: mixer(batch[C.AGENT_QS], batch[C.STATE_KEY])}

    qs = torch.randn(4, 7, 3, requires_grad=True)
    state = torch.randn(4, 8, 5)[:, :7]  # A strided slice, as the learner passes.
    rows = torch.arange(7)[None, :] < torch.tensor([7, 3, 1, 5])[:, None]
    out = mix_rows(mix, qs, state, rows)
    assert calls[-1] == (int(rows.sum()), 3)
    full = mixer(qs, state)
    torch.testing.assert_close(out[rows], full[rows])
    assert bool((out[~rows] == 0).all())
    out.sum().backward()
    assert bool((qs.grad[~rows] == 0).all()) and bool(qs.grad[rows].abs().sum() > 0)
    mix_rows(mix, qs, state, torch.ones_like(rows))
    assert calls[-1] == (4, 7, 3)


def test_td_loss_is_half_the_masked_mean_squared_error(ray_start):
    """pymarl2's nq_learner: loss = sum(0.5 * td^2 * mask) / sum(mask)."""
    algo = _filled_algo(small(QMIXConfig().task(MASKED)))
    try:
        learner = algo.learner_group._learner
        module = learner.module[C.SHARED_MODULE_ID].unwrapped()
        mixer = learner.module[C.MIXER_MODULE_ID].unwrapped()
        batch = _tensor_batch(learner, algo)
        with torch.no_grad():
            fwd = module.forward_train(batch)
            loss = learner.compute_loss_for_module(
                module_id=C.SHARED_MODULE_ID,
                config=algo.config,
                batch=batch,
                fwd_out=fwd,
            )
            q = fwd[C.Q_VALUES]
            acts = batch[Columns.ACTIONS].long()
            t = acts.shape[1]
            chosen = q[:, :t].gather(-1, acts.unsqueeze(-1)).squeeze(-1)
            q_tot = mixer.forward_train(
                {C.AGENT_QS: chosen, C.STATE_KEY: batch[C.STATE_KEY][:, :t]}
            )[C.Q_TOT]
            targets = learner.compute_targets(
                batch=batch, q_online=q, config=algo.config
            )
            mask = batch[Columns.LOSS_MASK].float()
            reference = (0.5 * (q_tot - targets) ** 2 * mask).sum() / mask.sum()
        torch.testing.assert_close(loss, reference)
    finally:
        algo.stop()


def test_the_target_pass_reuses_inputs_only_of_the_very_same_batch(ray_start):
    """forward_train keeps its batch's inputs for forward_target; a target pass on
    another batch (same shapes, other observations) must not take them."""
    config = get_algorithm("qmix").build(None).task(MASKED, {"episode_len": 12})
    algo = _filled_algo(small(config), episodes=20)
    try:
        learner = algo.learner_group._learner
        module = learner.module[C.SHARED_MODULE_ID].unwrapped()
        batch_a = _tensor_batch(learner, algo, episodes=8)
        batch_b = dict(batch_a)
        obs = dict(batch_a[Columns.OBS])
        obs[C.OBS_KEY] = obs[C.OBS_KEY] + 1.0  # Other observations, same shapes.
        batch_b[Columns.OBS] = obs
        with torch.no_grad():
            fresh_b = module.forward_target(batch_b)[C.Q_VALUES]
            module.forward_train(batch_a)
            after_a = module.forward_target(batch_b)[C.Q_VALUES]
            module.forward_train(batch_a)
            reused_a = module.forward_target(batch_a)[C.Q_VALUES]
            fresh_a = module.forward_target(batch_a)[C.Q_VALUES]
        assert torch.equal(after_a, fresh_b)
        assert torch.equal(reused_a, fresh_a)
        assert not torch.equal(fresh_a, fresh_b)
    finally:
        algo.stop()


def test_agent_trunk_is_part_of_the_checkpoint_structure():
    """A GRU checkpoint does not restore into a feed-forward config (and back), and a
    config saved before ``agent_trunk`` existed reads as the GRU one."""
    from ray.rllib.algorithms.algorithm_config import AlgorithmConfig

    from rsp_rllib.checkpoints import config_differences

    gru = QMIXConfig().task("builtin/same_action")
    mlp = QMIXConfig().task("builtin/same_action").training(agent_trunk="mlp")
    diffs = config_differences(gru, mlp)
    assert len(diffs) == 1 and "'agent_trunk': 'gru'" in diffs[0], diffs
    assert "'agent_trunk': 'mlp'" in diffs[0]
    old = gru.get_state()
    del old["agent_trunk"]
    assert config_differences(AlgorithmConfig.from_state(old), gru) == []
