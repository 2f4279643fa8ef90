"""Compiled M(q), h(q, qd) and computed torque of every robot in one call (hri_envs.sim).

h and the computed torque are the recursion of the numpy reference ``hri_envs.dynamics``
(recursive Newton-Euler in link coordinates), written as loops over robots, bodies and
coordinates: the reference's small-array numpy calls cost far more than its
arithmetic. M(q) comes from the composite rigid bodies instead of the reference's
columns (joint forces of qdd = e_j at rest), an independent algorithm that gives the
same numbers to rounding at a fifth of the cost. The tests hold this kernel to the
reference and both to PyBullet (~1e-12). :func:`plant_period` integrates the paper
fidelity's plant from the same M and h (a Cholesky solve) as PyBullet steps it;
tests/hri_envs/test_plant.py holds it to PyBullet's own steps. Compiled on first use
(numba, cache=True).
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def _frames(q, rot0, pos0, axis, prismatic, rot, pos):
    """Each body's rotation in its parent (n, 3, 3) and origin there (n, 3) at q."""
    for k in range(q.shape[0]):
        a0, a1, a2 = axis[k, 0], axis[k, 1], axis[k, 2]
        if prismatic[k]:
            for i in range(3):
                for j in range(3):
                    rot[k, i, j] = rot0[k, i, j]
                pos[k, i] = pos0[k, i] + (rot0[k, i, 0] * a0 + rot0[k, i, 1] * a1
                                          + rot0[k, i, 2] * a2) * q[k]
            continue
        s, c = np.sin(q[k]), np.cos(q[k])
        v = 1.0 - c
        # Rodrigues: I + s S(a) + (1 - c) S(a)^2, as the reference forms it
        j00 = 1.0 + v * (-a2 * a2 - a1 * a1)
        j01 = s * -a2 + v * (a1 * a0)
        j02 = s * a1 + v * (a2 * a0)
        j10 = s * a2 + v * (a0 * a1)
        j11 = 1.0 + v * (-a2 * a2 - a0 * a0)
        j12 = s * -a0 + v * (a2 * a1)
        j20 = s * -a1 + v * (a0 * a2)
        j21 = s * a0 + v * (a1 * a2)
        j22 = 1.0 + v * (-a1 * a1 - a0 * a0)
        for i in range(3):
            r0, r1, r2 = rot0[k, i, 0], rot0[k, i, 1], rot0[k, i, 2]
            rot[k, i, 0] = r0 * j00 + r1 * j10 + r2 * j20
            rot[k, i, 1] = r0 * j01 + r1 * j11 + r2 * j21
            rot[k, i, 2] = r0 * j02 + r1 * j12 + r2 * j22
            pos[k, i] = pos0[k, i]


@njit(cache=True, nogil=True, inline="always")
def _backward(rot, pos, axis, prismatic, com, f_body, t_body, out, f, t, g, w):
    """The inward pass of _rne from the tip to the root: each body's force f and
    moment t about its origin (its own and its children's), and out[k] the joint's
    share of them; f, t start at zero; g, w are scratch."""
    n = rot.shape[0]
    for k in range(n - 1, -1, -1):
        if k + 1 < n:
            for i in range(3):  # the child's force and moment in this frame
                g[i] = rot[k + 1, i, 0] * f[0] + rot[k + 1, i, 1] * f[1] + rot[k + 1, i, 2] * f[2]
                w[i] = rot[k + 1, i, 0] * t[0] + rot[k + 1, i, 1] * t[1] + rot[k + 1, i, 2] * t[2]
            p0, p1, p2 = pos[k + 1, 0], pos[k + 1, 1], pos[k + 1, 2]
            t[0] = w[0] + (p1 * g[2] - p2 * g[1])
            t[1] = w[1] + (p2 * g[0] - p0 * g[2])
            t[2] = w[2] + (p0 * g[1] - p1 * g[0])
            f[0], f[1], f[2] = g[0], g[1], g[2]
        c0, c1, c2 = com[k, 0], com[k, 1], com[k, 2]
        b0, b1, b2 = f_body[k, 0], f_body[k, 1], f_body[k, 2]
        t[0] = (t[0] + t_body[k, 0]) + (c1 * b2 - c2 * b1)
        t[1] = (t[1] + t_body[k, 1]) + (c2 * b0 - c0 * b2)
        t[2] = (t[2] + t_body[k, 2]) + (c0 * b1 - c1 * b0)
        f[0], f[1], f[2] = f[0] + b0, f[1] + b1, f[2] + b2
        if prismatic[k]:
            out[k] = f[0] * axis[k, 0] + f[1] * axis[k, 1] + f[2] * axis[k, 2]
        else:
            out[k] = t[0] * axis[k, 0] + t[1] * axis[k, 1] + t[2] * axis[k, 2]


@njit(cache=True, nogil=True)
def _rne(rot, pos, axis, prismatic, mass, com, inertia, qd, qdd, gravity, out, work):
    """out = the joint forces of (qd, qdd) under ``gravity``; ``work`` is scratch
    space, (2 n + 7, 3)."""
    n = rot.shape[0]
    f_body, t_body = work[:n], work[n:2 * n]
    om, al, ac, w, f, t, g = (work[2 * n], work[2 * n + 1], work[2 * n + 2], work[2 * n + 3],
                              work[2 * n + 4], work[2 * n + 5], work[2 * n + 6])
    for i in range(3):
        om[i] = al[i] = ac[i] = f[i] = t[i] = 0.0
    ac[2] = gravity
    for k in range(n):
        p0, p1, p2 = pos[k, 0], pos[k, 1], pos[k, 2]
        # acc + alpha x p + omega x (omega x p), in the parent frame
        x0 = om[1] * p2 - om[2] * p1
        x1 = om[2] * p0 - om[0] * p2
        x2 = om[0] * p1 - om[1] * p0
        w[0] = ac[0] + (al[1] * p2 - al[2] * p1) + (om[1] * x2 - om[2] * x1)
        w[1] = ac[1] + (al[2] * p0 - al[0] * p2) + (om[2] * x0 - om[0] * x2)
        w[2] = ac[2] + (al[0] * p1 - al[1] * p0) + (om[0] * x1 - om[1] * x0)
        o0, o1, o2 = om[0], om[1], om[2]
        l0, l1, l2 = al[0], al[1], al[2]
        for i in range(3):  # into the body's frame: R^T
            ac[i] = rot[k, 0, i] * w[0] + rot[k, 1, i] * w[1] + rot[k, 2, i] * w[2]
            om[i] = rot[k, 0, i] * o0 + rot[k, 1, i] * o1 + rot[k, 2, i] * o2
            al[i] = rot[k, 0, i] * l0 + rot[k, 1, i] * l1 + rot[k, 2, i] * l2
        a0, a1, a2 = axis[k, 0], axis[k, 1], axis[k, 2]
        u0, u1, u2 = qd[k] * a0, qd[k] * a1, qd[k] * a2
        if prismatic[k]:
            ac[0] = ac[0] + 2.0 * (om[1] * u2 - om[2] * u1) + qdd[k] * a0
            ac[1] = ac[1] + 2.0 * (om[2] * u0 - om[0] * u2) + qdd[k] * a1
            ac[2] = ac[2] + 2.0 * (om[0] * u1 - om[1] * u0) + qdd[k] * a2
        else:
            al[0] = al[0] + (om[1] * u2 - om[2] * u1) + qdd[k] * a0
            al[1] = al[1] + (om[2] * u0 - om[0] * u2) + qdd[k] * a1
            al[2] = al[2] + (om[0] * u1 - om[1] * u0) + qdd[k] * a2
            om[0] = om[0] + u0
            om[1] = om[1] + u1
            om[2] = om[2] + u2
        c0, c1, c2 = com[k, 0], com[k, 1], com[k, 2]
        x0 = om[1] * c2 - om[2] * c1
        x1 = om[2] * c0 - om[0] * c2
        x2 = om[0] * c1 - om[1] * c0
        m = mass[k]
        f_body[k, 0] = m * (ac[0] + (al[1] * c2 - al[2] * c1) + (om[1] * x2 - om[2] * x1))
        f_body[k, 1] = m * (ac[1] + (al[2] * c0 - al[0] * c2) + (om[2] * x0 - om[0] * x2))
        f_body[k, 2] = m * (ac[2] + (al[0] * c1 - al[1] * c0) + (om[0] * x1 - om[1] * x0))
        ia0 = inertia[k, 0, 0] * al[0] + inertia[k, 0, 1] * al[1] + inertia[k, 0, 2] * al[2]
        ia1 = inertia[k, 1, 0] * al[0] + inertia[k, 1, 1] * al[1] + inertia[k, 1, 2] * al[2]
        ia2 = inertia[k, 2, 0] * al[0] + inertia[k, 2, 1] * al[1] + inertia[k, 2, 2] * al[2]
        iw0 = inertia[k, 0, 0] * om[0] + inertia[k, 0, 1] * om[1] + inertia[k, 0, 2] * om[2]
        iw1 = inertia[k, 1, 0] * om[0] + inertia[k, 1, 1] * om[1] + inertia[k, 1, 2] * om[2]
        iw2 = inertia[k, 2, 0] * om[0] + inertia[k, 2, 1] * om[1] + inertia[k, 2, 2] * om[2]
        t_body[k, 0] = ia0 + (om[1] * iw2 - om[2] * iw1)
        t_body[k, 1] = ia1 + (om[2] * iw0 - om[0] * iw2)
        t_body[k, 2] = ia2 + (om[0] * iw1 - om[1] * iw0)
    _backward(rot, pos, axis, prismatic, com, f_body, t_body, out, f, t, g, w)


@njit(cache=True, nogil=True)
def _mass_crba(rot, pos, axis, prismatic, mass, com, inertia, big_m, comp):
    """M(q) (n, n) into big_m by the composite rigid bodies (Featherstone, Rigid Body
    Dynamics Algorithms, 6.2), in the bodies' own frames: each body's composite of itself
    and its descendants (mass, first moment h and rotational inertia J about its origin;
    ``inertia`` is about the centre of mass), then for each joint j the force and moment
    that accelerate its composite at qdd = e_j, carried to every joint above it: M[i, j]
    is joint i's share of them (the reference's columns, to rounding). ``comp`` is
    scratch, (n, 13): mass, h (3), J (9)."""
    n = rot.shape[0]
    for k in range(n):  # each body alone: J about its origin = I_com + m (|c|^2 E - c c^T)
        m = mass[k]
        c0, c1, c2 = com[k, 0], com[k, 1], com[k, 2]
        cc = c0 * c0 + c1 * c1 + c2 * c2
        comp[k, 0] = m
        comp[k, 1], comp[k, 2], comp[k, 3] = m * c0, m * c1, m * c2
        for i in range(3):
            ci = com[k, i]
            for j in range(3):
                e = cc if i == j else 0.0
                comp[k, 4 + 3 * i + j] = inertia[k, i, j] + m * (e - ci * com[k, j])
    for k in range(n - 1, 0, -1):  # add body k's composite to its parent's
        mk = comp[k, 0]
        hx, hy, hz = comp[k, 1], comp[k, 2], comp[k, 3]
        r = rot[k]
        px, py, pz = pos[k, 0], pos[k, 1], pos[k, 2]
        # h in the parent's axes, and J rotated: R J R^T
        g0 = r[0, 0] * hx + r[0, 1] * hy + r[0, 2] * hz
        g1 = r[1, 0] * hx + r[1, 1] * hy + r[1, 2] * hz
        g2 = r[2, 0] * hx + r[2, 1] * hy + r[2, 2] * hz
        comp[k - 1, 0] += mk
        comp[k - 1, 1] += g0 + mk * px
        comp[k - 1, 2] += g1 + mk * py
        comp[k - 1, 3] += g2 + mk * pz
        pp = px * px + py * py + pz * pz
        pg = px * g0 + py * g1 + pz * g2
        p = (px, py, pz)
        g = (g0, g1, g2)
        for i in range(3):
            for j in range(3):
                rj = 0.0
                for a in range(3):
                    t = 0.0
                    for b in range(3):
                        t += comp[k, 4 + 3 * a + b] * r[j, b]
                    rj += r[i, a] * t
                e = (mk * pp + 2.0 * pg) if i == j else 0.0
                comp[k - 1, 4 + 3 * i + j] += rj + e - mk * p[i] * p[j] - p[i] * g[j] \
                    - g[i] * p[j]
    for j in range(n):
        a0, a1, a2 = axis[j, 0], axis[j, 1], axis[j, 2]
        mj, hx, hy, hz = comp[j, 0], comp[j, 1], comp[j, 2], comp[j, 3]
        if prismatic[j]:  # f = m a, n = h x a
            f0, f1, f2 = mj * a0, mj * a1, mj * a2
            n0, n1, n2 = hy * a2 - hz * a1, hz * a0 - hx * a2, hx * a1 - hy * a0
        else:  # f = a x h, n = J a
            f0, f1, f2 = a1 * hz - a2 * hy, a2 * hx - a0 * hz, a0 * hy - a1 * hx
            n0 = comp[j, 4] * a0 + comp[j, 5] * a1 + comp[j, 6] * a2
            n1 = comp[j, 7] * a0 + comp[j, 8] * a1 + comp[j, 9] * a2
            n2 = comp[j, 10] * a0 + comp[j, 11] * a1 + comp[j, 12] * a2
        for i in range(j, -1, -1):
            if i < j:  # from body i + 1's frame into body i's
                r = rot[i + 1]
                px, py, pz = pos[i + 1, 0], pos[i + 1, 1], pos[i + 1, 2]
                g0 = r[0, 0] * f0 + r[0, 1] * f1 + r[0, 2] * f2
                g1 = r[1, 0] * f0 + r[1, 1] * f1 + r[1, 2] * f2
                g2 = r[2, 0] * f0 + r[2, 1] * f1 + r[2, 2] * f2
                w0 = r[0, 0] * n0 + r[0, 1] * n1 + r[0, 2] * n2
                w1 = r[1, 0] * n0 + r[1, 1] * n1 + r[1, 2] * n2
                w2 = r[2, 0] * n0 + r[2, 1] * n1 + r[2, 2] * n2
                n0 = w0 + (py * g2 - pz * g1)
                n1 = w1 + (pz * g0 - px * g2)
                n2 = w2 + (px * g1 - py * g0)
                f0, f1, f2 = g0, g1, g2
            b0, b1, b2 = axis[i, 0], axis[i, 1], axis[i, 2]
            v = (b0 * f0 + b1 * f1 + b2 * f2) if prismatic[i] else (b0 * n0 + b1 * n1 + b2 * n2)
            big_m[i, j] = v
            big_m[j, i] = v


@njit(cache=True, nogil=True)
def mass_and_bias(q, qd, friction, rot0, pos0, axis, prismatic, mass, com, inertia,
                  gravity):
    """(M (N, n, n), h (N, n)) of robots at q, qd (N, n): the chain's M(q) and
    C(q, qd) qd + F qd + g(q), F the viscous ``friction`` (n,)."""
    n_rob, n = q.shape
    big_m = np.zeros((n_rob, n, n))
    h = np.empty((n_rob, n))
    rot = np.empty((n, 3, 3))
    pos = np.empty((n, 3))
    rest = np.zeros(n)
    comp = np.empty((n, 13))
    work = np.empty((2 * n + 7, 3))
    for r in range(n_rob):
        _frames(q[r], rot0, pos0, axis, prismatic, rot, pos)
        _rne(rot, pos, axis, prismatic, mass, com, inertia, qd[r], rest, gravity, h[r], work)
        for j in range(n):
            h[r, j] += friction[j] * qd[r, j]
        _mass_crba(rot, pos, axis, prismatic, mass, com, inertia, big_m[r], comp)
    return big_m, h


@njit(cache=True, nogil=True, inline="always")
def _clip(r, tau, qd, friction, tau_max, torques, saturated, applied):
    """Robot r's computed torque tau + F qd clipped to +-tau_max into torques[r], each
    clipped joint counted in saturated[r], and applied = the clipped torque less the
    friction F qd; returns whether any joint was clipped."""
    clipped = False
    for j in range(tau.shape[0]):
        felt = friction[j] * qd[r, j]
        t = tau[j] + felt
        c = min(max(t, -tau_max[j]), tau_max[j])
        if c != t:
            saturated[r, j] += 1
            clipped = True
        torques[r, j] = c
        applied[j] = c - felt
    return clipped


@njit(cache=True, nogil=True)
def computed_torque(q, qd, qdd_ref, friction, tau_max, rot0, pos0, axis, prismatic, mass,
                    com, inertia, gravity, torques, saturated, applied):
    """One physics step of the computed-torque inner loop for every robot (hri_envs.sim):
    tau = RNE(q, qd, qdd_ref) + F qd clipped to +-tau_max into ``torques``, each clipped
    joint counted in ``saturated``, and ``applied`` = the clipped torque less the
    friction F qd that the plant's joints are given explicitly. The operations of the
    float loop it replaces, in its order."""
    n_rob, n = q.shape
    rot = np.empty((n, 3, 3))
    pos = np.empty((n, 3))
    tau = np.empty(n)
    work = np.empty((2 * n + 7, 3))
    for r in range(n_rob):
        _frames(q[r], rot0, pos0, axis, prismatic, rot, pos)
        _rne(rot, pos, axis, prismatic, mass, com, inertia, qd[r], qdd_ref[r], gravity,
             tau, work)
        _clip(r, tau, qd, friction, tau_max, torques, saturated, applied[r])


@njit(cache=True, nogil=True)
def ideal_step(q, qd, qdd_ref, mass, h, tau_max, period, torques, hit, q_new, qd_new):
    """The ideal fidelity's period (hri_envs.sim): torques = clip(M qdd_ref + h), ``hit``
    where a torque was clipped; when none was, the exact step of qdd_ref over ``period``
    into q_new, qd_new (q + qd T + (T^2 / 2) qdd, qd + qdd T, numpy's operations in
    numpy's order). Returns whether a torque was clipped: the caller then solves
    M qdd = torques - h and integrates that."""
    n_rob, n = q.shape
    clipped = False
    for r in range(n_rob):
        for j in range(n):
            s = 0.0
            for k in range(n):
                s += mass[r, j, k] * qdd_ref[r, k]
            t = s + h[r, j]
            c = min(max(t, -tau_max[j]), tau_max[j])
            torques[r, j] = c
            hit[r, j] = c != t
            clipped |= c != t
    if clipped:
        return True
    half = 0.5 * period * period
    for r in range(n_rob):
        for j in range(n):
            q_new[r, j] = q[r, j] + qd[r, j] * period + half * qdd_ref[r, j]
            qd_new[r, j] = qd[r, j] + qdd_ref[r, j] * period
    return False


@njit(cache=True, nogil=True)
def _solve_spd(a, b, x):
    """x = a^-1 b for the symmetric positive definite a (n, n) by Cholesky (a is
    overwritten with its factor)."""
    n = a.shape[0]
    for j in range(n):
        s = a[j, j]
        for k in range(j):
            s -= a[j, k] * a[j, k]
        d = np.sqrt(s)
        a[j, j] = d
        for i in range(j + 1, n):
            s = a[i, j]
            for k in range(j):
                s -= a[i, k] * a[j, k]
            a[i, j] = s / d
    for i in range(n):  # L y = b
        s = b[i]
        for k in range(i):
            s -= a[i, k] * x[k]
        x[i] = s / a[i, i]
    for i in range(n - 1, -1, -1):  # L^T x = y
        s = x[i]
        for k in range(i + 1, n):
            s -= a[k, i] * x[k]
        x[i] = s / a[i, i]


@njit(cache=True, nogil=True)
def plant_period(q, qd, qdd_ref, friction, tau_max, rot0, pos0, axis, prismatic, mass, com,
                 inertia, gravity, dt, n_steps, q_lo, q_hi, limit_margin, qd_cap, torques,
                 saturated, qd_peak):
    """``n_steps`` physics steps of the paper loop with the plant integrated here, as
    PyBullet integrates it where no contact or joint limit acts (hri_envs.sim): per step
    the clipped computed torque of :func:`computed_torque` (the same numbers), the
    plant's acceleration M(q)^-1 (applied - C(q, qd) qd - g(q)), then qd += qdd dt,
    q += qd dt (semi-implicit Euler). Where no joint of a robot is clipped, the applied
    torque is M qdd_ref + C qd + g, so that acceleration is qdd_ref itself (PyBullet's
    forward dynamics give it to ~1e-15); where one is, it is solved for (M by the
    composite rigid bodies, a Cholesky solve). q, qd (N, n) are advanced in place;
    ``torques`` holds the last step's, ``saturated`` counts the clipped joints and
    ``qd_peak`` (N, n) the largest |qd| of each joint over the period.

    Returns 0, or k + 1 when at the start of step k (k = n_steps: the end) a joint
    lay within ``limit_margin`` of a URDF limit q_lo, q_hi or moved faster than
    ``qd_cap``: there PyBullet's limit constraints (or its velocity clamp) might act,
    and the caller runs the period through PyBullet instead."""
    n_rob, n = q.shape
    rot = np.empty((n, 3, 3))
    pos = np.empty((n, 3))
    tau = np.empty(n)
    applied = np.empty(n)
    h0 = np.empty(n)
    rhs = np.empty(n)
    qdd = np.empty(n)
    rest = np.zeros(n)
    big_m = np.empty((n, n))
    comp = np.empty((n, 13))
    work = np.empty((2 * n + 7, 3))
    for r in range(n_rob):
        for j in range(n):
            qd_peak[r, j] = abs(qd[r, j])
    for k in range(n_steps + 1):
        for r in range(n_rob):
            for j in range(n):
                if q[r, j] < q_lo[j] + limit_margin or q[r, j] > q_hi[j] - limit_margin \
                        or abs(qd[r, j]) > qd_cap:
                    return k + 1
        if k == n_steps:
            return 0
        for r in range(n_rob):
            _frames(q[r], rot0, pos0, axis, prismatic, rot, pos)
            _rne(rot, pos, axis, prismatic, mass, com, inertia, qd[r], qdd_ref[r], gravity,
                 tau, work)
            # computed_torque's clip, the same operations; where it clips, the plant's
            # acceleration is M^-1 (applied - C qd - g)
            if _clip(r, tau, qd, friction, tau_max, torques, saturated, applied):
                _rne(rot, pos, axis, prismatic, mass, com, inertia, qd[r], rest, gravity,
                     h0, work)
                _mass_crba(rot, pos, axis, prismatic, mass, com, inertia, big_m, comp)
                for j in range(n):
                    rhs[j] = applied[j] - h0[j]
                _solve_spd(big_m, rhs, qdd)
            else:  # applied = M qdd_ref + C qd + g: the plant's acceleration is qdd_ref
                for j in range(n):
                    qdd[j] = qdd_ref[r, j]
            for j in range(n):
                v = qd[r, j] + qdd[j] * dt
                qd[r, j] = v
                q[r, j] = q[r, j] + v * dt
                if abs(v) > qd_peak[r, j]:
                    qd_peak[r, j] = abs(v)
    return 0
