"""The ``hri`` command line: reproduce, compare, render, and its bad-input handling.

The scenario runs are shortened (``--duration``) and shared per module; main() is
called in-process except for one check of the installed ``hri`` script.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from agents.cli import EXIT_INPUT_ERROR, main
from agents.compare import bootstrap_mean
from agents.reproduce import ACCEL_TOL_FRACTION, accel_columns, acceleration_bounds

# 18 s covers the first human encounter: the robots pass the human at BS1 at
# t ~ 9-17 s and ride the base torque bounds when they speed up again (t ~ 16.5 s).
FIRST_ENCOUNTER_S = "18"
FIRST_ENCOUNTER_TICKS = 1800
SUMMARY_KEYS = {
    "task_completion_time_s", "min_field_margin", "violation_ticks",
    "robot_caused_violation_ticks", "min_distance_m", "time_c_dot_below_1_s",
    "accel_bound_violations", "shield_status_counts", "shield_tick_time_mean_ms",
    "shield_tick_time_p99_ms", "ssm_violation_ticks", "ssm_moving_violation_ticks",
    "min_ssm_margin",
}
REQUIRED_COLUMNS = {
    "t", "safety_field", "safety_field_min", "c", "c_dot", "c_ddot", "min_distance", "cost",
    "robot_caused_violation", "shield_status", "ssm_separation", "ssm_margin", "ssm_violation",
    *accel_columns(3),
}
FIGURES = ("fig2_safety_field.png", "fig3_scaling.png", "fig4_accelerations.png",
           "fig5_ssm.png")
PNG_MAGIC = b"\x89PNG"
GIF_MAGIC = b"GIF8"
MP4_FTYP = b"ftyp"


def run_cli(argv: list[str]) -> tuple[int, str, str]:
    """main(argv) in-process; returns (exit code, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(argv)
    return code, out.getvalue(), err.getvalue()


def read_csv(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


# ---------------------------------------------------------------------- reproduce
@pytest.fixture(scope="module")
def reproduction(tmp_path_factory) -> tuple[Path, str]:
    out = tmp_path_factory.mktemp("reproduce")
    code, stdout, stderr = run_cli(
        ["reproduce", "--out", str(out), "--duration", FIRST_ENCOUNTER_S, "--no-progress"]
    )
    assert code == 0, stderr
    return out, stdout


def test_reproduce_writes_every_file(reproduction):
    out, _ = reproduction
    for name in ("shielded.csv", "unshielded.csv", "ssm.csv", "summary.json", *FIGURES):
        assert (out / name).stat().st_size > 0, name
    for name in FIGURES:
        assert (out / name).read_bytes()[:4] == PNG_MAGIC


def test_reproduce_csv_has_one_row_per_tick_and_the_columns(reproduction):
    out, _ = reproduction
    for name, statuses in (("shielded.csv", {"optimal", "relaxed", "fallback"}),
                           ("unshielded.csv", {"none"}), ("ssm.csv", {"optimal", "stopped"})):
        rows = read_csv(out / name)
        assert len(rows) == FIRST_ENCOUNTER_TICKS
        assert REQUIRED_COLUMNS <= set(rows[0])
        assert {r["shield_status"] for r in rows} <= statuses
        t = np.array([float(r["t"]) for r in rows])
        assert np.allclose(np.diff(t), 0.01)


def test_reproduce_summary_first_encounter(reproduction):
    out, stdout = reproduction
    summary = json.loads((out / "summary.json").read_text())
    for run in ("shielded", "unshielded"):
        assert SUMMARY_KEYS <= set(summary[run])
    shielded, unshielded = summary["shielded"], summary["unshielded"]
    assert shielded["robot_caused_violation_ticks"] == 0
    assert shielded["violation_ticks"] == 0
    assert unshielded["violation_ticks"] >= 1
    assert unshielded["min_field_margin"] < 0 < shielded["min_field_margin"]
    assert shielded["time_c_dot_below_1_s"] > 0 and unshielded["time_c_dot_below_1_s"] == 0
    # the robots crawl past the human at BS1 with F-bar at F-bar_min (within 5 %)
    assert shielded["time_at_field_min_s"] > 1.0
    (start, end), = shielded["at_field_min_windows_s"]
    assert 10.0 < start < end < 18.0
    assert shielded["accel_bound_violations"] == 0
    assert shielded["base_at_bound_ticks"] > 0  # the shield brakes at the torque limit
    assert shielded["task_completion_time_s"] is None  # truncated: JSON null
    assert shielded["shield_status_counts"]["fallback"] == 0
    assert sum(shielded["shield_status_counts"].values()) == FIRST_ENCOUNTER_TICKS
    assert unshielded["shield_tick_time_mean_ms"] is None
    assert "robot-caused violation ticks" in stdout and "shielded" in stdout
    # the SSM baseline keeps min_distance >= S_p where both others break it, slowing more
    ssm = summary["ssm"]
    assert SUMMARY_KEYS <= set(ssm) and summary["settings"]["shields"] == ["cbf", "ssm", "none"]
    assert ssm["ssm_violation_ticks"] == 0 and ssm["min_ssm_margin"] >= 0.0
    assert shielded["ssm_moving_violation_ticks"] > 0 and unshielded["ssm_violation_ticks"] > 0
    assert ssm["violation_ticks"] == 0 and ssm["min_distance_m"] > shielded["min_distance_m"]
    assert ssm["time_c_dot_below_1_s"] > shielded["time_c_dot_below_1_s"]
    assert "SSM violation ticks" in stdout and "ssm" in stdout


def test_shielded_accelerations_stay_in_their_bounds(reproduction):
    out, _ = reproduction
    rows = read_csv(out / "shielded.csv")
    for r in range(3):
        for joint in ("base_x", "base_y"):
            qdd = np.array([float(row[f"qdd_{r}_{joint}"]) for row in rows])
            lo = np.array([float(row[f"qdd_min_{r}_{joint}"]) for row in rows])
            hi = np.array([float(row[f"qdd_max_{r}_{joint}"]) for row in rows])
            half = 0.5 * (hi - lo)
            assert np.all(lo < hi)
            assert np.all(qdd <= hi + ACCEL_TOL_FRACTION * half)
            assert np.all(qdd >= lo - ACCEL_TOL_FRACTION * half)


def test_acceleration_bounds_are_the_torque_limits():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(2, 4, 4))
    mass = a @ np.swapaxes(a, 1, 2) + 4.0 * np.eye(4)
    bias = rng.normal(size=(2, 4))
    tau_max = np.array([5.0, 4.0, 3.0, 2.0])
    qdd = rng.normal(size=(2, 4))
    lo, hi = acceleration_bounds(mass, bias, tau_max, qdd)
    for j in range(4):
        for bound, sign in ((hi, 1.0), (lo, -1.0)):
            q = qdd.copy()
            q[:, j] = bound[:, j]
            tau = np.einsum("njk,nk->nj", mass, q) + bias
            np.testing.assert_allclose(tau[:, j], sign * tau_max[j])


# ---------------------------------------------------------------------- compare
def test_compare_two_paired_episodes(tmp_path):
    code, stdout, stderr = run_cli(
        ["compare", "--policy", "random", "--episodes", "2", "--seed", "3",
         "--duration", "1.5", "--out", str(tmp_path), "--no-progress"]
    )
    assert code == 0, stderr
    rows = read_csv(tmp_path / "episodes.csv")
    assert [(r["seed"], r["arm"]) for r in rows] == [
        ("3", "shielded"), ("3", "unshielded"), ("4", "shielded"), ("4", "unshielded"),
    ]
    assert {"return", "completion_time_s", "violation_ticks", "robot_caused_violation_ticks",
            "min_field_margin", "min_distance_m", "time_c_dot_below_1_s",
            "fallback_ticks"} <= set(rows[0])
    assert (tmp_path / "compare.png").read_bytes()[:4] == PNG_MAGIC
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["settings"]["episodes"] == 2
    assert "failure rate" in stdout and "95% CI" in stdout
    assert set(summary) == {"settings", "shielded", "unshielded", "shielded_minus_unshielded"}


def test_compare_three_ways(tmp_path):
    """--shield cbf,ssm,none: three arms in table order, ssm - shielded beside today's
    shielded - unshielded, the SSM metrics per episode."""
    code, stdout, stderr = run_cli(
        ["compare", "--shield", "none,ssm,cbf", "--episodes", "1", "--duration", "1",
         "--out", str(tmp_path), "--no-progress"])
    assert code == 0, stderr
    rows = read_csv(tmp_path / "episodes.csv")
    assert [r["arm"] for r in rows] == ["shielded", "unshielded", "ssm"]
    assert {"ssm_violation_ticks", "ssm_moving_violation_ticks", "min_ssm_margin"} <= set(rows[0])
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert {"ssm", "shielded_minus_unshielded", "ssm_minus_shielded"} <= set(summary)
    assert summary["ssm"]["min_ssm_margin"]["mean"] > 0
    header = stdout.splitlines()[2]
    assert header.index("shielded") < header.index("unshielded") < header.index("ssm -")


def test_bootstrap_mean_is_seeded_and_skips_nan():
    values = [1.0, 2.0, math.nan, 4.0, 7.0]
    a = bootstrap_mean(values, np.random.default_rng(1))
    b = bootstrap_mean(values, np.random.default_rng(1))
    assert a == b
    assert a.n == 4 and a.mean == pytest.approx(3.5)
    assert a.low <= a.mean <= a.high
    assert math.isnan(bootstrap_mean([math.nan], np.random.default_rng(1)).mean)


def test_compare_loads_a_saved_sb3_model(tmp_path):
    """A SAC model: PPO.load fails on it first, then SAC.load succeeds."""
    gym = pytest.importorskip("gymnasium")
    sb3 = pytest.importorskip("stable_baselines3")

    class SpacesOnly(gym.Env):
        observation_space = gym.spaces.Box(-np.inf, np.inf, (119,), np.float32)
        action_space = gym.spaces.Box(-1.0, 1.0, (25,), np.float32)

    model_path = tmp_path / "sac_model"
    sb3.SAC("MlpPolicy", SpacesOnly(), buffer_size=1, policy_kwargs={"net_arch": [4]},
            device="cpu").save(model_path)
    code, stdout, stderr = run_cli(
        ["compare", "--policy", str(model_path), "--episodes", "1", "--duration", "0.2",
         "--out", str(tmp_path / "out"), "--no-progress"]
    )
    assert code == 0, stderr
    assert "sac_model.zip" in stdout
    assert len(read_csv(tmp_path / "out" / "episodes.csv")) == 2


# ---------------------------------------------------------------------- render
def test_render_writes_a_small_gif(tmp_path):
    code, stdout, stderr = run_cli(
        ["render", "--out", str(tmp_path), "--duration", "0.6", "--no-progress"]
    )
    assert code == 0, stderr
    gif = tmp_path / "reproduction.gif"
    data = gif.read_bytes()
    assert data[:4] == GIF_MAGIC
    assert len(data) < 300_000
    assert str(gif) in stdout


def test_render_writes_an_mp4(tmp_path):
    pytest.importorskip("moviepy")
    code, stdout, stderr = run_cli(["render", "--out", str(tmp_path), "--duration", "0.6",
                                    "--format", "mp4", "--no-progress"])
    assert code == 0, stderr
    data = (tmp_path / "reproduction.mp4").read_bytes()
    assert data[4:8] == MP4_FTYP
    assert not (tmp_path / "reproduction.gif").exists()


def test_compare_counts_whole_paired_episodes(tmp_path):
    code, _, stderr = run_cli(["compare", "--policy", "paper", "--episodes", "2",
                               "--duration", "0.3", "--out", str(tmp_path)])
    assert code == 0, stderr
    assert "2/2 ep" in stderr and "4.0" not in stderr and "/4" not in stderr


def test_compare_against_a_learned_human(tmp_path):
    """``compare --human``: the policy against a (tiny) learned human and the scripted one."""
    pytest.importorskip("stable_baselines3")
    from agents.train_human import train_human

    model = train_human(64, tmp_path / "human", ppo_kwargs={"n_steps": 64, "batch_size": 32})
    code, stdout, stderr = run_cli(["compare", "--human", str(model.model_path), "--episodes",
                                    "1", "--out", str(tmp_path / "out"), "--no-progress"])
    assert code == 0, stderr
    summary = json.loads((tmp_path / "out" / "human_compare.json").read_text())
    assert set(summary) == {"learned/shield", "learned/none", "scripted/shield", "scripted/none"}
    assert summary["learned/shield"]["robot_caused_violation_ticks"] == 0
    assert summary["scripted/shield"]["robot_caused_violation_ticks"] == 0
    assert summary["scripted/none"]["violation_ticks"] > 0   # the control: unshielded violates


# ---------------------------------------------------------------------- bad input
@pytest.mark.parametrize("command", ["reproduce", "compare", "render", "train", "train-human"])
def test_help(command):
    code, stdout, _ = run_cli([command, "--help"])
    assert code == 0
    assert "--out" in stdout


def _bad_input_cases(tmp: Path) -> dict[str, list[str]]:
    a_file = tmp / "a_file"
    a_file.write_text("not a directory")
    junk_model = tmp / "junk.zip"
    junk_model.write_bytes(b"this is not a saved model")
    out = str(tmp / "out")
    return {
        "unknown policy": ["compare", "--policy", "telepathy", "--out", out],
        "missing model": ["compare", "--policy", str(tmp / "missing.zip"), "--out", out],
        "zero episodes": ["compare", "--episodes", "0", "--out", out],
        "negative duration": ["reproduce", "--duration", "-3", "--out", out],
        "unwritable out": ["render", "--out", str(a_file / "sub")],
        "missing out": ["reproduce"],
        "no command": [],
        "unloadable model": ["compare", "--policy", str(junk_model), "--out", out],
        "missing human model": ["compare", "--human", str(tmp / "no_human.zip"), "--out", out],
        "unknown algorithm": ["train", "--algo", "dqn", "--timesteps", "10", "--out", out],
        "zero timesteps": ["train", "--timesteps", "0", "--out", out],
        "too many envs": ["train", "--timesteps", "10", "--n-envs", "999", "--out", out],
        "unknown fidelity": ["train", "--fidelity", "exact", "--timesteps", "10", "--out", out],
        "zero human steps": ["train-human", "--steps", "0", "--out", out],
        "unknown shield": ["compare", "--shield", "cbf,iso", "--out", out],
        "reproduce without cbf": ["reproduce", "--shield", "ssm,none", "--out", out],
        "unknown plant": ["reproduce", "--plant", "euler", "--out", out],
    }


@pytest.mark.parametrize(
    "case",
    ["unknown policy", "missing model", "zero episodes", "negative duration",
     "unwritable out", "missing out", "no command", "unloadable model",
     "missing human model", "unknown algorithm", "zero timesteps", "too many envs",
     "unknown fidelity", "zero human steps", "unknown shield", "reproduce without cbf",
     "unknown plant"],
)
def test_bad_input_is_one_line_and_exit_2(case, tmp_path):
    if case == "unloadable model":
        pytest.importorskip("stable_baselines3")
    code, stdout, stderr = run_cli(_bad_input_cases(tmp_path)[case])
    assert code == EXIT_INPUT_ERROR
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    assert "error" in lines[0]
    assert "Traceback" not in stderr + stdout
    assert not (tmp_path / "out").exists()  # a failed command leaves no empty --out


def test_a_failed_command_keeps_an_out_dir_that_existed(tmp_path):
    out = tmp_path / "existing"
    out.mkdir()
    code, _, _ = run_cli(["compare", "--policy", str(tmp_path / "no.zip"), "--out", str(out)])
    assert code == EXIT_INPUT_ERROR and out.is_dir()
    nested = tmp_path / "a" / "b" / "c"
    code, _, _ = run_cli(["compare", "--policy", str(tmp_path / "no.zip"),
                          "--out", str(nested)])
    assert code == EXIT_INPUT_ERROR and not (tmp_path / "a").exists()


@pytest.mark.parametrize(("flag", "expected"), [([], {}), (["--fidelity", "ideal"],
                                                            {"fidelity": "ideal"})])
def test_train_passes_the_fidelity_to_the_envs(flag, expected, tmp_path, monkeypatch):
    """--fidelity reaches train()'s env_kwargs (without it the env's default, paper)."""
    pytest.importorskip("stable_baselines3")
    import agents.train

    def stub(**kwargs):  # stops the command where it would start training
        raise ValueError(f"env_kwargs={kwargs['env_kwargs'] or {}}")

    monkeypatch.setattr(agents.train, "train", stub)
    code, _, stderr = run_cli(["train", "--timesteps", "10", *flag,
                               "--out", str(tmp_path / "out")])
    assert code == EXIT_INPUT_ERROR and f"env_kwargs={expected}" in stderr


RL_COMMANDS = {
    "train": ["train", "--timesteps", "10"],
    "train-human": ["train-human", "--steps", "10"],
    "compare --human": ["compare", "--human", "human_model.zip"],
}


@pytest.mark.parametrize("missing", ["stable_baselines3", "torch"])
@pytest.mark.parametrize("command", RL_COMMANDS)
def test_rl_commands_without_the_rl_extra_say_so_in_one_line(command, missing, tmp_path,
                                                             monkeypatch):
    monkeypatch.setitem(sys.modules, missing, None)  # import fails as if not installed
    out = tmp_path / "out"
    code, stdout, stderr = run_cli([*RL_COMMANDS[command], "--out", str(out)])
    assert code == EXIT_INPUT_ERROR
    assert stderr.strip().splitlines() == [
        f"hri {command.split()[0]}: error: {command} needs the rl extra ({missing} is "
        "missing): pip install 'hri-envs[rl]'"
    ]
    assert not out.exists()


def test_mp4_without_moviepy_says_so_in_one_line(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "moviepy", None)
    out = tmp_path / "out"
    code, _, stderr = run_cli(["render", "--format", "mp4", "--out", str(out)])
    assert code == EXIT_INPUT_ERROR
    assert len(stderr.strip().splitlines()) == 1
    assert "pip install 'hri-envs[video]'" in stderr
    assert not out.exists()


def test_installed_script_reports_bad_input_in_one_line(tmp_path):
    script = shutil.which("hri")
    argv = [script] if script else [sys.executable, "-m", "agents.cli"]
    proc = subprocess.run(
        [*argv, "compare", "--policy", "telepathy", "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode == EXIT_INPUT_ERROR
    assert proc.stderr.strip().splitlines() == [
        "hri compare: error: unknown policy 'telepathy': choose paper, random, adversarial "
        "or the path of a stable-baselines3 model (.zip)"
    ]
    assert proc.stdout == ""


def test_reproduce_with_pybullet_stepping_gives_the_same_numbers(tmp_path):
    """`hri reproduce --plant bullet` (PyBullet at every physics step) and the default
    compiled plant write the same summary for the first 5 s (the robots start at 3 s),
    but for wall-clock times, to 1e-9 relative; the counts are equal."""
    summaries = {}
    for plant in ("chain", "bullet"):
        out = tmp_path / plant
        code, _, stderr = run_cli(["reproduce", "--out", str(out), "--duration", "5",
                                   "--shield", "cbf,none", "--plant", plant, "--no-progress"])
        assert code == 0, stderr
        summaries[plant] = json.loads((out / "summary.json").read_text())
    compared = 0
    for run in ("shielded", "unshielded"):
        for key, value in summaries["bullet"][run].items():
            other = summaries["chain"][run][key]
            if "time" in key and ("wall" in key or "_ms" in key):
                continue
            if isinstance(value, float):
                assert other == pytest.approx(value, rel=1e-9, abs=1e-12, nan_ok=True), key
            else:
                assert other == value, key
            compared += 1
    assert compared > 20
