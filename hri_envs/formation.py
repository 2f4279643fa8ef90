"""The robots' starting formation: each platform around the load, each tool on its grasp.

The grasp orientation points the tool straight down with the tool's x axis
towards the load centre; it is also the reference orientation ``R_ref`` of the
task's minimal orientation coordinates (hri_envs/task.py), so phi = 0 at the
grasp.
"""

from __future__ import annotations

import numpy as np

from hri_envs.cell import WorkCell
from hri_envs.errors import ConfigurationError
from hri_envs.kinematics import forward_kinematics, inverse_kinematics
from hri_envs.robot import DEFAULT_LIMITS

# Seed of the arm IK (j1 is set per robot): shoulder forward, elbow up, wrist down.
ARM_SEED = (0.0, 0.6, -1.2, 0.0, 1.3, np.pi)
# Start-pose quality: stay this far (rad) inside every arm joint limit.
LIMIT_CLEARANCE = 0.2


def grasp_rotations(cell: WorkCell) -> np.ndarray:
    """Tool-down grasp orientations (N, 3, 3), tool x axis towards the load centre."""
    b = cell.bearings()
    x_axis = np.stack([-np.cos(b), -np.sin(b), np.zeros_like(b)], axis=1)
    z_axis = np.tile([0.0, 0.0, -1.0], (b.size, 1))
    y_axis = np.cross(z_axis, x_axis)
    return np.stack([x_axis, y_axis, z_axis], axis=2)


_CACHE: dict[str, tuple[np.ndarray, np.ndarray]] = {}


def initial_configuration(cell: WorkCell) -> tuple[np.ndarray, np.ndarray]:
    """(q0 (N, 8), R_ref (N, 3, 3)) with the load centroid at PS1 (cached per layout)."""
    key = repr(cell)
    if key not in _CACHE:
        _CACHE[key] = _solve_initial_configuration(cell)
    return _CACHE[key]


def _solve_initial_configuration(cell: WorkCell) -> tuple[np.ndarray, np.ndarray]:
    centroid = np.asarray(cell.load_point("PS1"))
    bases = cell.base_positions(centroid[:2])
    grasps = cell.grasp_points(centroid)
    rot = grasp_rotations(cell)
    q_seed = np.zeros((cell.n_robots, 8))
    q_seed[:, :2] = bases
    q_seed[:, 2:] = ARM_SEED
    heading = grasps[:, :2] - bases
    # Modified DH with alpha_0 = pi: z_1 points down, so j1 turns the arm clockwise.
    q_seed[:, 2] = -np.arctan2(heading[:, 1], heading[:, 0])
    q0 = inverse_kinematics(grasps, rot, q_seed, base_fixed=True)
    lim = DEFAULT_LIMITS
    clearance = np.minimum(q0 - lim.q_min, lim.q_max - q0)[:, 2:]
    if np.any(clearance < LIMIT_CLEARANCE):
        raise ConfigurationError(
            f"the start formation puts an arm joint within {LIMIT_CLEARANCE} rad of its "
            f"limit (clearances {np.array2string(clearance, precision=2)}); move the robots"
        )
    q0.setflags(write=False)
    rot_ref = forward_kinematics(q0, None).ee_rot
    rot_ref.setflags(write=False)
    return q0, rot_ref
