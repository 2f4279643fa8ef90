"""The barriers of shields.barriers: the ungated lower bound F-hat and its authority at rest.

C.1 of docs/SHIELD.md: with the human frozen, F-hat (m = 1) <= F-bar, equal where every
robot point is faster than m_h and F-bar - F-hat = f_min per segment at rest. C.2: at rest
the gated field's rate does not depend on the robots' acceleration (m(0) = m'(0) = 0, the
degenerate case of the paper's row), F-hat's does, and its affine rate matches finite
differences of F-hat along a start from rest.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from shields.errors import ShieldConfigError
from shields.field import evaluate_field
from shields.filter import check_field_params

N, L, N_O = 3, 8, 15
F_MIN = 0.1


def scene(rng: np.random.Generator, speed: float, near: float = 0.5):
    """Random segments around the origin, a frozen human ``near`` m from them, robot
    endpoint speeds of about ``speed`` m/s (0: at rest)."""
    p0 = rng.normal(size=(N, L, 3))
    p1 = p0 + 0.5 * rng.normal(size=(N, L, 3))
    v0 = speed * rng.normal(size=(N, L, 3))
    v1 = v0 + speed * 0.5 * rng.normal(size=(N, L, 3))
    anchor = p0[0, 0] + near * rng.normal(size=3) / math.sqrt(3)
    hp = anchor + 0.3 * rng.normal(size=(N_O, 3))
    return p0, p1, v0, v1, hp, np.zeros((N_O, 3))


@pytest.mark.parametrize("speed", [0.0, 1e-4, 0.03, 0.1, 0.3, 2.0])
def test_ungated_field_bounds_the_gated_one_with_the_human_frozen(speed: float) -> None:
    rng = np.random.default_rng(int(speed * 1e4) + 1)
    for _ in range(30):
        p0, p1, v0, v1, hp, still = scene(rng, speed)
        gated = evaluate_field(p0, p1, v0, v1, hp, still, still).value
        lower = evaluate_field(p0, p1, v0, v1, hp, still, still, gated=False).value
        assert lower <= gated + 1e-9
        if speed == 0.0:  # the restart reserve: f_min per segment
            assert gated - lower == pytest.approx(F_MIN * N * L, rel=1e-12)
        if speed >= 2.0:  # every point fast: m = 1 on both
            assert gated - lower == pytest.approx(0.0, abs=1e-6 * gated)


def test_at_rest_only_the_ungated_rate_sees_the_acceleration() -> None:
    """The degenerate case: robots at rest. The gated field's weights vanish; the ungated
    field's rate is the finite-difference rate of F-hat for any start-up acceleration."""
    rng = np.random.default_rng(3)
    for _ in range(10):
        p0, p1, _, _, hp, still = scene(rng, 0.0)
        zero = np.zeros_like(p0)
        gated = evaluate_field(p0, p1, zero, zero, hp, still, still)
        lower = evaluate_field(p0, p1, zero, zero, hp, still, still, gated=False)
        assert np.abs(gated.W0).max() == 0.0 and np.abs(gated.W1).max() == 0.0
        assert np.abs(lower.W0).max() > 1e-3 and np.abs(lower.W1).max() > 1e-3
        a0, a1 = rng.normal(size=(2, N, L, 3))
        rate = lower.rate(a0, a1)
        h = 1e-6  # start from rest: p = p + a h^2 / 2, p_dot = a h
        moved = evaluate_field(p0 + 0.5 * a0 * h * h, p1 + 0.5 * a1 * h * h, a0 * h, a1 * h,
                               hp, still, still, gated=False).value
        assert (moved - lower.value) / h == pytest.approx(rate, rel=1e-4, abs=1e-6)
        # the gated field hardly moves in the same time: its change is of higher order
        moved_gated = evaluate_field(p0 + 0.5 * a0 * h * h, p1 + 0.5 * a1 * h * h, a0 * h,
                                     a1 * h, hp, still, still).value
        assert abs(moved_gated - gated.value) / h < 1e-3 * max(abs(rate), 1.0)


def test_approaching_the_human_from_rest_lowers_f_hat() -> None:
    """An acceleration towards the human makes the ungated rate negative (so (31b) limits
    it) while the gated rate stays 0 (the paper's row would let it pass)."""
    rng = np.random.default_rng(4)
    p0, p1, _, _, hp, still = scene(rng, 0.0, near=0.8)
    zero = np.zeros_like(p0)
    lower = evaluate_field(p0, p1, zero, zero, hp, still, still, gated=False)
    gated = evaluate_field(p0, p1, zero, zero, hp, still, still)
    towards = hp.mean(axis=0) - 0.5 * (p0 + p1)
    towards /= np.linalg.norm(towards, axis=-1, keepdims=True)
    assert lower.rate(towards, towards) < -1.0
    assert gated.rate(towards, towards) == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize(("m_h", "f_min", "ok"), [(0.1, 0.1, True), (0.05, 0.1, True),
                                                  (0.2, 0.1, False), (0.1, 0.05, False)])
def test_field_parameters_must_admit_the_lower_bound(m_h, f_min, ok) -> None:
    if ok:
        check_field_params(m_h, f_min)
    else:
        with pytest.raises(ShieldConfigError, match="tanh"):
            check_field_params(m_h, f_min)
