"""RSP's learner-side core, shared by every base algorithm: the preference target,
its running statistics, the preference loss and the RSP metrics.

MAPPO-RSP calls it from its learner connector (``PreferenceTargetConnector``, one
call per train batch, episodes concatenated), QMIX-RSP from its torch learner (one
call per replayed batch). Both hand it the same thing, the raw per-agent
observations ``[..., n, L]`` with an optional alive mask, so a change to the target
reaches both algorithms by construction.

The target (``../shared`` spec, RSP.md, "The preference loss", [decision, revised]):

    spread_l^t = population std across the (alive) agents of feature l at t
    os^t       = mean_l spread_l^t                     (the paper's raw metric)
    x^t        = mean over informative l of spread_l^t / sigma_l
    T^t        = smooth_step(tau - x^t, gamma)

where sigma_l is feature l's running population std over all (alive) agents and
timesteps the learner has trained on, and a feature is informative when
``sigma_l > INFORMATIVE_EPS``. x = 0 when all agents observe the same and about
sqrt((n - 1) / n) when their observations are independent draws, so one tau / gamma
works on every task. A task with no informative feature (every feature constant so
far) gets x = 0, i.e. T = smooth_step(tau, gamma): its agents do observe the same.
``tau="median"`` uses the running median of x instead of a fixed threshold.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import torch

from rsp_rllib import constants as C
from rsp_rllib.algorithms.rsp_options import (
    TAU_MEDIAN,
    RSPOptions,
    check_gamma,
    check_tau,
)
from rsp_rllib.nn.smooth_step import smooth_step

#: A feature whose running std is at most this is constant so far: left out of x.
INFORMATIVE_EPS = 1e-6
#: torch.quantile's input limit; larger metric inputs are strided down to it.
_QUANTILE_MAX = 1 << 20


class RunningMedian:
    """Median of the last ``window`` values pushed (``tau="median"``).

    Args:
        window: How many recent values count.
    """

    def __init__(self, window: int) -> None:
        if not (isinstance(window, int) and window >= 1):
            raise ValueError(f"tau_window must be an int >= 1, got {window!r}")
        self._history = np.zeros(window, np.float64)
        self._count = 0

    def push(self, values: np.ndarray) -> None:
        cap = self._history.shape[0]
        values = np.asarray(values, np.float64).reshape(-1)[-cap:]
        pos = (self._count + np.arange(values.shape[0])) % cap
        self._history[pos] = values
        self._count += values.shape[0]

    def value(self) -> float:
        filled = min(self._count, self._history.shape[0])
        if filled == 0:
            raise RuntimeError("running median requested before any value was pushed")
        return float(np.median(self._history[:filled]))

    def get_state(self) -> dict[str, Any]:
        return {"history": self._history.copy(), "count": self._count}

    def set_state(self, state: dict[str, Any]) -> None:
        self._history = np.asarray(state["history"], np.float64).copy()
        self._count = int(state["count"])


@dataclasses.dataclass
class TargetBatch:
    """What :meth:`PreferenceTarget.compute` returns, one value per row ``[...]``.

    Attributes:
        os: The paper's raw observation similarity os^t.
        spread: The relative spread x^t.
        target: T^t in [0, 1] (no gradient).
        tau: The threshold in force.
    """

    os: torch.Tensor
    spread: torch.Tensor
    target: torch.Tensor
    tau: float


class PreferenceTarget:
    """The preference target T^t and its running statistics (see the module doc).

    State (``get_state`` / ``set_state``, checkpointed by both learners): the
    per-feature running count, mean and sum of squared deviations, and the running
    median's history when ``tau="median"``.

    Args:
        tau: Threshold on the relative spread, or ``"median"``.
        gamma: Width of the smooth-step, > 0.
        tau_window: Values the running median covers.
    """

    def __init__(self, tau: float | str, gamma: float, tau_window: int = 10_000):
        self.tau = check_tau(tau)
        self.gamma = check_gamma(gamma)
        self._median = RunningMedian(tau_window) if self.tau == TAU_MEDIAN else None
        self._count = 0.0
        self._mean: torch.Tensor | None = None  # float64 [L]
        self._m2: torch.Tensor | None = None  # float64 [L]

    # -- running per-feature statistics -----------------------------------------
    def sigma(self) -> torch.Tensor | None:
        """Per-feature running population std ``[L]`` (None before any update)."""
        if self._mean is None or self._count <= 0:
            return None
        return (self._m2 / self._count).clamp(min=0.0).sqrt()

    def _update(self, obs: torch.Tensor, weight: torch.Tensor) -> None:
        """Chan's parallel merge of the rows ``obs [N, n, L]`` weighted ``[N, n]``."""
        w = weight.reshape(-1)
        count = float(w.sum())
        if count <= 0:
            return
        # Only the rows of weight > 0 (alive agents), one float64 copy of them
        # modified in place, and the weighted sums as matrix-vector products
        # (fewer passes over memory than elementwise products over every row; the
        # same statistics to float64 rounding, test; the speed-up is measured in
        # results/testbeds/fast_path.md).
        keep = (w > 0).nonzero().squeeze(1)
        x = obs.reshape(-1, obs.shape[-1]).index_select(0, keep).to(torch.float64)
        wk = w.index_select(0, keep).to(torch.float64)
        mean_b = (wk @ x) / count
        m2_b = wk @ x.sub_(mean_b).square_()
        if self._mean is None or self._mean.shape != mean_b.shape:
            if self._mean is not None:
                raise ValueError(
                    f"RSP preference target: observations have {mean_b.shape[0]} "
                    f"features, its running statistics {self._mean.shape[0]}"
                )
            self._count, self._mean, self._m2 = count, mean_b, m2_b
            return
        total = self._count + count
        delta = mean_b - self._mean
        self._mean = self._mean + delta * (count / total)
        self._m2 = self._m2 + m2_b + delta**2 * (self._count * count / total)
        self._count = total

    # -- the target -------------------------------------------------------------
    def compute(
        self,
        obs: torch.Tensor | np.ndarray,
        alive: torch.Tensor | np.ndarray | None = None,
        valid: torch.Tensor | np.ndarray | None = None,
        *,
        update: bool = True,
    ) -> TargetBatch:
        """os, x and T of every row, after folding the rows into the statistics.

        Args:
            obs: Raw observations ``[..., n, L]`` (any leading shape).
            alive: Optional bool ``[..., n]``; dead agents count in neither the
                spread nor the statistics. A row with no agent alive gets os = x = 0.
            valid: Optional ``[...]`` (bool or 0/1): rows that are data (padding
                rows get values but do not enter the statistics or the median).
            update: Fold the valid rows into the running statistics first.
        """
        obs = torch.as_tensor(obs, dtype=torch.float32)
        lead = obs.shape[:-2]
        n, L = obs.shape[-2:]
        total = math.prod(lead)
        a = (
            torch.ones((total, n), dtype=torch.float32)
            if alive is None
            else torch.as_tensor(alive).reshape(-1, n).to(torch.float32)
        )
        v = (
            None
            if valid is None
            else torch.as_tensor(valid).reshape(lead).to(torch.float32) > 0
        )
        if v is not None and not bool(v.all()):
            # Padding rows (most of a batch of short SMAX episodes) get os = x = 0
            # without passing over their [n, L] observations; the valid rows get
            # exactly what they would get in the padded computation (padding has
            # weight 0 in the statistics). They are gathered from ``obs`` as it
            # comes (often a non-contiguous slice of the train batch), never
            # copying the padded whole.
            rows = v.reshape(-1).nonzero().squeeze(1)
            x_v, a_v = obs[v.nonzero(as_tuple=True)], a[rows]
        else:
            rows, x_v, a_v = None, obs.reshape(-1, n, L), a
        if update:
            self._update(x_v, a_v)
        os_t, spread, tau = self._rows(x_v, a_v)
        if rows is not None:
            os_t = torch.zeros(total, dtype=torch.float32).index_copy(0, rows, os_t)
            spread = torch.zeros(total, dtype=torch.float32).index_copy(0, rows, spread)
        target = smooth_step(tau - spread, self.gamma)
        return TargetBatch(
            os=os_t.reshape(lead),
            spread=spread.reshape(lead),
            target=target.reshape(lead),
            tau=tau,
        )

    def _rows(
        self, x: torch.Tensor, a: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, float]:
        """os ``[N]``, x ``[N]`` and tau of data rows ``x [N, n, L]`` with alive
        ``a`` (the running median, if any, takes every row's x)."""
        na = a.sum(1, keepdim=True).clamp(min=1.0)  # [N, 1]
        wa = a.unsqueeze(-1)
        mean_a = (x * wa).sum(1) / na  # [N, L]
        # One temporary, squared and masked in place (the same numbers as the
        # out-of-place expression, bit for bit).
        dev = x - mean_a.unsqueeze(1)
        var = dev.square_().mul_(wa).sum(1) / na
        spread_l = var.clamp(min=0.0).sqrt()  # [N, L]; 0 where no agent alive
        os_t = spread_l.mean(-1)
        sigma = self.sigma()
        if sigma is None:
            raise RuntimeError(
                "RSP preference target: no statistics yet (the first batch had no "
                "valid, alive row)"
            )
        informative = sigma > INFORMATIVE_EPS
        if bool(informative.any()):
            rel = spread_l[:, informative] / sigma[informative].to(torch.float32)
            spread = rel.mean(-1)
        else:  # Every feature constant so far: the agents observe the same.
            spread = torch.zeros_like(os_t)
        if self._median is not None:
            self._median.push(spread.detach().cpu().numpy())
            tau = self._median.value()
        else:
            tau = float(self.tau)
        return os_t, spread, tau

    # -- state ------------------------------------------------------------------
    def get_state(self) -> dict[str, Any]:
        state: dict[str, Any] = {
            "count": self._count,
            "mean": None if self._mean is None else self._mean.numpy().copy(),
            "m2": None if self._m2 is None else self._m2.numpy().copy(),
        }
        if self._median is not None:
            state["median"] = self._median.get_state()
        return state

    def set_state(self, state: dict[str, Any]) -> None:
        if "mean" not in state:
            raise ValueError(
                "RSP preference target: this checkpoint's state has keys "
                f"{sorted(state)}; it was written by an rsp_rllib whose target used "
                "the raw os (no running feature statistics). Retrain, or restore "
                "with that version."
            )
        self._count = float(state["count"])
        self._mean = None if state["mean"] is None else torch.tensor(state["mean"])
        self._m2 = None if state["m2"] is None else torch.tensor(state["m2"])
        if self._median is not None:
            if "median" not in state:
                raise ValueError(
                    "RSP preference target: tau='median' but the checkpoint holds "
                    "no running median (it was trained with a fixed tau)"
                )
            self._median.set_state(state["median"])


def preference_loss(
    gate: torch.Tensor, target: torch.Tensor, n_agents: int, mask: torch.Tensor | None
) -> torch.Tensor:
    """L_pre = sum over agents of |g_a^t - T^t|, averaged over timesteps.

    With one row per (agent, timestep), that is ``n_agents`` times the (masked) mean
    of ``|g - T|`` over rows. No gradient flows through ``target``.

    Args:
        gate: g ``[B]``.
        target: T ``[B]``.
        n_agents: n.
        mask: optional bool ``[B]`` of valid rows.
    """
    err = (gate - target.detach()).abs()
    if mask is None:
        return n_agents * err.mean()
    return n_agents * err[mask].sum() / mask.sum().clamp(min=1)


def _quantiles(values: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    if values.numel() == 0:
        nan = torch.tensor(float("nan"))
        return nan, nan
    if values.numel() > _QUANTILE_MAX:
        values = values[:: math.ceil(values.numel() / _QUANTILE_MAX)]
    q = torch.quantile(values.float(), torch.tensor([0.1, 0.9]))
    return q[0], q[1]


def rsp_metrics(
    *,
    gate: torch.Tensor,
    agent_index: torch.Tensor,
    n_agents: int,
    target: torch.Tensor,
    spread: torch.Tensor,
    os: torch.Tensor,
    tau: float | torch.Tensor,
    l_pre: torch.Tensor,
    mask: torch.Tensor | None = None,
) -> dict[str, torch.Tensor | float]:
    """The per-iteration RSP metrics of one train batch (learner-metric keys).

    Every tensor argument holds one value per (agent, timestep) row, any shape, all
    the same: gate g, the agent's index, T, x and os of the row's timestep. ``mask``
    marks the rows that are data. Returns the masked mean of g, T, x and os, p10 /
    p90 of g and T, g per agent, the Pearson correlation of g with T over the rows
    (NaN when either is constant), tau and L_pre.
    """
    with torch.no_grad():
        g = gate.detach().reshape(-1)
        keep = (
            torch.ones_like(g, dtype=torch.bool)
            if mask is None
            else mask.reshape(-1).bool()
        )
        g = g[keep]
        t = target.reshape(-1)[keep].to(g.dtype)
        idx = agent_index.reshape(-1)[keep].long()
        total = max(g.numel(), 1)
        sums = torch.zeros(n_agents, dtype=g.dtype).index_add_(0, idx, g)
        counts = torch.zeros(n_agents, dtype=g.dtype).index_add_(
            0, idx, torch.ones_like(g)
        )
        per_agent = sums / counts.clamp(min=1)
        gc, tc = g - g.mean(), t - t.mean()
        denom = (gc.square().sum() * tc.square().sum()).sqrt()
        corr = (gc * tc).sum() / denom if float(denom) > 0 else torch.tensor(math.nan)
        g10, g90 = _quantiles(g)
        t10, t90 = _quantiles(t)
        stats: dict[str, Any] = {
            C.PREF_LOSS: l_pre.detach(),
            C.GATE_MEAN: g.sum() / total,
            C.GATE_P10: g10,
            C.GATE_P90: g90,
            C.PREF_TARGET_MEAN: t.sum() / total,
            C.PREF_TARGET_P10: t10,
            C.PREF_TARGET_P90: t90,
            C.GATE_TARGET_CORR: corr,
            C.REL_SPREAD_MEAN: spread.reshape(-1)[keep].sum() / total,
            C.PREF_TAU_MEAN: float(tau),
            C.OBS_SIM_MEAN: os.reshape(-1)[keep].sum() / total,
        }
        for i in range(n_agents):
            stats[C.GATE_MEAN_AGENT.format(i)] = per_agent[i]
    return stats


def preference_target_from_config(config: Any) -> PreferenceTarget | None:
    """The learner's preference target for an algorithm config's RSP options.

    None when the config has no RSP options or its gate is off (the gate-free
    ablation has no target).
    """
    options = RSPOptions.from_algorithm_config(config)
    if options is None or options.gate != "learned":
        return None
    return PreferenceTarget(options.tau, options.gamma, options.tau_window)
