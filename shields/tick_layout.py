"""The layout of the compiled shield tick's packed arrays (shields.tick_kernel).

prm holds the parameters (packed once per filter, shields.tick_arrays.pack_params), so
and io the tick's scalar and integer results, wsf and wsi its scratch: one allocation
per problem size (workspace), viewed by views in the same order on both sides.
"""

from __future__ import annotations

import numpy as np
from numba import njit

# prm: the parameters, packed once per filter (shields.tick_arrays.pack_params)
(P_GAMMA_F, P_GAMMA_C, P_K0, P_K1, P_GAMMA_V, P_DELTA1, P_DELTA2, P_TORQUE_MARGIN,
 P_EPS, P_C_MIN, P_C_DECEL, P_C_GAMMA, P_C_HORIZON, P_C_MAX_ROWS, P_C_RELEASE,
 P_REACTION, P_REST, P_RELEASE_MARGIN, P_EXACT, P_HUMAN_CAP, N_PRM) = range(21)
# so: scalar results
(S_LAM, S_BRAKE_C_DDOT, S_STOP_TIME, S_VIOLATION, S_MARGIN, S_HUMAN, S_ROBOTS,
 S_PREDICTED, S_HORIZON, S_LOWER_MARGIN, S_CLR_MIN, S_GAP_K, S_CLR_K, S_RC_K, S_HC_K,
 S_GAP_MIN, S_BARRIER_MIN, S_BRAKE_SLACK, S_C_LO, S_C_HI, S_MAX_QD, S_HA_K, N_SO) = range(23)
# New names go last: a kernel that another module's cached kernel reads them through is
# not recompiled when only this file changes (numba's cache follows a function's own
# file), so an index that moved would be read from its old place.
#: columns of pair_f (shields.tick_clearance.clearance_pairs)
PAIR_F = 9
# io: integer results
(I_STATUS, I_N_PAIRS, I_K_ROBOT, I_K_SEG, I_K_BONE, I_N_BAR, I_N_KEPT, I_HOLDS,
 I_BASIS_GIVEN, N_IO) = range(10)


def workspace(n: int, n_j: int, n_l: int, n_b: int, max_rows: int, exact: bool):
    """The arrays shield_tick writes (see there), allocated once per problem size:
    (wsf, wsi) scratch and the sizes of the per-tick arrays (Cb, barb, srcb)."""
    r = n_j - 6
    n_x = 1 + n * r
    m = 1 + n * n_j * (3 if exact else 2)
    n_bar = 3 + max_rows
    n_pairs = n * n_l * n_b
    sizes = (n * n_j * r, 3 * n * n_j, 9, n_x, n_x, PAIR_F * n_pairs, n * n_j, n * n_j, N_SO)
    wsf = np.zeros(sum(sizes))
    wsi = np.zeros(3 * n_pairs + N_IO, dtype=np.int64)
    return wsf, wsi, ((m + n_bar, n_x + 4), (n_bar, n_x + 6), 2 * m + 3 * n_bar)


@njit(cache=True, nogil=True)
def views(wsf, wsi, n, n_j, r, n_l, n_b):
    """The views of shield_tick's scratch arrays into wsf / wsi (the order of workspace)."""
    n_x = 1 + n * r
    n_pairs = n * n_l * n_b
    o = 0
    basis = wsf[o: o + n * n_j * r].reshape((n, n_j, r))
    o += n * n_j * r
    g = wsf[o: o + 3 * n * n_j].reshape((3, n, n_j))
    o += 3 * n * n_j
    fs = wsf[o: o + 9].reshape((3, 3))
    o += 9
    qvec = wsf[o: o + n_x]
    o += n_x
    x0 = wsf[o: o + n_x]
    o += n_x
    pair_f = wsf[o: o + PAIR_F * n_pairs].reshape((n_pairs, PAIR_F))
    o += PAIR_F * n_pairs
    brake_qdd = wsf[o: o + n * n_j].reshape((n, n_j))
    o += n * n_j
    brake_du = wsf[o: o + n * n_j].reshape((n, n_j))
    o += n * n_j
    so = wsf[o: o + N_SO]
    pair_i = wsi[: 3 * n_pairs].reshape((n_pairs, 3))
    io = wsi[3 * n_pairs: 3 * n_pairs + N_IO]
    return basis, g, fs, qvec, x0, pair_f, brake_qdd, brake_du, so, pair_i, io
