"""Tests of shields.field against an independent scalar implementation of eqs. 14-20.

The reference integrates the pointwise formulas of DESIGN.md section 2 with adaptive
quadrature (scipy.integrate.quad), split where the integrands are not smooth.
"""

from __future__ import annotations

import sys

import numpy as np
import pytest
from scipy.integrate import quad

from shields.errors import ShieldConfigError
from shields.field import (
    D_EPS,
    FieldParams,
    evaluate_field,
    safety_field,
    safety_field_affine,
    safety_field_rate,
)

M_H, F_MIN = 0.1, 0.1
QUAD = {"epsabs": 1e-14, "epsrel": 1e-12, "limit": 400}


# ---------------------------------------------------------------- scalar reference


def ref_point(s, seg, hum):
    """f (eq. 14) and fdot (eq. 20) at segment parameter s; seg, hum are tuples of 3-vectors."""
    p0, p1, v0, v1, a0, a1 = seg
    po, vo, ao = hum
    p, v, a = p0 + (p1 - p0) * s, v0 + (v1 - v0) * s, a0 + (a1 - a0) * s
    r, u = p - po, v - vo
    d = np.linalg.norm(r)
    beta = r / d
    ddot = beta @ u
    speed = np.linalg.norm(v)
    x = speed / M_H
    m = 1.0 if x >= 1 else x**3 * (6 * x**2 - 15 * x + 10)
    dm = np.zeros(3) if (speed == 0 or x >= 1) else 30 * x**2 * (1 - x) ** 2 / M_H * v / speed
    alpha2 = np.tanh(ddot)
    f = d + m * alpha2 + (1 - m) * F_MIN
    dddot = beta @ (a - ao) + (u @ u - (beta @ u) ** 2) / d
    fdot = ddot + m * (1 - alpha2**2) * dddot + (alpha2 - F_MIN) * (dm @ a)
    return f, fdot


def ref_breaks(seg, hum):
    """Where the integrands are not smooth: closest point, |pdot| = m_h, slowest point."""
    p0, p1, v0, v1 = seg[:4]
    e, dv = p1 - p0, v1 - v0
    pts = [-(p0 - hum[0]) @ e / (e @ e)] if e @ e > 0 else []
    if dv @ dv > 0:
        pts.append(-(v0 @ dv) / (dv @ dv))
        roots = np.roots([dv @ dv, 2 * v0 @ dv, v0 @ v0 - M_H**2])
        pts += [r.real for r in roots if abs(r.imag) < 1e-14]
    return [0.0, *sorted(p for p in pts if 0 < p < 1), 1.0]


def ref_pair(seg, hum, k=0, absolute=False):
    """Integral over s of f (k = 0) or fdot (k = 1), or of |f|, for one segment and point."""
    bps = ref_breaks(seg, hum)

    def fun(s):
        val = ref_point(s, seg, hum)[k]
        return abs(val) if absolute else val

    return sum(quad(fun, a, b, **QUAD)[0] for a, b in zip(bps[:-1], bps[1:], strict=True))


def ref_field(cfg, k=0):
    """Per-robot F-bar_i (eq. 18), or its rate (k = 1), by the scalar reference."""
    p0, p1, v0, v1, a0, a1, hp, hv, ha = cfg
    out = np.zeros(p0.shape[0])
    for i in range(p0.shape[0]):
        for li in range(p0.shape[1]):
            seg = (p0[i, li], p1[i, li], v0[i, li], v1[i, li], a0[i, li], a1[i, li])
            for j in range(hp.shape[0]):
                out[i] += ref_pair(seg, (hp[j], hv[j], ha[j]), k) / hp.shape[0]
    return out


# ---------------------------------------------------------------- random configurations


def unit(rng):
    x = rng.normal(size=3)
    return x / np.linalg.norm(x)


def seg_point_distance(p0, p1, q):
    e = p1 - p0
    s = np.clip((q - p0) @ e / (e @ e), 0.0, 1.0)
    return np.linalg.norm(p0 + e * s - q)


def random_config(rng, n=2, n_seg=3, n_o=4, d_min=0.05, d_max=10.0, v_max=1.0, still=(),
                  fast=False):
    """Segments 0.1-1.2 m long, each human point at a log-uniform distance in
    [d_min, d_max] from a random segment (and nowhere closer than d_min), endpoint speeds
    up to v_max (10 m_h), human speeds up to 2 m/s. Robots in ``still`` do not move; with
    ``fast``, every robot point moves faster than m_h."""
    p0 = rng.uniform(-1.0, 1.0, (n, n_seg, 3))
    p1 = p0 + np.array([[unit(rng) * rng.uniform(0.1, 1.2) for _ in range(n_seg)]
                        for _ in range(n)])
    hp = np.zeros((n_o, 3))
    for j in range(n_o):
        while True:
            i, li = rng.integers(n), rng.integers(n_seg)
            q = p0[i, li] + (p1[i, li] - p0[i, li]) * rng.uniform(0, 1)
            q = q + unit(rng) * np.exp(rng.uniform(np.log(d_min), np.log(d_max)))
            dists = [seg_point_distance(p0[a, b], p1[a, b], q)
                     for a in range(n) for b in range(n_seg)]
            if min(dists) >= d_min:
                hp[j] = q
                break
    speed = lambda *shape: rng.uniform(0.0, v_max, shape)[..., None]  # noqa: E731
    v0 = rng.normal(size=(n, n_seg, 3)) * speed(n, n_seg) / np.sqrt(3)
    v1 = rng.normal(size=(n, n_seg, 3)) * speed(n, n_seg) / np.sqrt(3)
    if fast:  # parallel endpoint velocities, both faster than 2 m_h
        v0 = np.array([[unit(rng) * rng.uniform(0.2, v_max) for _ in range(n_seg)]
                       for _ in range(n)])
        v1 = v0 * rng.uniform(0.5, 2.0, (n, n_seg, 1))
    a0, a1 = rng.normal(size=(n, n_seg, 3)), rng.normal(size=(n, n_seg, 3))
    for i in still:
        v0[i] = v1[i] = a0[i] = a1[i] = 0.0
    hv = np.array([unit(rng) * rng.uniform(0, 2.0) for _ in range(n_o)])
    ha = rng.normal(size=(n_o, 3))
    return p0, p1, v0, v1, a0, a1, hp, hv, ha


def random_pair(rng, kind):
    """One segment and one human point (N = L = n_o = 1), hard cases by kind."""
    length = rng.uniform(0.05, 1.2) if kind != "close" else 1.2
    p0 = rng.uniform(-2, 2, 3)
    e = unit(rng) * length
    normal = np.cross(e, unit(rng))
    normal /= np.linalg.norm(normal)
    dist = 0.05 if kind == "close" else np.exp(rng.uniform(np.log(0.05), np.log(10.0)))
    po = p0 + e * rng.uniform(-0.1, 1.1) + normal * dist
    v0, v1 = unit(rng) * rng.uniform(0, 1.0), unit(rng) * rng.uniform(0, 1.0)
    if kind == "near_zero_speed":  # |pdot(s)| dips close to 0 inside the segment
        v1 = -v0 * rng.uniform(0.5, 2.0) + unit(rng) * 0.003
    if kind == "crossing":  # |pdot(s)| crosses m_h inside the segment
        v0, v1 = unit(rng) * 0.03, unit(rng) * 0.6
    if kind == "still_end":
        v0 = np.zeros(3)
    if kind == "fast":  # faster than m_h all along
        v1 = v0 / np.linalg.norm(v0) * rng.uniform(0.2, 1.0)
        v0 = v1 * rng.uniform(0.5, 2.0)
    vo = unit(rng) * rng.uniform(0, 2.0)
    a0, a1, ao = rng.normal(size=3), rng.normal(size=3), rng.normal(size=3)
    return tuple(x[None, None] for x in (p0, p0 + e, v0, v1, a0, a1)) + tuple(
        x[None] for x in (po, vo, ao))


def as_seg_hum(cfg):
    p0, p1, v0, v1, a0, a1, hp, hv, ha = cfg
    return (p0[0, 0], p1[0, 0], v0[0, 0], v1[0, 0], a0[0, 0], a1[0, 0]), (hp[0], hv[0], ha[0])


def field_args(cfg):
    p0, p1, v0, v1, _, _, hp, hv, _ = cfg
    return p0, p1, v0, v1, hp, hv


def rate_args(cfg):
    p0, p1, v0, v1, a0, a1, hp, hv, ha = cfg
    return p0, p1, v0, v1, a0, a1, hp, hv, ha


def evaluation(cfg, **kw):
    p0, p1, v0, v1, _, _, hp, hv, ha = cfg
    return evaluate_field(p0, p1, v0, v1, hp, hv, ha, **kw)


# ---------------------------------------------------------------- accuracy

PAIR_KINDS = ["random", "close", "near_zero_speed", "crossing", "still_end", "fast"]


@pytest.mark.parametrize("kind", PAIR_KINDS)
@pytest.mark.parametrize("seed", range(8))
def test_single_pair_matches_adaptive_quadrature(kind, seed):
    """F_{i,l,j} (eq. 16) and its rate within 1e-6 of the integral of |f| (resp. |fdot|)."""
    cfg = random_pair(np.random.default_rng([seed, PAIR_KINDS.index(kind)]), kind)
    seg, hum = as_seg_hum(cfg)
    ev = evaluation(cfg)
    assert abs(ev.value - ref_pair(seg, hum)) <= 1e-6 * ref_pair(seg, hum, absolute=True)
    rate = ev.rate(cfg[4], cfg[5])
    assert abs(rate - ref_pair(seg, hum, 1)) <= 1e-6 * ref_pair(seg, hum, 1, absolute=True)


@pytest.mark.parametrize(("seed", "motion"), [
    (0, "mixed"), (1, "one_still"), (2, "all_fast"), (3, "all_still"), (4, "mixed")])
def test_field_matches_adaptive_quadrature(seed, motion):
    """F-bar_i (eq. 18) and F-bar (eq. 19) for random multi-robot configurations."""
    still = {"one_still": (0,), "all_still": (0, 1)}.get(motion, ())
    cfg = random_config(np.random.default_rng(seed), still=still, fast=motion == "all_fast")
    ref = ref_field(cfg)
    per_robot = evaluation(cfg).per_robot
    np.testing.assert_allclose(per_robot, ref, rtol=1e-6)
    assert safety_field(*field_args(cfg)) == pytest.approx(ref.sum(), rel=1e-6)


@pytest.mark.parametrize("fast", [False, True])
def test_rate_matches_adaptive_quadrature(fast):
    cfg = random_config(np.random.default_rng(7), still=(1,), fast=fast)
    assert safety_field_rate(*rate_args(cfg)) == pytest.approx(ref_field(cfg, 1).sum(), rel=1e-6)


def test_default_rule_matches_a_much_finer_one():
    cfg = random_config(np.random.default_rng(11), n=3, n_seg=8, n_o=15, d_min=0.05)
    fine = evaluation(cfg, nodes=16, chunk_width=0.3)
    default = evaluation(cfg)
    assert default.value == pytest.approx(fine.value, rel=1e-8)
    assert default.rate(cfg[4], cfg[5]) == pytest.approx(fine.rate(cfg[4], cfg[5]), rel=1e-7)
    assert fine.n_nodes > 3 * default.n_nodes


# ---------------------------------------------------------------- rate


def trajectory(cfg, jerk_seed=0):
    """State at time t of points moving with the configuration's velocities and
    accelerations plus a random jerk (smooth, consistent to all orders)."""
    p0, p1, v0, v1, a0, a1, hp, hv, ha = cfg
    rng = np.random.default_rng(jerk_seed)
    jerks = [rng.normal(size=x.shape) * (np.abs(a).sum(-1, keepdims=True) > 0)
             for x, a in ((p0, a0), (p1, a1), (hp, ha))]

    def at(t):
        out = []
        for (p, v, a), j in zip(((p0, v0, a0), (p1, v1, a1), (hp, hv, ha)), jerks, strict=True):
            out.append((p + v * t + a * t**2 / 2 + j * t**3 / 6, v + a * t + j * t**2 / 2))
        (q0, w0), (q1, w1), (qh, wh) = out
        return q0, q1, w0, w1, qh, wh

    return at


@pytest.mark.parametrize("seed", range(4))
def test_rate_is_the_time_derivative_of_the_field(seed):
    """Central difference of F-bar along a smooth trajectory; robot 0 has still points,
    others cross m_h, human points come down to 0.05 m."""
    rng = np.random.default_rng(100 + seed)
    cfg = random_config(rng, n=3, n_seg=3, n_o=5, d_min=0.05, d_max=3.0, still=(0,))
    v0, v1 = cfg[2].copy(), cfg[3].copy()
    v0[1, 0] = 0.0  # a still endpoint that accelerates
    cfg = (*cfg[:2], v0, v1, *cfg[4:])
    at, h = trajectory(cfg, seed), 1e-4
    fd = (safety_field(*at(h)) - safety_field(*at(-h))) / (2 * h)
    rate = safety_field_rate(*rate_args(cfg))
    assert rate == pytest.approx(fd, rel=1e-5)


def test_affine_form_reproduces_the_direct_rate():
    cfg = random_config(np.random.default_rng(3), n=3, n_seg=8, n_o=15, still=(2,))
    ev = evaluation(cfg)
    direct = safety_field_rate(*rate_args(cfg))
    assert ev.rate(cfg[4], cfg[5]) == pytest.approx(direct, rel=1e-10)
    w0, w1, w = safety_field_affine(*field_args(cfg), cfg[8])
    assert np.sum(w0 * cfg[4]) + np.sum(w1 * cfg[5]) + w == pytest.approx(direct, rel=1e-10)
    assert ev.rate_per_robot(cfg[4], cfg[5]).sum() == pytest.approx(direct, rel=1e-10)
    # linear in the accelerations: a unit acceleration of one endpoint picks its weight
    a0 = np.zeros_like(cfg[4])
    a0[1, 2, 0] = 1.0
    assert ev.rate(a0, np.zeros_like(a0)) - ev.w == pytest.approx(ev.W0[1, 2, 0], rel=1e-9)


# ---------------------------------------------------------------- features and closed forms


@pytest.mark.parametrize(("v0", "v1"), [
    ((0.15, 0.0, 0.0), (0.0, 0.15, 0.0)),  # fast all along, v0.v1 = 0 below m_h^2
    ((0.3, 0.0, 0.0), (-0.3, 0.01, 0.0)),  # dips to 0.005 m/s mid-segment
    ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),  # still
])
def test_speed_pieces_with_fast_slow_and_still_robots_together(v0, v1):
    """One segment of each kind (the parametrised one, always fast, always still) and
    a human point near each: every F_{i,l,j} and its rate as the scalar reference."""
    rng = np.random.default_rng(21)
    p0 = np.array([[[0.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]], [[0.0, 2.0, 0.0]]])
    p1 = p0 + np.array([0.8, 0.0, 0.0])
    vel0 = np.array([[v0], [[0.5, 0.3, 0.0]], [[0.0, 0.0, 0.0]]])
    vel1 = np.array([[v1], [[0.4, -0.2, 0.1]], [[0.0, 0.0, 0.0]]])
    a0, a1 = rng.normal(size=(3, 1, 3)), rng.normal(size=(3, 1, 3))
    a0[2] = a1[2] = 0.0
    hp = np.array([[0.4, 0.1, 0.2], [0.3, 1.05, -0.1], [0.7, 2.2, 0.0]])
    hv, ha = rng.normal(size=(3, 3)), rng.normal(size=(3, 3))
    cfg = (p0, p1, vel0, vel1, a0, a1, hp, hv, ha)
    ev = evaluation(cfg)
    np.testing.assert_allclose(ev.per_robot, ref_field(cfg), rtol=1e-6)
    assert ev.rate(a0, a1) == pytest.approx(ref_field(cfg, 1).sum(), rel=1e-6)
    assert safety_field_rate(*rate_args(cfg)) == pytest.approx(ev.rate(a0, a1), rel=1e-10)
    assert not ev.W0[2].any() and not ev.W1[2].any()


def test_still_robots_feature_f1():
    """F.1: still robot points have local index f = d + f_min >= f_min, so F-bar is at
    least N L f_min, and the robots' accelerations do not enter the rate (m = m' = 0)."""
    cfg = random_config(np.random.default_rng(5), n=2, n_seg=3, n_o=4, still=(0, 1))
    seg, hum = as_seg_hum(cfg)
    for s in np.linspace(0, 1, 11):
        assert ref_point(s, seg, hum)[0] >= F_MIN
    for j in range(4):  # every local index F_{i,l,j}, one at a time
        for i, li in ((0, 0), (1, 2)):
            one = [x[i:i + 1, li:li + 1] for x in cfg[:4]] + [x[j:j + 1] for x in cfg[6:8]]
            assert safety_field(*one) >= F_MIN
    ev = evaluation(cfg)
    assert ev.value >= 2 * 3 * F_MIN
    assert not ev.W0.any() and not ev.W1.any()


def distance_integral(length, x0, h):
    """Integral over s in [0, 1] of |(length s, 0, 0) - (x0, h, 0)|, in closed form."""
    def g(x):
        return 0.5 * (x * np.hypot(x, h) + h * h * np.arcsinh(x / h))
    return (g(length - x0) - g(-x0)) / length


@pytest.mark.parametrize(("length", "x0", "h"), [
    (1.0, 0.5, 0.05), (1.2, 0.0, 0.05), (0.3, 2.0, 0.4), (1.0, -3.0, 10.0), (0.1, 0.05, 1e-3)])
def test_still_segment_closed_form(length, x0, h):
    """One still segment and one human point: F = integral of d + f_min, and its rate
    for a moving human point is -v_o . integral of (p - p_o) / d."""
    p0, p1 = np.zeros((1, 1, 3)), np.array([[[length, 0.0, 0.0]]])
    still = np.zeros((1, 1, 3))
    po, vo = np.array([[x0, h, 0.0]]), np.array([[0.7, -0.4, 0.3]])
    f = safety_field(p0, p1, still, still, po, vo)
    assert f == pytest.approx(distance_integral(length, x0, h) + F_MIN, rel=1e-12)
    d0, d1 = np.hypot(x0, h), np.hypot(length - x0, h)
    ddot = (-vo[0, 0] * (d1 - d0)
            + vo[0, 1] * h * (np.arcsinh((length - x0) / h) + np.arcsinh(x0 / h))) / length
    rate = safety_field_rate(p0, p1, still, still, still, still, po, vo, np.zeros((1, 3)))
    assert rate == pytest.approx(ddot, rel=1e-10, abs=1e-14)


def test_zero_length_segment_is_a_point():
    p = np.array([[[0.3, -0.2, 1.0]]])
    po, vo = np.array([[1.0, 1.0, 1.0]]), np.zeros((1, 3))
    f = safety_field(p, p, np.zeros_like(p), np.zeros_like(p), po, vo)
    assert f == pytest.approx(np.linalg.norm(p[0, 0] - po[0]) + F_MIN, rel=1e-12)


def test_translation_and_robot_permutation_invariance():
    cfg = random_config(np.random.default_rng(9), n=3, n_seg=4, n_o=6)
    ev = evaluation(cfg)
    shift = np.array([1000.0, -500.0, 20.0])
    moved = (cfg[0] + shift, cfg[1] + shift, *cfg[2:6], cfg[6] + shift, *cfg[7:])
    assert evaluation(moved).value == pytest.approx(ev.value, rel=1e-9)
    perm = [2, 0, 1]
    swapped = tuple(x[perm] for x in cfg[:6]) + cfg[6:]
    ev_swapped = evaluation(swapped)
    np.testing.assert_allclose(ev_swapped.per_robot, ev.per_robot[perm], rtol=1e-12)
    np.testing.assert_allclose(ev_swapped.W0, ev.W0[perm], rtol=1e-12, atol=1e-15)
    assert ev.value == pytest.approx(ev.per_robot.sum(), rel=1e-14)


# ---------------------------------------------------------------- guard d -> 0


@pytest.mark.parametrize("s_on", [0.0, 0.4, 1.0])
def test_human_point_on_a_segment_stays_finite(s_on):
    cfg = random_config(np.random.default_rng(13), n=1, n_seg=1, n_o=1)
    p0, p1 = cfg[0], cfg[1]
    on = p0[0] + (p1[0] - p0[0]) * s_on
    ev = evaluation((*cfg[:6], on, *cfg[7:]))
    assert np.isfinite([ev.value, ev.w, *ev.W0.ravel(), *ev.W1.ravel()]).all()
    assert np.isfinite(safety_field_rate(*rate_args((*cfg[:6], on, *cfg[7:]))))
    near = on + np.cross(p1[0, 0] - p0[0, 0], [0.3, 0.1, 0.9]) * 1e-7  # off the line
    nearby = evaluation((*cfg[:6], near, *cfg[7:])).value  # the field is continuous there
    assert abs(ev.value - nearby) <= 1e-6 * ref_pair(*as_seg_hum(cfg), absolute=True)
    assert D_EPS < 1e-7


# ---------------------------------------------------------------- vectorisation


def count_python_calls(fn):
    calls = 0

    def profiler(frame, event, arg):
        nonlocal calls
        calls += event in ("call", "c_call")

    sys.setprofile(profiler)
    try:
        fn()
    finally:
        sys.setprofile(None)
    return calls


@pytest.mark.parametrize("which", ["evaluate", "rate"])
def test_no_python_loop_over_robots_links_points_or_nodes(which):
    """The interpreter does the same work for 1 x 1 x 1 and 3 x 8 x 15 (x nodes)."""
    def run(cfg):
        if which == "evaluate":
            return lambda: evaluation(cfg)
        return lambda: safety_field_rate(*rate_args(cfg))

    def fast_config(n, n_seg, n_o):  # same code path: every robot point faster than m_h
        cfg = random_config(np.random.default_rng(1), n=n, n_seg=n_seg, n_o=n_o)
        v = np.ones((n, n_seg, 3))
        return (cfg[0], cfg[1], v, 2 * v, *cfg[4:])

    small, large = fast_config(1, 1, 1), fast_config(3, 8, 15)
    run(small)()  # warm caches
    run(large)()
    assert evaluation(large).n_nodes > 300 * evaluation(small).n_nodes / 20
    assert count_python_calls(run(small)) == count_python_calls(run(large))


# ---------------------------------------------------------------- bad input

ARGS = ["seg_p0", "seg_p1", "seg_v0", "seg_v1", "human_p", "human_v", "human_a"]
RATE_ARGS = ["seg_p0", "seg_p1", "seg_v0", "seg_v1", "seg_a0", "seg_a1",
             "human_p", "human_v", "human_a"]


def named_args(cfg, names):
    p0, p1, v0, v1, a0, a1, hp, hv, ha = cfg
    values = {"seg_p0": p0, "seg_p1": p1, "seg_v0": v0, "seg_v1": v1, "seg_a0": a0,
              "seg_a1": a1, "human_p": hp, "human_v": hv, "human_a": ha}
    return [values[n].copy() for n in names]


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("k", range(len(RATE_ARGS)))
def test_non_finite_input_is_named(k, bad):
    cfg = random_config(np.random.default_rng(2))
    args = named_args(cfg, RATE_ARGS)
    args[k].flat[1] = bad
    with pytest.raises(ShieldConfigError, match=RATE_ARGS[k]):
        safety_field_rate(*args)
    if RATE_ARGS[k] in ARGS:
        args = named_args(cfg, ARGS)
        args[ARGS.index(RATE_ARGS[k])].flat[1] = bad
        with pytest.raises(ShieldConfigError, match=RATE_ARGS[k]):
            evaluate_field(*args)


@pytest.mark.parametrize("k", range(len(RATE_ARGS)))
def test_mismatched_shape_is_named(k):
    args = named_args(random_config(np.random.default_rng(2)), RATE_ARGS)
    args[k] = args[k][..., :2] if k else args[k][None]
    with pytest.raises(ShieldConfigError, match=RATE_ARGS[k]):
        safety_field_rate(*args)
    args = named_args(random_config(np.random.default_rng(2)), RATE_ARGS)
    args[k] = args[k][:1]
    if k and RATE_ARGS[k] != "human_p":  # N and n_o are set by seg_p0 and human_p
        with pytest.raises(ShieldConfigError, match=RATE_ARGS[k]):
            safety_field_rate(*args)


def test_empty_and_wrong_rank_inputs():
    cfg = random_config(np.random.default_rng(2))
    args = named_args(cfg, ARGS)
    with pytest.raises(ShieldConfigError, match="human_p"):
        evaluate_field(*args[:4], np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3)))
    with pytest.raises(ShieldConfigError, match="seg_p0"):
        evaluate_field(np.zeros((2, 3)), *args[1:])
    ev = evaluate_field(*args)
    with pytest.raises(ShieldConfigError, match="seg_a1"):
        ev.rate(cfg[4], cfg[5][:, :1])
    with pytest.raises(ShieldConfigError, match="seg_a0"):
        ev.rate(np.full_like(cfg[4], np.nan), cfg[5])


@pytest.mark.parametrize("bad", ["complex", "text"])
@pytest.mark.parametrize("k", range(len(RATE_ARGS)))
def test_non_real_input_is_refused(k, bad):
    """Complex values (whose imaginary part a cast to float would drop) and text."""
    cfg = random_config(np.random.default_rng(2))
    args = named_args(cfg, RATE_ARGS)
    args[k] = args[k] + 1j if bad == "complex" else np.full(args[k].shape, "x")
    with pytest.raises(ShieldConfigError, match="real numbers"):
        safety_field_rate(*args)
    if RATE_ARGS[k] in ARGS:
        with pytest.raises(ShieldConfigError, match="real numbers"):
            evaluate_field(*[args[RATE_ARGS.index(n)] for n in ARGS])
    else:  # an acceleration: refused by the affine form's rate too
        a0, a1 = (args[RATE_ARGS.index(n)] for n in ("seg_a0", "seg_a1"))
        with pytest.raises(ShieldConfigError, match="real numbers"):
            evaluation(cfg).rate(a0, a1)


@pytest.mark.parametrize("kw", [
    {"m_h": 0.0}, {"m_h": -1.0}, {"m_h": np.nan}, {"f_min": np.inf}, {"nodes": 0},
    {"nodes": 2.5}, {"nodes": True}, {"chunk_width": 0.0}, {"chunk_width": np.inf}])
def test_bad_parameters(kw):
    with pytest.raises(ShieldConfigError, match=next(iter(kw))):
        FieldParams(**kw)
    with pytest.raises(ShieldConfigError, match=next(iter(kw))):
        safety_field(*field_args(random_config(np.random.default_rng(2))), **kw)


def test_results_are_read_only():
    ev = evaluation(random_config(np.random.default_rng(2)))
    for a in (ev.per_robot, ev.W0, ev.W1, ev.w_per_robot):
        with pytest.raises(ValueError, match="read-only"):
            a[...] = 0.0
