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


#: Bytes of float32 observations per chunk of rows in the target's passes: small
#: enough that the temporaries stay in the allocator's heap and the CPU's caches
#: (whole-batch temporaries of a 10-agent SMAX batch are ~50 MB each, and a fresh
#: allocation of that size is paid again in page faults on every call).
CHUNK_BYTES = 1 << 22


def _cat(parts: list[torch.Tensor]) -> torch.Tensor:
    return parts[0] if len(parts) == 1 else torch.cat(parts)


class _Chunks:
    """The data rows of one ``compute`` call, gathered chunk by chunk.

    Data rows are the valid ones (all when ``valid`` is None or all true), taken
    from ``obs`` as it comes (often a non-contiguous slice of a train batch) by
    their leading indices, never copying the padded whole; :data:`CHUNK_BYTES` of
    observations per chunk.

    Args:
        obs: ``[..., n, L]`` float32.
        alive: ``[prod(...), n]`` float32 weights (1 alive, 0 dead).
        valid: bool ``[...]`` or None.
    """

    def __init__(
        self, obs: torch.Tensor, alive: torch.Tensor, valid: torch.Tensor | None
    ) -> None:
        lead = obs.shape[:-2]
        n, L = obs.shape[-2:]
        self.obs = obs
        self.rows = None  # Flat indices of the data rows; None: every row.
        self.index = None  # Their leading indices (a tuple), or None: flat rows.
        if valid is not None and not bool(valid.all()):
            self.index = valid.nonzero(as_tuple=True)
            self.rows = valid.reshape(-1).nonzero().squeeze(1)
            alive = alive[self.rows]
        elif not obs.is_contiguous() and len(lead) > 1:
            self.index = torch.ones(lead, dtype=torch.bool).nonzero(as_tuple=True)
        self.flat = obs.reshape(-1, n, L) if self.index is None else None
        self.alive = alive
        self.count = alive.shape[0]
        step = max(1, CHUNK_BYTES // max(1, n * L * 4))
        self.spans = [
            slice(i, min(i + step, self.count)) for i in range(0, self.count, step)
        ] or [slice(0, 0)]  # No data row: one empty chunk.

    def __iter__(self):
        """``(x [c, n, L], alive [c, n])`` per chunk."""
        for span in self.spans:
            if self.index is None:
                x = self.flat[span]
            else:
                x = self.obs[tuple(i[span] for i in self.index)]
            yield x, self.alive[span]


class _BatchMoments:
    """Count, mean and squared deviations of one batch's alive rows, in float64,
    accumulated chunk by chunk around a shift (the running mean, else the first
    chunk's mean): ``mean = c + S1 / N`` and ``M2 = S2 - S1^2 / N`` with ``S1``,
    ``S2`` the weighted sums of ``x - c`` and ``(x - c)^2``. With the shift near the
    mean nothing cancels: the statistics of a two-pass computation to float64
    rounding (test)."""

    def __init__(self, shift: torch.Tensor | None) -> None:
        self.shift = shift
        self.count = 0.0
        self.s1: torch.Tensor | None = None
        self.s2: torch.Tensor | None = None

    def add(self, x: torch.Tensor, alive: torch.Tensor) -> None:
        """Folds in the rows ``x [c, n, L]`` of weight ``alive [c, n]`` > 0."""
        w = alive.reshape(-1)
        keep = (w > 0).nonzero().squeeze(1)
        if keep.numel() == 0:
            return
        xk = x.reshape(-1, x.shape[-1]).index_select(0, keep).to(torch.float64)
        wk = w.index_select(0, keep).to(torch.float64)
        count = float(wk.sum())
        if self.shift is None or self.shift.shape[0] != xk.shape[1]:
            self.shift = (wk @ xk) / count  # (A feature-count mismatch: _merge.)
        xk.sub_(self.shift)
        s1, s2 = wk @ xk, wk @ xk.square_()
        self.s1 = s1 if self.s1 is None else self.s1 + s1
        self.s2 = s2 if self.s2 is None else self.s2 + s2
        self.count += count

    def result(self) -> tuple[float, torch.Tensor, torch.Tensor]:
        """``(count, mean [L], M2 [L])`` (count > 0)."""
        mean = self.shift + self.s1 / self.count
        m2 = (self.s2 - self.s1 * self.s1 / self.count).clamp(min=0.0)
        return self.count, mean, m2


def _agent_spread(
    x: torch.Tensor, a: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-feature population std across the alive agents ``[c, L]`` (0 where no
    agent is alive) and its mean over features, os ``[c]``, of rows ``x [c, n, L]``
    with alive ``a [c, n]``."""
    na = a.sum(1, keepdim=True).clamp(min=1.0)  # [c, 1]
    wa = a.unsqueeze(-1)
    mean_a = (x * wa).sum(1) / na  # [c, L]
    # One temporary, squared and masked in place (the same numbers as the
    # out-of-place expression, bit for bit).
    dev = x - mean_a.unsqueeze(1)
    var = dev.square_().mul_(wa).sum(1) / na
    spread_l = var.clamp(min=0.0).sqrt()
    return spread_l, spread_l.mean(-1)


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

    def _merge(self, count: float, mean_b: torch.Tensor, m2_b: torch.Tensor) -> None:
        """Chan's parallel merge of one batch's count, mean and squared deviations."""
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

        One pass over the data rows, a chunk of :data:`CHUNK_BYTES` at a time
        (:class:`_Chunks`): each chunk's alive rows go into the batch's moments
        and its per-feature spreads are kept (n times smaller than the rows); the
        statistics are merged after the pass, and x divides the kept spreads by
        the merged sigma.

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
        chunks = _Chunks(obs, a, v)
        moments = _BatchMoments(self._mean) if update else None
        os_parts, spread_l_parts = [], []
        for x, a_c in chunks:
            if moments is not None:
                moments.add(x, a_c)
            spread_l, os_c = _agent_spread(x, a_c)
            spread_l_parts.append(spread_l)
            os_parts.append(os_c)
        if moments is not None and moments.count > 0:
            self._merge(*moments.result())
        spread, tau = self._relative_spread(spread_l_parts)
        os_t = _cat(os_parts)
        if chunks.rows is not None:
            rows = chunks.rows
            os_t = torch.zeros(total, dtype=torch.float32).index_copy(0, rows, os_t)
            spread = torch.zeros(total, dtype=torch.float32).index_copy(0, rows, spread)
        target = smooth_step(tau - spread, self.gamma)
        return TargetBatch(
            os=os_t.reshape(lead),
            spread=spread.reshape(lead),
            target=target.reshape(lead),
            tau=tau,
        )

    def _relative_spread(
        self, spread_l_parts: list[torch.Tensor]
    ) -> tuple[torch.Tensor, float]:
        """x ``[N]`` of the data rows from their per-feature spreads (chunks of
        ``[c, L]``), and tau (the running median, if any, takes every row's x)."""
        sigma = self.sigma()
        if sigma is None:
            raise RuntimeError(
                "RSP preference target: no statistics yet (the first batch had no "
                "valid, alive row)"
            )
        informative = sigma > INFORMATIVE_EPS
        if bool(informative.any()):
            sigma_inf = sigma[informative].to(torch.float32)
            spread = _cat(
                [(sl[:, informative] / sigma_inf).mean(-1) for sl in spread_l_parts]
            )
        else:  # Every feature constant so far: the agents observe the same.
            spread = torch.zeros(sum(sl.shape[0] for sl in spread_l_parts))
        if self._median is not None:
            self._median.push(spread.detach().cpu().numpy())
            tau = self._median.value()
        else:
            tau = float(self.tau)
        return spread, tau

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
