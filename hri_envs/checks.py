"""One-line checks of the envs' numeric keyword arguments (``gym.make``, ``parallel_env``).

Each check raises :class:`~hri_envs.errors.ConfigurationError` (a ValueError)
naming the argument, the rule and the value, e.g.
``field_min must be a finite number > 0, got -5``.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence
from typing import Any

import numpy as np

from hri_envs.errors import ConfigurationError


def all_finite(arr: np.ndarray) -> bool:
    """Whether every entry of the float array ``arr`` is finite: one dot product finds any
    NaN or inf (the per-step checks' fast path); where a huge finite entry overflows it,
    the exact test decides."""
    return math.isfinite(np.vdot(arr, arr)) or bool(np.isfinite(arr).all())


def check_number(name: str, value: Any, *, low: float | None = None, strict: bool = True,
                 high: float | None = None) -> float:
    """``value`` as a float: a finite real (not a bool) with ``value > low`` (``>=``
    unless ``strict``) and ``value <= high`` where given."""
    rule = "a finite number"
    if low is not None:
        rule += f" {'>' if strict else '>='} {low:g}"
    if high is not None:
        rule += f"{' and' if low is not None else ''} <= {high:g}"
    ok = isinstance(value, numbers.Real) and not isinstance(value, bool)
    if ok:
        number = float(value)
        ok = math.isfinite(number)
        if ok and low is not None:
            ok = number > low if strict else number >= low
        if ok and high is not None:
            ok = number <= high
    if not ok:
        raise ConfigurationError(f"{name} must be {rule}, got {value!r}")
    return number


def check_positive_int(name: str, value: Any) -> int:
    """``value`` as an int >= 1 (numpy integers too, not bools)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1:
        raise ConfigurationError(f"{name} must be an integer >= 1, got {value!r}")
    return int(value)


def check_jitter(value: Any) -> tuple[float, float] | None:
    """``human_jitter``: None or (time jitter s, position jitter m), each finite and >= 0."""
    if value is None:
        return None
    if isinstance(value, str | bytes) or not isinstance(value, Sequence) or len(value) != 2:
        raise ConfigurationError(
            f"human_jitter must be None or (time s, position m), got {value!r}"
        )
    return (check_number("human_jitter[0] (time, s)", value[0], low=0.0, strict=False),
            check_number("human_jitter[1] (position, m)", value[1], low=0.0, strict=False))


def check_weights(name: str, weights: Any) -> None:
    """Every field of a reward-weights dataclass is a finite number >= 0 (a magnitude)."""
    for field_name, value in vars(weights).items():
        check_number(f"{name}.{field_name}", value, low=0.0, strict=False)


def check_env_numbers(*, physics_hz: Any, control_hz: Any, policy_hz: Any,
                      field_min: Any) -> None:
    """The numeric arguments both envs take; the rates' order (physics >= control >=
    policy, whole ratios) is :class:`hri_envs.core.Rates`'s check."""
    for name, value in (("physics_hz", physics_hz), ("control_hz", control_hz),
                        ("policy_hz", policy_hz), ("field_min", field_min)):
        check_number(name, value, low=0.0)
