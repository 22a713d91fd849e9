"""Every string key the package uses: module ids, batch columns, metric keys.

Keeping them in one place means a connector that writes a column and the module or
learner that reads it can never disagree on its spelling.
"""

from __future__ import annotations

# ---------------------------------------------------------------------------
# Module ids.
# ---------------------------------------------------------------------------
#: The one module that all agents map to when they share a policy.
SHARED_MODULE_ID = "shared"
#: QMIX's mixer: a learner-only module next to the agent network (never sampled with).
MIXER_MODULE_ID = "mixer"

# ---------------------------------------------------------------------------
# Observation dict keys (per agent) produced by ``rsp_rllib.envs.RSPMultiAgentEnv``.
# ---------------------------------------------------------------------------
#: The agent's raw local observation (what os^t is computed on).
OBS_KEY = "obs"
#: The environment's global state (for centralized critics / mixers).
STATE_KEY = "state"
#: 1.0 for an available action, 0.0 for an unavailable one.
ACTION_MASK_KEY = "action_mask"

#: PettingZoo's own convention for masked observations.
PZ_OBSERVATION_KEY = "observation"
PZ_ACTION_MASK_KEY = "action_mask"

#: Info key a task sets to True/False at the end of an episode to report a win.
INFO_WON_KEY = "won"
#: Info key a task sets every step to say whether the agent is alive (SMAC-style
#: dead agents stay in the episode with only a no-op; RSA and os leave them out).
INFO_ALIVE_KEY = "alive"

# ---------------------------------------------------------------------------
# Batch columns added by this package's connectors.
# ---------------------------------------------------------------------------
#: int64 [B], the agent's position in the ordered agent list.
AGENT_INDEX = "rsp_agent_index"
#: int64 [B], each row's previous action (-1 at an episode's first step): the
#: QMIX agent network's last-action input at inference (pymarl2's obs_last_action).
LAST_ACTION = "rsp_last_action"
#: float32 [B], observation similarity os^t of the row's timestep (train batch only).
OBS_SIMILARITY = "rsp_obs_similarity"
#: float32 [B], the relative observation spread x^t of the row's timestep (train
#: batch only; ``rsp_rllib.algorithms.rsp_core``).
REL_SPREAD = "rsp_rel_spread"
#: float32 [B], the preference target T^t = smooth_step(tau - x^t) (train batch only).
PREF_TARGET = "rsp_pref_target"
#: float32 [B], the threshold tau in force when the target was computed.
PREF_TAU = "rsp_pref_tau"
#: bool [B], whether the row's agent was alive when it observed (``INFO_ALIVE_KEY``;
#: True for tasks that report none): MAPPO's death masking (train batch only).
ACTIVE = "rsp_active"

# ---------------------------------------------------------------------------
# Forward-pass outputs added by the RSP module.
# ---------------------------------------------------------------------------
#: float32 [B], the weight network's output g(o) in [0, 1].
GATE = "rsp_gate"

# ---------------------------------------------------------------------------
# QMIX (value decomposition). Its train batch is joint: one row per episode with
# all agents aligned per timestep (see ``rsp_rllib.algorithms.qmix.replay``), under
# RLlib's own column names where one fits: ``Columns.OBS`` (a dict of ``OBS_KEY``
# [B, T+1, n, L] and ``ACTION_MASK_KEY`` [B, T+1, n, A]), ``STATE_KEY`` [B, T+1, S],
# ``Columns.ACTIONS`` [B, T, n], ``Columns.REWARDS`` (team reward) [B, T],
# ``Columns.TERMINATEDS`` [B, T] (1.0 at a terminal step only, never at a
# truncation), ``Columns.LOSS_MASK`` [B, T] (1.0 where the episode has a step) and
# ``ALIVE`` bool [B, T+1, n] (only when a sampled episode had a dead agent).
# ---------------------------------------------------------------------------
#: bool [B, T+1, n], False where a SMAC-style task says the agent is dead.
ALIVE = "rsp_alive"
#: float32 [..., A], the agent network's per-action Q-values (train: [B, T+1, n, A]).
Q_VALUES = "q_values"
#: float32 [..., n], per-agent values fed to the mixer.
AGENT_QS = "agent_qs"
#: float32 [...], the mixer's team value Q_tot.
Q_TOT = "q_tot"

# ---------------------------------------------------------------------------
# Config keys (``learner_config_dict`` / ``model_config``).
# ---------------------------------------------------------------------------
#: Key of the RSP options dict inside ``config.learner_config_dict``.
RSP_LEARNER_CONFIG_KEY = "rsp"
#: ``learner_config_dict`` key: separate Adam optimizers for actor and critic
#: (MAPPO's way; default True; ``enable_rsp`` sets False unless asked).
SEPARATE_OPTIMIZERS_KEY = "rsp_separate_optimizers"

# ---------------------------------------------------------------------------
# Metric keys. Env-runner metrics land under ``result["env_runners"][key]``;
# learner metrics under ``result["learners"][module_id][key]``.
# ---------------------------------------------------------------------------
#: Mean over the iteration's episodes of each episode's mean RSA.
RSA_EPISODE_MEAN = "rsa/episode_mean"
#: Mean RSA over all timesteps sampled in the iteration.
RSA_STEP_MEAN = "rsa/step_mean"
#: Mean observation similarity os^t over the iteration's timesteps.
OBS_SIM_MEAN = "obs_similarity/mean"
#: Team return: per episode, the mean over agents of each agent's return.
TEAM_RETURN_MEAN = "team/episode_return_mean"
#: Fraction of finished episodes whose final info said ``won=True``.
WIN_RATE = "team/win_rate"
#: Episode length.
EPISODE_LEN_MEAN = "team/episode_len_mean"

#: QMIX learner metrics (under the agent module id).
QMIX_LOSS = "loss"
TD_ERROR_ABS = "td_error_abs"
Q_TAKEN_MEAN = "q_taken_mean"
TARGET_MEAN = "target_mean"
EPSILON = "epsilon"
NUM_TARGET_UPDATES = "num_target_updates"
#: QMIX's replay metrics land under ``result[REPLAY_RESULTS]``.
REPLAY_RESULTS = "replay"
#: Episodes held in the replay buffer.
REPLAY_NUM_EPISODES = "num_episodes"

#: Learner metrics (per module).
PREF_LOSS = "rsp/pref_loss"
PREF_TARGET_MEAN = "rsp/pref_target_mean"
PREF_TARGET_P10 = "rsp/pref_target_p10"
PREF_TARGET_P90 = "rsp/pref_target_p90"
PREF_TAU_MEAN = "rsp/tau"
#: Mean relative observation spread x^t (what the target thresholds).
REL_SPREAD_MEAN = "rsp/rel_spread_mean"
GATE_MEAN = "rsp/gate_mean"
GATE_P10 = "rsp/gate_p10"
GATE_P90 = "rsp/gate_p90"
#: Pearson correlation of g with T over the batch's rows.
GATE_TARGET_CORR = "rsp/gate_target_corr"
#: Format with the agent index: ``GATE_MEAN_AGENT.format(i)``.
GATE_MEAN_AGENT = "rsp/gate_mean_agent_{}"

# ---------------------------------------------------------------------------
# Numerical safety and fault injection (``rsp_rllib.envs.wrappers`` /
# ``rsp_rllib.envs.faults``).
# ---------------------------------------------------------------------------
#: What ``RSPMultiAgentEnv`` does with NaN / inf in observations, states or rewards:
#: "raise" (default: a ValueError naming the agent and step) or "clip" (opt-in).
NONFINITE_MODES = ("raise", "clip")
#: Default bound of the opt-in clip: NaN -> 0, +-inf and finite values beyond it ->
#: +-NONFINITE_CLIP_VALUE.
NONFINITE_CLIP_VALUE = 1e6
#: Info key ``rsp_rllib.envs.faults.FaultyParallelEnv`` adds to every agent's info:
#: "<env instance id>:<episode index>", so tests can trace samples to episodes.
FAULT_TAG_KEY = "fault_tag"
