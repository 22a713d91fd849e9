"""Value types of the command-line options that ``rsp-rllib train`` and
``rsp-rllib sweep`` share: each one names the flag and what it expected."""

from __future__ import annotations

import argparse
import ast
import math
from collections.abc import Callable
from typing import Any


def parse_env_config(pairs: list[str], flag: str = "--env-config") -> dict[str, Any]:
    """``["n_agents=4", "noise=0.1"]`` -> ``{"n_agents": 4, "noise": 0.1}``.

    Values are read as Python literals where they parse (numbers, bools, lists),
    else kept as strings.
    """
    out: dict[str, Any] = {}
    for pair in pairs:
        key, sep, raw = pair.partition("=")
        if not sep or not key:
            raise argparse.ArgumentTypeError(f"{flag} expects key=value, got {pair!r}")
        try:
            out[key] = ast.literal_eval(raw)
        except (ValueError, SyntaxError):
            out[key] = raw
    return out


def int_at_least(minimum: int, what: str | None = None) -> Callable[[str], int]:
    """An argparse type: an integer >= ``minimum``; the message names ``what``
    (a flag) when given."""

    def parse(s: str) -> int:
        try:
            v = int(s)
        except ValueError:
            v = minimum - 1
        if v < minimum:
            prefix = f"{what} must be" if what else "expected"
            raise argparse.ArgumentTypeError(
                f"{prefix} an integer >= {minimum}, got {s}"
            )
        return v

    parse.__name__ = (what or f"int_at_least_{minimum}").lstrip("-").replace("-", "_")
    return parse


#: An integer >= 1 / >= 0.
positive_int = int_at_least(1)
nonneg_int = int_at_least(0)


def nonneg_float(what: str) -> Callable[[str], float]:
    """An argparse type: a finite number >= 0; the message names ``what``."""

    def parse(s: str) -> float:
        try:
            v = float(s)
        except ValueError:
            v = float("nan")
        if not math.isfinite(v):
            raise argparse.ArgumentTypeError(
                f"{what} must be a finite number >= 0, got {s}"
            )
        if v < 0:
            raise argparse.ArgumentTypeError(f"{what} must be >= 0, got {s}")
        return v

    parse.__name__ = what.lstrip("-").replace("-", "_")
    return parse
