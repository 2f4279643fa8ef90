"""agents.progress: a bar over simulated time ends at the run's real duration."""

from __future__ import annotations

import io

import pytest

from agents.progress import Progress, expected_end_s

PLAN_S = 63.0


def test_the_expected_end_grows_while_the_task_is_slowed_and_is_exact_at_the_end():
    assert expected_end_s(0.0, 0.0, PLAN_S) == PLAN_S
    assert expected_end_s(20.0, 15.0, PLAN_S) == pytest.approx(68.0)  # 5 s behind the plan
    assert expected_end_s(70.75, PLAN_S, PLAN_S) == 70.75
    assert expected_end_s(71.0, PLAN_S + 0.01, PLAN_S) == 71.0  # never below the time so far


def test_a_bar_over_a_slowed_run_counts_to_its_real_duration():
    """The shielded reproduction: 63 s of plan done in 70.75 s (c_dot < 1 for a while)."""
    stream = io.StringIO()
    bar = Progress(PLAN_S, "shielded", file=stream)
    dt, t, c = 0.25, 0.0, 0.0
    while c < PLAN_S - 1e-9:
        t += dt
        c = min(c + (0.5 if 10.0 <= t < 25.5 else 1.0) * dt, PLAN_S)  # slowed for 15.5 s
        bar.update_to(t, expected_end_s(t, c, PLAN_S))
    bar.close()
    assert t == pytest.approx(70.75)
    last = stream.getvalue().replace("\r", "\n").strip().splitlines()[-1]
    assert "100%" in last and "70.8/70.8 s" in last


def test_a_bar_of_whole_episodes_shows_no_fractions():
    stream = io.StringIO()
    with Progress(2, "paired episodes", unit="ep", decimals=0, file=stream) as bar:
        bar.note("seed 0 shielded t=3/150 s")
        bar.update_to(1)
        bar.update_to(2)
    assert "2/2 ep" in stream.getvalue() and "2.0" not in stream.getvalue()
