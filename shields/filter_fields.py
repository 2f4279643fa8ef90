"""What the safety filter reads of the field on one tick, and the check of its parameters.

The three field evaluations of a tick (the real one, the human frozen, and ungated with
the human frozen, eqs. 14-25) as a :class:`FieldSet`, and the default way to get them,
:func:`evaluate_tick_fields`. Importable without numba and without shields.field (that
import is local to the call).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from shields.clearance import Clearances
from shields.errors import ShieldConfigError
from shields.state import ShieldState


class FieldLike(Protocol):
    """What the filter reads from a field evaluation (``shields.field.FieldEvaluation``).

    ``dF/dt = sum(W0 * a0) + sum(W1 * a1) + w`` for the segment endpoint
    accelerations a0, a1 (N, L, 3).
    """

    value: float
    W0: np.ndarray
    W1: np.ndarray
    w: float


@dataclass(frozen=True)
class FieldSet:
    """The three field evaluations of one tick: real, human frozen, ungated and frozen."""

    total: FieldLike
    frozen: FieldLike
    lower: FieldLike


FieldsFn = Callable[[ShieldState], FieldSet]
#: ``ShieldState -> Clearances | None``: the capsule clearances (default shields.clearance).
ClearancesFn = Callable[[ShieldState], "Clearances | None"]


@dataclass(frozen=True)
class _NoHuman:
    """The field of an empty cell: infinitely safe, insensitive to the robots."""

    value: float
    W0: np.ndarray
    W1: np.ndarray
    w: float


def evaluate_tick_fields(state: ShieldState) -> FieldSet:
    """Default :data:`FieldsFn`: the fields the env attached (``field``, and
    ``frozen_field`` and ``lower_field`` when it evaluated them in the same pass), and
    the others from one :func:`shields.field.evaluate_fields` call (they share their
    geometry)."""
    if state.field is not None and state.frozen_field is not None \
            and state.lower_field is not None:
        return FieldSet(state.field, state.frozen_field, state.lower_field)
    if state.human_p.shape[0] == 0:
        zeros = np.zeros_like(state.seg_p0)
        empty = _NoHuman(math.inf, zeros, zeros, 0.0)
        return FieldSet(empty, empty, empty)
    from shields.field import evaluate_fields  # local: keeps this module importable alone

    still = np.zeros_like(state.human_v)
    variants = [(still, still, True), (still, still, False)]
    if state.field is None:
        variants.insert(0, (state.human_v, state.human_a, True))
    fields = evaluate_fields(state.seg_p0, state.seg_p1, state.seg_v0, state.seg_v1,
                             state.human_p, tuple(variants), m_h=state.m_h, f_min=state.f_min)
    total = state.field if state.field is not None else fields[0]
    return FieldSet(total, fields[-2], fields[-1])



def check_field_params(m_h: float, f_min: float) -> None:
    """ShieldConfigError unless the ungated field bounds the gated one from below.

    With the human frozen, a robot point slower than m_h (where m < 1) has
    |d_dot| <= |p_dot| < m_h, and f >= d + tanh(d_dot) holds there iff
    tanh(d_dot) <= f_min (docs/SHIELD.md, C.1): so tanh(m_h) <= f_min is needed. The
    paper's values pass with little to spare (tanh(0.1) = 0.0997 <= 0.1).
    """
    if math.tanh(m_h) > f_min:
        raise ShieldConfigError(
            f"the shield's lower bound F-hat <= F-bar needs tanh(m_h) <= f_min; got m_h = "
            f"{m_h}, f_min = {f_min} (tanh(m_h) = {math.tanh(m_h):.4g})"
        )
