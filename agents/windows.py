"""Time windows of a boolean series: where the shield slows the task, F-bar at F-bar_min."""

from __future__ import annotations

import numpy as np

# c_dot counts as "slowed down" below 1 - C_DOT_SLOW_TOL: after a slow-down the paper's
# controller brings c_dot back to 1 exponentially, never exactly. agents.rollout's metric,
# the plots' shading and the reproduction's windows all use it.
C_DOT_SLOW_TOL = 1e-3
# Stretches closer than this are one window (a c_dot that touches 1 for a tick
# inside one encounter is still one slow-down).
MERGE_GAP_S = 0.5


def time_windows(t: np.ndarray, mask: np.ndarray,
                 merge_gap_s: float = MERGE_GAP_S) -> list[tuple[float, float]]:
    """(start, end) times of the stretches where ``mask`` holds, gaps < merge_gap_s merged."""
    t = np.asarray(t, dtype=float)
    flags = np.concatenate([[0], np.asarray(mask, dtype=bool).astype(int), [0]])
    edges = np.flatnonzero(np.diff(flags))
    windows: list[tuple[float, float]] = []
    for a, b in zip(edges[::2], edges[1::2]):
        start, end = float(t[a]), float(t[b - 1])
        if windows and start - windows[-1][1] < merge_gap_s:
            windows[-1] = (windows[-1][0], end)
        else:
            windows.append((start, end))
    return windows


def slowdown_windows(t: np.ndarray, c_dot: np.ndarray) -> list[tuple[float, float]]:
    """(start, end) times of the stretches with c_dot < 1 - C_DOT_SLOW_TOL."""
    return time_windows(t, np.asarray(c_dot) < 1.0 - C_DOT_SLOW_TOL)
