"""The figures at the size a reader sees them (issue 15, item 16), on synthetic runs.

Fig. 2 shows both curves whole and a violation tall enough to see; Fig. 4 draws one
line per distinct torque bound with a compact legend; compare.png says how many
episodes a mean covers.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from agents import plots

F_MIN = 68.0
T = np.linspace(0.0, 70.0, 701)
#: A violation is visible when the red fill is at least this tall on the saved figure.
MIN_VISIBLE_PX = 12.0
N_ROBOTS = 3


class Table:
    """A TickTable from columns."""

    def __init__(self, name: str, **columns: np.ndarray) -> None:
        self.name = name
        self.columns = columns

    def column(self, name: str) -> np.ndarray:
        return self.columns[name]


@pytest.fixture
def figures(monkeypatch):
    """The figures the plot functions would save, kept open for inspection."""
    kept = []
    monkeypatch.setattr(plots, "_save", lambda fig, path: kept.append(fig) or path)
    yield kept
    for fig in kept:
        plots.plt.close(fig)


def field_runs() -> tuple[Table, Table]:
    """Encounters at 12 s (unshielded 3.2 below F_min) and a far human (F ~ 250) at 40 s."""
    dip = 110.0 - 45.2 * np.exp(-((T - 12.0) / 2.0) ** 2)
    far = 140.0 * np.exp(-((T - 40.0) / 5.0) ** 2)
    f_u = dip + far
    f_s = np.maximum(f_u, F_MIN + 0.9)
    c_dot = np.where((T > 9.0) & (T < 18.0), 0.5, 1.0)
    common = {"t": T, "safety_field_min": np.full_like(T, F_MIN)}
    return (Table("shielded", safety_field=f_s, c_dot=c_dot, **common),
            Table("unshielded", safety_field=f_u, c_dot=np.ones_like(T), **common))


def test_fig2_shows_the_whole_curves_and_a_visible_violation(figures, tmp_path):
    shielded, unshielded = field_runs()
    plots.plot_safety_field(shielded, unshielded, tmp_path / "fig2.png")
    fig = figures[0]
    fig.set_dpi(plots.DPI)  # the size it is saved at
    full, zoom = fig.axes[:2]
    peak = max(shielded.column("safety_field").max(), unshielded.column("safety_field").max())
    assert full.get_ylim()[1] >= peak  # no curve leaves the plot
    deepest = unshielded.column("safety_field").min()
    low, high = zoom.get_ylim()
    assert low < deepest < F_MIN < high
    fig.canvas.draw()
    to_px = zoom.transData.transform
    depth_px = to_px((12.0, F_MIN))[1] - to_px((12.0, deepest))[1]
    assert depth_px >= MIN_VISIBLE_PX
    labels = fig.axes[0].get_legend_handles_labels()[1]
    assert any(label.startswith("violation") for label in labels)


def accel_run(offset_robot: int | None, offset: float) -> Table:
    cols = {"t": T}
    for r in range(N_ROBOTS):
        for joint in plots.BASE_JOINTS:
            bump = 0.01 * np.sin(T + r)  # robots differ by coupling terms of ~0.01 m/s^2
            shift = offset if r == offset_robot else 0.0
            cols[f"qdd_{r}_{joint}"] = 0.2 * np.sin(0.1 * T + r)
            cols[f"qdd_min_{r}_{joint}"] = -0.52 + bump + shift
            cols[f"qdd_max_{r}_{joint}"] = 0.52 + bump + shift
    return Table("shielded", **cols)


def dashed(ax) -> list:
    return [line for line in ax.get_lines() if line.get_linestyle() == "--"]


def test_fig4_draws_one_line_per_distinct_bound(figures, tmp_path):
    plots.plot_accelerations(accel_run(None, 0.0), tmp_path / "fig4.png")
    axes = figures[0].axes
    assert [len(dashed(ax)) for ax in axes[:2]] == [2, 2]  # lower and upper, shared
    legend = [t.get_text() for t in axes[1].get_legend().get_texts()]
    assert legend == ["robot 1", "robot 2", "robot 3", "torque bounds, robots 1-3"]
    upper = dashed(axes[0])[1].get_ydata()
    run = accel_run(None, 0.0)
    np.testing.assert_array_equal(  # the outer envelope: no robot's own bound is wider
        upper, np.max([run.column(f"qdd_max_{r}_base_x") for r in range(N_ROBOTS)], axis=0))


def test_fig4_keeps_a_robot_whose_bound_differs(figures, tmp_path):
    plots.plot_accelerations(accel_run(1, 0.1), tmp_path / "fig4.png")
    axes = figures[0].axes
    assert [len(dashed(ax)) for ax in axes[:2]] == [4, 4]
    legend = [t.get_text() for t in axes[1].get_legend().get_texts()]
    assert "torque bounds, robots 1, 3" in legend and "torque bounds, robot 2" in legend


def test_compare_says_how_many_episodes_a_mean_covers(figures, tmp_path):
    metrics = (("completion_time_s", "task completion time (s)"), ("return", "return"))
    unshielded = {"completion_time_s": np.array([63.0, 63.2]), "return": np.array([1.0, 2.0])}
    shielded = {"completion_time_s": np.array([70.8, np.nan]), "return": np.array([1.5, 2.5])}
    intervals = {arm: {k: (float(np.nanmean(v)), float(np.nanmin(v)), float(np.nanmax(v)))
                       for k, v in values.items()}
                 for arm, values in (("unshielded", unshielded), ("shielded", shielded))}
    plots.plot_comparison(metrics, unshielded, shielded, intervals, "t", tmp_path / "c.png")
    completion, ret = figures[0].axes[:2]
    assert [t.get_text() for t in completion.get_xticklabels()] == [
        "shielded\nn = 1 of 2", "unshielded\nn = 2 of 2"]
    assert [t.get_text() for t in ret.get_xticklabels()] == ["shielded", "unshielded"]


def test_three_arms_are_drawn_in_order(figures, tmp_path):
    metrics = (("return", "return"),)
    values = {arm: {"return": np.array([1.0, 2.0])} for arm in ("ssm", "shielded", "unshielded")}
    intervals = {arm: {"return": (1.5, 1.0, 2.0)} for arm in values}
    plots.plot_arms(metrics, values, intervals, "t", tmp_path / "c.png")
    labels = [t.get_text() for t in figures[0].axes[0].get_xticklabels()]
    assert labels == ["shielded", "unshielded", "ssm"]     # the tables' order


def test_fig5_draws_the_field_and_the_ssm_margin_per_run(figures, tmp_path):
    class Run:
        def __init__(self, name: str, shift: float) -> None:
            self.name = name
            t = np.linspace(0.0, 10.0, 101)
            self._columns = {"t": t, "safety_field": 70.0 + 5 * np.cos(t) + shift,
                             "safety_field_min": np.full_like(t, 68.0),
                             "ssm_margin": np.sin(t) + shift}

        def column(self, name: str) -> np.ndarray:
            return self._columns[name]

    runs = [Run("shielded", 0.0), Run("unshielded", -1.0), Run("ssm", 2.0)]
    plots.plot_ssm(runs, tmp_path / "fig5.png")
    top, bottom = figures[0].axes[:2]
    assert [line.get_label() for line in top.get_lines()[:3]] == [r.name for r in runs]
    assert len(bottom.collections) == 3      # one below-zero fill per run


def test_the_figures_are_written(tmp_path):
    shielded, unshielded = field_runs()
    for path in (plots.plot_safety_field(shielded, unshielded, tmp_path / "fig2.png"),
                 plots.plot_accelerations(accel_run(None, 0.0), tmp_path / "fig4.png")):
        assert Path(path).read_bytes()[:4] == b"\x89PNG"
