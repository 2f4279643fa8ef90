"""The person tracker between the world and the shield (hri_envs.perception).

Its noise, delay, rate, drops and velocity are what was configured; the true human stays
inside the bounds it declares; the env's own metrics stay on the true human; bad
configuration gets one line naming the field.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from hri_envs import Perception
from hri_envs.errors import ConfigurationError
from hri_envs.human import ScriptedHuman
from hri_envs.perception import Tracker
from hri_envs.transport_env import CooperativeTransportEnv

DT = 0.01


def walk(duration: float = 11.0) -> tuple[np.ndarray, np.ndarray]:
    """True skeleton positions and velocities per control tick of a human walking 4 m and
    back at up to 1.5 m/s, (T, 15, 3) each."""
    human = ScriptedHuman([(0.0, 0.0, 0.0), (0.5, 0.0, 0.0), (5.5, 4.0, 0.0), (10.5, 0.0, 1.0)])
    times = np.arange(0.0, duration, DT)
    return np.array([human.state(t).positions for t in times]), np.array(
        [human.state(t).velocities for t in times])


def run(perception: Perception, truth: np.ndarray, seed: int = 0) -> tuple[np.ndarray, ...]:
    tracker = Tracker(perception, DT)
    tracker.reset(np.random.default_rng(seed), truth[0])
    out = [tracker.observe(p) for p in truth]
    p, v, a = (np.array(x) for x in zip(*out, strict=True))
    return p, v, a


def test_noise_has_the_configured_statistics_and_bound():
    still = np.tile(np.array([[1.0, 2.0, 1.0]]), (15, 1))
    truth = np.repeat(still[None], 3000, axis=0)
    p, _, _ = run(Perception(noise=0.02), truth)
    err = (p - truth).reshape(-1, 3)
    # a 3-D normal clipped at 3 sigma in norm keeps ~98.5 % of its per-axis deviation
    assert np.std(err) == pytest.approx(0.02 * 0.985, rel=0.03)
    assert np.abs(err.mean(axis=0)).max() < 0.02 * 0.03
    assert np.linalg.norm(err, axis=1).max() <= 0.06 + 1e-12


@pytest.mark.parametrize("latency", [0.0, 0.05, 0.1, 0.15])
def test_the_delay_is_the_configured_latency(latency):
    truth, _ = walk()
    p, _, _ = run(Perception(latency=latency, rate_hz=100.0), truth)
    lag = round(latency / DT)
    np.testing.assert_array_equal(p[lag:], truth[: len(truth) - lag])
    np.testing.assert_array_equal(p[:lag], np.repeat(truth[:1], lag, axis=0))


def test_a_slow_tracker_updates_at_its_rate_and_holds_in_between():
    truth, _ = walk()
    truth = truth + np.arange(len(truth))[:, None, None] * 1e-3   # every frame differs
    p, _, _ = run(Perception(rate_hz=30.0), truth)
    changes = np.flatnonzero(np.any(np.diff(p, axis=0) != 0.0, axis=(1, 2))) + 1
    gaps = np.diff(changes)
    assert set(gaps.tolist()) <= {3, 4}
    assert len(changes) / (len(truth) * DT) == pytest.approx(30.0, rel=0.03)


def test_frames_drop_at_the_configured_rate_and_never_too_many_in_a_row():
    truth, _ = walk(60.0)
    truth = truth + np.arange(len(truth))[:, None, None] * 1e-3   # every frame differs
    p, _, _ = run(Perception(rate_hz=50.0, drop_rate=0.2, max_drops=2), truth)
    delivered = np.flatnonzero(np.any(np.diff(p, axis=0) != 0.0, axis=(1, 2))) + 1
    gaps = np.diff(delivered) // 2           # frames every 2 ticks: 1 = none dropped
    lost = gaps - 1
    assert lost.max() <= 2
    # with the cap the loss is slightly under 0.2 (runs of 3 are cut)
    assert lost.sum() / gaps.sum() == pytest.approx(0.2 * (1 - 0.2**2), abs=0.02)


def test_velocity_is_a_finite_difference_and_there_is_no_acceleration():
    truth, true_v = walk()
    p, v, a = run(Perception(rate_hz=100.0, velocity_window=0.05), truth)
    np.testing.assert_allclose(v[10:], (p[10:] - p[5:-5]) / 0.05, atol=1e-12)
    assert not np.any(a)
    assert np.abs(v[200:] - true_v[198:-2]).max() < 0.5   # centred near 2.5 ticks back


@pytest.mark.parametrize("perception", [
    Perception(latency=0.1, noise=0.02, drop_rate=0.05, rate_hz=30.0),
    Perception(latency=0.15, noise=0.05, drop_rate=0.1, rate_hz=20.0, max_drops=2),
])
def test_the_true_human_stays_within_the_declared_bounds(perception):
    truth, true_v = walk()
    b = perception.bounds(DT)
    for seed in range(3):
        p, v, _ = run(perception, truth, seed)
        assert np.all(np.linalg.norm(p - truth, axis=-1) <= b.position)
        assert np.all(np.linalg.norm(v - true_v, axis=-1) <= b.velocity)
        assert np.all(np.linalg.norm(true_v, axis=-1) <= b.speed)


def test_the_same_seed_gives_the_same_measurements():
    truth, _ = walk(2.0)
    perception = Perception(latency=0.05, noise=0.02, drop_rate=0.1, rate_hz=30.0)
    one, two, other = (run(perception, truth, s)[0] for s in (5, 5, 6))
    np.testing.assert_array_equal(one, two)
    assert np.any(one != other)


def test_perfect_perception_declares_no_bounds():
    assert Perception().is_perfect and Perception().bounds(DT) is None
    assert not Perception(rate_hz=30.0).is_perfect


def test_the_env_degrades_what_the_shield_reads_and_keeps_its_metrics_true():
    perception = Perception(latency=0.1, noise=0.02, drop_rate=0.05, rate_hz=30.0)
    kw = {"max_episode_time": 1.0, "human_schedule": [(0.0, 2.0, 2.0), (3.0, 4.0, 2.0)]}
    plain, seen = CooperativeTransportEnv(**kw), CooperativeTransportEnv(perception=perception,
                                                                        **kw)
    try:
        _, info_a = plain.reset(seed=3)
        _, info_b = seen.reset(seed=3)
        for _ in range(5):
            action = np.zeros(25, np.float32)
            *_, info_a = plain.step(action)
            *_, info_b = seen.step(action)
            assert info_a["safety_field"] == info_b["safety_field"]
            assert info_a["min_distance"] == info_b["min_distance"]
            assert info_a["ssm_margin"] == info_b["ssm_margin"]
        state = seen.unwrapped.shield_state()
        truth = seen.unwrapped.core.human_state
        assert state.field is None and not np.any(state.human_a)
        assert np.any(state.human_p != truth.positions)
        np.testing.assert_array_equal(plain.unwrapped.shield_state().human_p,
                                      plain.unwrapped.core.human_state.positions)
        assert seen.unwrapped.perception_bounds() is not None
        assert plain.unwrapped.perception_bounds() is None
    finally:
        plain.close()
        seen.close()


@pytest.mark.parametrize(("kwargs", "field"), [
    ({"latency": -0.1}, "latency"),
    ({"noise": math.nan}, "noise"),
    ({"drop_rate": 1.0}, "drop_rate"),
    ({"rate_hz": "fast"}, "rate_hz"),
    ({"rate_hz": 0.0}, "rate_hz"),
    ({"noise_bound": math.inf}, "noise_bound"),
    ({"max_drops": 1.5}, "max_drops"),
    ({"max_drops": -1}, "max_drops"),
    ({"velocity_window": 0.0}, "velocity_window"),
    ({"max_speed": (1.6, 2.0)}, "max_speed"),
    ({"max_accel": -1.0}, "max_accel"),
])
def test_bad_perception_names_the_field(kwargs, field):
    with pytest.raises(ConfigurationError, match=f"Perception.{field}") as err:
        Perception(**kwargs)
    assert "\n" not in str(err.value)


def test_the_env_refuses_a_bad_perception_argument():
    with pytest.raises(ConfigurationError, match="perception must be"):
        CooperativeTransportEnv(perception={"latency": 0.1})
    with pytest.raises(ConfigurationError, match="rate_hz must be <= control_hz"):
        CooperativeTransportEnv(perception=Perception(rate_hz=200.0))
