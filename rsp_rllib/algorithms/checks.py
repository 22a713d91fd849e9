"""Checks of numeric and boolean settings shared by the configs' ``validate()``:
each raises a ValueError that names the setting, the value and what was expected."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

_NUMBER = (int, float, np.integer, np.floating)


def _is_number(value: Any) -> bool:
    return isinstance(value, _NUMBER) and not isinstance(value, bool)


def check_positive(name: str, value: Any) -> None:
    """A finite number > 0 (not a bool)."""
    if not (_is_number(value) and math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")


def check_non_negative(name: str, value: Any) -> None:
    """A finite number >= 0 (not a bool)."""
    if not (_is_number(value) and math.isfinite(value) and value >= 0):
        raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")


def check_range(name: str, value: Any, low: float, high: float) -> None:
    """A number in ``[low, high]``."""
    if not (_is_number(value) and low <= value <= high):
        raise ValueError(f"{name} must be a number in [{low}, {high}], got {value!r}")


def check_int(name: str, value: Any, minimum: int) -> None:
    """An int >= ``minimum`` (not a bool)."""
    if not (
        isinstance(value, (int, np.integer))
        and not isinstance(value, bool)
        and value >= minimum
    ):
        raise ValueError(f"{name} must be an int >= {minimum}, got {value!r}")


def check_bool(name: str, value: Any) -> None:
    """True or False (not 0 / 1 or a string)."""
    if not isinstance(value, bool):
        raise ValueError(f"{name} must be True or False, got {value!r}")


def check_positive_or_schedule(name: str, value: Any) -> None:
    """A finite number > 0, or an RLlib schedule (``[[timestep, value], ...]``)
    whose values are finite and >= 0 (a schedule may anneal to 0)."""
    if isinstance(value, (list, tuple)):
        for point in value:
            if not (isinstance(point, (list, tuple)) and len(point) == 2):
                raise ValueError(
                    f"{name} schedule must be [[timestep, value], ...], got {value!r}"
                )
            check_non_negative(
                f"{name} (schedule value at timestep {point[0]})", point[1]
            )
        return
    check_positive(name, value)
