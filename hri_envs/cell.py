"""The work cell: stations, the robots' formation around the load, the default plan.

Picking stations PS1, PS2 and the depositing station DS are where the load's
centroid rests; BS1 and BS2 are the human's base stations. The layout is
chosen so that the paper's timeline happens (DESIGN.md section 5): the human
walks from the north to BS1, beside the path of the first transport
PS1 -> DS, which passes it at t ~ 10-18 s; at t ~ 40-50 s it crosses the cell
ahead of the second transport to BS2, beside that transport's path, passed at
t ~ 50-61 s. Both stations are ~0.5 m from the passing formation's nearest
link: unshielded, the field drops to ~65 there, below F-bar_min = 68
(hri_envs.core.CELL_FIELD_MIN); slowed, the robots pass with F-bar at
F-bar_min and the human is never touched.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from types import MappingProxyType

import numpy as np

from hri_envs.errors import ConfigurationError
from hri_envs.human import paper_schedule
from hri_envs.task import Move

STATION_NAMES = ("PS1", "PS2", "DS", "BS1", "BS2")


def _default_stations() -> MappingProxyType:
    return MappingProxyType(
        {
            "PS1": (-5.0, 3.5),
            "PS2": (-5.0, -3.5),
            "DS": (5.0, 0.0),
            "BS1": (2.29, 3.76),
            "BS2": (1.88, -3.90),
        }
    )


def _cell_from_fields(values: dict) -> WorkCell:
    """A WorkCell from its field values (unpickling), stations read-only again."""
    return WorkCell(**{**values, "stations": MappingProxyType(dict(values["stations"]))})


@dataclass(frozen=True)
class WorkCell:
    """Geometry and timing of the cooperative transport cell (SI units, degrees for bearings).

    Attributes:
        stations: name -> (x, y) of PS1, PS2, DS, BS1, BS2.
        load_height: height of the load centroid while held (m).
        grasp_radius: distance of each grasp point from the load centre (m).
        base_radius: distance of each platform centre from the load centre (m).
        robot_bearings_deg: bearing of robot i around the load.
        human_start: where the human stands at t = 0.
        initial_rest, carry_time, return_time, station_rest: the plan's timing (s).
        human_leave_start, human_arrive_bs1, human_leave_bs1, human_arrive_bs2: the
            human's default schedule (s): it reaches BS1 as the first transport
            approaches, and crosses the cell to BS2 ahead of the second.
    """

    stations: MappingProxyType = field(default_factory=_default_stations)
    load_height: float = 1.1
    grasp_radius: float = 0.45
    base_radius: float = 1.6
    robot_bearings_deg: tuple[float, ...] = (90.0, 210.0, 330.0)
    human_start: tuple[float, float] = (1.0, 7.5)
    initial_rest: float = 3.0
    carry_time: float = 17.0
    return_time: float = 17.0
    station_rest: float = 3.0
    human_leave_start: float = 6.0
    human_arrive_bs1: float = 11.0
    human_leave_bs1: float = 40.5
    human_arrive_bs2: float = 50.0

    def __post_init__(self) -> None:
        missing = [n for n in STATION_NAMES if n not in self.stations]
        if missing:
            raise ConfigurationError(f"work cell lacks stations {missing}")
        for name, xy in self.stations.items():
            if len(xy) != 2 or not np.all(np.isfinite(xy)):
                raise ConfigurationError(f"station {name!r} must be a finite (x, y), got {xy}")
        for name in ("carry_time", "return_time"):
            if getattr(self, name) <= 0:
                raise ConfigurationError(f"{name} must be positive")

    def __reduce__(self):
        # A mappingproxy cannot be pickled: rebuild the cell from its fields, stations as a dict.
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        values["stations"] = dict(self.stations)
        return (_cell_from_fields, (values,))

    @property
    def n_robots(self) -> int:
        return len(self.robot_bearings_deg)

    def human_schedule(self) -> list[tuple[float, float, float]]:
        """The paper's schedule: stand, walk to BS1, wait, cross the cell to BS2."""
        return paper_schedule(
            self.human_start, self.station("BS1"), self.station("BS2"),
            t_arrive_bs1=self.human_arrive_bs1, t_leave_bs1=self.human_leave_bs1,
            t_arrive_bs2=self.human_arrive_bs2, t_start=self.human_leave_start,
        )

    def station(self, name: str) -> np.ndarray:
        """(x, y) of a station; ConfigurationError for an unknown name."""
        if name not in self.stations:
            raise ConfigurationError(
                f"unknown station {name!r}; known stations: {sorted(self.stations)}"
            )
        return np.asarray(self.stations[name], dtype=float)

    def load_point(self, name: str) -> tuple[float, float, float]:
        x, y = self.station(name)
        return (float(x), float(y), self.load_height)

    def plan(self) -> list[Move]:
        """PS1 -> DS with the first load, back to PS2, PS2 -> DS with the second load."""
        rest = self.station_rest
        return [
            Move(self.load_point("DS"), self.carry_time, rest, True, "PS1->DS"),
            Move(self.load_point("PS2"), self.return_time, rest, False, "DS->PS2"),
            Move(self.load_point("DS"), self.carry_time, rest, True, "PS2->DS"),
        ]

    def bearings(self) -> np.ndarray:
        return np.deg2rad(np.asarray(self.robot_bearings_deg, dtype=float))

    def base_positions(self, centroid_xy: np.ndarray) -> np.ndarray:
        """Platform centres (N, 2) around a load centred at ``centroid_xy``."""
        b = self.bearings()
        return np.asarray(centroid_xy) + self.base_radius * np.stack([np.cos(b), np.sin(b)], 1)

    def grasp_points(self, centroid: np.ndarray) -> np.ndarray:
        """Grasp points (N, 3) on a load centred at ``centroid``."""
        b = self.bearings()
        offsets = self.grasp_radius * np.stack([np.cos(b), np.sin(b), np.zeros_like(b)], 1)
        return np.asarray(centroid) + offsets
