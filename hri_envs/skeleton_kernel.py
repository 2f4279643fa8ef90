"""Compiled skeleton pose of one instant (behind hri_envs.skeleton._pose).

The same gait kinematics as the numpy reference in hri_envs.skeleton (which the tests
hold this kernel to, ~1e-13): second-order jets (value, first and second time
derivative) through the pelvis motion, the gait phase and amplitude, the limbs'
sagittal angles and the heading rotation. A jet is a (v, d, dd) tuple here; the
reference's _Jet objects cost a Python call per operation, ~100 of them a pose.
Compiled on first use (numba, cache=True).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# limbs [l_arm, r_arm, l_leg, r_leg]: middle (elbow / knee) and end (hand / foot) points
MID = (5, 6, 11, 12)
END = (7, 8, 13, 14)
SIDE = (1.0, -1.0, 1.0, -1.0)
ARM = (1.0, 1.0, 0.0, 0.0)


@njit(cache=True, nogil=True)
def _mul(a0, a1, a2, b0, b1, b2):
    """Jet product (the chain rule to second order)."""
    return a0 * b0, a1 * b0 + a0 * b1, a2 * b0 + 2.0 * a1 * b1 + a0 * b2


@njit(cache=True, nogil=True)
def _sin(a0, a1, a2):
    s, c = math.sin(a0), math.cos(a0)
    return s, c * a1, c * a2 + -s * a1 * a1


@njit(cache=True, nogil=True)
def _cos(a0, a1, a2):
    s, c = math.sin(a0), math.cos(a0)
    return c, -s * a1, -s * a2 + -c * a1 * a1


@njit(cache=True, nogil=True)
def pose_kernel(prm, xy, vel, acc, jerk, heading, distance, ly, z_off):
    """Positions, velocities, accelerations (15, 3) of the skeleton at one instant.

    prm: gait_speed, stride_length, hip_swing, arm_swing, elbow_flex, knee_flex,
    upper_arm_length, forearm_length, thigh_length, shin_length, hip_height, bob_depth,
    shoulder (height of the shoulders above the hips); heading (3,): the heading jet.
    """
    gait_speed, stride, hip_swing, arm_swing, elbow_flex, knee_flex = prm[0], prm[1], \
        prm[2], prm[3], prm[4], prm[5]
    lengths_upper = (prm[6], prm[6], prm[8], prm[8])
    lengths_lower = (prm[7], prm[7], prm[9], prm[9])
    hip_height, bob_depth, shoulder = prm[10], prm[11], prm[12]
    vx, vy, ax, ay = vel[0], vel[1], acc[0], acc[1]
    speed = math.hypot(vx, vy)
    va = vx * ax + vy * ay
    # amplitude w / (1 + w) of w = |v|^2 / gait_speed^2: smooth through rest
    g2 = gait_speed ** -2
    w0 = (vx * vx + vy * vy) * g2
    w1 = (2.0 * va) * g2
    w2 = (2.0 * ((ax * ax + ay * ay) + (vx * jerk[0] + vy * jerk[1]))) * g2
    f1 = (1.0 + w0) ** -2
    f2 = -2.0 * (1.0 + w0) ** -3
    amp = (w0 / (1.0 + w0), f1 * w1, f1 * w2 + f2 * w1 * w1)
    k = 2.0 * np.pi / stride
    speed_rate = va / speed if speed > 0 else 0.0
    phase = (k * distance, k * speed, k * speed_rate)
    s0 = _sin(*phase)
    c0 = _cos(*phase)
    pos = np.empty((15, 3))
    vel_o = np.empty((15, 3))
    acc_o = np.empty((15, 3))
    lx = np.zeros((3, 15))  # jets of the body-frame coordinates, a row per order
    lz = np.zeros((3, 15))
    for i in range(15):
        lz[0, i] = z_off[i]
    root_z = (shoulder, shoulder, 0.0, 0.0)
    for limb in range(4):
        side, arm = SIDE[limb], ARM[limb]
        leg = 1.0 - arm
        s = (s0[0] * side, s0[1] * side, s0[2] * side)
        c = (c0[0] * side, c0[1] * side, c0[2] * side)
        swing = hip_swing * leg - arm_swing * arm
        t = _mul(*amp, *s)
        root = (t[0] * swing, t[1] * swing, t[2] * swing)
        half = ((1.0 + c[0]) * 0.5, c[1] * 0.5, c[2] * 0.5)
        ef = 0.5 * elbow_flex * arm
        elbow = ((1.0 - s[0]) * ef, -s[1] * ef, -s[2] * ef)
        hh = _mul(*half, *half)
        kf = knee_flex * leg
        inner = (elbow[0] - hh[0] * kf, elbow[1] - hh[1] * kf, elbow[2] - hh[2] * kf)
        flex = _mul(*amp, *inner)
        distal = (root[0] + flex[0], root[1] + flex[1], root[2] + flex[2])
        up, lo = lengths_upper[limb], lengths_lower[limb]
        rs, rc = _sin(*root), _cos(*root)
        ds, dc = _sin(*distal), _cos(*distal)
        for o in range(3):
            mid_x = up * rs[o]
            mid_dz = -up * rc[o]
            lx[o, MID[limb]] = mid_x
            lx[o, END[limb]] = mid_x + lo * ds[o]
            lz[o, MID[limb]] = mid_dz + (root_z[limb] if o == 0 else 0.0)
            lz[o, END[limb]] = (mid_dz - lo * dc[o]) + (root_z[limb] if o == 0 else 0.0)
    # the hips drop at double support: z_hip = hip_height - amp bob_depth s0^2
    ab = (amp[0] * bob_depth, amp[1] * bob_depth, amp[2] * bob_depth)
    t = _mul(*ab, *s0)
    bob = _mul(*t, *s0)
    z_hip = (hip_height - bob[0], -bob[1], -bob[2])
    ch = _cos(heading[0], heading[1], heading[2])
    sh = _sin(heading[0], heading[1], heading[2])
    base_x = (xy[0], vx, ax)
    base_y = (xy[1], vy, ay)
    for i in range(15):
        wx1 = _mul(*ch, lx[0, i], lx[1, i], lx[2, i])
        wy1 = _mul(*sh, lx[0, i], lx[1, i], lx[2, i])
        for o, out in ((0, pos), (1, vel_o), (2, acc_o)):
            out[i, 0] = (wx1[o] + -(sh[o] * ly[i])) + base_x[o]
            out[i, 1] = (wy1[o] + ch[o] * ly[i]) + base_y[o]
            out[i, 2] = lz[o, i] + z_hip[o]
    return pos, vel_o, acc_o
