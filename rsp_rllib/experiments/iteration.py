"""What every run does at the end of a training iteration, one rule for
``rsp-rllib train`` and every sweep trial, and the per-iteration metrics
(:func:`flatten_result`) that their progress rows hold.

:class:`TrialResultHook` is attached to a run's config (``build_config(...,
budget=N)``), so the same code runs inside ``Algorithm.train()`` whether the
harness's own loop or Tune calls it:

1. **Evaluation freshness.** RLlib's results repeat the last evaluation's
   metrics in every later iteration; ``result[EVAL_FRESH_KEY]`` says whether the
   iteration's evaluation is its own (the count of evaluation episodes grew over
   it, :func:`evaluation_episodes`). The count is
   taken when the algorithm is built and when a checkpoint is loaded (Tune's
   restore; ``rsp-rllib train``'s resume calls :meth:`TrialResultHook.sync`), so
   the rule is exact after a resume too.
2. **The final policy is evaluated**: when the iteration reaches the budget and
   did not evaluate, the hook runs ``algorithm.evaluate()`` (if the run evaluates
   at all), so a run's last row always carries the final policy's greedy metrics.
3. **Evaluation time**: the iteration's wall seconds in greedy evaluation
   (``result[EVAL_TIME_KEY]``, the progress rows' ``eval_time_s``), so that
   training speed can be read without the tests.
4. **A compact progress copy** of the headline metrics, env steps/s and the ETA
   under ``result[PROGRESS_KEY]`` (Tune's table: its column lookup splits keys at
   "/", which RLlib's metric names such as ``team/episode_return_mean`` contain).
"""

from __future__ import annotations

import contextlib
import math
import os
import time
from typing import Any

from rsp_rllib import constants as C

#: The budget's unit (and Tune's stop criterion).
STEPS_KEY = "num_env_steps_sampled_lifetime"
#: Result key: whether the iteration's evaluation metrics are its own (True) or
#: RLlib's repeat of an earlier evaluation (False; progress rows drop them).
EVAL_FRESH_KEY = "rsp_eval_fresh"
#: Result key of the compact metrics that Tune's table shows.
PROGRESS_KEY = "rsp_progress"
#: Result key: wall seconds the iteration spent in greedy evaluation (measured by
#: the hook's evaluate callbacks), so training speed can exclude the tests.
EVAL_TIME_KEY = "rsp_eval_time_s"
#: Algorithm attributes: when the running evaluation started, and the evaluation
#: seconds of the iteration so far.
_EVAL_START_ATTR = "_rsp_evaluation_started"
_EVAL_SECONDS_ATTR = "_rsp_evaluation_seconds"
#: Algorithm attribute: evaluation episodes counted at the hook's last look.
_EVAL_EPISODES_ATTR = "_rsp_evaluation_episodes"
#: The agent module's learner statistics a progress row keeps (PPO's and QMIX's).
LEARNER_STATS = (
    "policy_loss",
    "vf_loss",
    "entropy",
    "vf_explained_var",
    "loss",
    "td_error_abs",
    "q_taken_mean",
    "target_mean",
    "epsilon",
)
#: Compact name -> ``flatten_result`` column.
PROGRESS_COLUMNS = {
    "return": "episode_return_mean",
    "win": "win_rate",
    "rsa": "rsa_mean",
    "test_return": "eval_episode_return_mean",
    "test_win": "eval_win_rate",
    "test_rsa": "eval_rsa_mean",
}


def _num(x: Any) -> float | None:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


#: Greedy test episodes per evaluation (the paper's protocol).
EVAL_EPISODES = 32


def evaluation_episodes(algorithm: Any) -> float:
    """Greedy-evaluation episodes ``algorithm`` has played in all (0 before any).

    RLlib's results repeat the last evaluation's metrics in every later iteration
    (its metrics logger keeps them), and the ``num_episodes_lifetime`` they report
    is not the running total; this count from the logger is. An iteration
    evaluated iff the count grew over it.
    """
    from ray.rllib.utils.metrics import (
        ENV_RUNNER_RESULTS,
        EVALUATION_RESULTS,
        NUM_EPISODES_LIFETIME,
    )

    key = (EVALUATION_RESULTS, ENV_RUNNER_RESULTS, NUM_EPISODES_LIFETIME)
    try:
        return float(algorithm.metrics.peek(key))
    except KeyError:  # No evaluation yet (peek's default does not cover parents).
        return 0.0


def eval_metrics(
    result: dict[str, Any], *, fresh: bool = True
) -> dict[str, float | None]:
    """Greedy-evaluation metrics of a result (all None if it has no evaluation).

    Args:
        result: ``algo.train()``'s result, or ``{"evaluation": algo.evaluate()}``.
        fresh: False when this iteration did not evaluate (see
            ``evaluation_episodes``): the repeated metrics are dropped.
    """
    er = ((result.get("evaluation") or {}).get("env_runners") or {}) if fresh else {}
    return {
        "eval_episode_return_mean": _num(er.get(C.TEAM_RETURN_MEAN)),
        "eval_rsa_mean": _num(er.get(C.RSA_EPISODE_MEAN)),
        "eval_win_rate": _num(er.get(C.WIN_RATE)),
        "eval_num_episodes": _num(er.get("num_episodes")),
    }


def flatten_result(
    result: dict[str, Any], *, eval_fresh: bool = True
) -> dict[str, float | None]:
    """The per-iteration metrics this project reports, from ``algo.train()``.

    ``eval_fresh=False`` drops the evaluation metrics RLlib repeats from an earlier
    iteration (``eval_metrics``).
    """
    er = result.get("env_runners", {})
    row: dict[str, float | None] = {
        "env_steps": _num(result.get("num_env_steps_sampled_lifetime")),
        "episode_return_mean": _num(er.get(C.TEAM_RETURN_MEAN)),
        "rllib_episode_return_mean": _num(er.get("episode_return_mean")),
        "episode_len_mean": _num(er.get(C.EPISODE_LEN_MEAN)),
        "rsa_mean": _num(er.get(C.RSA_EPISODE_MEAN)),
        "rsa_step_mean": _num(er.get(C.RSA_STEP_MEAN)),
        "obs_similarity_mean": _num(er.get(C.OBS_SIM_MEAN)),
        "win_rate": _num(er.get(C.WIN_RATE)),
        "num_episodes": _num(er.get("num_episodes")),
        **eval_metrics(result, fresh=eval_fresh),
        "eval_time_s": _num(result.get(EVAL_TIME_KEY)),
    }
    stats = (result.get("learners") or {}).get(C.SHARED_MODULE_ID)
    if isinstance(stats, dict):  # The agent module (QMIX's "mixer" has no such keys).
        for key in LEARNER_STATS:
            if key in stats:
                row[key] = _num(stats[key])
        for key, value in stats.items():
            if key.startswith("rsp/"):
                row[key.replace("/", "_")] = _num(value)
    return row


def progress_line(
    i: int, row: dict[str, Any], total_steps: int, sps: float, eta_s: float
) -> str:
    def f(key: str, fmt: str = "{:.3f}") -> str:
        v = row.get(key)
        return "-" if v is None else fmt.format(v)

    return (
        f"iter {i:4d} | steps {int(row['env_steps'] or 0):>8d}/{total_steps} | "
        f"{sps:7.0f} steps/s | return {f('episode_return_mean', '{:.2f}')} | "
        f"win {f('win_rate', '{:.2f}')} | RSA {f('rsa_mean')} | "
        f"os {f('obs_similarity_mean', '{:.4f}')} | g {f('rsp_gate_mean')} | "
        f"T {f('rsp_pref_target_mean')} | "
        f"ETA {eta_s:5.0f}s"
    )


def stop_algorithm(algorithm: Any) -> None:
    """Stops ``algorithm`` and removes the log directory that Tune's ``Trainable``
    made for it under ``~/ray_results`` when it was built outside Tune, if the run
    left it empty (the new API stack writes nothing there): one empty folder per
    run otherwise piles up in the user's home. A Tune trial's directory holds its
    files and is never touched."""
    from ray.train.constants import DEFAULT_STORAGE_PATH

    logdir = getattr(algorithm, "logdir", None)
    try:
        algorithm.stop()
    finally:
        if logdir and os.path.dirname(os.path.abspath(logdir)) == os.path.abspath(
            DEFAULT_STORAGE_PATH
        ):
            with contextlib.suppress(OSError):  # Not empty, or gone already.
                os.rmdir(logdir)


class TrialResultHook:
    """The end-of-iteration rule of every run (see the module docstring).

    Args:
        budget: Env steps of the run.
    """

    def __init__(self, budget: int) -> None:
        if isinstance(budget, bool) or not isinstance(budget, int) or budget < 1:
            raise ValueError(f"budget must be an integer >= 1, got {budget!r}")
        self.budget = budget

    def attach(self, config: Any) -> Any:
        """Registers the hook's callbacks on ``config`` (an AlgorithmConfig)."""
        return config.callbacks(
            on_algorithm_init=self.sync,
            on_checkpoint_loaded=self.sync,
            on_train_result=self,
            on_evaluate_start=self.evaluation_started,
            on_evaluate_end=self.evaluation_ended,
        )

    @staticmethod
    def sync(*, algorithm: Any, **kwargs: Any) -> None:
        """Takes the algorithm's evaluation-episode count as the baseline of its
        next iteration (after a build or a restore)."""
        setattr(algorithm, _EVAL_EPISODES_ATTR, evaluation_episodes(algorithm))

    @staticmethod
    def evaluation_started(*, algorithm: Any, **kwargs: Any) -> None:
        """Notes when a greedy evaluation starts (``on_evaluate_start``)."""
        setattr(algorithm, _EVAL_START_ATTR, time.perf_counter())

    @staticmethod
    def evaluation_ended(*, algorithm: Any, **kwargs: Any) -> None:
        """Adds the evaluation's wall time to the iteration's (``on_evaluate_end``)."""
        started = getattr(algorithm, _EVAL_START_ATTR, None)
        if started is not None:
            spent = getattr(algorithm, _EVAL_SECONDS_ATTR, 0.0)
            spent += time.perf_counter() - started
            setattr(algorithm, _EVAL_SECONDS_ATTR, spent)
            setattr(algorithm, _EVAL_START_ATTR, None)

    def __call__(self, *, algorithm: Any, result: dict, **kwargs: Any) -> None:
        steps = result.get(STEPS_KEY) or 0
        # Without a baseline (a hook called by hand on an algorithm it was not
        # attached to) the first call takes RLlib's word.
        seen = getattr(algorithm, _EVAL_EPISODES_ATTR, None)
        episodes = evaluation_episodes(algorithm)
        fresh = seen is None or episodes > seen
        if (
            steps >= self.budget
            and algorithm.config.evaluation_interval
            and eval_metrics(result, fresh=fresh)["eval_num_episodes"] is None
        ):
            result["evaluation"] = algorithm.evaluate()
            fresh, episodes = True, evaluation_episodes(algorithm)
        setattr(algorithm, _EVAL_EPISODES_ATTR, episodes)
        result[EVAL_FRESH_KEY] = fresh
        result[EVAL_TIME_KEY] = getattr(algorithm, _EVAL_SECONDS_ATTR, 0.0)
        setattr(algorithm, _EVAL_SECONDS_ATTR, 0.0)
        row = flatten_result(result, eval_fresh=fresh)
        progress = {
            short: row[key]
            for short, key in PROGRESS_COLUMNS.items()
            if row.get(key) is not None
        }
        elapsed = result.get("time_total_s") or 0.0
        if steps and elapsed > 0:
            progress["steps_per_s"] = steps / elapsed
            progress["eta_s"] = max(self.budget - steps, 0) / progress["steps_per_s"]
        result[PROGRESS_KEY] = progress

    def __eq__(self, other: object) -> bool:
        return isinstance(other, TrialResultHook) and other.budget == self.budget

    def __hash__(self) -> int:
        return hash((TrialResultHook, self.budget))
