"""Tests of hri_envs.human: schedules, the poses they drive, derivatives, VelocityHuman."""

from __future__ import annotations

import numpy as np
import pytest

from hri_envs.errors import ConfigurationError
from hri_envs.human import (
    BONES,
    MAX_WALKING_SPEED,
    MIN_JERK_PEAK_FACTOR,
    POINT_NAMES,
    TURN_DURATION,
    HumanState,
    ScriptedHuman,
    VelocityHuman,
    paper_schedule,
)

START, BS1, BS2 = (-4.0, -3.0), (-1.5, -1.0), (-3.5, 2.5)  # an 81 deg turn at BS1
D_LIMIT = MAX_WALKING_SPEED * 2.0 / MIN_JERK_PEAK_FACTOR  # m covered in 2 s at the speed bound
# Every kind of corner: a turn between two moves, turns at the end of a long and a short wait,
# a reversal, and a segment exactly at the speed bound.
TURNY = [
    (0.0, 0.0, 0.0),
    (3.0, 2.0, 0.0),
    (5.0, 2.0, 1.5),
    (6.5, 2.0, 1.5),
    (9.0, 0.0, 1.5),
    (9.2, 0.0, 1.5),
    (11.2, D_LIMIT, 1.5),
    (13.5, 0.0, 1.5),
]
SCHEDULES = {"paper": paper_schedule(START, BS1, BS2), "turny": TURNY}
IDX = {name: i for i, name in enumerate(POINT_NAMES)}


@pytest.fixture(params=list(SCHEDULES))
def human(request: pytest.FixtureRequest) -> ScriptedHuman:
    return ScriptedHuman(SCHEDULES[request.param])


def sample_times(h: ScriptedHuman, n: int, seed: int = 0) -> np.ndarray:
    """Random times over the schedule and a second around it, plus times inside each turn."""
    rng = np.random.default_rng(seed)
    begin, end, _ = h.turns.T
    turns = begin + (end - begin) * rng.uniform(size=begin.size)
    return np.sort(np.concatenate([rng.uniform(h.t_start - 1, h.t_end + 1, n), turns]))


FIELDS = ("positions", "velocities", "accelerations", "pelvis_xy", "pelvis_velocity", "heading")


def states(h: ScriptedHuman, ts: np.ndarray) -> dict[str, np.ndarray]:
    s = h.states(ts)
    return {k: getattr(s, k) for k in FIELDS}


# ---------------------------------------------------------------- poses while walking
def test_the_compiled_walk_is_the_float_path_to_the_last_bit(human: ScriptedHuman) -> None:
    """state(t) runs the whole scripted walk in one kernel; _state_floats, the segment and
    turn arithmetic in Python floats before the pose kernel, gives the very same numbers
    (also for one waypoint, before the start and after the end)."""
    for h in (human, ScriptedHuman([(2.0, 1.0, -1.0)])):
        for t in [*sample_times(h, 400, seed=3), h.t_start - 5.0, h.t_end + 5.0]:
            fast, ref = h.state(t), h._state_floats(float(t))
            for name in FIELDS:
                np.testing.assert_array_equal(getattr(fast, name), getattr(ref, name))
                assert not getattr(fast, name).flags.writeable if name != "heading" else \
                    isinstance(fast.heading, float)




def test_state_shapes_read_only_and_batched(human: ScriptedHuman) -> None:
    s = human.state(5.0)
    assert isinstance(s, HumanState) and isinstance(s.heading, float)
    assert s.positions.shape == s.velocities.shape == s.accelerations.shape == (15, 3)
    assert s.pelvis_xy.shape == s.pelvis_velocity.shape == (2,)
    with pytest.raises(ValueError):
        s.positions[0, 0] = 1.0
    ts = sample_times(human, 50)
    batch = human.states(ts)
    assert batch.positions.shape == (ts.size, 15, 3) and batch.heading.shape == (ts.size,)
    for i in (0, 17, ts.size - 1):
        one = human.state(ts[i])
        for k in FIELDS:
            np.testing.assert_array_equal(getattr(batch, k)[i], getattr(one, k), err_msg=k)


def test_skeleton_sanity(human: ScriptedHuman) -> None:
    ts = sample_times(human, 1500)
    p = states(human, ts)["positions"]
    z = p[..., 2]
    assert (z[:, IDX["head"]] > np.delete(z, IDX["head"], axis=1).max(axis=1)).all()
    feet = z[:, [IDX["l_foot"], IDX["r_foot"]]]
    assert feet.min() >= 0.0 and feet.max() < 0.25
    assert feet.min(axis=1).max() < 0.1  # a foot is always near the ground
    hands, shoulders = [IDX["l_hand"], IDX["r_hand"]], [IDX["l_shoulder"], IDX["r_shoulder"]]
    assert (z[:, hands] < z[:, shoulders]).all()
    # rigid bones keep their length while walking and turning
    a, b = np.array(BONES).T
    lengths = np.linalg.norm(p[:, a] - p[:, b], axis=-1)
    np.testing.assert_allclose(lengths, np.broadcast_to(lengths[0], lengths.shape), atol=1e-9)


def test_standing_pose_and_gait_swing() -> None:
    h = ScriptedHuman([(0.0, 0.0, 0.0), (10.0, 8.0, 0.0)])
    body = h.body
    stand = h.state(-1.0)
    p = stand.positions
    # standing: legs and arms straight down, nothing moves
    np.testing.assert_allclose(p[IDX["l_foot"], :2], p[IDX["l_hip"], :2], atol=1e-12)
    np.testing.assert_allclose(p[IDX["r_hand"], :2], p[IDX["r_shoulder"], :2], atol=1e-12)
    assert p[IDX["l_foot"], 2] == pytest.approx(body.foot_height)
    assert np.abs(stand.velocities).max() == 0 and np.abs(stand.accelerations).max() == 0

    def swing(schedule: list[tuple[float, float, float]]) -> tuple[float, float]:
        """Largest foot reach ahead of / behind the hip, and deepest pelvis drop (bob)."""
        hh = ScriptedHuman(schedule)
        p = states(hh, np.linspace(hh.t_start, hh.t_end, 2000))["positions"]
        reach = np.abs(p[:, IDX["l_foot"], 0] - p[:, IDX["l_hip"], 0]).max()
        return float(reach), float(body.hip_height - p[:, IDX["l_hip"], 2].min())

    (slow, slow_bob), (fast, fast_bob) = (
        swing([(0.0, 0.0, 0.0), (30.0, 8.0, 0.0)]),  # peak 0.5 m/s
        swing([(0.0, 0.0, 0.0), (10.0, 8.0, 0.0)]),  # peak 1.5 m/s
    )
    assert 0.05 < slow < fast < 0.5
    assert 0.0 < slow_bob < fast_bob <= body.bob_depth


# ---------------------------------------------------------------- schedule timing and bounds


def test_speed_bound_dense(human: ScriptedHuman) -> None:
    ts = np.linspace(human.t_start - 1, human.t_end + 1, 40001)
    speed = np.linalg.norm(states(human, ts)["pelvis_velocity"], axis=1)
    assert speed.max() <= MAX_WALKING_SPEED * (1 + 1e-9)


def test_speed_bound_reached_at_the_limit() -> None:
    h = ScriptedHuman(TURNY)
    ts = np.linspace(9.2, 11.2, 4001)
    speed = np.linalg.norm(states(h, ts)["pelvis_velocity"], axis=1)
    assert speed.max() == pytest.approx(MAX_WALKING_SPEED, rel=1e-6)


def test_waypoints_on_time(human: ScriptedHuman) -> None:
    for t, x, y in human.schedule:
        s = human.state(t)
        np.testing.assert_allclose(s.pelvis_xy, [x, y], atol=1e-9, rtol=0)
        assert np.linalg.norm(s.pelvis_velocity) < 1e-12


def test_still_before_after_and_during_waits() -> None:
    sched = SCHEDULES["paper"]
    h = ScriptedHuman(sched)
    t_arrive, *bs1 = sched[1]
    t_leave = sched[2][0]
    # the pelvis never moves during the wait, the body turns only in its last TURN_DURATION
    ts = np.linspace(t_arrive, t_leave, 3001)
    st = states(h, ts)
    np.testing.assert_allclose(st["pelvis_xy"], np.broadcast_to(bs1, (ts.size, 2)), atol=1e-12)
    assert np.abs(st["pelvis_velocity"]).max() < 1e-12
    still = ts < t_leave - TURN_DURATION
    assert np.abs(st["velocities"][still]).max() < 1e-12
    np.testing.assert_allclose(st["positions"][still], st["positions"][:1].repeat(still.sum(), 0))
    turning = ~still
    assert np.abs(st["velocities"][turning]).max() > 0.05  # turning in place
    for t in (h.t_start - 5.0, h.t_end + 0.0, h.t_end + 5.0):  # before and after: at rest
        s = h.state(t)
        assert np.abs(s.velocities).max() < 1e-12 and np.abs(s.accelerations).max() < 1e-9


def test_waits_without_turn_are_fully_still() -> None:
    h = ScriptedHuman([(0.0, 0.0, 0.0), (3.0, 2.0, 0.0), (6.0, 2.0, 0.0), (9.0, 4.0, 0.0)])
    st = states(h, np.linspace(3.0, 6.0, 301))
    assert np.abs(st["velocities"]).max() < 1e-12 and np.abs(st["accelerations"]).max() < 1e-9


# ---------------------------------------------------------------- smoothness and derivatives


def test_derivatives_match_finite_differences(human: ScriptedHuman) -> None:
    ts, h = sample_times(human, 600, seed=1), 1e-4
    s, sp, sm = states(human, ts), states(human, ts + h), states(human, ts - h)
    fd_vel = (sp["positions"] - sm["positions"]) / (2 * h)
    fd_acc = (sp["positions"] - 2 * s["positions"] + sm["positions"]) / h**2
    np.testing.assert_allclose(s["velocities"], fd_vel, atol=1e-5, rtol=0)
    np.testing.assert_allclose(s["accelerations"], fd_acc, atol=2e-3, rtol=0)
    fd_pelvis = (sp["pelvis_xy"] - sm["pelvis_xy"]) / (2 * h)
    np.testing.assert_allclose(s["pelvis_velocity"], fd_pelvis, atol=1e-7, rtol=0)
    # the test exercises the gait and the turns, not only a translating rigid body
    assert np.abs(s["accelerations"]).max() > 5.0
    assert np.ptp(s["heading"]) > 1.0 and np.abs(s["heading"] - sp["heading"]).max() > 1e-4


def test_continuity_at_segment_and_turn_boundaries(human: ScriptedHuman) -> None:
    edges = np.concatenate([human.schedule[:, 0], human.turns[:, 0], human.turns[:, 1]])
    eps = 1e-7
    before, after = states(human, edges - eps), states(human, edges + eps)
    # tolerances: the largest rate of each quantity times 2 eps
    for key, tol in (("positions", 1e-5), ("velocities", 1e-4), ("accelerations", 1e-3),
                     ("heading", 1e-5)):  # fmt: skip
        np.testing.assert_allclose(after[key], before[key], atol=tol, rtol=0, err_msg=key)


def test_heading_continuous_and_bounded_rate(human: ScriptedHuman) -> None:
    ts = np.linspace(human.t_start - 1, human.t_end + 1, 20001)
    heading = states(human, ts)["heading"]
    assert np.abs(np.diff(heading)).max() < 1e-2  # no jumps (no 2 pi wrap either)


def test_faces_walking_direction(human: ScriptedHuman) -> None:
    ts = np.linspace(human.t_start, human.t_end, 5001)
    st = states(human, ts)
    begin, end, _ = human.turns.T
    in_turn = ((ts[:, None] >= begin) & (ts[:, None] <= end)).any(axis=1)
    v = st["pelvis_velocity"]
    walking = (np.linalg.norm(v, axis=1) > 0.1) & ~in_turn
    facing = np.stack([np.cos(st["heading"]), np.sin(st["heading"])], axis=1)
    cos = np.sum(facing[walking] * v[walking], axis=1) / np.linalg.norm(v[walking], axis=1)
    assert walking.sum() > 1000 and cos.min() > 1 - 1e-9
    p = st["positions"]
    shoulders = p[:, IDX["l_shoulder"], :2] - p[:, IDX["r_shoulder"], :2]
    left = np.stack([-facing[:, 1], facing[:, 0]], axis=1)
    # left is left, and the shoulders are square to the heading
    np.testing.assert_allclose(shoulders, left * human.body.shoulder_width, atol=1e-12)


# ---------------------------------------------------------------- schedule validation


@pytest.mark.parametrize(
    ("schedule", "match"),
    [
        ([], "empty"),
        (np.zeros((0, 3)), "empty"),
        ([(0.0, 0.0, 0.0), (2.0, 1.0, 0.0), (2.0, 2.0, 0.0)], "waypoint 2.*strictly increasing"),
        ([(0.0, 0.0, 0.0), (2.0, 1.0, 0.0), (1.0, 2.0, 0.0)], "waypoint 2.*strictly increasing"),
        ([(0.0, 0.0, 0.0), (1.0, 5.0, 0.0)], "waypoint 1.*too fast.*9.375 m/s"),
        ([(0.0, 0.0, 0.0), (2.0, 1.01 * D_LIMIT, 0.0)], "waypoint 1.*too fast.*1.616 m/s"),
        ([(0.0, 0.0, 0.0), (5.0, 1.0, np.nan)], "waypoint 1.*not finite"),
        ([(0.0, 0.0, 0.0), (np.inf, 1.0, 0.0)], "waypoint 1.*not finite"),
        ([(0.0, 0.0), (1.0, 1.0)], "shape"),
        ([0.0, 0.0, 0.0], "shape"),
        ([(0.0, 0.0, 0.0), (1.0, 1.0)], "sequence of"),
        ("abc", "sequence of"),
    ],
)
def test_bad_schedules_rejected(schedule: object, match: str) -> None:
    with pytest.raises(ConfigurationError, match=match):
        ScriptedHuman(schedule)  # type: ignore[arg-type]


def test_too_fast_message_gives_the_earliest_arrival() -> None:
    with pytest.raises(ConfigurationError, match=r"arrive at t >= 5\.859"):
        ScriptedHuman([(0.0, 0.0, 0.0), (2.0, 5.0, 0.0)])  # 1.875 * 5 / 1.6 = 5.859 s
    ScriptedHuman([(0.0, 0.0, 0.0), (1.875 * 5 / 1.6, 5.0, 0.0)])  # exactly at the bound
    ScriptedHuman([(0.0, 0.0, 0.0), (2.0, 5.0, 0.0)], max_speed=5.0)  # a faster bound


@pytest.mark.parametrize("max_speed", [0.0, -1.0, np.nan, np.inf, "fast"])
def test_bad_max_speed(max_speed: object) -> None:
    with pytest.raises(ConfigurationError, match="max_speed"):
        ScriptedHuman(TURNY, max_speed=max_speed)  # type: ignore[arg-type]


def test_single_waypoint_stands_still() -> None:
    h = ScriptedHuman([(1.0, 2.0, 3.0)])
    for t in (0.0, 1.0, 50.0):
        s = h.state(t)
        np.testing.assert_allclose(s.pelvis_xy, [2.0, 3.0])
        assert np.abs(s.velocities).max() == 0.0
    with pytest.raises(ConfigurationError, match="finite"):
        h.state(np.nan)


def test_paper_schedule() -> None:
    sched = paper_schedule(START, BS1, BS2)
    assert sched == [(2.0, *START), (14.0, *BS1), (48.5, *BS1), (54.0, *BS2)]
    h = ScriptedHuman(sched)
    ((begin, end, turn),) = h.turns  # one turn, in place, in the last second at BS1
    assert (begin, end) == (48.5 - TURN_DURATION, 48.5) and abs(turn) > 1.0
    assert h.state(30.0).pelvis_xy.tolist() == list(BS1)
    assert h.state(54.0).pelvis_xy.tolist() == list(BS2)
    with pytest.raises(ConfigurationError, match="bs2_xy"):
        paper_schedule(START, BS1, (1.0, np.nan))
    with pytest.raises(ConfigurationError, match="too fast"):  # 10 m in 5.5 s
        ScriptedHuman(paper_schedule(START, BS1, (8.5, -1.0)))


# ---------------------------------------------------------------- jitter


def test_jittered_reproducible_and_different() -> None:
    h = ScriptedHuman(SCHEDULES["paper"])
    a = h.jittered(np.random.default_rng(7), time_jitter=0.5, pos_jitter=0.2)
    b = h.jittered(np.random.default_rng(7), time_jitter=0.5, pos_jitter=0.2)
    c = h.jittered(np.random.default_rng(8), time_jitter=0.5, pos_jitter=0.2)
    np.testing.assert_array_equal(a.schedule, b.schedule)
    assert not np.allclose(a.schedule, c.schedule)
    assert np.abs(a.schedule - h.schedule).max() <= 0.5
    assert not np.allclose(a.schedule[:, 1:], h.schedule[:, 1:])
    np.testing.assert_array_equal(a.schedule[1, 1:], a.schedule[2, 1:])  # the wait stays a wait
    zero = h.jittered(np.random.default_rng(0), 0.0, 0.0)
    np.testing.assert_array_equal(zero.schedule, h.schedule)


@pytest.mark.parametrize("name", list(SCHEDULES))
def test_jittered_keeps_order_and_speed_bound(name: str) -> None:
    h = ScriptedHuman(SCHEDULES[name])
    rng = np.random.default_rng(123)
    for _ in range(20):  # large jitter: forces reordering and stretching
        j = h.jittered(rng, time_jitter=3.0, pos_jitter=1.5)  # validated on construction
        assert (np.diff(j.schedule[:, 0]) > 0).all()
        ts = np.linspace(j.t_start, j.t_end, 4001)
        speed = np.linalg.norm(states(j, ts)["pelvis_velocity"], axis=1)
        assert speed.max() <= MAX_WALKING_SPEED * (1 + 1e-9)


def test_jittered_rejects_bad_arguments() -> None:
    h = ScriptedHuman(TURNY)
    with pytest.raises(TypeError):
        h.jittered(np.random.RandomState(0), 0.1, 0.1)  # type: ignore[arg-type]
    with pytest.raises(ConfigurationError, match="pos_jitter"):
        h.jittered(np.random.default_rng(0), 0.1, -1.0)


# ---------------------------------------------------------------- VelocityHuman


def run(vh: VelocityHuman, commands: dict[int, tuple[float, float]], n: int, dt: float) -> dict:
    """States before each of n steps; commands[i] is set before step i."""
    out: list[HumanState] = []
    for i in range(n):
        if i in commands:
            vh.set_velocity(commands[i])
        out.append(vh.state())
        vh.step(dt)
    return {k: np.array([getattr(s, k) for s in out]) for k in FIELDS}


def test_velocity_human_clips_by_norm() -> None:
    vh = VelocityHuman((0.0, 0.0))
    np.testing.assert_allclose(vh.set_velocity((3.0, 4.0)), [0.96, 1.28])  # direction kept
    np.testing.assert_allclose(vh.command, [0.96, 1.28])
    np.testing.assert_array_equal(vh.set_velocity((0.3, -0.4)), [0.3, -0.4])
    vh.set_velocity((30.0, 40.0))
    for _ in range(100):
        vh.step(0.05)
    np.testing.assert_allclose(vh.state().pelvis_velocity, [0.96, 1.28], atol=1e-6)
    assert vh.state().heading == pytest.approx(np.arctan2(4, 3), abs=1e-6)


def test_velocity_human_speed_and_accel_bounds() -> None:
    vh = VelocityHuman((0.0, 0.0), max_accel=2.5)
    rng = np.random.default_rng(3)
    dt = 0.01
    cmds = {i: tuple(rng.uniform(-3, 3, 2)) for i in range(0, 3000, 40)}  # abrupt reversals
    st = run(vh, cmds, 3000, dt)
    v = st["pelvis_velocity"]
    speed = np.linalg.norm(v, axis=1)
    assert speed.max() <= MAX_WALKING_SPEED and speed.max() > 1.5
    accel = np.linalg.norm(np.diff(v, axis=0) / dt, axis=1)
    assert accel.max() <= 2.5 * (1 + 1e-6) and accel.max() > 2.4  # the bound is active
    assert np.isfinite(st["accelerations"]).all() and np.abs(st["accelerations"]).max() < 100


def test_velocity_human_derivatives_consistent() -> None:
    """Positions integrate the reported velocities, velocities the reported accelerations."""
    vh = VelocityHuman((1.0, -2.0), heading=0.3)
    dt, n, change = 1e-3, 6000, 3000
    # gentle commands: the acceleration clip stays off, so accelerations jump only at `change`
    st = run(vh, {0: (1.0, 0.0), change: (0.5, 0.8)}, n, dt)
    p, v, a = st["positions"], st["velocities"], st["accelerations"]
    fd_v = (p[2:] - p[:-2]) / (2 * dt)
    fd_a = (v[2:] - v[:-2]) / (2 * dt)
    keep = np.ones(n - 2, bool)
    keep[[change - 2, change - 1]] = False  # the two central differences across the change
    np.testing.assert_allclose(v[1:-1][keep], fd_v[keep], atol=1e-5, rtol=0)
    np.testing.assert_allclose(a[1:-1][keep], fd_a[keep], atol=5e-4, rtol=0)
    np.testing.assert_allclose(v[1:-1], fd_v, atol=5e-3, rtol=0)  # velocities continuous
    assert np.abs(a).max() > 2.0  # gait and turn really exercised
    a_, b_ = np.array(BONES).T
    lengths = np.linalg.norm(p[:, a_] - p[:, b_], axis=-1)
    np.testing.assert_allclose(lengths, np.broadcast_to(lengths[0], lengths.shape), atol=1e-9)


def test_velocity_human_step_size_independent() -> None:
    a, b = VelocityHuman((1.0, 2.0)), VelocityHuman((1.0, 2.0))
    for vh in (a, b):
        vh.set_velocity((1.2, -0.7))
    a.step(0.2)
    for _ in range(4):
        b.step(0.05)
    sa, sb = a.state(), b.state()
    np.testing.assert_allclose(sa.positions, sb.positions, atol=1e-12)
    np.testing.assert_allclose(sa.accelerations, sb.accelerations, atol=1e-9)
    assert a.time == pytest.approx(0.2) and b.time == pytest.approx(0.2)


@pytest.mark.parametrize(
    "command", [(1.0, 2.0, 3.0), (np.nan, 0.0), (0.0, np.inf), "go", None, [[1.0, 2.0]]]
)
def test_velocity_human_rejects_bad_commands(command: object) -> None:
    vh = VelocityHuman((0.0, 0.0))
    with pytest.raises(ConfigurationError, match="velocity command"):
        vh.set_velocity(command)  # type: ignore[arg-type]
    np.testing.assert_array_equal(vh.command, [0.0, 0.0])  # unchanged


def test_velocity_human_rejects_bad_arguments() -> None:
    vh = VelocityHuman((0.0, 0.0))
    for dt in (0.0, -0.1, np.nan):
        with pytest.raises(ConfigurationError, match="dt"):
            vh.step(dt)
    with pytest.raises(ConfigurationError, match="start_xy"):
        VelocityHuman((0.0,))
    with pytest.raises(ConfigurationError, match="heading"):
        VelocityHuman((0.0, 0.0), heading=np.nan)
    with pytest.raises(ConfigurationError, match="max_accel"):
        VelocityHuman((0.0, 0.0), max_accel=0.0)


def test_velocity_human_reset() -> None:
    vh = VelocityHuman((1.0, 1.0), heading=0.5)
    vh.set_velocity((1.0, 0.0))
    for _ in range(50):
        vh.step(0.02)
    assert np.linalg.norm(vh.state().pelvis_xy - [1.0, 1.0]) > 0.3
    vh.reset()
    s = vh.state()
    assert vh.time == 0.0 and s.heading == 0.5
    np.testing.assert_array_equal(s.pelvis_xy, [1.0, 1.0])
    assert np.abs(s.velocities).max() == 0.0 and np.abs(vh.command).max() == 0.0
    vh.reset(start_xy=(3.0, 4.0), heading=-1.0)
    assert vh.state().pelvis_xy.tolist() == [3.0, 4.0] and vh.state().heading == -1.0
    still = VelocityHuman((0.0, 0.0)).state()  # same skeleton as a standing ScriptedHuman
    np.testing.assert_allclose(
        still.positions, ScriptedHuman([(0.0, 0.0, 0.0)]).state(0.0).positions, atol=1e-15
    )
