"""The compiled shield tick (shields.tick_kernel, SafetyFilter backend "numba") against
the numpy reference (backend "numpy"): the same decisions and numbers, tick for tick.

The compiled tick takes its null-space basis from a QR of J^T instead of the SVD: the
QP is the same problem in rotated coordinates, so the QP's point in (c_ddot, delta_u),
the active rows, the statuses and every report field agree to rounding (1e-9 here, ~1e-14
seen), and the QP's rows agree once mapped back to delta_u (C_w B^T). Compared on
synthetic states in every branch (near limits, bodies, torque modes, held stops, failing
backends) and, as the before/after check of issue #14, on the logged control ticks of
shielded runs of several scenarios.
"""

from __future__ import annotations

import dataclasses
import math
import re

import numpy as np
import pytest
from shield_cases import DU_MAX, J, N, random_field, random_state
from shield_scenarios import SCENARIOS, run_episode

from shields.cbf import null_space_basis
from shields.filter import FieldSet, SafetyFilter
from shields.params import CBFParams
from shields.qp import DAQP_INF
from shields.tick_basis import (
    CONDITION_FLOOR,
    condition,
    condition_bound,
    null_bases,
    null_bases_ok,
)
from shields.tick_kernel import daqp_rows

TOL = 1e-9
EXACT = ("status", "reason", "unavoidable", "onset", "active", "solver")
NUMBERS = ("slack", "correction", "field", "field_margin", "lower_margin", "clearance",
           "stop_time", "mu1", "mu3")
BONES = np.array([[0, 1], [1, 2], [2, 3], [3, 4], [0, 5]])
RADII = np.array([0.2, 0.1, np.nan, 0.05, 0.25, 0.1, 0.08, 0.07])


def close(a: float, b: float, tol: float = TOL) -> bool:
    return a == b or abs(a - b) <= tol * max(1.0, abs(a), abs(b))


PAIR = re.compile(r"clearance\[robot_\d+\.seg\d+\|bone\d+\]|robot_\d+\.seg\d+\|bone\d+")


def untied(text):
    """text with capsule pair names blanked: two pairs whose closest point is the same
    human joint (bones sharing it) tie to rounding, and which one the reference's
    np.argmin / stable argsort names is its rounding's choice. Their rows are the same
    constraint (assert_same_qp compares every row's numbers); only the name differs."""
    if isinstance(text, tuple):
        return sorted(PAIR.sub("pair", t) for t in text)
    return PAIR.sub("pair", text) if isinstance(text, str) else text


def assert_same_tick(fast, ref, where: str = "") -> None:
    """Two FilterResults of the same tick: identical decisions, numbers to rounding."""
    a, b = fast.report, ref.report
    for name in EXACT:
        va, vb = getattr(a, name), getattr(b, name)
        if va != vb and name in ("reason", "active"):
            va, vb = untied(va), untied(vb)
        assert va == vb, (where, name, va, vb)
    for name in NUMBERS:
        assert close(getattr(a, name), getattr(b, name)), (where, name, getattr(a, name),
                                                           getattr(b, name))
    assert a.residual == b.residual or max(a.residual, b.residual) < 1e-11, where
    np.testing.assert_allclose(a.mu2, b.mu2, rtol=TOL, atol=TOL, err_msg=where)
    assert close(fast.c_ddot, ref.c_ddot), where
    np.testing.assert_allclose(fast.delta_u, ref.delta_u, rtol=TOL, atol=TOL, err_msg=where)
    for name in ("protective_stop", "unavoidable", "onset"):
        assert getattr(fast.command, name) == getattr(ref.command, name), (where, name)


def assert_same_qp(fast, ref, state) -> None:
    """The same rows, bounds and names; the coefficients equal once mapped to delta_u."""
    qa, qb = fast.qp, ref.qp
    assert qa.C.shape == qb.C.shape and untied(qa.blocked) == untied(qb.blocked)
    # the clearance rows come sorted by their barrier value; two pairs whose closest
    # point is the same human joint tie to rounding, and either order is the same QP:
    # compare in one canonical order (value, ties to TOL by name)
    order_a, order_b = canonical(qa), canonical(qb)
    for names_a, names_b in ((qa.lower_names, qb.lower_names),
                             (qa.upper_names, qb.upper_names)):
        assert [untied(names_a[k]) for k in order_a] == [untied(names_b[k]) for k in order_b]
    np.testing.assert_allclose(qa.lower[order_a], qb.lower[order_b], rtol=TOL, atol=TOL)
    np.testing.assert_allclose(qa.upper[order_a], qb.upper[order_b], rtol=TOL, atol=TOL)
    ba = null_bases_of(state)
    bb = null_space_basis(state.task_jacobian)

    def to_delta_u(C, basis):
        n, j, r = basis.shape
        w = C[:, 1:].reshape(C.shape[0], n, r)
        return np.concatenate((C[:, :1], np.einsum("mnr,njr->mnj", w, basis).reshape(
            C.shape[0], -1)), axis=1)

    np.testing.assert_allclose(to_delta_u(qa.C[order_a], ba), to_delta_u(qb.C[order_b], bb),
                               atol=1e-9)
    bars_a, bars_b = canonical_barriers(qa.barriers), canonical_barriers(qb.barriers)
    assert [untied(r.name) for r in bars_a] == [untied(r.name) for r in bars_b]
    for ra, rb in zip(bars_a, bars_b, strict=True):
        assert close(ra.offset, rb.offset) and close(ra.bound, rb.bound)
        assert close(ra.value, rb.value)
    np.testing.assert_allclose(qa.rows.lower, qb.rows.lower, rtol=TOL, atol=TOL)
    assert qa.rows.c_bounds == pytest.approx(qb.rows.c_bounds, rel=TOL, abs=TOL)


def canonical_barriers(barriers) -> list:
    """The barrier rows with runs of values equal to TOL sorted by name (the field rows
    first, as built)."""
    out = list(barriers[:3])
    rest = list(barriers[3:])
    k = 0
    while k < len(rest):
        end = k + 1
        while end < len(rest) and close(rest[end].value, rest[k].value):
            end += 1
        out += sorted(rest[k:end], key=lambda r: r.name)
        k = end
    return out


def canonical(qp) -> np.ndarray:
    """Row indices of the QP with its kept barrier rows in canonical_barriers' order."""
    n_hard = qp.rows.A.shape[0]
    kept = [r.name for r in canonical_barriers(qp.barriers)]
    position = {name: n_hard + k for k, name in enumerate(
        qp.lower_names[n_hard:].tolist())}
    return np.array(list(range(n_hard)) + [position[n] for n in kept if n in position],
                    dtype=np.int64)


def null_bases_of(state) -> np.ndarray:
    n, _, j = state.task_jacobian.shape
    out = np.empty((n, j, j - 6))
    null_bases(state.task_jacobian, out)
    return out


def body_state(rng, **kw):
    """A random state with capsules: a human near robot 0, the other robots far."""
    near = state_seg(rng)
    human = near.seg_p0[0, 3] + 0.3 * rng.normal(size=(6, 3))
    state = dataclasses.replace(near, human_p=human, human_v=0.5 * rng.normal(size=(6, 3)),
                                human_a=np.zeros((6, 3)), seg_radius=RADII, human_bones=BONES,
                                bone_radius=np.full(len(BONES), 0.06))
    return dataclasses.replace(state, **kw)


def state_seg(rng, **kw):
    state = random_state(rng, near_limits=bool(rng.integers(2)), **kw)
    shift = np.array([[0.0, 0.0, 0.0], [6.0, 0.0, 0.0], [0.0, 7.0, 0.0]])[:, None, :]
    return dataclasses.replace(state, seg_p0=state.seg_p0 + shift, seg_p1=state.seg_p1 + shift)


def test_null_bases_span_the_svd_null_space() -> None:
    """Orthonormal and in null(J_i) for any rank; the SVD's subspace (its projector)
    wherever the null space is unique; the condition number tells the other cases."""
    rng = np.random.default_rng(0)
    for k in range(60):
        jac = rng.normal(size=(N, 6, J))
        if k % 7 == 0:
            jac[2, :, 3] = 0.0                         # a joint the task does not see
        deficient = k % 5 == 0
        if deficient:
            jac[1, 5] = jac[1, 4] * (1.0 + 1e-9 * (k % 2))   # rank 5, or nearly
        basis = np.empty((N, J, J - 6))
        worst = null_bases(jac, basis)
        ref = null_space_basis(jac)
        assert (worst < CONDITION_FLOOR) == deficient
        sigma = np.linalg.svd(jac, compute_uv=False)
        true = (sigma[:, -1] / sigma[:, 0]).min()
        if true > 1e-7:  # below, J J^T's eigenvalues are rounding (still below the floor)
            assert worst == pytest.approx(true, rel=1e-6)
        for i in range(N):
            np.testing.assert_allclose(basis[i].T @ basis[i], np.eye(J - 6), atol=1e-12)
            np.testing.assert_allclose(jac[i] @ basis[i], 0.0, atol=1e-8)
            if not (deficient and i == 1):
                np.testing.assert_allclose(basis[i] @ basis[i].T, ref[i] @ ref[i].T,
                                           atol=1e-12)


def _conditioned(rng, ratio, spread):
    """A random 6 x J task Jacobian with sigma_min / sigma_max = ratio: the singular
    values spread geometrically, or all but the least equal."""
    u, _ = np.linalg.qr(rng.normal(size=(6, 6)))
    v, _ = np.linalg.qr(rng.normal(size=(J, 6)))
    sigma = np.geomspace(1.0, ratio, 6) if spread else np.r_[np.ones(5), ratio]
    sigma *= rng.uniform(0.1, 10.0)
    return (u * sigma) @ v.T


def test_the_cheap_condition_verdict_is_the_exact_one() -> None:
    """null_bases_ok (the tick's test) writes null_bases' very bases and says whether
    every J_i has condition() >= CONDITION_FLOOR, for ratios from far below to far above
    the floor; its cheap bound is never above the ratio, and at most 6 times below. The
    control: the bound alone would refuse well-conditioned Jacobians near the floor."""
    rng = np.random.default_rng(3)
    bound_alone_wrong, verdicts = 0, set()
    for k in range(120):
        ratios = np.exp(rng.uniform(np.log(1e-7), np.log(1e-2), N))
        if k % 3 == 0:  # near the floor, where the bound cannot tell
            ratios = CONDITION_FLOOR * rng.uniform(0.5, 3.0, N)
        jac = np.array([_conditioned(rng, r, spread=k % 2 == 0) for r in ratios])
        exact = np.array([condition(jac[i]) for i in range(N)])
        a, b = np.empty((N, J, J - 6)), np.empty((N, J, J - 6))
        worst = null_bases(jac, a)
        verdict = null_bases_ok(jac, b, CONDITION_FLOOR)
        assert verdict == (worst >= CONDITION_FLOOR)
        verdicts.add(verdict)
        np.testing.assert_array_equal(a, b)
        for i in range(N):
            r = np.zeros((J, 6))
            r[:6] = np.linalg.qr(jac[i].T, mode="r")
            bound = condition_bound(r, 6)
            assert bound == pytest.approx(
                1.0 / (np.linalg.norm(r[:6]) * np.linalg.norm(np.linalg.inv(r[:6]))), rel=1e-9)
            assert bound <= ratios[i] * (1 + 1e-9) and ratios[i] <= 6.0 * bound * (1 + 1e-9)
            if exact[i] >= CONDITION_FLOOR and bound < CONDITION_FLOOR:
                bound_alone_wrong += 1
    assert bound_alone_wrong > 0 and verdicts == {True, False}


def test_an_ill_conditioned_jacobian_takes_the_svd_basis() -> None:
    """At a task singularity the compiled tick uses the reference's basis: the same QP."""
    rng = np.random.default_rng(1)
    for _ in range(5):
        state = body_state(rng)
        jac = state.task_jacobian.copy()
        jac[0, 5] = jac[0, 4]
        state = dataclasses.replace(state, task_jacobian=jac)
        fast, ref = _pair(state, random_field(rng, state.field_min + 2.0, scale=0.05))
        delta_u = DU_MAX * np.sign(rng.normal(size=(N, J)))
        a, b = fast.filter(state, 1.0, delta_u), ref.filter(state, 1.0, delta_u)
        assert_same_tick(a, b)
        np.testing.assert_allclose(a.qp.C, b.qp.C, atol=1e-12)


def _pair(state, field, params=None, **kw):
    fields = (lambda s: FieldSet(field, field, field)) if field is not None else None
    return (SafetyFilter(params, fields=fields, backend="numba", **kw),
            SafetyFilter(params, fields=fields, backend="numpy", **kw))


@pytest.mark.parametrize("mode", ["exact", "paper"])
@pytest.mark.parametrize("bodies", [False, True])
def test_compiled_tick_matches_the_reference_on_synthetic_states(mode, bodies) -> None:
    """Random states (near the limits or not, with capsules or not), fields from far above
    to below F_min, adversarial actions: every tick the same."""
    rng = np.random.default_rng(10 + 2 * ("exact", "paper").index(mode) + int(bodies))
    params = CBFParams(torque_rows=mode)
    statuses = set()
    for i in range(40):
        state = body_state(rng) if bodies else state_seg(rng)
        field = random_field(rng, float(rng.uniform(state.field_min - 2, state.field_min + 8)),
                             scale=0.05)
        fast, ref = _pair(state, field, params)
        c_ddot = state.c_ddot_max * float(rng.uniform(-1, 1))
        delta_u = np.sign(rng.normal(size=(N, J))) * DU_MAX * float(rng.uniform(0, 1))
        for tick in range(3):                          # the supervisor's state carries on
            a, b = fast.filter(state, c_ddot, delta_u), ref.filter(state, c_ddot, delta_u)
            assert_same_tick(a, b, f"state {i} tick {tick}")
            assert_same_qp(a, b, state)
            statuses.add(a.report.status)
            state = dataclasses.replace(state, qd=0.5 * state.qd)
    assert "optimal" in statuses and len(statuses) >= 2  # the QP point and the stop


def test_compiled_tick_matches_the_reference_at_rest_and_in_a_held_stop() -> None:
    """Robots at rest (stop time 0, blocked rows), a held stop and its release once the
    person (touching robot 0 at first) has stepped away and the field is high."""
    rng = np.random.default_rng(3)
    near = body_state(rng, qd=np.zeros((N, J)))
    away = dataclasses.replace(near, human_p=near.human_p + [30.0, 0.0, 0.0])
    low = random_field(rng, near.field_min - 5.0, scale=0.05)
    high = dataclasses.replace(low, value=near.field_min + 20.0)
    current = {"field": low}
    kw = {"fields": lambda s: FieldSet(*(current["field"],) * 3)}
    fast, ref = SafetyFilter(backend="numba", **kw), SafetyFilter(backend="numpy", **kw)
    for tick in range(70):
        current["field"] = low if tick < 5 else high
        state = near if tick < 5 else away
        assert_same_tick(fast.filter(state, 0.0, np.zeros((N, J))),
                         ref.filter(state, 0.0, np.zeros((N, J))), f"tick {tick}")
    assert fast.last.report.status == "optimal" and fast.counts == ref.counts


# the bad point moves c_ddot only: its residual (reported in the reason) is the same in
# every null-space basis (row norms and c_ddot's coefficients do not depend on it)
@pytest.mark.parametrize("solve", [lambda qp: None, lambda qp: 1e3 * np.eye(qp.n_vars)[0]],
                         ids=["none", "bad_point"])
def test_compiled_tick_matches_the_reference_with_a_failing_backend(solve) -> None:
    rng = np.random.default_rng(4)
    for _ in range(5):
        state = body_state(rng)
        fast, ref = _pair(state, random_field(rng, 40.0), solve=solve)
        assert_same_tick(fast.filter(state, 1.0, DU_MAX * np.ones((N, J))),
                         ref.filter(state, 1.0, DU_MAX * np.ones((N, J))))


def test_clearance_pairs_left_out_change_nothing() -> None:
    """The sphere bound leaves out far pairs only: with the human far from every link
    (each pair beyond the horizon) and close to one, the least clearance, the approach
    test and the rows are the reference's."""
    rng = np.random.default_rng(5)
    for far in (1.0, 3.0, 30.0):
        for _ in range(10):
            state = body_state(rng)
            state = dataclasses.replace(state, human_p=state.human_p + [far, 0.0, 0.0])
            fast, ref = _pair(state, random_field(rng, state.field_min + 3.0))
            a, b = fast.filter(state, 0.5, np.zeros((N, J))), ref.filter(state, 0.5,
                                                                          np.zeros((N, J)))
            assert_same_tick(a, b)
            assert_same_qp(a, b, state)
            assert math.isfinite(a.report.clearance)


def test_compiled_tick_falls_back_to_the_reference_for_other_inputs() -> None:
    """A non-contiguous array or int bones: the reference computes the tick."""
    rng = np.random.default_rng(6)
    state = body_state(rng)
    wide = np.zeros((N, J, 2))
    wide[..., 0] = state.qd
    odd = dataclasses.replace(state, qd=wide[..., 0], human_bones=BONES.astype(np.int32))
    field = random_field(rng, 40.0)
    fast, ref = _pair(odd, field)
    assert_same_tick(fast.filter(odd, 0.5, np.zeros((N, J))), ref.filter(odd, 0.5,
                                                                          np.zeros((N, J))))


SCENARIO_RUNS = [("default", "paper", 14.0), ("charges_load_cell", "adversarial", 12.0),
                 ("steps_in", "paper", 20.0), ("inside", "random", 2.0)]


@pytest.mark.parametrize(("scenario", "policy", "duration"), SCENARIO_RUNS,
                         ids=[s for s, _, _ in SCENARIO_RUNS])
def test_compiled_tick_matches_the_reference_on_logged_env_ticks(scenario, policy, duration):
    """Issue #14's before/after check: every control tick of a shielded run, replayed
    through the compiled and the reference filter (each with the env's own field, as the
    wrappers use it): the same commands, statuses, reasons, active rows and report."""
    ep = run_episode(SCENARIOS[scenario](0, duration=duration), policy, 0, shielded=True,
                     keep_ticks=True)
    fast, ref = SafetyFilter(backend="numba"), SafetyFilter(backend="numpy")
    for k, tick in enumerate(ep.ticks):
        a = fast.filter(tick.state, tick.c_ddot_policy, tick.delta_u_policy)
        b = ref.filter(tick.state, tick.c_ddot_policy, tick.delta_u_policy)
        assert_same_tick(a, b, f"{scenario} tick {k}")
        # the logged run itself took the compiled filter's command
        assert a.report.status == tick.status and close(a.c_ddot, tick.c_ddot)
    assert fast.counts == ref.counts
    assert sum(fast.counts.values()) == len(ep.ticks) > 0


def test_lazy_blocked_rows_and_daqp_arrays_on_logged_env_ticks() -> None:
    """CompiledQP.blocked is read on first use (a stopped tick that needs no QP never
    reads it): read late, after later ticks reused the filter's scratch, it equals the
    value computed at once from the tick's rows, and the QP's. And daqp_compact gives
    daqp, bit for bit, the arrays DaqpSolve.solve_compact makes of compact()'s."""
    ep = run_episode(SCENARIOS["charges_load_cell"](0, duration=12.0), "adversarial", 0,
                     shielded=True, keep_ticks=True)
    flt = SafetyFilter(backend="numba")
    eager, builders = [], []
    for tick in ep.ticks:
        builder = flt.filter(tick.state, tick.c_ddot_policy, tick.delta_u_policy)._qp
        work = builder.work
        kinds = builder.barb[: builder.n_bar, work.n_x + 4]
        names = work.barrier_names(builder.srcb[2 * work.m:].reshape(-1, 3), builder.n_bar)
        eager.append(tuple(n for n, kind in zip(names, kinds, strict=True) if kind == 2.0))
        builders.append(builder)
    assert any(eager) and not all(eager)  # both kinds of tick were seen
    for k, (builder, blocked) in enumerate(zip(builders, eager, strict=True)):
        assert builder.blocked == blocked == builder().blocked, k
        P, q, C, lower, upper = builder.compact()
        expected = (P, q, np.ascontiguousarray(C), np.maximum(lower, -DAQP_INF),
                    np.minimum(upper, DAQP_INF))
        for a, b in zip(builder.daqp_compact(), expected, strict=True):
            assert a.shape == b.shape and a.flags.c_contiguous and a.tobytes() == b.tobytes()


def test_daqp_rows_clip_as_numpy_does() -> None:
    """Infinite bounds clipped to +-DAQP_INF, NaN and signed zeros kept, as np.minimum
    and np.maximum give them."""
    Cb = np.zeros((6, 3 + 4))
    Cb[:, :3] = np.arange(18.0).reshape(6, 3)
    Cb[:, 3] = [-np.inf, np.nan, -0.0, -1e31, 2.0, -1e30]
    Cb[:, 4] = [np.inf, np.nan, -0.0, 1e31, 3.0, 1e30]
    C, lower, upper = np.empty((5, 3)), np.empty(5), np.empty(5)
    daqp_rows(Cb, 5, DAQP_INF, C, lower, upper)
    assert C.tobytes() == Cb[:5, :3].tobytes()
    assert lower.tobytes() == np.maximum(Cb[:5, 3], -DAQP_INF).tobytes()
    assert upper.tobytes() == np.minimum(Cb[:5, 4], DAQP_INF).tobytes()


def test_the_state_check_is_compiled_and_numpys() -> None:
    """ShieldState.validate's finiteness pass is the compiled one (a moved kernel once
    left it on numpy's slower path, unnoticed), and it says what numpy says: finite, and
    not with a NaN or an inf in any array field."""
    import shields.state as state_module

    assert state_module._finite_kernel is not None
    state = random_state(np.random.default_rng(7))
    arrays = state._arrays()
    assert state_module._finite_kernel(arrays) and state_module._all_finite(arrays)
    for k, a in enumerate(arrays):
        for bad in (math.nan, math.inf):
            broken = np.array(a, dtype=float)
            broken.flat[broken.size // 2] = bad
            trial = arrays[:k] + (broken,) + arrays[k + 1:]
            assert not state_module._finite_kernel(trial)
            assert not bool(np.isfinite(np.concatenate([np.ravel(x) for x in trial])).all())
