"""The figures: the paper's Figs. 2-4 from a reproduction, and the comparison plot.

Every function takes plain per-run tables (anything with ``name`` and
``column(name) -> ndarray``), writes one PNG and returns its path. Headless
(Agg backend).
"""

from __future__ import annotations

import textwrap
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
SSM_COLOR = "tab:green"
#: Each arm's colour, in the order the comparison plot draws them (the tables' order).
ARM_COLORS = {"shielded": SHIELDED_COLOR, "unshielded": UNSHIELDED_COLOR, "ssm": SSM_COLOR}
#: Panel titles wrap at this many characters (three panels share the figure's width).
TITLE_WRAP = 40
LIMIT_COLOR = "black"
NOMINAL_COLOR = "tab:gray"
VIOLATION_COLOR = "tab:red"
SLOWDOWN_COLOR = "0.88"
ROBOT_COLORS = ("tab:blue", "tab:green", "tab:purple")
BOUND_COLOR = "0.35"
# Fig. 4: the robots' torque bounds differ only through small coupling terms (at most
# ~0.02 m/s^2, 4 % of their half-width, ~4 px, in the reproduction): bounds that stay
# within this fraction of the half-width of each other are drawn as one line.
BOUND_MERGE_FRACTION = 0.04
# Fig. 2: the top panel shows the whole curves (to this factor of their maximum); the
# zoom panel spans F-bar_min - max(ZOOM_BELOW_FRACTION F-bar_min, 3 x the deepest
# violation) to ZOOM_ABOVE_FACTOR F-bar_min, where the violations and the minima are.
FIELD_HEADROOM = 1.05
ZOOM_BELOW_FRACTION = 0.15
ZOOM_ABOVE_FACTOR = 1.45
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
    # hollow and small: the violation fill under an unshielded minimum stays visible
    ax.plot(t[k], f[k], "o", color=color, mfc="white", mew=1.2, ms=3.5, zorder=5)
    ax.annotate(
        f"{f[k]:.1f}", (t[k], f[k]), xytext=(8, 8 if above else -12),
        textcoords="offset points", color=color, fontsize=FONT_SIZE - 1, fontweight="bold",
    )


def _field_zoom(f_min: float, lowest: float) -> tuple[float, float]:
    """The zoom panel's y-range: F-bar_min near the bottom, the deepest point inside."""
    depth = max(f_min - lowest, 0.0)
    return f_min - max(ZOOM_BELOW_FRACTION * f_min, 3.0 * depth), ZOOM_ABOVE_FACTOR * f_min


def plot_safety_field(shielded: TickTable, unshielded: TickTable, path: Path) -> Path:
    """Fig. 2: F-bar over time, shielded and unshielded, with F-bar_min.

    The top panel shows both curves whole; the bottom one zooms on F-bar_min, where
    the violations (red, F-bar < F-bar_min) and the encounters' minima are.
    """
    fig, (ax, zoom) = plt.subplots(
        2, 1, figsize=(WIDTH_IN, 5.6), sharex=True, gridspec_kw={"height_ratios": (3, 2)}
    )
    f_min = float(shielded.column("safety_field_min")[0])
    t_s, f_s = shielded.column("t"), shielded.column("safety_field")
    t_u, f_u = unshielded.column("t"), unshielded.column("safety_field")
    finite = np.concatenate([f_s[np.isfinite(f_s)], f_u[np.isfinite(f_u)], [f_min]])
    below = f_u < f_min
    for a in (ax, zoom):
        _shade_slowdowns(a, t_s, shielded.column("c_dot"),
                         "shield slows the task ($\\dot c<1$)" if a is ax else None)
        a.plot(t_u, f_u, color=UNSHIELDED_COLOR, lw=1.4, label="unshielded")
        a.plot(t_s, f_s, color=SHIELDED_COLOR, lw=1.6, label="shielded")
        if below.any():
            a.fill_between(t_u, f_u, f_min, where=below, color=VIOLATION_COLOR, alpha=0.6,
                           linewidth=0, interpolate=True,
                           label="violation ($\\bar F<\\bar F_{min}$)")
        a.axhline(f_min, color=LIMIT_COLOR, ls="--", lw=1.2,
                  label=f"$\\bar F_{{min}}$ = {f_min:g}")
    for window in slowdown_windows(t_s, shielded.column("c_dot")):
        padded = (window[0] - WINDOW_PAD_S, window[1] + WINDOW_PAD_S)
        _annotate_minimum(zoom, t_s, f_s, padded, SHIELDED_COLOR, above=True)
        _annotate_minimum(zoom, t_u, f_u, padded, UNSHIELDED_COLOR, above=False)
    ax.set_ylim(0, FIELD_HEADROOM * float(finite.max()))
    zoom.set_ylim(*_field_zoom(f_min, float(finite.min())))
    zoom.set_xlim(0, max(t_s[-1], t_u[-1]))
    zoom.set_xlabel("t (s)")
    ax.set_ylabel("safety field $\\bar F$")
    zoom.set_ylabel("$\\bar F$ near $\\bar F_{min}$")
    ax.set_title("Human safety field (Fig. 2); below: zoom on $\\bar F_{min}$")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -1.02), ncol=3, frameon=False)
    fig.align_ylabels((ax, zoom))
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


def distinct_bounds(bounds: Sequence[np.ndarray], tol: float) -> list[list[int]]:
    """Group the indices of ``bounds`` (series of one length) whose series stay within
    ``tol`` of the group's first one everywhere: one line per group is drawn."""
    groups: list[list[int]] = []
    for k, series in enumerate(bounds):
        for group in groups:
            if np.max(np.abs(series - bounds[group[0]])) <= tol:
                group.append(k)
                break
        else:
            groups.append([k])
    return groups


def _robots_text(group: Sequence[int]) -> str:
    names = [str(r + 1) for r in group]
    if len(names) == 1:
        return f"robot {names[0]}"
    if [int(n) for n in names] == list(range(int(names[0]), int(names[-1]) + 1)):
        return f"robots {names[0]}-{names[-1]}"
    return "robots " + ", ".join(names)


def plot_accelerations(shielded: TickTable, path: Path, n_robots: int = 3) -> Path:
    """Fig. 4: base joint accelerations of every robot with their torque bounds.

    Bounds of different robots that agree to BOUND_MERGE_FRACTION of their half-width
    are drawn as one grey line, their outer envelope (so no robot's measured
    acceleration seems to cross a bound it kept); a distinct one in the robot's colour.
    """
    t = shielded.column("t")
    fig, axes = plt.subplots(2, 1, figsize=(WIDTH_IN, 6.0), sharex=True)
    legend: dict[str, object] = {}
    for ax, joint in zip(axes, BASE_JOINTS):
        for r in range(n_robots):
            color = ROBOT_COLORS[r % len(ROBOT_COLORS)]
            (line,) = ax.plot(t, shielded.column(f"qdd_{r}_{joint}"), color=color, lw=1.3)
            legend.setdefault(f"robot {r + 1}", line)
        half = 0.5 * float(np.median(
            shielded.column(f"qdd_max_0_{joint}") - shielded.column(f"qdd_min_0_{joint}")))
        for side in ("qdd_min", "qdd_max"):
            series = [shielded.column(f"{side}_{r}_{joint}") for r in range(n_robots)]
            outer = np.min if side == "qdd_min" else np.max
            for group in distinct_bounds(series, BOUND_MERGE_FRACTION * half):
                shared = len(group) > 1
                color = BOUND_COLOR if shared else ROBOT_COLORS[group[0] % len(ROBOT_COLORS)]
                envelope = outer([series[r] for r in group], axis=0)
                (line,) = ax.plot(t, envelope, color=color, ls="--", lw=1.0)
                legend.setdefault(f"torque bounds, {_robots_text(group)}", line)
        ax.set_ylabel(f"$\\ddot q$ {joint} (m/s$^2$)")
        ax.set_title(joint)
    axes[-1].legend(list(legend.values()), list(legend.keys()), loc="upper center",
                    bbox_to_anchor=(0.5, -0.2), ncol=min(len(legend), 4), frameon=False)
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
    """:func:`plot_arms` of the two arms "unshielded" and "shielded"."""
    return plot_arms(metrics, {"unshielded": unshielded, "shielded": shielded}, intervals,
                     title, path)


def plot_arms(
    metrics: Sequence[tuple[str, str]],
    values: dict[str, dict[str, np.ndarray]],
    intervals: dict[str, dict[str, tuple[float, float, float]]],
    title: str,
    path: Path,
) -> Path:
    """Paired episodes per metric: bars of the means with 95 % CIs, one line per episode.

    A mean covers the finite values only (e.g. the episodes that completed the task):
    where some are missing, the arm's label says how many, ``n = k of N``.

    Args:
        metrics: (key, axis label) of each panel.
        values: arm -> key -> per-episode values, paired by index; drawn in the order
            shielded, unshielded, ssm (then any other arm), as the tables.
        intervals: arm -> key -> (mean, low, high).
    """
    n = len(metrics)
    cols = 3
    rows = int(np.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(WIDTH_IN * 1.25, 3.0 * rows), squeeze=False)
    rank = {name: i for i, name in enumerate(ARM_COLORS)}
    names = sorted(values, key=lambda a: rank.get(a, len(rank)))
    arms = [(arm, ARM_COLORS.get(arm, "tab:gray")) for arm in names]
    xs = np.arange(len(arms))
    for ax, (key, label) in zip(axes.flat, metrics):
        for x, (arm, color) in enumerate(arms):
            mean, lo, hi = intervals[arm][key]
            if np.isfinite(mean):
                err = [[mean - lo], [hi - mean]]
                ax.bar(x, mean, color=color, alpha=0.35, width=0.6)
                ax.errorbar(x, mean, yerr=err, color=color, capsize=6, lw=1.6)
        series = [np.asarray(values[arm][key], dtype=float) for arm in names]
        for ys in zip(*series):
            ax.plot(xs, ys, color="0.4", lw=0.8, marker="o", ms=3, alpha=0.7)
        if not any(np.isfinite(v).any() for v in series):
            ax.text(0.5, 0.5, "n/a", transform=ax.transAxes, ha="center", va="center",
                    color="0.5")
            ax.set_yticks([])
        labels = list(names)
        if not all(np.isfinite(v).all() for v in series):
            labels = [f"{name}\nn = {int(np.isfinite(v).sum())} of {len(v)}"
                      for name, v in zip(names, series, strict=True)]
        ax.set_xticks(xs, labels)
        ax.set_xlim(-0.6, len(arms) - 0.4)
        ax.set_title(textwrap.fill(label, TITLE_WRAP))
    for ax in list(axes.flat)[n:]:
        ax.set_visible(False)
    fig.suptitle(title)
    fig.tight_layout(rect=(0.0, 0.0, 1.0, 1.0 - 0.35 / fig.get_figheight()))
    return _save(fig, path)


def plot_ssm(runs: Sequence[TickTable], path: Path) -> Path:
    """F-bar and ssm_margin = min_distance - S_p over time, one line per run.

    Top: the safety field with F-bar_min (below it: an F-bar violation); bottom: the SSM
    margin of ISO/TS 15066 (below 0: min_distance < S_p, an SSM violation). Each run in
    its arm's colour, shaded where it violates.
    """
    fig, axes = plt.subplots(2, 1, figsize=(WIDTH_IN, 6.4), sharex=True)
    f_min = float(runs[0].column("safety_field_min")[0])
    panels = (
        (axes[0], "safety_field", f_min, "$\\bar F$"),
        (axes[1], "ssm_margin", 0.0, "min distance $- S_p$ (m)"),
    )
    for ax, name, limit, ylabel in panels:
        shown = []
        for run in runs:
            t, y = run.column("t"), run.column(name)
            color = ARM_COLORS.get(run.name, "tab:gray")
            ax.plot(t, y, color=color, lw=1.3, label=run.name)
            ax.fill_between(t, y, limit, where=y < limit, color=color, alpha=0.2, lw=0)
            shown.append(y[np.isfinite(y)])
        values = np.concatenate(shown) if shown else np.zeros(1)
        if values.size:
            low, high = float(values.min()), float(np.percentile(values, 95))
            pad = 0.05 * (high - low or 1.0)
            ax.set_ylim(min(low, limit) - pad, max(high, limit) + pad)
        ax.axhline(limit, color=LIMIT_COLOR, lw=1.0,
                   label="$\\bar F_{min}$" if name == "safety_field" else None)
        ax.set_ylabel(ylabel)
    axes[0].set_title("Safety field and ISO/TS 15066 SSM margin, by shield (shaded: violated)")
    axes[0].legend(loc="upper right", ncols=len(runs) + 1)
    axes[1].set_xlabel("t (s)")
    fig.tight_layout()
    return _save(fig, path)
