"""Compiled ScriptedHuman.state: the scripted walk at one instant in one call.

The same float arithmetic as the Python path of hri_envs.human.ScriptedHuman.state (the
waypoint segment, the minimum-jerk profile along it and the heading turns), then
hri_envs.skeleton_kernel.pose_kernel: the skeleton of the two paths is the same to the
last bit (tests/hri_envs/test_human.py holds them to it). Powers go through libm's pow,
as Python's ** does, with the exponents passed in at run time (POWERS): a constant 2.0
would let LLVM turn pow(x, 2.0) into x * x, which rounds differently about once in a
thousand. Compiled on first use (numba, cache=True).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from hri_envs.skeleton_kernel import pose_kernel

#: The exponents 2 and 3, an argument of scripted_state (see the module docstring).
POWERS = np.array([2.0, 3.0])
POWERS.flags.writeable = False


@njit(cache=True, nogil=True)
def _min_jerk(t, two, three):
    """hri_envs.human._min_jerk_scalar."""
    return (math.pow(t, three) * (10.0 + t * (-15.0 + 6.0 * t)),
            30.0 * math.pow(t, two) * math.pow(1.0 - t, two),
            60.0 * t * (1.0 - t) * (1.0 - 2.0 * t),
            60.0 + t * (-360.0 + 360.0 * t))


@njit(cache=True, nogil=True)
def scripted_state(t, times, xys, deltas, durs, walked, lengths, turn_start, turn_width,
                   turn_delta, heading0, prm, ly, z_off, powers):
    """(positions, velocities, accelerations (15, 3), pelvis xy (2,), pelvis velocity
    (2,), heading) of the scripted human at time ``t`` (finite); ``powers``: POWERS."""
    two, three = powers[0], powers[1]
    k = min(max(np.searchsorted(times, t, side="right") - 1, 0), durs.shape[0] - 1)
    dur = durs[k]
    tau = min(max((t - times[k]) / dur, 0.0), 1.0)
    s, s1, s2, s3 = _min_jerk(tau, two, three)
    x0, y0, dx, dy = xys[k, 0], xys[k, 1], deltas[k, 0], deltas[k, 1]
    v, a, j = s1 / dur, s2 / math.pow(dur, two), s3 / math.pow(dur, three)
    xy = np.array([x0 + dx * s, y0 + dy * s])
    vel = np.array([dx * v, dy * v])
    acc = np.array([dx * a, dy * a])
    jerk = np.array([dx * j, dy * j])
    psi = np.array([heading0, 0.0, 0.0])
    for n in range(turn_start.shape[0]):
        start, width, delta = turn_start[n], turn_width[n], turn_delta[n]
        h, h1, h2, _ = _min_jerk(min(max((t - start) / width, 0.0), 1.0), two, three)
        psi[0] += h * delta
        psi[1] += h1 / width * delta
        psi[2] += h2 / math.pow(width, two) * delta
    pos, vel_pts, acc_pts = pose_kernel(prm, xy, vel, acc, jerk, psi,
                                        walked[k] + lengths[k] * s, ly, z_off)
    return pos, vel_pts, acc_pts, xy, vel, psi[0]
