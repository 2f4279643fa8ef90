"""The robust shield's tightening (shields.robust, docs/SHIELD.md G), without a simulator.

- the margins bound the true field from below for every human state consistent with
  the measurement (sampled: positions within r, velocities within e and below V);
- their rates (the W0, W1, w the rows add) match finite differences of the margins;
- they vanish at zero bounds; bad bounds get one line naming the field.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from shield_cases import random_state

from shields.errors import ShieldConfigError
from shields.field import evaluate_field
from shields.robust import PerceptionBounds, RobustClearances, RobustFields, margins

N_O = 15


def scene(rng: np.random.Generator, speed: float) -> dict:
    """Three robots' segments near a 15-point human 0.6-3 m away, robots at ``speed``."""
    base = rng.uniform(-1.0, 1.0, (3, 1, 3)) * [2.0, 2.0, 0.0] + [0.0, 0.0, 1.0]
    p0 = base + rng.normal(scale=0.4, size=(3, 8, 3))
    p1 = p0 + rng.normal(scale=0.3, size=(3, 8, 3))
    v0 = rng.normal(scale=speed, size=(3, 8, 3))
    v1 = v0 + rng.normal(scale=0.3 * speed, size=(3, 8, 3))
    centre = rng.uniform(2.0, 3.5) * np.array([np.cos(a := rng.uniform(0, 6.3)), np.sin(a), 0])
    hp = centre + [0.0, 0.0, 1.0] + rng.normal(scale=0.3, size=(N_O, 3))
    hv = rng.normal(scale=0.5, size=(N_O, 3))
    return dict(seg_p0=p0, seg_p1=p1, seg_v0=v0, seg_v1=v1, human_p=hp, human_v=hv,
                human_a=np.zeros((N_O, 3)))


def bounds(r: float, e: float, speed: float = 2.0) -> PerceptionBounds:
    return PerceptionBounds(position=np.full(N_O, r), velocity=np.full(N_O, e),
                            speed=np.full(N_O, speed))


def field(s: dict, hp: np.ndarray, hv: np.ndarray, gated: bool = True):
    return evaluate_field(s["seg_p0"], s["seg_p1"], s["seg_v0"], s["seg_v1"], hp, hv,
                          np.zeros_like(hp), gated=gated)


def in_ball(rng, centre: np.ndarray, radius: float) -> np.ndarray:
    """Points of the ball's boundary and inside (the worst cases sit on it)."""
    u = rng.normal(size=centre.shape)
    u /= np.linalg.norm(u, axis=-1, keepdims=True)
    return centre + u * radius * rng.uniform(0.7, 1.0, (centre.shape[0], 1))


@pytest.mark.parametrize("robot_speed", [0.03, 0.3, 1.0])
@pytest.mark.parametrize(("r", "e"), [(0.02, 0.0), (0.3, 0.5), (0.6, 2.0)])
def test_the_margins_bound_every_consistent_human(robot_speed, r, e):
    rng = np.random.default_rng(7)
    worst = np.inf
    for _ in range(6):
        s = scene(rng, robot_speed)
        state = random_state(rng, **s)
        b = bounds(r, e)
        m = margins(state, b)
        est = field(s, s["human_p"], s["human_v"])
        est_hat = field(s, s["human_p"], np.zeros((N_O, 3)), gated=False)
        for _ in range(40):
            hp = in_ball(rng, s["human_p"], r)
            hv = in_ball(rng, s["human_v"], e) if e > 0 else s["human_v"]
            hv = hv * np.minimum(1.0, b.speed[:, None] / np.linalg.norm(hv, axis=1,
                                                                           keepdims=True))
            true = field(s, hp, hv).value
            true_hat = field(s, hp, np.zeros((N_O, 3)), gated=False).value
            assert true >= est.value - m.field - 1e-9
            assert true_hat >= est_hat.value - m.lower - 1e-9
            worst = min(worst, (true - est.value + m.field) / m.field)
    assert worst < 0.97   # the sampled humans come near the bound somewhere


def _moved_margins(s: dict, a0: np.ndarray, a1: np.ndarray, t: float,
                   b: PerceptionBounds):
    """The margins after the robots move for t s at endpoint accelerations a0, a1."""
    moved = {**s, "seg_p0": s["seg_p0"] + s["seg_v0"] * t + 0.5 * a0 * t * t,
             "seg_p1": s["seg_p1"] + s["seg_v1"] * t + 0.5 * a1 * t * t,
             "seg_v0": s["seg_v0"] + a0 * t, "seg_v1": s["seg_v1"] + a1 * t}
    return margins(random_state(np.random.default_rng(0), **moved), b)


def test_the_margins_rates_are_their_finite_differences():
    rng = np.random.default_rng(3)
    b = bounds(0.25, 0.8)
    h = 1e-6
    for speed in (0.05, 0.5):
        s = scene(rng, speed)
        a0, a1 = rng.normal(size=(3, 8, 3)), rng.normal(size=(3, 8, 3))
        m0, m1 = _moved_margins(s, a0, a1, 0.0, b), _moved_margins(s, a0, a1, h, b)
        rate_f = np.sum(m0.field_W0 * a0) + np.sum(m0.field_W1 * a1) + m0.field_w
        rate_l = np.sum(m0.lower_W0 * a0) + np.sum(m0.lower_W1 * a1) + m0.lower_w
        assert (m1.field - m0.field) / h == pytest.approx(rate_f, rel=1e-3, abs=1e-4)
        assert (m1.lower - m0.lower) / h == pytest.approx(rate_l, rel=1e-3, abs=1e-4)


def test_the_tightening_vanishes_at_zero_bounds():
    rng = np.random.default_rng(1)
    s = scene(rng, 0.5)
    state = random_state(rng, **s)
    zero = bounds(0.0, 0.0)
    assert zero.is_zero
    m = margins(state, zero)
    assert m.field == 0.0 and m.lower == 0.0 and m.field_w == 0.0
    assert not np.any(m.field_W0) and not np.any(m.lower_W1)
    plain = RobustFields(zero)(state)
    assert plain.total.value == field(s, s["human_p"], s["human_v"]).value
    small = margins(state, bounds(1e-6, 1e-6))
    assert 0.0 < small.field < 1e-3 and 0.0 < small.lower < 1e-3


def test_the_held_row_is_the_rate_of_the_held_field():
    """(31r) of the robust shield: the rate of F-bar(p^, v^) - delta_F with the frame held
    (the human's points do not move), against a finite difference of the robots' motion."""
    rng = np.random.default_rng(5)
    s = scene(rng, 0.6)
    b = bounds(0.2, 0.6)
    state = random_state(rng, **s, seg_jac0=np.zeros((3, 8, 3, 8)),
                         seg_jac1=np.zeros((3, 8, 3, 8)), seg_jdqd0=np.zeros((3, 8, 3)),
                         seg_jdqd1=np.zeros((3, 8, 3)))
    held = RobustFields(b)(state).frozen
    h = 1e-6
    moved = {**s, "seg_p0": s["seg_p0"] + h * s["seg_v0"], "seg_p1": s["seg_p1"] + h * s["seg_v1"]}
    later = field(moved, s["human_p"], s["human_v"]).value - margins(
        random_state(np.random.default_rng(0), **moved), b).field
    # zero endpoint accelerations: the rate is the constant w
    assert (later - held.value) / h == pytest.approx(held.w, rel=1e-4, abs=1e-3)


def test_the_clearances_shrink_by_the_radius():
    rng = np.random.default_rng(2)
    s = scene(rng, 0.3)
    bones = np.array([[0, 1], [1, 2], [2, 3]])
    state = random_state(rng, **s, seg_radius=np.full(8, 0.1), human_bones=bones,
                         bone_radius=np.full(3, 0.05))
    nominal = RobustClearances(bounds(0.0, 0.0))(state)
    robust = RobustClearances(bounds(0.2, 0.5))(state)
    np.testing.assert_allclose(robust.clearance, nominal.clearance - 0.2, atol=1e-12)
    assert np.all(robust.human_closing >= nominal.human_closing)


@pytest.mark.parametrize(("kwargs", "name"), [
    ({"position": [-0.1] * N_O}, "position"),
    ({"velocity": [np.nan] * N_O}, "velocity"),
    ({"speed": "fast"}, "speed"),
    ({"speed": [1.0] * 3}, "speed"),
])
def test_bad_bounds_name_the_field(kwargs, name):
    base = {"position": [0.1] * N_O, "velocity": [0.1] * N_O, "speed": [1.6] * N_O}
    with pytest.raises(ShieldConfigError, match=name) as err:
        PerceptionBounds(**{**base, **kwargs})
    assert "\n" not in str(err.value)


def test_bounds_for_another_skeleton_are_refused():
    rng = np.random.default_rng(4)
    state = random_state(rng, **scene(rng, 0.3))
    b = PerceptionBounds(position=[0.1] * 3, velocity=[0.1] * 3, speed=[1.0] * 3)
    with pytest.raises(ShieldConfigError, match="points"):
        RobustFields(b)(replace(state))
