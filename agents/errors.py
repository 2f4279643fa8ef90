"""Exception tree of the agents package.

:class:`AgentsError` is the root; :class:`InputError` (also a ``ValueError``)
is what the command line turns into a one-line message and exit code 2.
"""

from __future__ import annotations

import numbers
from typing import Any


class AgentsError(Exception):
    """Root of every error raised by :mod:`agents` on purpose."""


class InputError(AgentsError, ValueError):
    """A user input is invalid: unknown policy, missing model file, unwritable output."""


def check_int(name: str, value: Any, minimum: int) -> int:
    """``value`` as an int >= ``minimum``, else InputError naming ``name`` (bools refused)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise InputError(f"{name} must be an integer, got {value!r}")
    if value < minimum:
        raise InputError(f"{name} must be >= {minimum}, got {value}")
    return int(value)
