"""The figures: the paper's Figs. 2-4 from a reproduction, and the comparison plot.

Every function takes plain per-run tables (anything with ``name`` and
``column(name) -> ndarray``), writes one PNG and returns its path. Headless
(Agg backend).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Protocol

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from agents.windows import C_DOT_SLOW_TOL, slowdown_windows  # noqa: E402

DPI = 130
WIDTH_IN = 8.0
FONT_SIZE = 10
SHIELDED_COLOR = "tab:blue"
UNSHIELDED_COLOR = "tab:orange"
LIMIT_COLOR = "black"
NOMINAL_COLOR = "tab:gray"
VIOLATION_COLOR = "tab:red"
SLOWDOWN_COLOR = "0.88"
ROBOT_COLORS = ("tab:blue", "tab:green", "tab:purple")
# F-bar grows without bound as the human walks away; show up to this multiple of F-bar_min.
FIELD_YMAX_FACTOR = 3.0
BASE_JOINTS = ("base_x", "base_y")
WINDOW_PAD_S = 1.0  # look for an encounter's minimum this far around the slow-down

plt.rcParams.update(
    {
        "font.size": FONT_SIZE,
        "axes.titlesize": FONT_SIZE + 1,
        "axes.labelsize": FONT_SIZE,
        "legend.fontsize": FONT_SIZE - 1,
        "axes.grid": True,
        "grid.alpha": 0.3,
        "axes.spines.top": False,
        "axes.spines.right": False,
    }
)


class TickTable(Protocol):
    """One run's per-tick columns."""

    name: str

    def column(self, name: str) -> np.ndarray: ...


def _save(fig: Figure, path: Path) -> Path:
    fig.savefig(path, dpi=DPI, bbox_inches="tight")
    plt.close(fig)
    return path


def _shade_slowdowns(ax: Axes, t: np.ndarray, c_dot: np.ndarray, label: str | None) -> None:
    """Grey bands where c_dot < 1 (the shield slows the task)."""
    slow = c_dot < 1.0 - C_DOT_SLOW_TOL
    if slow.any():
        ax.fill_between(
            t, 0, 1, where=slow, color=SLOWDOWN_COLOR, transform=ax.get_xaxis_transform(),
            linewidth=0, label=label, zorder=0,
        )


def _annotate_minimum(
    ax: Axes, t: np.ndarray, f: np.ndarray, window: tuple[float, float], color: str,
    above: bool,
) -> None:
    """Mark and label the minimum of ``f`` inside ``window``."""
    inside = (t >= window[0]) & (t <= window[1])
    if not inside.any():
        return
    k = np.flatnonzero(inside)[np.argmin(f[inside])]
    ax.plot(t[k], f[k], "o", color=color, ms=4, zorder=5)
    ax.annotate(
        f"{f[k]:.1f}", (t[k], f[k]), xytext=(8, 8 if above else -12),
        textcoords="offset points", color=color, fontsize=FONT_SIZE - 1, fontweight="bold",
    )


def plot_safety_field(shielded: TickTable, unshielded: TickTable, path: Path) -> Path:
    """Fig. 2: F-bar over time, shielded and unshielded, with F-bar_min."""
    fig, ax = plt.subplots(figsize=(WIDTH_IN, 3.8))
    f_min = float(shielded.column("safety_field_min")[0])
    t_s = shielded.column("t")
    _shade_slowdowns(ax, t_s, shielded.column("c_dot"), "shield slows the task ($\\dot c<1$)")
    t_u, f_u = unshielded.column("t"), unshielded.column("safety_field")
    ax.plot(t_u, f_u, color=UNSHIELDED_COLOR, lw=1.4, label="unshielded")
    ax.plot(t_s, shielded.column("safety_field"), color=SHIELDED_COLOR, lw=1.6, label="shielded")
    below = f_u < f_min
    if below.any():
        ax.fill_between(
            t_u, f_u, f_min, where=below, color=VIOLATION_COLOR, alpha=0.6, linewidth=0,
            interpolate=True, label="violation ($\\bar F<\\bar F_{min}$)",
        )
    ax.axhline(f_min, color=LIMIT_COLOR, ls="--", lw=1.2, label=f"$\\bar F_{{min}}$ = {f_min:g}")
    for window in slowdown_windows(t_s, shielded.column("c_dot")):
        padded = (window[0] - WINDOW_PAD_S, window[1] + WINDOW_PAD_S)
        _annotate_minimum(ax, t_s, shielded.column("safety_field"), padded, SHIELDED_COLOR,
                          above=True)
        _annotate_minimum(ax, t_u, f_u, padded, UNSHIELDED_COLOR, above=False)
    ax.set_ylim(0, FIELD_YMAX_FACTOR * f_min)
    ax.set_xlim(0, max(t_s[-1], t_u[-1]))
    ax.set_xlabel("t (s)")
    ax.set_ylabel("safety field $\\bar F$")
    ax.set_title("Human safety field (Fig. 2)")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.18), ncol=3, frameon=False)
    return _save(fig, path)


def plot_scaling(shielded: TickTable, path: Path) -> Path:
    """Fig. 3: c, c_dot, c_ddot of the shielded run against the nominal t, 1, 0."""
    t = shielded.column("t")
    fig, axes = plt.subplots(3, 1, figsize=(WIDTH_IN, 6.0), sharex=True)
    series = (
        ("c", "$c$ (s)", t, "nominal $c=t$"),
        ("c_dot", "$\\dot c$", np.ones_like(t), "nominal $\\dot c=1$"),
        ("c_ddot", "$\\ddot c$ (1/s)", np.zeros_like(t), "nominal $\\ddot c=0$"),
    )
    c_dot = shielded.column("c_dot")
    for ax, (name, label, nominal, nominal_label) in zip(axes, series):
        _shade_slowdowns(ax, t, c_dot, None)
        ax.plot(t, nominal, color=NOMINAL_COLOR, ls="--", lw=1.2, label=nominal_label)
        ax.plot(t, shielded.column(name), color=SHIELDED_COLOR, lw=1.4, label="shielded")
        ax.set_ylabel(label)
        ax.legend(loc="best", framealpha=0.9)
    axes[1].set_ylim(bottom=min(0.0, float(c_dot.min())) - 0.05, top=1.15)
    axes[-1].set_xlabel("t (s)")
    axes[-1].set_xlim(0, t[-1])
    axes[0].set_title("Time scaling of the shielded run (Fig. 3); grey: $\\dot c<1$")
    fig.align_ylabels(axes)
    return _save(fig, path)


def plot_accelerations(shielded: TickTable, path: Path, n_robots: int = 3) -> Path:
    """Fig. 4: base joint accelerations of every robot with their torque bounds."""
    t = shielded.column("t")
    fig, axes = plt.subplots(2, 1, figsize=(WIDTH_IN, 6.0), sharex=True)
    for ax, joint in zip(axes, BASE_JOINTS):
        for r in range(n_robots):
            color = ROBOT_COLORS[r % len(ROBOT_COLORS)]
            lo = shielded.column(f"qdd_min_{r}_{joint}")
            hi = shielded.column(f"qdd_max_{r}_{joint}")
            ax.plot(t, hi, color=color, ls="--", lw=0.9, alpha=0.8)
            ax.plot(t, lo, color=color, ls="--", lw=0.9, alpha=0.8,
                    label=f"robot {r + 1} bounds")
            ax.plot(t, shielded.column(f"qdd_{r}_{joint}"), color=color, lw=1.3,
                    label=f"robot {r + 1} measured")
        ax.set_ylabel(f"$\\ddot q$ {joint} (m/s$^2$)")
        ax.set_title(joint)
    handles, labels = axes[0].get_legend_handles_labels()
    # ncol columns fill top-down: one column per robot, measured above bounds.
    order = sorted(range(len(labels)), key=lambda k: (labels[k].split()[1], "bounds" in labels[k]))
    axes[-1].legend(
        [handles[k] for k in order], [labels[k] for k in order], loc="upper center",
        bbox_to_anchor=(0.5, -0.2), ncol=n_robots, frameon=False,
    )
    axes[-1].set_xlabel("t (s)")
    axes[-1].set_xlim(0, t[-1])
    fig.suptitle(
        "Base accelerations of the shielded run and their torque bounds (Fig. 4)", y=0.98
    )
    fig.align_ylabels(axes)
    return _save(fig, path)


def plot_comparison(
    metrics: Sequence[tuple[str, str]],
    unshielded: dict[str, np.ndarray],
    shielded: dict[str, np.ndarray],
    intervals: dict[str, dict[str, tuple[float, float, float]]],
    title: str,
    path: Path,
) -> Path:
    """Paired episodes per metric: bars of the means with 95 % CIs, one line per episode.

    Args:
        metrics: (key, axis label) of each panel.
        unshielded, shielded: key -> per-episode values, paired by index.
        intervals: arm ("unshielded"/"shielded") -> key -> (mean, low, high).
    """
    n = len(metrics)
    cols = 3
    rows = int(np.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(WIDTH_IN * 1.25, 3.0 * rows), squeeze=False)
    arms = (("unshielded", UNSHIELDED_COLOR), ("shielded", SHIELDED_COLOR))
    for ax, (key, label) in zip(axes.flat, metrics):
        for x, (arm, color) in enumerate(arms):
            mean, lo, hi = intervals[arm][key]
            if np.isfinite(mean):
                err = [[mean - lo], [hi - mean]]
                ax.bar(x, mean, color=color, alpha=0.35, width=0.6)
                ax.errorbar(x, mean, yerr=err, color=color, capsize=6, lw=1.6)
        a, b = unshielded[key], shielded[key]
        for ya, yb in zip(a, b):
            ax.plot([0, 1], [ya, yb], color="0.4", lw=0.8, marker="o", ms=3, alpha=0.7)
        if not (np.isfinite(a).any() or np.isfinite(b).any()):
            ax.text(0.5, 0.5, "n/a", transform=ax.transAxes, ha="center", va="center",
                    color="0.5")
            ax.set_yticks([])
        ax.set_xticks([0, 1], ["unshielded", "shielded"])
        ax.set_xlim(-0.6, 1.6)
        ax.set_title(label)
    for ax in list(axes.flat)[n:]:
        ax.set_visible(False)
    fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path)
