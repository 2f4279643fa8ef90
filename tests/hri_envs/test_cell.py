"""WorkCell layout and plan, the start formation, and configuration errors of the cell,
the rates and the core (no simulation needed)."""

from __future__ import annotations

from types import MappingProxyType

import numpy as np
import pytest

from hri_envs.cell import STATION_NAMES, WorkCell
from hri_envs.core import HUMAN_MODES, Rates, TransportCore
from hri_envs.errors import ConfigurationError
from hri_envs.formation import initial_configuration
from hri_envs.kinematics import forward_kinematics
from hri_envs.robot import DEFAULT_LIMITS
from hri_envs.transport_env import CooperativeTransportEnv

CELL = WorkCell()
TOOL_DOWN = np.array([0.0, 0.0, -1.0])
IK_TOL = 1e-9  # m / rad: the start formation is solved, not approximated


def stations_without(name: str) -> MappingProxyType:
    return MappingProxyType({k: v for k, v in CELL.stations.items() if k != name})


# ---------------------------------------------------------------- stations
def test_every_station_is_defined_and_finite():
    assert set(CELL.stations) == set(STATION_NAMES)
    for name in STATION_NAMES:
        xy = CELL.station(name)
        assert xy.shape == (2,) and np.all(np.isfinite(xy))
    assert CELL.load_point("PS1") == (*CELL.stations["PS1"], CELL.load_height)


def test_unknown_station_names_the_known_ones():
    with pytest.raises(ConfigurationError, match=r"unknown station 'PS3'.*'BS1'"):
        CELL.station("PS3")
    with pytest.raises(ValueError):  # ConfigurationError is a ValueError too
        CELL.load_point("ps1")  # names are case-sensitive


@pytest.mark.parametrize("missing", STATION_NAMES)
def test_a_cell_missing_a_station_is_rejected(missing):
    with pytest.raises(ConfigurationError, match=f"lacks stations.*{missing}"):
        WorkCell(stations=stations_without(missing))


@pytest.mark.parametrize("xy", [(np.nan, 0.0), (0.0, np.inf), (1.0,), (1.0, 2.0, 3.0)])
def test_a_bad_station_position_is_rejected(xy):
    stations = MappingProxyType({**CELL.stations, "DS": xy})
    with pytest.raises(ConfigurationError, match="station 'DS'"):
        WorkCell(stations=stations)


@pytest.mark.parametrize("name", ["carry_time", "return_time"])
@pytest.mark.parametrize("value", [0.0, -1.0])
def test_non_positive_move_times_are_rejected(name, value):
    with pytest.raises(ConfigurationError, match=name):
        WorkCell(**{name: value})


# ---------------------------------------------------------------- plan and formation
def test_plan_carries_ps1_to_ds_returns_to_ps2_and_carries_ps2_to_ds():
    plan = CELL.plan()
    assert [m.label for m in plan] == ["PS1->DS", "DS->PS2", "PS2->DS"]
    assert [m.carrying for m in plan] == [True, False, True]
    assert [m.target for m in plan] == [
        CELL.load_point("DS"), CELL.load_point("PS2"), CELL.load_point("DS"),
    ]
    assert [m.duration for m in plan] == [CELL.carry_time, CELL.return_time, CELL.carry_time]


def test_bases_and_grasps_surround_the_load_at_the_bearings():
    centroid = np.array(CELL.load_point("PS1"))
    bases = CELL.base_positions(centroid[:2])
    grasps = CELL.grasp_points(centroid)
    np.testing.assert_allclose(np.linalg.norm(bases - centroid[:2], axis=1), CELL.base_radius)
    np.testing.assert_allclose(np.linalg.norm(grasps - centroid, axis=1), CELL.grasp_radius)
    np.testing.assert_allclose(grasps[:, 2], CELL.load_height)
    bearings = np.rad2deg(np.arctan2(*(bases - centroid[:2]).T[::-1])) % 360.0
    np.testing.assert_allclose(bearings, CELL.robot_bearings_deg)
    np.testing.assert_allclose(grasps.mean(axis=0), centroid, atol=1e-12)  # 120 deg apart


def test_start_formation_puts_each_tool_down_on_its_grasp_point():
    q0, rot_ref = initial_configuration(CELL)
    kin = forward_kinematics(q0, None)
    centroid = np.array(CELL.load_point("PS1"))
    np.testing.assert_allclose(kin.ee_pos, CELL.grasp_points(centroid), atol=IK_TOL)
    np.testing.assert_allclose(kin.ee_rot[:, :, 2], np.tile(TOOL_DOWN, (3, 1)), atol=IK_TOL)
    np.testing.assert_allclose(q0[:, :2], CELL.base_positions(centroid[:2]), atol=IK_TOL)
    np.testing.assert_array_equal(rot_ref, kin.ee_rot)
    assert np.all(q0 > DEFAULT_LIMITS.q_min) and np.all(q0 < DEFAULT_LIMITS.q_max)
    assert not q0.flags.writeable  # cached and shared: must not be mutated


def test_default_human_schedule_visits_bs1_then_bs2_on_time():
    schedule = np.array(CELL.human_schedule())
    np.testing.assert_allclose(schedule[0, 1:], CELL.human_start)
    arrive_bs1 = schedule[schedule[:, 0] == CELL.human_arrive_bs1]
    arrive_bs2 = schedule[schedule[:, 0] == CELL.human_arrive_bs2]
    np.testing.assert_allclose(arrive_bs1[0, 1:], CELL.station("BS1"))
    np.testing.assert_allclose(arrive_bs2[0, 1:], CELL.station("BS2"))
    assert np.all(np.diff(schedule[:, 0]) > 0)


# ---------------------------------------------------------------- rates
def test_rates_derive_the_step_ratios():
    rates = Rates(physics_hz=1000.0, control_hz=100.0, policy_hz=20.0)
    assert (rates.physics_per_control, rates.control_per_policy) == (10, 5)
    assert Rates(100.0, 100.0, 100.0).physics_per_control == 1


@pytest.mark.parametrize(
    ("rates", "match"),
    [
        ((0.0, 100.0, 10.0), "physics_hz must be positive"),
        ((1000.0, -100.0, 10.0), "control_hz must be positive"),
        ((1000.0, 100.0, np.nan), "policy_hz must be positive"),
        ((np.inf, 100.0, 10.0), "physics_hz must be positive"),
        ((1000.0, 300.0, 10.0), "physics_hz / control_hz must be a whole number"),
        ((1000.0, 100.0, 30.0), "control_hz / policy_hz must be a whole number"),
        ((100.0, 1000.0, 10.0), "physics_hz / control_hz must be a whole number >= 1"),
        ((1000.0, 100.0, 200.0), "control_hz / policy_hz must be a whole number >= 1"),
    ],
)
def test_bad_rates_are_rejected(rates, match):
    with pytest.raises(ConfigurationError, match=match):
        Rates(*rates)


def test_the_env_rejects_bad_rates_before_building_a_world():
    with pytest.raises(ValueError, match="control_hz / policy_hz"):
        CooperativeTransportEnv(policy_hz=7.0)


# ---------------------------------------------------------------- core / env options
@pytest.mark.parametrize("mode", ["Scripted", "agent", "", None])
def test_bad_human_mode_is_rejected_naming_the_modes(mode):
    with pytest.raises(ConfigurationError, match=r"human must be one of.*'velocity'"):
        TransportCore(human=mode)
    with pytest.raises(ValueError, match="human must be one of"):
        CooperativeTransportEnv(human=mode)
    assert "scripted" in HUMAN_MODES


@pytest.mark.parametrize("kwargs", [{"render_mode": "ansi"}, {"max_episode_time": 0.0},
                                    {"max_episode_time": np.nan}])
def test_bad_env_options_are_rejected(kwargs):
    with pytest.raises(ValueError, match=next(iter(kwargs))):
        CooperativeTransportEnv(**kwargs)
