"""Named algorithm variants: base methods, RSP, and the paper's ablations."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

from ray.rllib.algorithms.algorithm_config import AlgorithmConfig

from rsp_rllib.algorithms.mappo import MAPPOConfig
from rsp_rllib.algorithms.qmix import QMIXConfig, VDNMixer


@dataclasses.dataclass(frozen=True)
class AlgoVariant:
    """A named way to build a config.

    Attributes:
        name: CLI name, e.g. "mappo-rsp".
        base: Base method ("mappo", "qmix").
        variant: "shared+id", "shared", "no-sharing", "rsp", "rsp-no-pref",
            "rsp-no-gate", "vdn".
        description: One line for ``rsp-rllib list-algos``.
        build: ``build(beta) -> AlgorithmConfig`` (beta None = the default).
        uses_beta: Whether ``--beta`` applies.
    """

    name: str
    base: str
    variant: str
    description: str
    build: Callable[[float | None], AlgorithmConfig]
    uses_beta: bool = False


def _rsp_kwargs(beta: float | None) -> dict:
    return {} if beta is None else {"beta": beta}


ALGORITHMS: dict[str, AlgoVariant] = {
    v.name: v
    for v in [
        AlgoVariant(
            "mappo",
            "mappo",
            "shared+id",
            "MAPPO: shared actor + agent-ID one-hot, centralized critic (baseline)",
            lambda beta: MAPPOConfig().sharing("shared", agent_id_onehot=True),
        ),
        AlgoVariant(
            "mappo-noid",
            "mappo",
            "shared",
            "MAPPO with a plain shared actor, no agent ID",
            lambda beta: MAPPOConfig().sharing("shared", agent_id_onehot=False),
        ),
        AlgoVariant(
            "mappo-noshare",
            "mappo",
            "no-sharing",
            "MAPPO with one actor network per agent (no parameter sharing)",
            lambda beta: MAPPOConfig().sharing("none"),
        ),
        AlgoVariant(
            "mappo-rsp",
            "mappo",
            "rsp",
            "MAPPO-RSP: revised shared policy + preference loss",
            lambda beta: MAPPOConfig().rsp(**_rsp_kwargs(beta)),
            uses_beta=True,
        ),
        AlgoVariant(
            "mappo-rsp-nopref",
            "mappo",
            "rsp-no-pref",
            "ablation: MAPPO-RSP without the preference loss (beta = 0)",
            lambda beta: MAPPOConfig().rsp(beta=0.0),
        ),
        AlgoVariant(
            "mappo-rsp-nogate",
            "mappo",
            "rsp-no-gate",
            "ablation: MAPPO-RSP without the weight network (shared + individual)",
            lambda beta: MAPPOConfig().rsp(gate="none"),
        ),
        AlgoVariant(
            "qmix",
            "qmix",
            "shared+id",
            "QMIX (pymarl2): shared GRU Q-network + agent-ID one-hot, QMIX mixer",
            lambda beta: QMIXConfig().sharing("shared", agent_id_onehot=True),
        ),
        AlgoVariant(
            "qmix-noid",
            "qmix",
            "shared",
            "QMIX with a plain shared GRU Q-network, no agent ID",
            lambda beta: QMIXConfig().sharing("shared", agent_id_onehot=False),
        ),
        AlgoVariant(
            "qmix-rsp",
            "qmix",
            "rsp",
            "QMIX-RSP: revised shared Q-network (feed-forward individual trunk) + "
            "preference loss",
            lambda beta: QMIXConfig().rsp(**_rsp_kwargs(beta)),
            uses_beta=True,
        ),
        AlgoVariant(
            "qmix-rsp-grutrunk",
            "qmix",
            "rsp-gru-trunk",
            "QMIX-RSP with a second GRU as the individual trunk (slower than the "
            "default; speed and learning: results/qmix/rsp_trunk_kinds.md)",
            lambda beta: QMIXConfig().rsp(individual_trunk="gru", **_rsp_kwargs(beta)),
            uses_beta=True,
        ),
        AlgoVariant(
            "qmix-rsp-sharedtrunk",
            "qmix",
            "rsp-shared-trunk",
            "QMIX-RSP with the individual heads on the shared GRU (one GRU: faster, "
            "learns slower; results/qmix/rsp_trunk_variants.md)",
            lambda beta: QMIXConfig().rsp(share_trunk=True, **_rsp_kwargs(beta)),
            uses_beta=True,
        ),
        AlgoVariant(
            "qmix-rsp-nopref",
            "qmix",
            "rsp-no-pref",
            "ablation: QMIX-RSP without the preference loss (beta = 0)",
            lambda beta: QMIXConfig().rsp(beta=0.0),
        ),
        AlgoVariant(
            "qmix-rsp-nogate",
            "qmix",
            "rsp-no-gate",
            "ablation: QMIX-RSP without the weight network (shared + individual)",
            lambda beta: QMIXConfig().rsp(gate="none"),
        ),
        AlgoVariant(
            "vdn",
            "qmix",
            "vdn",
            "VDN: QMIX's agent network (+ ID) with a sum mixer",
            lambda beta: QMIXConfig().training(mixer=VDNMixer),
        ),
    ]
}


def get_algorithm(name: str) -> AlgoVariant:
    """The named variant; ValueError listing the known names otherwise."""
    try:
        return ALGORITHMS[name]
    except KeyError:
        raise ValueError(
            f"unknown algorithm {name!r}; expected one of {sorted(ALGORITHMS)}"
        ) from None
