"""Compiled forward kinematics (behind hri_envs.kinematics.forward_kinematics).

The same recursion as the numpy reference in hri_envs.kinematics (which the tests hold
this kernel to, ~1e-13): link frames by the chain product, the joint axes z_k and
moments m_k = o_k x z_k, the bodies' affine velocity fields v(p) = V_b + omega_b x p
and their rates at qdd = 0, a(p) = A_b + (S(alpha_b) + S(omega_b)^2) p, then every
tracked point's position, velocity, Jdot qdot and Jacobian. Written as loops over
robots, joints and points: the numpy version's ~60 array calls on tiny arrays cost
more than their arithmetic. Compiled on first use (numba, cache=True).
"""

from __future__ import annotations

import numpy as np
from numba import njit

N_ARM = 6
ARM0 = 3  # LINK_NAMES index of the turret, the first arm link
TCP = 9  # LINK_NAMES index of the tool (the TCP)
PLATFORM = 2


@njit(cache=True, nogil=True)
def _cross(a0, a1, a2, b0, b1, b2):
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


@njit(cache=True, nogil=True)
def fk_kernel(q, qd, rot_cos, rot_sin, rot_fixed, joint_pos, child_pos, tool_rot,
              point_link, point_body, point_local, point_mask):
    """(points p, v, a (N, P, 3), point Jacobians (N, P, 3, 8), link_pos (N, 10, 3),
    link_rot (N, 10, 3, 3), the TCP's twist, 6x8 Jacobian and Jdot qdot) for q, qd
    (N, 8); the TCP is the last point."""
    n = q.shape[0]
    n_pts = point_link.shape[0]
    link_rot = np.zeros((n, 10, 3, 3))
    link_pos = np.zeros((n, 10, 3))
    z = np.empty((n, N_ARM, 3))  # joint axes
    pos = np.empty((n, n_pts, 3))
    vel_p = np.empty((n, n_pts, 3))
    acc_p = np.empty((n, n_pts, 3))
    jac = np.zeros((n, n_pts, 3, 8))
    ee_vel = np.empty((n, 6))
    ee_jac = np.zeros((n, 6, 8))
    ee_jdqd = np.empty((n, 6))
    moment = np.empty((N_ARM, 3))
    omega = np.zeros((N_ARM + 1, 3))
    vel = np.zeros((N_ARM + 1, 3))
    alpha = np.zeros((N_ARM + 1, 3))
    acc = np.zeros((N_ARM + 1, 3))
    lin = np.empty((N_ARM + 1, 3, 3))  # S(alpha_b) + S(omega_b)^2
    local = np.empty((3, 3))
    for r in range(n):
        for k in range(ARM0):
            for a in range(3):
                link_rot[r, k, a, a] = 1.0
        link_pos[r, 1, 0] = q[r, 0]
        link_pos[r, PLATFORM, 0] = q[r, 0]
        link_pos[r, PLATFORM, 1] = q[r, 1]
        # link frames: R_k = R_{k-1} joint_rot_k Rz(q_k), o_k = o_{k-1} + R_{k-1} joint_pos_k
        for k in range(N_ARM):
            c, s = np.cos(q[r, 2 + k]), np.sin(q[r, 2 + k])
            for a in range(3):
                for b in range(3):
                    local[a, b] = c * rot_cos[k, a, b] + s * rot_sin[k, a, b] + rot_fixed[k, a, b]
            if k == 0:
                link_rot[r, ARM0] = local
            else:
                for a in range(3):
                    for b in range(3):
                        link_rot[r, ARM0 + k, a, b] = (
                            link_rot[r, ARM0 + k - 1, a, 0] * local[0, b]
                            + link_rot[r, ARM0 + k - 1, a, 1] * local[1, b]
                            + link_rot[r, ARM0 + k - 1, a, 2] * local[2, b])
        for a in range(3):
            for b in range(3):
                link_rot[r, TCP, a, b] = (link_rot[r, TCP - 1, a, 0] * tool_rot[0, b]
                                          + link_rot[r, TCP - 1, a, 1] * tool_rot[1, b]
                                          + link_rot[r, TCP - 1, a, 2] * tool_rot[2, b])
        for a in range(3):
            link_pos[r, ARM0, a] = link_pos[r, PLATFORM, a] + joint_pos[0, a]
        for k in range(N_ARM):
            for a in range(3):
                link_pos[r, ARM0 + k + 1, a] = link_pos[r, ARM0 + k, a] + (
                    link_rot[r, ARM0 + k, a, 0] * child_pos[k, 0]
                    + link_rot[r, ARM0 + k, a, 1] * child_pos[k, 1]
                    + link_rot[r, ARM0 + k, a, 2] * child_pos[k, 2])
        # axes, moments, and the cumulative velocity fields (Featherstone's recursion)
        for k in range(N_ARM):
            for a in range(3):
                z[r, k, a] = link_rot[r, ARM0 + k, a, 2]
            o = link_pos[r, ARM0 + k]
            moment[k, 0], moment[k, 1], moment[k, 2] = _cross(
                o[0], o[1], o[2], z[r, k, 0], z[r, k, 1], z[r, k, 2])
        vel[0, 0], vel[0, 1], vel[0, 2] = qd[r, 0], qd[r, 1], 0.0
        for k in range(N_ARM):
            w = qd[r, 2 + k]
            # omega_k x z_k and mdot_k = V_k x z_k + omega_k x m_k (before joint k's term)
            wz = _cross(omega[k, 0], omega[k, 1], omega[k, 2], z[r, k, 0], z[r, k, 1], z[r, k, 2])
            wm = _cross(omega[k, 0], omega[k, 1], omega[k, 2],
                        moment[k, 0], moment[k, 1], moment[k, 2])
            zv = _cross(z[r, k, 0], z[r, k, 1], z[r, k, 2], vel[k, 0], vel[k, 1], vel[k, 2])
            for a in range(3):
                omega[k + 1, a] = omega[k, a] + w * z[r, k, a]
                vel[k + 1, a] = vel[k, a] + w * moment[k, a]
                alpha[k + 1, a] = alpha[k, a] + w * wz[a]
                acc[k + 1, a] = acc[k, a] + w * (wm[a] - zv[a])  # sum of qd_k mdot_k
        for b in range(N_ARM + 1):
            ov = _cross(omega[b, 0], omega[b, 1], omega[b, 2], vel[b, 0], vel[b, 1], vel[b, 2])
            ox, oy, oz = omega[b, 0], omega[b, 1], omega[b, 2]
            al = alpha[b]
            # S(alpha) + S(omega)^2 = S(alpha) + omega omega^T - |omega|^2 I
            sq = ox * ox + oy * oy + oz * oz
            lin[b, 0, 0] = ox * ox - sq
            lin[b, 1, 1] = oy * oy - sq
            lin[b, 2, 2] = oz * oz - sq
            lin[b, 0, 1] = ox * oy - al[2]
            lin[b, 1, 0] = ox * oy + al[2]
            lin[b, 0, 2] = ox * oz + al[1]
            lin[b, 2, 0] = ox * oz - al[1]
            lin[b, 1, 2] = oy * oz - al[0]
            lin[b, 2, 1] = oy * oz + al[0]
            for a in range(3):
                acc[b, a] += ov[a]  # A_b = sum qd_k mdot_k + omega_b x V_b
        # tracked points
        for i in range(n_pts):
            lk, bd = point_link[i], point_body[i]
            for a in range(3):
                pos[r, i, a] = (link_rot[r, lk, a, 0] * point_local[i, 0]
                                + link_rot[r, lk, a, 1] * point_local[i, 1]
                                + link_rot[r, lk, a, 2] * point_local[i, 2]) + link_pos[r, lk, a]
            px, py, pz = pos[r, i, 0], pos[r, i, 1], pos[r, i, 2]
            wp = _cross(omega[bd, 0], omega[bd, 1], omega[bd, 2], px, py, pz)
            for a in range(3):
                vel_p[r, i, a] = wp[a] + vel[bd, a]
                acc_p[r, i, a] = (lin[bd, a, 0] * px + lin[bd, a, 1] * py
                                  + lin[bd, a, 2] * pz) + acc[bd, a]
            jac[r, i, 0, 0] = 1.0
            jac[r, i, 1, 1] = 1.0
            for k in range(N_ARM):
                if point_mask[k, i] != 0.0:
                    zp = _cross(z[r, k, 0], z[r, k, 1], z[r, k, 2], px, py, pz)
                    for a in range(3):
                        jac[r, i, a, 2 + k] = zp[a] + moment[k, a]
        # the TCP: every arm joint moves it; the angular rows are the joint axes
        for a in range(3):
            ee_vel[r, a] = vel_p[r, n_pts - 1, a]
            ee_vel[r, 3 + a] = omega[N_ARM, a]
            ee_jdqd[r, a] = acc_p[r, n_pts - 1, a]
            ee_jdqd[r, 3 + a] = alpha[N_ARM, a]
            for c in range(8):
                ee_jac[r, a, c] = jac[r, n_pts - 1, a, c]
            for k in range(N_ARM):
                ee_jac[r, 3 + a, 2 + k] = z[r, k, a]
        omega[:] = 0.0
        vel[:] = 0.0
        alpha[:] = 0.0
        acc[:] = 0.0
    return pos, vel_p, acc_p, jac, link_pos, link_rot, ee_vel, ee_jac, ee_jdqd
