"""RSP's options: the one source of their defaults, shared by every base algorithm."""

from __future__ import annotations

import dataclasses
import math
import numbers
from typing import Any

from rsp_rllib import constants as C
from rsp_rllib.nn.recurrent import INDIVIDUAL_TRUNKS, is_width

GATES = ("learned", "none")
#: ``tau`` value selecting the running median of x as the threshold.
TAU_MEDIAN = "median"


def check_tau(tau: Any) -> float | str:
    """``tau`` as stored: a finite float or ``"median"``; ValueError otherwise."""
    if isinstance(tau, str) and tau == TAU_MEDIAN:
        return TAU_MEDIAN
    if isinstance(tau, bool) or not isinstance(tau, numbers.Real):
        raise ValueError(
            f"RSP tau must be a finite number or {TAU_MEDIAN!r} (the running median "
            f"of the relative spread), got {tau!r}"
        )
    if not math.isfinite(tau):
        raise ValueError(f"RSP tau must be a finite number, got {tau!r}")
    return float(tau)


def check_gamma(gamma: Any) -> float:
    """``gamma`` as a float: a finite number > 0; ValueError otherwise."""
    ok = isinstance(gamma, numbers.Real) and not isinstance(gamma, bool)
    if not ok or not math.isfinite(gamma) or not gamma > 0:
        raise ValueError(
            f"RSP gamma (smooth-step width) must be a finite number > 0, got {gamma!r}"
        )
    return float(gamma)


#: Options that may be Tune search spaces (they act in the learner only, which
#: reads them per trial; the module's structure options cannot vary by trial).
SEARCHABLE = ("beta", "tau", "gamma")


def is_search_space(value: Any) -> bool:
    """Whether ``value`` is a Tune search space (``tune.grid_search([...])``,
    ``tune.uniform(...)``, ``tune.choice(...)``, ...)."""
    if isinstance(value, dict):
        return set(value) == {"grid_search"}
    return type(value).__module__.startswith("ray.tune.search")


def _search_candidates(value: Any) -> list[Any]:
    """The values of a search space that can be checked before any trial runs."""
    if isinstance(value, dict):
        return list(value["grid_search"])
    categories = getattr(value, "categories", None)
    out = [] if categories is None else list(categories)
    for bound in ("lower", "upper"):
        b = getattr(value, bound, None)
        if b is not None and not (bound == "lower" and b == float("-inf")):
            out.append(b)
    return out


def split_search_spaces(
    base: RSPOptions, options: dict[str, Any]
) -> tuple[RSPOptions, dict[str, Any]]:
    """``(options without search spaces, {name: search space})``.

    Every value a search space can be checked for now (grid values, categories,
    bounds) is validated like a plain option, so a bad one fails before Tune starts;
    the value each trial draws is validated again when its learner reads it.

    Raises:
        ValueError: A search space on an option other than :data:`SEARCHABLE`, or an
            invalid candidate value (the message names it).
    """
    spaces = {k: v for k, v in options.items() if is_search_space(v)}
    bad = sorted(set(spaces) - set(SEARCHABLE))
    if bad:
        raise ValueError(
            f"RSP options {bad} cannot be Tune search spaces (they shape the module); "
            f"only {list(SEARCHABLE)} can"
        )
    plain = base.replace(**{k: v for k, v in options.items() if k not in spaces})
    for name, space in spaces.items():
        for value in _search_candidates(space):
            plain.replace(**{name: value})
    return plain, spaces


@dataclasses.dataclass(frozen=True)
class RSPOptions:
    """Options of the revised shared policy.

    Attributes:
        beta: Weight of the preference loss L_pre (Eq. 12); 0 disables it (the
            "no preference loss" ablation). [decision, revised 2026-12-16] default
            0.1: the paper gives no value; in the beta sweep on the built-in tasks
            (``results/rsp/beta_sweep.md``) 0.1 is the smallest beta at which both
            MAPPO-RSP's and QMIX-RSP's gates follow the target, at no cost in return
            (0.01, the earlier default, left QMIX-RSP's gate near 0.5). Earlier
            rationale: beta * L_pre (<= n_agents) stays of the order of PPO's
            policy loss.
        gate: "learned" (weight network g, Eq. 8) or "none" (the Eq. 7 sum, the
            "no weight network" ablation).
        tau: Threshold of the target T = smooth_step(tau - x) on the relative
            observation spread x (``rsp_core``), or ``"median"``: the running median
            of x. [decision, revised] default 0.25: identical observations (x = 0)
            give T = 1, a spread of tau + gamma / 2 or more gives T = 0.
        gamma: Width of the smooth-step, > 0 ([decision, revised] default 0.5).
        tau_window: Timesteps covered by the running median (``tau="median"``).
        share_trunk: Put the individual heads on the shared policy's trunk instead
            of a separate individual trunk ([decision] default False).
        shared_agent_id: Feed the agent-ID one-hot to the shared network, as the base
            method (MAPPO / pymarl2's QMIX) does.
        gate_hidden: Hidden widths of the weight network.
        individual_hidden: Width of the individual trunk (QMIX: its GRU, or both
            layers of its feed-forward trunk; MAPPO: each of its hidden layers), or
            the widths of its layers (QMIX's feed-forward trunk, MAPPO); None =
            the shared network's width. A narrower or shallower trunk makes RSP
            cheaper and learned slower on the built-in tasks (results/performance.md).
        individual_trunk: Kind of the individual trunk: "mlp" (feed-forward, no
            state) or "gru" (recurrent); None = the base method's default: QMIX
            "mlp" ([decision], see ``RSPRecurrentQNetwork``), MAPPO the kind of its
            ``trunk`` setting.
    """

    beta: float = 0.1
    gate: str = "learned"
    tau: float | str = 0.25
    gamma: float = 0.5
    tau_window: int = 10_000
    share_trunk: bool = False
    shared_agent_id: bool = True
    gate_hidden: tuple[int, ...] = (32,)
    individual_hidden: int | tuple[int, ...] | None = None
    individual_trunk: str | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.beta, (int, float)) or not math.isfinite(self.beta):
            raise ValueError(f"RSP beta must be a finite number, got {self.beta!r}")
        if self.beta < 0:
            raise ValueError(f"RSP beta must be >= 0, got {self.beta!r}")
        if self.gate not in GATES:
            raise ValueError(f"RSP gate must be one of {GATES}, got {self.gate!r}")
        object.__setattr__(self, "tau", check_tau(self.tau))
        object.__setattr__(self, "gamma", check_gamma(self.gamma))
        if not (isinstance(self.tau_window, int) and self.tau_window >= 1):
            raise ValueError(
                f"RSP tau_window must be an int >= 1, got {self.tau_window!r}"
            )
        if not self.gate_hidden or any(int(w) < 1 for w in self.gate_hidden):
            raise ValueError(
                f"RSP gate_hidden must be positive widths, got {self.gate_hidden!r}"
            )
        object.__setattr__(self, "gate_hidden", tuple(int(w) for w in self.gate_hidden))
        w = self.individual_hidden
        if isinstance(w, (list, tuple)):
            if not w or not all(is_width(x) for x in w):
                raise ValueError(
                    f"RSP individual_hidden widths must be ints >= 1, got {w!r}"
                )
            w = tuple(int(x) for x in w)
            object.__setattr__(self, "individual_hidden", w)
        elif w is not None and not is_width(w):
            raise ValueError(
                f"RSP individual_hidden must be an int >= 1, a list of them or None, "
                f"got {w!r}"
            )
        if w is not None and self.share_trunk:
            raise ValueError(
                "RSP share_trunk=True puts the individual heads on the shared trunk; "
                f"individual_hidden={w} has no trunk to size (leave it None)"
            )
        kind = self.individual_trunk
        if kind is not None and kind not in INDIVIDUAL_TRUNKS:
            raise ValueError(
                f"RSP individual_trunk must be one of {INDIVIDUAL_TRUNKS} or None, "
                f"got {kind!r}"
            )
        if kind is not None and self.share_trunk:
            raise ValueError(
                "RSP share_trunk=True puts the individual heads on the shared trunk; "
                f"individual_trunk={kind!r} has no trunk to choose (leave it None)"
            )

    def replace(self, **changes: Any) -> RSPOptions:
        """A copy with ``changes`` applied (validated)."""
        unknown = set(changes) - {f.name for f in dataclasses.fields(self)}
        if unknown:
            raise TypeError(
                f"unknown RSP option(s) {sorted(unknown)}; expected "
                f"{[f.name for f in dataclasses.fields(self)]}"
            )
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["gate_hidden"] = list(self.gate_hidden)
        if isinstance(self.individual_hidden, tuple):
            d["individual_hidden"] = list(self.individual_hidden)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> RSPOptions:
        return cls(**d)

    def model_config(self) -> dict[str, Any]:
        """The RSPPolicyModule model_config entries these options set."""
        return {
            "gate": self.gate,
            "gate_hidden": list(self.gate_hidden),
            "share_trunk": self.share_trunk,
            "agent_id_onehot": self.shared_agent_id,
            "individual_hidden": (
                list(self.individual_hidden)
                if isinstance(self.individual_hidden, tuple)
                else self.individual_hidden
            ),
            "individual_trunk": self.individual_trunk,
        }

    @classmethod
    def from_algorithm_config(cls, config: Any) -> RSPOptions | None:
        """The options stored in ``config.learner_config_dict`` (None if absent)."""
        d = (getattr(config, "learner_config_dict", None) or {}).get(
            C.RSP_LEARNER_CONFIG_KEY
        )
        return None if d is None else cls.from_dict(d)
