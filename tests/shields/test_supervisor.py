"""The protective stop's supervisor (shields.supervisor): modes, statuses and labels."""

from __future__ import annotations

from shields.supervisor import Checks, Supervisor

DT = 0.01


def checks(**kw) -> Checks:
    base = {"qp_ok": True, "solver_failed": False, "infeasible": None, "approach": None,
            "at_rest": False, "release_ok": False}
    return Checks(**{**base, **kw})


def test_certified_ticks_apply_the_qp() -> None:
    sup = Supervisor(release_time=0.5)
    d = sup.step(checks(), DT)
    assert d.apply_qp and d.status == "optimal" and not d.unavoidable and sup.mode == "move"


def test_a_clean_onset_marks_the_brake_unavoidable_until_rest() -> None:
    sup = Supervisor(release_time=0.5)
    sup.step(checks(), DT)
    onset = sup.step(checks(approach="field approach"), DT)
    assert not onset.apply_qp and onset.onset and onset.unavoidable and onset.status == "stopped"
    braking = sup.step(checks(), DT)                      # still moving: still the brake
    assert braking.unavoidable and not braking.onset and braking.reason.startswith("holding")
    rest = sup.step(checks(at_rest=True), DT)
    assert not rest.unavoidable and not rest.apply_qp


def test_statuses_name_the_cause() -> None:
    sup = Supervisor(release_time=0.5)
    assert sup.step(checks(qp_ok=False, infeasible="rows"), DT).status == "relaxed"
    sup.reset()
    failed = sup.step(checks(qp_ok=False, solver_failed=True, infeasible="crash"), DT)
    assert failed.status == "fallback" and not failed.unavoidable  # a failure is no excuse


def test_a_stop_after_a_stop_is_not_clean() -> None:
    sup = Supervisor(release_time=0.02)
    sup.step(checks(approach="x"), DT)                    # onset from a fresh episode: clean
    for _ in range(3):                                    # release after 0.02 s at rest
        d = sup.step(checks(at_rest=True, release_ok=True), DT)
    assert d.apply_qp
    again = sup.step(checks(approach="y"), DT)
    assert again.unavoidable                              # the tick before was certified
    sup.reset()
    sup.step(checks(qp_ok=False, solver_failed=True, infeasible="crash"), DT)
    sup.step(checks(at_rest=True, release_ok=True), DT)
    assert sup.mode == "stop"


def test_release_needs_every_condition_for_the_whole_time() -> None:
    sup = Supervisor(release_time=0.05)
    sup.step(checks(approach="x"), DT)
    ok = {"at_rest": True, "release_ok": True}
    for broken in ({"at_rest": False}, {"release_ok": False}, {"approach": "again"},
                   {"qp_ok": False, "infeasible": "rows"}):
        for _ in range(4):
            assert not sup.step(checks(**ok), DT).apply_qp
        assert not sup.step(checks(**{**ok, **broken}), DT).apply_qp   # the clock restarts
    results = [sup.step(checks(**ok), DT).apply_qp for _ in range(5)]
    assert results == [False, False, False, False, True]
