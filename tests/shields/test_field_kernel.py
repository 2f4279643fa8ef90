"""The compiled field kernel (shields.field_kernel) against the numpy reference.

Every regime the quadrature has: fast robots, points crossing m_h, still robots and
still segments, near-zero speeds, a human point 5 cm from a link, the ungated field,
the human frozen; the three-robot, eight-link, fifteen-point shape of the env and
single pairs. Agreement to 1e-12 relative: F-bar and F-bar_i to themselves, W0 and W1
to their largest entry, and w, a sum of cancelling terms, to the scale of the terms
(|w| + |F-bar| + the largest weights, in SI units with speeds of order 1 m/s).
"""

from __future__ import annotations

import numpy as np
import pytest
from test_field import PAIR_KINDS, random_config, random_pair

from shields.errors import ShieldConfigError
from shields.field import evaluate_field, evaluate_fields, safety_field

RTOL = 1e-12


def assert_agree(new, ref):
    assert new.n_nodes == ref.n_nodes
    np.testing.assert_allclose(new.value, ref.value, rtol=RTOL, atol=0)
    np.testing.assert_allclose(new.per_robot, ref.per_robot, rtol=RTOL, atol=0)
    scale = abs(ref.w) + np.abs(ref.w_per_robot).max() + abs(ref.value) \
        + np.abs(ref.W0).max() + np.abs(ref.W1).max()
    assert abs(new.w - ref.w) <= RTOL * scale
    assert np.abs(new.w_per_robot - ref.w_per_robot).max() <= RTOL * scale
    for a, b in ((new.W0, ref.W0), (new.W1, ref.W1)):
        assert np.abs(a - b).max() <= RTOL * (np.abs(b).max() + 1e-300)


def both(cfg, frozen=False, **kw):
    p0, p1, v0, v1, _, _, hp, hv, ha = cfg
    if frozen:
        hv, ha = np.zeros_like(hv), np.zeros_like(ha)
    args = (p0, p1, v0, v1, hp, hv, ha)
    return evaluate_field(*args, **kw), evaluate_field(*args, backend="numpy", **kw)


REGIMES = {  # random_config keyword arguments
    "mixed": {},
    "fast": {"fast": True},
    "slow": {"v_max": 0.15},
    "around m_h": {"v_max": 0.25, "still": (1,)},
    "still": {"still": (0, 1, 2)},
    "close": {"d_min": 0.05, "d_max": 0.2},
}


@pytest.mark.parametrize("regime", REGIMES)
@pytest.mark.parametrize("gated", [True, False])
@pytest.mark.parametrize("frozen", [False, True])
def test_kernel_matches_numpy_in_every_regime(regime, gated, frozen):
    rng = np.random.default_rng(hash((regime, gated, frozen)) % 2**32)
    for _ in range(8):
        cfg = random_config(rng, n=3, n_seg=8, n_o=15, **REGIMES[regime])
        assert_agree(*both(cfg, frozen=frozen, gated=gated))


@pytest.mark.parametrize("kind", PAIR_KINDS)
def test_kernel_matches_numpy_on_hard_single_pairs(kind):
    rng = np.random.default_rng(7)
    for _ in range(40):
        cfg = random_pair(rng, kind)
        for gated in (True, False):
            assert_agree(*both(cfg, gated=gated))


def test_kernel_matches_numpy_with_other_rules_and_parameters():
    rng = np.random.default_rng(3)
    cfg = random_config(rng, n=2, n_seg=4, n_o=5, v_max=0.3)
    for kw in ({"nodes": 3}, {"nodes": 10, "chunk_width": 0.4}, {"m_h": 0.3, "f_min": 0.2}):
        assert_agree(*both(cfg, **kw))


def test_kernel_handles_degenerate_segments_and_contact():
    """A zero-length segment agrees to 1e-12. A human point ON a segment is guarded (d >=
    D_EPS) in both; there the reference's squared distance to the line is rounding
    (|r0|^2 - (r0.e)^2 / |e|^2 from expanded dot products) while the kernel forms r0
    first, so only finiteness and F-bar (to 1e-8) are compared."""
    rng = np.random.default_rng(5)
    cfg = list(random_config(rng, n=2, n_seg=3, n_o=4))
    cfg[1] = cfg[1].copy()
    cfg[1][0, 0] = cfg[0][0, 0]  # a zero-length segment
    assert_agree(*both(tuple(cfg)))
    cfg[6] = cfg[6].copy()
    cfg[6][0] = 0.5 * (cfg[0][1, 1] + cfg[1][1, 1])  # a human point on a segment
    new, ref = both(tuple(cfg))
    assert np.isfinite([new.value, new.w]).all() and np.isfinite(new.W0).all()
    np.testing.assert_allclose(new.value, ref.value, rtol=1e-8)


@pytest.mark.parametrize("still", [(), (1,)])
def test_batched_fields_equal_single_calls_bit_for_bit(still):
    """Robots moving around m_h, and one of them at rest (its chunks a block of their
    own in the gated pass)."""
    cfg = random_config(np.random.default_rng(11), n=3, n_seg=8, n_o=15, v_max=0.3,
                        still=still)
    p0, p1, v0, v1, _, _, hp, hv, ha = cfg
    zero = np.zeros_like(hv)
    variants = ((hv, ha, True), (zero, zero, True), (zero, zero, False))
    for backend in ("numba", "numpy"):
        batch = evaluate_fields(p0, p1, v0, v1, hp, variants, backend=backend)
        for ev, (v, a, g) in zip(batch, variants, strict=True):
            one = evaluate_field(p0, p1, v0, v1, hp, v, a, gated=g, backend=backend)
            assert ev.value == one.value and ev.w == one.w
            np.testing.assert_array_equal(ev.W0, one.W0)
            np.testing.assert_array_equal(ev.W1, one.W1)


def test_safety_field_uses_the_same_pass():
    cfg = random_config(np.random.default_rng(2), n=3, n_seg=8, n_o=15)
    p0, p1, v0, v1, _, _, hp, hv, _ = cfg
    ref = evaluate_field(p0, p1, v0, v1, hp, hv, np.zeros_like(hv), backend="numpy")
    np.testing.assert_allclose(safety_field(p0, p1, v0, v1, hp, hv), ref.value, rtol=RTOL)


def test_unknown_backend_is_refused():
    cfg = random_config(np.random.default_rng(0))
    with pytest.raises(ShieldConfigError, match="backend"):
        both(cfg, backend="fortran")


def test_results_are_read_only_and_finite_check_names_the_input():
    cfg = random_config(np.random.default_rng(0))
    ev = both(cfg)[0]
    for a in (ev.W0, ev.W1, ev.per_robot, ev.w_per_robot):
        assert not a.flags.writeable
    p0, p1, v0, v1, _, _, hp, hv, ha = cfg
    bad = hv.copy()
    bad[1, 2] = np.nan
    with pytest.raises(ShieldConfigError, match="human_v"):
        evaluate_field(p0, p1, v0, v1, hp, bad, ha)


@pytest.mark.parametrize("v_max", [0.05, 0.3, 1.0])
def test_batched_gated_and_ungated_of_one_human_equal_single_calls(v_max):
    cfg = random_config(np.random.default_rng(12), n=3, n_seg=8, n_o=15, v_max=v_max,
                        fast=v_max == 1.0)
    p0, p1, v0, v1, _, _, hp, hv, ha = cfg
    zero = np.zeros_like(hv)
    gated, ungated = evaluate_fields(p0, p1, v0, v1, hp, ((zero, zero, True),
                                                           (zero, zero, False)))
    alone = evaluate_field(p0, p1, v0, v1, hp, zero, zero, gated=False)
    assert ungated.value == alone.value and ungated.w == alone.w
    np.testing.assert_array_equal(ungated.W0, alone.W0)
    if v_max == 1.0:  # every point faster than m_h: the gate changes nothing
        assert ungated.value == gated.value
        np.testing.assert_array_equal(ungated.W1, gated.W1)


def test_twins_follow_array_equal_and_inputs_of_other_layouts_give_the_same_fields():
    from shields.field_kernel import twins

    cfg = random_config(np.random.default_rng(13), n=3, n_seg=8, n_o=15, v_max=0.3)
    p0, p1, v0, v1, _, _, hp, hv, ha = cfg
    zero, neg_zero = np.zeros_like(hv), -np.zeros_like(hv)
    stack_v = np.array([hv, zero, neg_zero, hv.copy(), zero])
    stack_a = np.array([ha, zero, zero, ha, ha])
    np.testing.assert_array_equal(twins(stack_v, stack_a), [0, 1, 1, 0, 4])
    variants = ((hv, ha, True), (zero, zero, True), (neg_zero, zero, False))
    fast = evaluate_fields(p0, p1, v0, v1, hp, variants)
    # a Fortran-ordered array and lists: the converted path, the same numbers
    slow = evaluate_fields(p0, p1, v0, v1, np.asfortranarray(hp),
                           tuple((v.tolist(), a, g) for v, a, g in variants))
    for a, b in zip(fast, slow, strict=True):
        assert a.value == b.value and a.w == b.w and a.n_nodes == b.n_nodes
        np.testing.assert_array_equal(a.W0, b.W0)
        np.testing.assert_array_equal(a.W1, b.W1)
        np.testing.assert_array_equal(a.per_robot, b.per_robot)


def test_strided_segment_arrays_give_the_same_fields_and_messages():
    cfg = random_config(np.random.default_rng(14), n=3, n_seg=8, n_o=15, v_max=0.3)
    p0, p1, v0, v1, _, _, hp, hv, ha = cfg
    # as an env's kinematics gives them: views into larger point arrays
    views = []
    for a in (p0, p1, v0, v1):
        wide = np.zeros((*a.shape[:2], 6))
        wide[..., ::2] = a
        views.append(wide[..., ::2])
    assert not views[0].flags.c_contiguous
    zero = np.zeros_like(hv)
    variants = ((hv, ha, True), (zero, zero, True), (zero, zero, False))
    for a, b in zip(evaluate_fields(p0, p1, v0, v1, hp, variants),
                    evaluate_fields(*views, hp, variants), strict=True):
        assert a.value == b.value and a.w == b.w
        np.testing.assert_array_equal(a.W0, b.W0)
        np.testing.assert_array_equal(a.W1, b.W1)
    views[2][1, 3, 0] = np.inf
    with pytest.raises(ShieldConfigError, match="seg_v0"):
        evaluate_fields(*views, hp, variants)
    # the segments' message first, before a human array's, as for any other layout
    with pytest.raises(ShieldConfigError, match="seg_v0"):
        evaluate_fields(*views, hp, ((hv[:3], ha, True),))
