"""The env's kinematic state of a control tick in one compiled call.

Forward kinematics (hri_envs.kinematics_kernel), the analytic pose (eq. 2,
hri_envs.clik_kernel.pose_kernel), the time-scaled reference (eq. 7, as
hri_envs.task.scaled_reference computes it) and the CLIK terms (eq. 10,
hri_envs.clik_kernel.clik_kernel), chained inside the compiled code: the four
Python calls, their checks and the boxing of their intermediate arrays cost more than
the arithmetic between them. The same kernels on the same numbers, so the outputs equal
the separate calls' bit for bit (tests/hri_envs/test_tick_state.py holds them to it).
Compiled on first use (numba, cache=True).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from hri_envs.clik_kernel import clik_kernel, pose_kernel
from hri_envs.kinematics_kernel import TCP, fk_kernel

# status of tick_state
OK, NOT_FINITE, SINGULAR = 0, 1, 2


@njit(cache=True, nogil=True)
def _reference(leg_start, leg_dur, leg_dur_sq, origin, delta, sigma_start, c, c_dot,
               c_dot_sq):
    """sigma_r, sigma_r', the drift and gain of sigma_r'' (eq. 7): NominalTrajectory's
    quintic legs in the same operations (``leg_dur_sq`` = dur**2 and ``c_dot_sq`` =
    c_dot**2 come from Python, whose pow numba's would not repeat to the last bit)."""
    k = np.searchsorted(leg_start, c, side="right") - 1
    sigma = sigma_start.copy()
    d_sigma = np.zeros(sigma.shape[0])
    dd_sigma = np.zeros(sigma.shape[0])
    if k >= 0:
        dur = leg_dur[k]
        tau = min(max((c - leg_start[k]) / dur, 0.0), 1.0)
        t2 = tau * tau
        t3 = t2 * tau
        s = t3 * (10.0 + tau * (-15.0 + 6.0 * tau))
        ds = t2 * (30.0 + tau * (-60.0 + 30.0 * tau)) / dur
        dds = tau * (60.0 + tau * (-180.0 + 120.0 * tau)) / leg_dur_sq[k]
        if tau >= 1.0:
            ds = dds = 0.0
        for i in range(3):
            sigma[i] = origin[k, i] + s * delta[k, i]
            d_sigma[i] = ds * delta[k, i]
            dd_sigma[i] = dds * delta[k, i]
    return sigma, d_sigma * c_dot, dd_sigma * c_dot_sq, d_sigma


@njit(cache=True, nogil=True)
def tick_state(q, qd, rot_cos, rot_sin, rot_fixed, joint_pos, child_pos, tool_rot,
               point_link, point_body, point_local, point_mask, rot_ref, leg_start, leg_dur,
               leg_dur_sq, origin, delta, sigma_start, c, c_dot, c_dot_sq, j_sigma,
               j_sigma_inv, k_d, k_p, k_null_d, k_null_p, posture, arm):
    """(status, the FK kernel's nine arrays, the pose kernel's four, the CLIK kernel's
    five, |qd|_inf, max |error| over the position and over the orientation entries).

    status NOT_FINITE: q or qd holds NaN or inf; SINGULAR: the CLIK kernel declined. In
    both the outputs mean nothing and the caller takes the separate calls (which raise
    the error, or fall back to numpy).
    """
    status, speed = OK, 0.0
    for r in range(q.shape[0]):
        for j in range(q.shape[1]):
            if not (math.isfinite(q[r, j]) and math.isfinite(qd[r, j])):
                status = NOT_FINITE
            speed = max(speed, abs(qd[r, j]))
    fk = fk_kernel(q, qd, rot_cos, rot_sin, rot_fixed, joint_pos, child_pos, tool_rot,
                   point_link, point_body, point_local, point_mask)
    pos, link_rot, ee_jac, ee_jdqd = fk[0], fk[5], fk[7], fk[8]
    pose = pose_kernel(pos[:, -1].copy(), link_rot[:, TCP].copy(), ee_jac, ee_jdqd, qd,
                       rot_ref)
    ref = _reference(leg_start, leg_dur, leg_dur_sq, origin, delta, sigma_start, c, c_dot,
                     c_dot_sq)
    terms = clik_kernel(pose[0], pose[1], pose[2], pose[3], q, qd, j_sigma, j_sigma_inv,
                        ref[0], ref[1], ref[2], ref[3], k_d, k_p, k_null_d, k_null_p,
                        posture, arm)
    if status == OK and not terms[5]:
        status = SINGULAR
    err = terms[3]
    e_pos = e_rot = 0.0
    for i in range(err.shape[0]):
        if i % 6 < 3:
            e_pos = max(e_pos, abs(err[i]))
        else:
            e_rot = max(e_rot, abs(err[i]))
    return status, fk, pose, terms[:5], speed, e_pos, e_rot
